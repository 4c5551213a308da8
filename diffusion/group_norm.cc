#include "diffusion/group_norm.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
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

template <class To, class From>
inline To BitCast(From f) {
  static_assert(sizeof(To) == sizeof(From));
  To t;
  std::memcpy(&t, &f, sizeof(t));
  return t;
}

// Branch-free so that the loops calling these vectorise in each clone below. exp(-|v|) <= 1
// as 2^n times a degree-6 polynomial on [-ln2/2, ln2/2] (Cephes' expf coefficients), n found
// by the round-to-nearest of adding 1.5 * 2^23; then v * sigmoid(v) with one division. No
// clamp of the argument: GCC split a clamped argument into three cases, one more division
// each, and the kernel ran at a third of its speed; below -87 exp is replaced by 0 instead.
// (An earlier fusion in the plain layout lost to LibTorch's Sleef SiLU because its loops fell
// to scalar code; here every loop runs over a frame's contiguous channels.)
__attribute__((always_inline)) inline float Silu(float v) {
  constexpr float kShifter = 12582912.0f;  // 1.5 * 2^23
  const float x = -std::fabs(v);
  const float t = x * 1.44269504088896341f + kShifter;
  const float n = t - kShifter;
  float r = x - n * 0.693359375f;
  r = r - n * -2.12194440e-4f;
  float p = 1.9875691500e-4f;
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  p = p * r * r + r + 1.0f;
  const int32_t e = (BitCast<int32_t>(t) - BitCast<int32_t>(kShifter) + 127) * (1 << 23);
  const float q = x < -87.0f ? 0.0f : p * BitCast<float>(e);  // exp(-|v|)
  // sigmoid(v) = 1 / (1 + q) for v >= 0 and q / (1 + q) below. -inf gives NaN (-inf * 0):
  // making it 0 cost another division per vector, and a non-finite activation fails the
  // pass's checks either way.
  return (v < 0.0f ? v * q : v) / (1.0f + q);
}

__attribute__((always_inline)) inline uint16_t ToBf16(float f) {
  const uint32_t u = BitCast<uint32_t>(f);
  const uint32_t rounded = (u + 0x7FFFu + ((u >> 16) & 1u)) >> 16;
  return (u & 0x7FFFFFFFu) > 0x7F800000u ? uint16_t{0x7FC0} : static_cast<uint16_t>(rounded);
}
}  // namespace

float SiluOf(float v) { return Silu(v); }
uint16_t Bf16Bits(float f) { return ToBf16(f); }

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
                                 int64_t sample, int64_t valid, void* y, FilmRows film, NormOutput out) {
  const int64_t C = shape.channels, L = shape.frames, per_group = C / shape.groups;
  const float* xs = x + sample * L * C;
  float* yf = out.bf16 ? nullptr : static_cast<float*>(y) + sample * L * C;
  uint16_t* yb = out.bf16 ? static_cast<uint16_t*>(y) + sample * L * C : nullptr;
  if (valid > 0) {
    // Per-channel vectors and one frame's row, reused by the thread: no allocation per norm
    // once warm.
    thread_local std::vector<float> scratch;
    if (static_cast<int64_t>(scratch.size()) < 6 * C) scratch.resize(6 * C);
    float *acc = scratch.data(), *mean = acc + C, *scale = acc + 2 * C, *film_scale = acc + 3 * C,
          *film_shift = acc + 4 * C, *row = acc + 5 * C;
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
    }
    // Frame by frame: the normed values into the output row (float) or the thread's row (bf16),
    // then SiLU and the narrowing over that row, each a loop over contiguous channels.
    for (int64_t l = 0; l < valid; ++l) {
      const float* xr = xs + l * C;
      float* v = out.bf16 ? row : yf + l * C;
      if (film.scale != nullptr) {
        for (int64_t c = 0; c < C; ++c) {
          const float normed = (xr[c] - mean[c]) * scale[c] + bias[c];
          v[c] = normed * film_scale[c] + film_shift[c];
        }
      } else {
        for (int64_t c = 0; c < C; ++c) v[c] = (xr[c] - mean[c]) * scale[c] + bias[c];
      }
      if (out.silu)
        for (int64_t c = 0; c < C; ++c) v[c] = Silu(v[c]);
      if (out.bf16)
        for (int64_t c = 0; c < C; ++c) yb[l * C + c] = ToBf16(v[c]);
    }
  }
  const int64_t first_padded = std::max<int64_t>(valid, 0) * C;
  if (out.bf16)
    std::fill(yb + first_padded, yb + L * C, uint16_t{0});
  else
    std::fill(yf + first_padded, yf + L * C, 0.0f);
}

__attribute__((target_clones("avx512f", "avx2", "default")))
void SiluValues(const float* x, int64_t n, void* y, bool bf16) {
  if (bf16) {
    uint16_t* yb = static_cast<uint16_t*>(y);
    for (int64_t i = 0; i < n; ++i) yb[i] = ToBf16(Silu(x[i]));
  } else {
    float* yf = static_cast<float*>(y);
    for (int64_t i = 0; i < n; ++i) yf[i] = Silu(x[i]);
  }
}

}  // namespace walkgen
