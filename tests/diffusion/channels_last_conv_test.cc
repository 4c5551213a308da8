#include "diffusion/channels_last_conv.h"

#include <cmath>
#include <cstdint>
#include <cstring>
#include <random>
#include <thread>
#include <vector>

#include <omp.h>

#include "diffusion/precision.h"
#include "gtest/gtest.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

std::vector<float> RandomValues(size_t n, uint32_t seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> d(0.0f, 1.0f);
  std::vector<float> v(n);
  for (float& x : v) x = d(rng);
  return v;
}

// Round to bfloat16 (nearest, ties to even) as LibTorch and oneDNN do.
uint16_t ToBf16(float f) {
  uint32_t bits;
  std::memcpy(&bits, &f, 4);
  return static_cast<uint16_t>((bits + 0x7fff + ((bits >> 16) & 1)) >> 16);
}
float FromBf16(uint16_t h) {
  const uint32_t bits = static_cast<uint32_t>(h) << 16;
  float f;
  std::memcpy(&f, &bits, 4);
  return f;
}

// x (rows, frames, in) through the convolution in double: (rows, out_frames, out).
std::vector<double> Reference(const Conv1dShape& s, const std::vector<float>& x, int64_t rows, int64_t frames,
                              const std::vector<float>& w, const std::vector<float>* bias) {
  const int64_t out_frames = s.OutFrames(frames);
  std::vector<double> y(rows * out_frames * s.out, 0.0);
  for (int64_t r = 0; r < rows; ++r)
    for (int64_t t = 0; t < out_frames; ++t)
      for (int64_t o = 0; o < s.out; ++o) {
        double acc = bias != nullptr ? (*bias)[o] : 0.0;
        for (int64_t k = 0; k < s.kernel; ++k) {
          const int64_t f = t * s.stride - s.pad + k * s.dilation;
          if (f < 0 || f >= frames) continue;
          for (int64_t i = 0; i < s.in; ++i)
            acc += static_cast<double>(w[(o * s.in + i) * s.kernel + k]) * x[(r * frames + f) * s.in + i];
        }
        y[(r * out_frames + t) * s.out + o] = acc;
      }
  return y;
}

std::vector<bool> Precisions() {
  std::vector<bool> p = {false};
  if (CpuHasNativeBf16()) p.push_back(true);
  return p;
}

// Every shape the network uses (kernel 3 padded, kernel 3 stride 2, kernel 1) against a plain
// loop, at several batches and lengths through one object, with and without a bias.
TEST(ChannelsLastConv1d, ComputesTheConvolution) {
  const std::vector<Conv1dShape> shapes = {{5, 7, 3, 1, 1, 1, 1}, {16, 32, 3, 2, 1, 1, 1}, {24, 8, 1, 1, 0, 1, 1},
                                           {6, 6, 3, 1, 2, 2, 1}};
  for (bool bf16 : Precisions()) {
    for (const Conv1dShape& s : shapes) {
      for (bool with_bias : {true, false}) {
        SCOPED_TRACE(::testing::Message() << (bf16 ? "bf16" : "fp32") << " in " << s.in << " out " << s.out
                                        << " kernel " << s.kernel << " stride " << s.stride
                                        << (with_bias ? " bias" : ""));
        std::vector<float> w = RandomValues(s.out * s.in * s.kernel, 1), bias = RandomValues(s.out, 2);
        absl::StatusOr<std::unique_ptr<ChannelsLastConv1d>> conv =
            ChannelsLastConv1d::Create(s, w.data(), with_bias ? bias.data() : nullptr, bf16);
        ASSERT_OK(conv);
        if (bf16)  // the reference sees the weights as the convolution does
          for (float& v : w) v = FromBf16(ToBf16(v));
        for (auto [rows, frames] : {std::pair<int64_t, int64_t>{1, 40}, {3, 17}, {2, 4}, {1, 40}}) {
          std::vector<float> x = RandomValues(rows * frames * s.in, 3 + rows + frames);
          std::vector<uint16_t> xb(x.size());
          for (size_t i = 0; i < x.size(); ++i) x[i] = FromBf16(xb[i] = ToBf16(x[i]));
          std::vector<float> y(rows * s.OutFrames(frames) * s.out, NAN);
          ASSERT_OK((*conv)->Run(bf16 ? static_cast<const void*>(xb.data()) : x.data(), rows, frames, y.data()));
          const std::vector<double> want = Reference(s, x, rows, frames, w, with_bias ? &bias : nullptr);
          for (size_t i = 0; i < y.size(); ++i) ASSERT_NEAR(y[i], want[i], 1e-4 * (1 + std::abs(want[i]))) << i;
        }
      }
    }
  }
}

