#include "diffusion/group_norm.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <random>
#include <vector>

#include "gtest/gtest.h"

namespace walkgen {
namespace {

// x (B, C, L) with `valid[b]` frames of random values (mean `mean`) and zeros after them.
std::vector<float> Random(int64_t B, int64_t C, int64_t L, const std::vector<int64_t>& valid, float mean,
                          uint32_t seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> n(mean, 1.0f);
  std::vector<float> x(B * C * L, 0.0f);
  for (int64_t b = 0; b < B; ++b)
    for (int64_t c = 0; c < C; ++c)
      for (int64_t l = 0; l < valid[b]; ++l) x[(b * C + c) * L + l] = n(rng);
  return x;
}

std::vector<float> Norm(const std::vector<float>& x, int64_t B, int64_t C, int64_t L, int64_t G,
                        const std::vector<int64_t>& valid, const std::vector<float>& w, const std::vector<float>& bias) {
  std::vector<float> y(x.size(), -1.0f);
  const GroupNormShape shape{C, L, G, 1e-5f};
  for (int64_t b = 0; b < B; ++b)
    for (int64_t g = 0; g < G; ++g) GroupNormPrefix(shape, x.data(), w.data(), bias.data(), b, g, valid[b], y.data());
  return y;
}

TEST(GroupNormPrefix, NormalisesEachGroupOverItsValidFramesAndZeroesTheRest) {
  const int64_t B = 2, C = 8, L = 40, G = 4;
  const std::vector<int64_t> valid = {37, 40};
  const std::vector<float> x = Random(B, C, L, valid, 1000.0f, 1);  // a large mean against a unit spread
  std::vector<float> w(C), bias(C);
  for (int64_t c = 0; c < C; ++c) w[c] = 0.5f + 0.1f * c, bias[c] = -0.2f * c;
  const std::vector<float> y = Norm(x, B, C, L, G, valid, w, bias);
  for (int64_t b = 0; b < B; ++b)
    for (int64_t g = 0; g < G; ++g) {
      const int64_t per = C / G;
      double sum = 0, sq = 0;
      for (int64_t c = g * per; c < (g + 1) * per; ++c)
        for (int64_t l = 0; l < valid[b]; ++l) sum += x[(b * C + c) * L + l];
      const double mean = sum / (per * valid[b]);
      for (int64_t c = g * per; c < (g + 1) * per; ++c)
        for (int64_t l = 0; l < valid[b]; ++l) sq += std::pow(x[(b * C + c) * L + l] - mean, 2);
      const double rstd = 1 / std::sqrt(sq / (per * valid[b]) + 1e-5);
      for (int64_t c = g * per; c < (g + 1) * per; ++c)
        for (int64_t l = 0; l < L; ++l) {
          const float got = y[(b * C + c) * L + l];
          if (l >= valid[b]) {
            EXPECT_EQ(got, 0.0f) << b << " " << c << " " << l;
          } else {
            const double want = (x[(b * C + c) * L + l] - mean) * rstd * w[c] + bias[c];
            // Float data at mean 1000 carry ~6e-5 of rounding; the statistics must not add more.
            EXPECT_NEAR(got, want, 2e-3) << b << " " << c << " " << l;
          }
        }
    }
}

// The promise the kernel exists for: a sample's output is the same bits however long the
// zero padding after it, and whatever its batch mates hold.
TEST(GroupNormPrefix, ASamplesBitsDoNotDependOnPaddingOrBatchMates) {
  const int64_t C = 12, G = 3;
  std::vector<float> w(C, 1.3f), bias(C, 0.1f);
  for (int64_t valid : {1, 15, 16, 17, 37, 120}) {
    const std::vector<float> alone = Random(1, C, valid, {valid}, 0.3f, 7);
    const std::vector<float> ya = Norm(alone, 1, C, valid, G, {valid}, w, bias);
    for (int64_t L : {valid + 3, valid + 64, int64_t{200}}) {
      if (L < valid) continue;
      // Sample 1 of 3 in a batch padded to L: the same values, other rows around it.
      std::vector<float> batch = Random(3, C, L, {L, valid, L / 2 + 1}, -2.0f, 11);
      for (int64_t c = 0; c < C; ++c) {
        std::memcpy(&batch[(1 * C + c) * L], &alone[c * valid], valid * sizeof(float));
        std::fill(batch.begin() + (1 * C + c) * L + valid, batch.begin() + (1 * C + c + 1) * L, 0.0f);
      }
      const std::vector<float> yb = Norm(batch, 3, C, L, G, {L, valid, L / 2 + 1}, w, bias);
      for (int64_t c = 0; c < C; ++c)
        for (int64_t l = 0; l < valid; ++l)
          ASSERT_EQ(std::memcmp(&ya[c * valid + l], &yb[(1 * C + c) * L + l], sizeof(float)), 0)
              << "valid " << valid << " padded to " << L << ", channel " << c << " frame " << l;
    }
  }
}

TEST(GroupNormPrefix, ASampleWithoutValidFramesIsZero) {
  const int64_t C = 4, L = 8;
  std::vector<float> x(C * L, 5.0f), w(C, 1.0f), bias(C, 1.0f);
  const std::vector<float> y = Norm(x, 1, C, L, 2, {0}, w, bias);
  for (float v : y) EXPECT_EQ(v, 0.0f);
}

// (B, C, L) as (B, L, C) and back.
std::vector<float> Transposed(const std::vector<float>& x, int64_t B, int64_t rows, int64_t cols) {
  std::vector<float> t(x.size());
  for (int64_t b = 0; b < B; ++b)
    for (int64_t r = 0; r < rows; ++r)
      for (int64_t c = 0; c < cols; ++c) t[(b * cols + c) * rows + r] = x[(b * rows + r) * cols + c];
  return t;
}

// x and the result (B, L, C).
std::vector<float> NormChannelsLast(const std::vector<float>& x, int64_t B, int64_t C, int64_t L, int64_t G,
                                    const std::vector<int64_t>& valid, const std::vector<float>& w,
                                    const std::vector<float>& bias, FilmRows film = {}) {
  std::vector<float> y(x.size(), -1.0f);
  const GroupNormShape shape{C, L, G, 1e-5f};
  for (int64_t b = 0; b < B; ++b)
    GroupNormPrefixChannelsLast(shape, x.data(), w.data(), bias.data(), b, valid[b], y.data(), film);
  return y;
}

// The channels-last kernel is the same norm (up to the order of its sums), FiLM included, and
// zeroes the padding.
TEST(GroupNormPrefixChannelsLast, MatchesThePlainLayoutsNorm) {
  const int64_t B = 3, C = 24, L = 40, G = 6;
  const std::vector<int64_t> valid = {37, 40, 1};
  const std::vector<float> x = Random(B, C, L, valid, 1000.0f, 3);
  std::vector<float> w(C), bias(C), scale(B * C), shift(B * C);
  for (int64_t c = 0; c < C; ++c) w[c] = 0.5f + 0.1f * c, bias[c] = -0.2f * c;
  for (int64_t i = 0; i < B * C; ++i) scale[i] = 0.01f * i - 0.3f, shift[i] = 0.5f - 0.02f * i;
  const GroupNormShape shape{C, L, G, 1e-5f};
  for (bool with_film : {false, true}) {
    SCOPED_TRACE(with_film ? "FiLM" : "no FiLM");
    const FilmRows film = with_film ? FilmRows{scale.data(), shift.data()} : FilmRows{};
    std::vector<float> plain(x.size(), -1.0f);
    for (int64_t b = 0; b < B; ++b)
      for (int64_t g = 0; g < G; ++g)
        GroupNormPrefix(shape, x.data(), w.data(), bias.data(), b, g, valid[b], plain.data(), film);
    const std::vector<float> last =
        Transposed(NormChannelsLast(Transposed(x, B, C, L), B, C, L, G, valid, w, bias, film), B, L, C);
    for (int64_t i = 0; i < B * C * L; ++i) {
      if (i % L >= valid[i / (C * L)]) {
        EXPECT_EQ(last[i], 0.0f) << i;
      } else {
        EXPECT_NEAR(last[i], plain[i], 2e-3) << i;  // float data at mean 1000 carry ~6e-5 of rounding
      }
    }
  }
}

TEST(GroupNormPrefixChannelsLast, ASamplesBitsDoNotDependOnPaddingOrBatchMates) {
  const int64_t C = 12, G = 3;
  std::vector<float> w(C, 1.3f), bias(C, 0.1f);
  for (int64_t valid : {1, 15, 17, 120}) {
    const std::vector<float> alone = Random(1, valid, C, {C}, 0.3f, 7);  // (1, L, C): every value set
    const std::vector<float> ya = NormChannelsLast(alone, 1, C, valid, G, {valid}, w, bias);
    for (int64_t L : {valid + 3, int64_t{200}}) {
      std::vector<float> batch = Random(3, L, C, {C, C, C}, -2.0f, 11);
      std::copy(alone.begin(), alone.end(), batch.begin() + L * C);
      std::fill(batch.begin() + L * C + valid * C, batch.begin() + 2 * L * C, 0.0f);
      const std::vector<float> yb = NormChannelsLast(batch, 3, C, L, G, {L, valid, L / 2 + 1}, w, bias);
      ASSERT_EQ(std::memcmp(ya.data(), &yb[L * C], valid * C * sizeof(float)), 0)
          << "valid " << valid << " padded to " << L;
      for (int64_t i = valid * C; i < L * C; ++i) ASSERT_EQ(yb[L * C + i], 0.0f) << i;
    }
  }
  std::vector<float> x(4 * 8, 5.0f), w4(4, 1.0f), b4(4, 1.0f);
  for (float v : NormChannelsLast(x, 1, 4, 8, 2, {0}, w4, b4)) EXPECT_EQ(v, 0.0f) << "no valid frames";
}

// SiLU to within a few float ulp of the exact value over the range activations take and
// beyond, where exp under- and overflows, and with the signs, zeros and NaN kept.
TEST(SiluOf, IsVTimesSigmoidOfV) {
  for (float v = -120.0f; v <= 120.0f; v += 0.0137f) {
    const double want = v / (1.0 + std::exp(-static_cast<double>(v)));
    EXPECT_NEAR(SiluOf(v), want, 4e-7 * std::abs(want) + 1e-30) << v;
  }
  for (float v : {1e-20f, -1e-20f}) EXPECT_FLOAT_EQ(SiluOf(v), 0.5f * v) << v;  // sigmoid(0) = 1/2
  EXPECT_EQ(SiluOf(3.0e38f), 3.0e38f);
  EXPECT_EQ(SiluOf(-3.0e38f), 0.0f);
  EXPECT_EQ(SiluOf(0.0f), 0.0f);
  EXPECT_EQ(SiluOf(std::numeric_limits<float>::infinity()), std::numeric_limits<float>::infinity());
  EXPECT_TRUE(std::isnan(SiluOf(-std::numeric_limits<float>::infinity())));  // documented: -inf * 0
  EXPECT_TRUE(std::isnan(SiluOf(std::nanf(""))));
  // The pass over a run of values (a FiLM applied apart) gives the same bits, body and tail.
  std::vector<float> x(37), y(37);
  std::vector<uint16_t> yb(37);
  for (size_t i = 0; i < x.size(); ++i) x[i] = 0.37f * static_cast<float>(i) - 6.0f;
  SiluValues(x.data(), 37, y.data(), false);
  SiluValues(x.data(), 37, yb.data(), true);
  for (size_t i = 0; i < x.size(); ++i) {
    EXPECT_EQ(y[i], SiluOf(x[i])) << i;
    EXPECT_EQ(yb[i], Bf16Bits(SiluOf(x[i]))) << i;
  }
}

float FromBits(uint32_t u) {
  float f;
  std::memcpy(&f, &u, sizeof(f));
  return f;
}

// Round to nearest, ties to even, as c10::BFloat16 does; NaN stays NaN (a mantissa carry
// would make one infinity).
TEST(Bf16Bits, RoundsToNearestEven) {
  EXPECT_EQ(Bf16Bits(1.0f), 0x3F80);
  EXPECT_EQ(Bf16Bits(-2.0f), 0xC000);
  EXPECT_EQ(Bf16Bits(-0.0f), 0x8000);
  EXPECT_EQ(Bf16Bits(FromBits(0x3F808000u)), 0x3F80) << "a tie goes to the even neighbour below";
  EXPECT_EQ(Bf16Bits(FromBits(0x3F818000u)), 0x3F82) << "a tie goes to the even neighbour above";
  EXPECT_EQ(Bf16Bits(FromBits(0x3F808001u)), 0x3F81);
  EXPECT_EQ(Bf16Bits(FromBits(0x3F807FFFu)), 0x3F80);
  EXPECT_EQ(Bf16Bits(FromBits(0x7F7FFFFFu)), 0x7F80) << "the largest float rounds to infinity";
  EXPECT_EQ(Bf16Bits(std::numeric_limits<float>::infinity()), 0x7F80);
  for (uint32_t nan : {0x7FC00000u, 0x7F800001u, 0xFFFFFFFFu}) {
    const uint16_t b = Bf16Bits(FromBits(nan));
    EXPECT_EQ(b & 0x7F80, 0x7F80);
    EXPECT_NE(b & 0x007F, 0) << std::hex << nan << " became an infinity";
  }
}

// The fused outputs are the plain output's values passed through SiluOf and Bf16Bits, bit
// for bit, FiLM or not, with zeros in the padding; and a sample's bits still do not depend
// on its padding.
TEST(GroupNormPrefixChannelsLast, WritesSiluAndBf16InItsOwnPass) {
  const int64_t B = 2, C = 40, L = 33, G = 8;  // 40 channels: vector bodies and tails
  const std::vector<int64_t> valid = {29, 33};
  const std::vector<float> x = Random(B, L, C, {C, C}, 0.2f, 5);
  std::vector<float> w(C), bias(C), scale(B * C), shift(B * C);
  for (int64_t c = 0; c < C; ++c) w[c] = 0.7f + 0.05f * c, bias[c] = 0.1f - 0.03f * c;
  for (int64_t i = 0; i < B * C; ++i) scale[i] = 0.02f * i - 0.5f, shift[i] = 0.3f - 0.01f * i;
  const GroupNormShape shape{C, L, G, 1e-5f};
  for (bool with_film : {false, true}) {
    SCOPED_TRACE(with_film ? "FiLM" : "no FiLM");
    const FilmRows film = with_film ? FilmRows{scale.data(), shift.data()} : FilmRows{};
    const std::vector<float> normed = NormChannelsLast(x, B, C, L, G, valid, w, bias, film);
    std::vector<float> silu(x.size(), -1.0f);
    std::vector<uint16_t> bf16(x.size(), 0xFFFF), bf16_only(x.size(), 0xFFFF);
    for (int64_t b = 0; b < B; ++b) {
      GroupNormPrefixChannelsLast(shape, x.data(), w.data(), bias.data(), b, valid[b], silu.data(), film,
                                  NormOutput{true, false});
      GroupNormPrefixChannelsLast(shape, x.data(), w.data(), bias.data(), b, valid[b], bf16.data(), film,
                                  NormOutput{true, true});
      GroupNormPrefixChannelsLast(shape, x.data(), w.data(), bias.data(), b, valid[b], bf16_only.data(), film,
                                  NormOutput{false, true});
    }
    int negative = 0;
    for (int64_t i = 0; i < B * L * C; ++i) {
      if ((i / C) % L >= valid[i / (L * C)]) {
        ASSERT_EQ(silu[i], 0.0f) << i;
        ASSERT_EQ(bf16[i], 0) << i;
        ASSERT_EQ(bf16_only[i], 0) << i;
        continue;
      }
      negative += normed[i] < 0;
      ASSERT_EQ(silu[i], SiluOf(normed[i])) << i;
      ASSERT_EQ(bf16[i], Bf16Bits(SiluOf(normed[i]))) << i;
      ASSERT_EQ(bf16_only[i], Bf16Bits(normed[i])) << i;
    }
    EXPECT_GT(negative, B * C * 10) << "both branches of SiLU are exercised";
  }
  // Alone against padded with a batch mate: the same bf16 bits.
  std::vector<uint16_t> alone(valid[0] * C), padded(B * L * C);
  GroupNormPrefixChannelsLast(GroupNormShape{C, valid[0], G, 1e-5f}, x.data(), w.data(), bias.data(), 0, valid[0],
                              alone.data(), {}, NormOutput{true, true});
  for (int64_t b = 0; b < B; ++b)
    GroupNormPrefixChannelsLast(shape, x.data(), w.data(), bias.data(), b, valid[b], padded.data(), {},
                                NormOutput{true, true});
  EXPECT_EQ(std::memcmp(alone.data(), padded.data(), alone.size() * sizeof(uint16_t)), 0);
}

}  // namespace
}  // namespace walkgen
