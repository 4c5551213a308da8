#include "diffusion/group_norm.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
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

}  // namespace
}  // namespace walkgen
