#include "diffusion/group_norm.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <vector>

namespace walkgen {
namespace {
// Partial sums in fixed lanes: value i of a group's valid run adds into lane i % kLanes, so
// the order depends on the valid frames alone. The compiler vectorises the lanes.
constexpr int kLanes = 16;

double Sum(const float* lanes) {
  double s = 0;
  for (int k = 0; k < kLanes; ++k) s += lanes[k];
  return s;
}
}  // namespace

// One build per vector width, picked at load time: the portable build's SSE2 ran the norms at
// a quarter of AVX-512's speed, and a batch-16 step 4 ms slower than LibTorch's kernel. Each
// clone sums in the same lanes (contraction into FMA is off for this file), so the result
// does not depend on the CPU's width either.
__attribute__((target_clones("avx512f", "avx2", "default")))
void GroupNormPrefix(const GroupNormShape& shape, const float* x, const float* weight, const float* bias,
                     int64_t sample, int64_t group, int64_t valid, float* y, FilmRows film) {
  const int64_t per_group = shape.channels / shape.groups, L = shape.frames;
  const int64_t first = group * per_group;
  const int64_t offset = (sample * shape.channels + first) * L;
  const float* xg = x + offset;
  float* yg = y + offset;
  if (valid <= 0) {
    for (int64_t i = 0; i < per_group * L; ++i) yg[i] = 0.0f;
    return;
  }
  // The group's valid values as one run, rows end to end: in place when the rows are not
  // padded, else copied, so that one sample's values meet the lanes in the same order either
  // way, with a single short tail per group rather than one per row.
  const int64_t n = per_group * valid;
  const float* run = xg;
  if (valid < L) {
    thread_local std::vector<float> scratch;
    if (static_cast<int64_t>(scratch.size()) < n) scratch.resize(n);
    for (int64_t c = 0; c < per_group; ++c) std::memcpy(&scratch[c * valid], xg + c * L, valid * sizeof(float));
    run = scratch.data();
  }
  const int64_t full = n - n % kLanes;

  float lanes[kLanes] = {};
  for (int64_t i = 0; i < full; i += kLanes)
    for (int k = 0; k < kLanes; ++k) lanes[k] += run[i + k];
  for (int64_t i = full; i < n; ++i) lanes[i - full] += run[i];
  const double count = static_cast<double>(n);
  const float mean = static_cast<float>(Sum(lanes) / count);

  // A second pass over the centred values: the variance keeps its precision when the mean
  // is large against the spread.
  float squares[kLanes] = {};
  for (int64_t i = 0; i < full; i += kLanes)
    for (int k = 0; k < kLanes; ++k) {
      const float d = run[i + k] - mean;
      squares[k] += d * d;
    }
  for (int64_t i = full; i < n; ++i) {
    const float d = run[i] - mean;
    squares[i - full] += d * d;
  }
  const float rstd = static_cast<float>(1.0 / std::sqrt(Sum(squares) / count + shape.eps));

  for (int64_t c = 0; c < per_group; ++c) {
    const float* row = xg + c * L;
    float* out = yg + c * L;
    const float scale = rstd * weight[first + c];
    const float shift = bias[first + c];
    if (film.scale != nullptr) {
      // Rounded as LibTorch rounds y * (1 + s) + t: the norm's value first, then each op.
      const float film_scale = 1.0f + film.scale[sample * shape.channels + first + c];
      const float film_shift = film.shift[sample * shape.channels + first + c];
      for (int64_t l = 0; l < valid; ++l) {
        const float normed = (row[l] - mean) * scale + shift;
        out[l] = normed * film_scale + film_shift;
      }
    } else {
      for (int64_t l = 0; l < valid; ++l) out[l] = (row[l] - mean) * scale + shift;
    }
    for (int64_t l = valid; l < L; ++l) out[l] = 0.0f;
  }
}

__attribute__((target_clones("avx512f", "avx2", "default")))
void GroupNormPrefixChannelsLast(const GroupNormShape& shape, const float* x, const float* weight, const float* bias,
                                 int64_t sample, int64_t valid, float* y, FilmRows film) {
  const int64_t C = shape.channels, L = shape.frames, per_group = C / shape.groups;
  const float* xs = x + sample * L * C;
  float* ys = y + sample * L * C;
  if (valid > 0) {
    // Per-channel vectors, reused by the thread: no allocation per norm once warm.
    thread_local std::vector<float> scratch;
    if (static_cast<int64_t>(scratch.size()) < 5 * C) scratch.resize(5 * C);
    float *acc = scratch.data(), *mean = acc + C, *scale = acc + 2 * C, *film_scale = acc + 3 * C,
          *film_shift = acc + 4 * C;
    const double count = static_cast<double>(valid * per_group);
    auto per_group_total = [&](int64_t g) {
      double s = 0;
      for (int64_t c = g * per_group; c < (g + 1) * per_group; ++c) s += acc[c];
      return s;
    };
    for (int64_t c = 0; c < C; ++c) acc[c] = 0.0f;
    for (int64_t l = 0; l < valid; ++l)
      for (int64_t c = 0; c < C; ++c) acc[c] += xs[l * C + c];
    for (int64_t g = 0; g < shape.groups; ++g) {
      const float m = static_cast<float>(per_group_total(g) / count);
      for (int64_t c = g * per_group; c < (g + 1) * per_group; ++c) mean[c] = m;
    }
    // A second pass over the centred values, as GroupNormPrefix.
    for (int64_t c = 0; c < C; ++c) acc[c] = 0.0f;
    for (int64_t l = 0; l < valid; ++l)
      for (int64_t c = 0; c < C; ++c) {
        const float d = xs[l * C + c] - mean[c];
        acc[c] += d * d;
      }
    for (int64_t g = 0; g < shape.groups; ++g) {
      const float rstd = static_cast<float>(1.0 / std::sqrt(per_group_total(g) / count + shape.eps));
      for (int64_t c = g * per_group; c < (g + 1) * per_group; ++c) scale[c] = rstd * weight[c];
    }
    if (film.scale != nullptr) {
      for (int64_t c = 0; c < C; ++c) {
        film_scale[c] = 1.0f + film.scale[sample * C + c];
        film_shift[c] = film.shift[sample * C + c];
      }
      for (int64_t l = 0; l < valid; ++l)
        for (int64_t c = 0; c < C; ++c) {
          const float normed = (xs[l * C + c] - mean[c]) * scale[c] + bias[c];
          ys[l * C + c] = normed * film_scale[c] + film_shift[c];
        }
    } else {
      for (int64_t l = 0; l < valid; ++l)
        for (int64_t c = 0; c < C; ++c) ys[l * C + c] = (xs[l * C + c] - mean[c]) * scale[c] + bias[c];
    }
  }
  for (int64_t i = std::max<int64_t>(valid, 0) * C; i < L * C; ++i) ys[i] = 0.0f;
}

}  // namespace walkgen