// Both compute threads run the same layer at once when their shares have one shape: each
// result must be what that input gives alone (a scratchpad held by the primitive was shared
// between them, and walks moved by tens of centimetres).
TEST(ChannelsLastConv1d, ConcurrentCallsOfOneShapeKeepTheirBits) {
  const Conv1dShape s{128, 128, 3, 1, 1, 1, 1};
  const int64_t rows = 8, frames = 120;
  for (bool bf16 : Precisions()) {
    SCOPED_TRACE(bf16 ? "bf16" : "fp32");
    const std::vector<float> w = RandomValues(s.out * s.in * s.kernel, 4), bias = RandomValues(s.out, 5);
    absl::StatusOr<std::unique_ptr<ChannelsLastConv1d>> conv = ChannelsLastConv1d::Create(s, w.data(), bias.data(), bf16);
    ASSERT_OK(conv);
    std::vector<std::vector<uint16_t>> xb(2);
    std::vector<std::vector<float>> xf(2), alone(2);
    for (int k = 0; k < 2; ++k) {
      xf[k] = RandomValues(rows * frames * s.in, 10 + k);
      for (float v : xf[k]) xb[k].push_back(ToBf16(v));
      alone[k].assign(rows * frames * s.out, 0.0f);
      ASSERT_OK((*conv)->Run(bf16 ? static_cast<const void*>(xb[k].data()) : xf[k].data(), rows, frames,
                             alone[k].data()));
    }
    std::vector<int> mismatches(2, 0);
    std::vector<std::thread> threads;
    for (int k = 0; k < 2; ++k)
      threads.emplace_back([&, k] {
        std::vector<float> y(rows * frames * s.out);
        for (int i = 0; i < 30; ++i) {
          if (!(*conv)->Run(bf16 ? static_cast<const void*>(xb[k].data()) : xf[k].data(), rows, frames, y.data()).ok() ||
              std::memcmp(y.data(), alone[k].data(), y.size() * sizeof(float)) != 0)
            ++mismatches[k];
        }
      });
    for (std::thread& t : threads) t.join();
    EXPECT_EQ(mismatches[0], 0);
    EXPECT_EQ(mismatches[1], 0);
  }
}

// oneDNN fixes a primitive's thread count when it makes it, from the calling thread's OpenMP
// setting: a thread set to another count (a scheduler lane of one thread after a server of
// two) gets a plan of its own rather than one that starts a team at every run. Both give the
// same bits.
TEST(ChannelsLastConv1d, AThreadCountGetsPlansOfItsOwn) {
  const Conv1dShape s{32, 32, 3, 1, 1, 1, 1};
  const int64_t rows = 3, frames = 40;
  const std::vector<float> w = RandomValues(s.out * s.in * s.kernel, 8), x = RandomValues(rows * frames * s.in, 9);
  absl::StatusOr<std::unique_ptr<ChannelsLastConv1d>> conv = ChannelsLastConv1d::Create(s, w.data(), nullptr, false);
  ASSERT_OK(conv);
  const int saved = omp_get_max_threads();
  std::vector<float> two(rows * frames * s.out), one(two.size()), again(two.size());
  omp_set_num_threads(2);
  ASSERT_OK((*conv)->Run(x.data(), rows, frames, two.data()));
  const size_t plans = ChannelsLastConv1d::CachedPlans();
  omp_set_num_threads(1);
  ASSERT_OK((*conv)->Run(x.data(), rows, frames, one.data()));
  EXPECT_EQ(ChannelsLastConv1d::CachedPlans(), plans + 1);
  ASSERT_OK((*conv)->Run(x.data(), rows, frames, again.data()));
  EXPECT_EQ(ChannelsLastConv1d::CachedPlans(), plans + 1) << "the same count reuses its plan";
  omp_set_num_threads(saved);
  EXPECT_EQ(std::memcmp(one.data(), two.data(), one.size() * sizeof(float)), 0);
}

