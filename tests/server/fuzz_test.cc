// Deterministic mutation fuzzing of the untrusted-input boundary: the BVH parser and the
// request validation (server/convert.h), thousands of cases in a few seconds in every CTest
// run. Whatever the input: no crash, no hang, an OK result holds only finite, in-range
// values (the features the model would see included), and an error names a request field
// and quotes input only as printable ASCII.
#include <cmath>
#include <cstdio>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "gtest/gtest.h"
#include "motion/bvh.h"
#include "motion/dataset.h"
#include "motion/features.h"
#include "server/convert.h"
#include "tests/testing/random_model.h"
#include "tests/testing/test_server.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

ModelInfo Info() { return testing::TestModelInfo(); }

// A 20-frame walk on the model skeleton, as a client would upload it.
std::string SeedBvh(const Skeleton& sk) {
  BvhClip clip;
  clip.skeleton = sk;
  clip.motion.frame_time = 1.0 / 30.0;
  clip.motion.Resize(20, sk.NumJoints());
  for (int f = 0; f < 20; ++f)
    for (int j = 0; j < sk.NumJoints(); ++j) {
      clip.motion.T(f, j) = sk.joints[j].offset;
      if (j == 1) clip.motion.T(f, j).z += 4.0 * f;
      clip.motion.R(f, j) = Quat::AxisAngle({1, 0, 0}, 0.01 * (f + j));
    }
  return WriteBvh(clip);
}

// Tokens that have broken parsers: non-numbers, numbers at and past every limit, control bytes.
const std::vector<std::string>& Nasty() {
  static const std::vector<std::string> kNasty = {
      "1e308", "-1e308", "1e39", "3.5e38", "1e-320", "nan", "-nan", "inf", "-inf", "NaN", "1e999",
      "0x1p1023", "99999999", "100000001", "-0", "", " ", "{", "}", "\x1b[2J", "\xe9", "\xef\xbb\xbf",
      "\x00", "JOINT", "End Site", "OFFSET", "CHANNELS 7", "MOTION", "Frames: 999999999",
      std::string(600, '9'), "1." + std::string(400, '1'), "\r\n", "\n\n\n"};
  return kNasty;
}

std::string Mutate(std::string s, std::mt19937_64* rng) {
  std::uniform_int_distribution<int> op(0, 5);
  const int rounds = (*rng)() % 2 ? 1 : 1 + static_cast<int>((*rng)() % 4);
  for (int r = 0; r < rounds && !s.empty(); ++r) {
    const size_t at = (*rng)() % s.size();
    switch (op(*rng)) {
      case 0:  // flip a byte
        s[at] = static_cast<char>((*rng)() & 0xff);
        break;
      case 1:  // delete a span
        s.erase(at, 1 + (*rng)() % 16);
        break;
      case 2: {  // insert a nasty token
        const auto& n = Nasty();
        s.insert(at, n[(*rng)() % n.size()]);
        break;
      }
      case 3: {  // replace the token at `at` with a nasty one
        size_t b = at, e = at;
        while (b > 0 && s[b - 1] != ' ' && s[b - 1] != '\n') --b;
        while (e < s.size() && s[e] != ' ' && s[e] != '\n') ++e;
        const auto& n = Nasty();
        s.replace(b, e - b, n[(*rng)() % n.size()]);
        break;
      }
      case 4: {  // duplicate a line
        const size_t b = s.rfind('\n', at), e = s.find('\n', at);
        if (b != std::string::npos && e != std::string::npos) s.insert(e, s.substr(b, e - b));
        break;
      }
      default:  // truncate
        s.resize(at);
    }
  }
  return s;
}

void ExpectPrintable(absl::string_view message) {
  for (char c : message) ASSERT_TRUE(c >= 0x20 && c < 0x7f) << "byte " << static_cast<int>(c) << " in: " << message;
}

TEST(Fuzz, BvhParserNeverCrashesAndKeepsItsPromises) {
  const ModelInfo info = Info();
  const std::string seed = SeedBvh(info.skeleton);
  std::mt19937_64 rng(20261216);
  int ok = 0;
  for (int i = 0; i < 20000; ++i) {
    const std::string text = Mutate(seed, &rng);
    absl::StatusOr<BvhClip> clip = ParseBvh(text);
    if (!clip.ok()) {
      EXPECT_EQ(clip.status().code(), absl::StatusCode::kInvalidArgument);
      ExpectPrintable(clip.status().message());
      continue;
    }
    ++ok;
    for (const Vec3& t : clip->motion.translations)
      ASSERT_TRUE(std::abs(t.x) <= 1e8 && std::abs(t.y) <= 1e8 && std::abs(t.z) <= 1e8) << "case " << i;
    for (const Quat& q : clip->motion.rotations)
      ASSERT_TRUE(std::isfinite(q.w) && std::isfinite(q.x) && std::isfinite(q.y) && std::isfinite(q.z)) << "case " << i;
  }
  EXPECT_GT(ok, 500) << "the mutations should leave some files valid";
  std::printf("%d of 20000 mutated files parsed\n", ok);
}

TEST(Fuzz, TransferValidationAcceptsOnlyWhatTheModelCanTake) {
  const ModelInfo info = Info();
  const std::string seed = SeedBvh(info.skeleton);
  std::mt19937_64 rng(7);
  int ok = 0;
  for (int i = 0; i < 8000; ++i) {
    v1::TransferRequest r;
    r.set_bvh(Mutate(seed, &rng));
    r.set_style(i % 7 == 0 ? Mutate("elderly", &rng) : "elderly");
    if (i % 5 == 0) r.set_strength(std::ldexp(static_cast<float>(rng() % 1000) / 500.0f - 1.0f, rng() % 300 - 150));
    absl::StatusOr<ResolvedTransfer> t = ResolveTransfer(r, info, {});
    if (!t.ok()) {
      EXPECT_EQ(t.status().code(), absl::StatusCode::kInvalidArgument);
      ExpectPrintable(t.status().message());
      const absl::string_view m = t.status().message();
      EXPECT_TRUE(absl::StartsWith(m, "bvh: ") || absl::StartsWith(m, "style: ") || absl::StartsWith(m, "strength: "))
          << m;
      continue;
    }
    ++ok;
    // What passed validation encodes to finite features: nothing non-finite reaches the model.
    absl::StatusOr<Features> f = Encode(info.spec, info.skeleton, t->spec.input);
    ASSERT_OK(f);
    for (float v : f->data) ASSERT_TRUE(std::isfinite(v)) << "case " << i;
  }
  EXPECT_GT(ok, 150);
  std::printf("%d of 8000 mutated transfers passed validation\n", ok);
}

// Also on a server with a few-step student, whose default for a fresh walk is the few-step
// sampler: what an unset sampler resolves to must pass the same bounds.
TEST(Fuzz, SynthesizeValidationNamesTheField) {
  for (const bool student : {false, true}) {
    ModelInfo info = Info();
    if (student) info.student_version = "fuzz-student";
    std::mt19937_64 rng(11);
    const std::vector<float> floats = {0.0f, -0.0f, 1.0f, 10.0f, 10.000001f, -1.0f, 1e-45f, 3.4e38f, 1e30f,
                                       std::numeric_limits<float>::infinity(), -std::numeric_limits<float>::infinity(),
                                       std::numeric_limits<float>::quiet_NaN(), 4.0f, 20.0f, 0.5f};
    const std::vector<std::string> names = {"walk", "elderly", "1", "99", "", "-1", "\x1b[31m", "\xe9", "walk ",
                                            std::string(300, 'w'), "0000000000000000000001", "18446744073709551617"};
    for (int i = 0; i < 5000; ++i) {
      v1::SynthesizeRequest r;
      r.set_content(names[rng() % names.size()]);
      r.set_style(names[rng() % names.size()]);
      if (rng() % 2) r.set_frames(static_cast<uint32_t>(rng() % 3 == 0 ? rng() : rng() % 700));
      else r.set_seconds(floats[rng() % floats.size()]);
      r.set_sampler(static_cast<v1::Sampler>(rng() % 4));
      r.set_steps(static_cast<uint32_t>(rng() % 3 == 0 ? rng() : rng() % 120));
      if (rng() % 2) r.set_guidance(floats[rng() % floats.size()]);
      if (rng() % 3 == 0) r.set_eta(floats[rng() % floats.size()]);
      if (rng() % 3 == 0) r.set_temperature(floats[rng() % floats.size()]);
      r.set_preview_every(static_cast<uint32_t>(rng() % 3 == 0 ? rng() : rng() % 10));
      absl::StatusOr<ResolvedSynthesize> s = ResolveSynthesize(r, info, {});
      if (!s.ok()) {
        EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument);
        ExpectPrintable(s.status().message());
        const absl::string_view m = s.status().message();
        bool named = false;
        for (const char* field : {"content: ", "style: ", "frames: ", "seconds: ", "length: ", "sampler: ", "steps: ",
                                  "guidance: ", "eta: ", "temperature: ", "preview_every: "})
          named = named || absl::StartsWith(m, field);
        EXPECT_TRUE(named) << m;
        continue;
      }
      const SampleSpec& spec = s->spec;
      EXPECT_GE(spec.frames, info.min_frames);
      EXPECT_LE(spec.frames, info.max_frames);
      EXPECT_GE(spec.steps, 1);
      EXPECT_LE(spec.steps, info.diffusion_steps);
      EXPECT_TRUE(std::isfinite(spec.guidance) && spec.guidance >= 0 && spec.guidance <= 10);
      absl::StatusOr<float> eta = ResolveEta(info, spec.sampler, spec.eta);
      ASSERT_OK(eta);
      EXPECT_TRUE(*eta >= 0 && *eta <= 1) << *eta;
      absl::StatusOr<float> temperature = ResolveTemperature(info, spec.sampler, spec.temperature);
      ASSERT_OK(temperature);
      EXPECT_TRUE(*temperature >= kMinTemperature && *temperature <= 1) << *temperature;
      if (r.sampler() == v1::SAMPLER_UNSPECIFIED) {
        EXPECT_EQ(spec.sampler, student ? SamplerKind::kFast : SamplerKind::kDdim);
      }
      if (spec.sampler == SamplerKind::kFast) {
        EXPECT_LE(spec.steps, info.sampling.max_fast_steps);
      }
    }
  }
}

// The messages item 7 of issue 10 asked to fix.
TEST(Fuzz, MessagesSayWhatTheValueWas) {
  const ModelInfo info = Info();
  v1::SynthesizeRequest r;
  r.set_content("walk");
  r.set_style("normal");
  r.set_frames(60);
  r.set_guidance(10.000001f);
  EXPECT_STATUS(ResolveSynthesize(r, info, {}), absl::StatusCode::kInvalidArgument,
                "guidance: must be finite in [0, 10], got 10.000001");
  r.set_guidance(-0.5f);
  EXPECT_STATUS(ResolveSynthesize(r, info, {}), absl::StatusCode::kInvalidArgument, "got -0.5");
}

}  // namespace
}  // namespace walkgen