// More shapes than the process keeps primitives for: the least recent go, every call still
// computes, and a layer's own go with it.
TEST(ChannelsLastConv1d, ManyShapesStayCorrectWithinTheBound) {
  const size_t before = ChannelsLastConv1d::CachedPlans();
  const Conv1dShape s{4, 4, 3, 1, 1, 1, 1};
  const std::vector<float> w = RandomValues(48, 6);
  absl::StatusOr<std::unique_ptr<ChannelsLastConv1d>> conv = ChannelsLastConv1d::Create(s, w.data(), nullptr, false);
  ASSERT_OK(conv);
  static_assert(14 * 300 > ChannelsLastConv1d::kMaxCachedPlans, "more shapes than the cache keeps");
  for (int64_t rows = 1; rows <= 14; ++rows)
    for (int64_t frames = 1; frames <= 300; ++frames) {
      const std::vector<float> x = RandomValues(rows * frames * 4, static_cast<uint32_t>(rows * 1000 + frames));
      std::vector<float> y(rows * frames * 4);
      ASSERT_OK((*conv)->Run(x.data(), rows, frames, y.data()));
      if (frames % 60 != 0 && !(rows == 14 && frames == 300)) continue;
      const std::vector<double> want = Reference(s, x, rows, frames, w, nullptr);
      for (size_t i = 0; i < y.size(); ++i)
        ASSERT_NEAR(y[i], want[i], 1e-4 * (1 + std::abs(want[i]))) << rows << " x " << frames;
    }
  EXPECT_EQ(ChannelsLastConv1d::CachedPlans(), ChannelsLastConv1d::kMaxCachedPlans) << "4,200 shapes were made";
  conv->reset();
  EXPECT_LE(ChannelsLastConv1d::CachedPlans(), before);
}

TEST(ChannelsLastConv1d, RefusesBadShapesAndCalls) {
  const std::vector<float> w(64, 0.5f);
  for (const Conv1dShape& bad : {Conv1dShape{0, 4, 3, 1, 1, 1, 1}, Conv1dShape{4, 4, 3, 0, 1, 1, 1},
                                 Conv1dShape{4, 4, 3, 1, -1, 1, 1}, Conv1dShape{4, 4, 0, 1, 1, 1, 1}}) {
    absl::StatusOr<std::unique_ptr<ChannelsLastConv1d>> c = ChannelsLastConv1d::Create(bad, w.data(), nullptr, false);
    ASSERT_FALSE(c.ok());
    EXPECT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument) << c.status();
  }
  absl::StatusOr<std::unique_ptr<ChannelsLastConv1d>> grouped =
      ChannelsLastConv1d::Create(Conv1dShape{4, 4, 3, 1, 1, 1, 2}, w.data(), nullptr, false);
  ASSERT_FALSE(grouped.ok());
  EXPECT_EQ(grouped.status().code(), absl::StatusCode::kUnimplemented);

  absl::StatusOr<std::unique_ptr<ChannelsLastConv1d>> conv =
      ChannelsLastConv1d::Create(Conv1dShape{4, 4, 3, 1, 0, 1, 1}, w.data(), nullptr, false);
  ASSERT_OK(conv);
  std::vector<float> x(64, 1.0f), y(64);
  for (auto [rows, frames] : {std::pair<int64_t, int64_t>{0, 8}, {1, 0}, {1, 2}}) {  // 2 frames: none out of kernel 3
    absl::Status s = (*conv)->Run(x.data(), rows, frames, y.data());
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << rows << " x " << frames << ": " << s;
  }
}

}  // namespace
}  // namespace walkgen
