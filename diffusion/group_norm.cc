#include "diffusion/group_norm.h"

#include <algorithm>
#include <cmath>

namespace walkgen {
namespace {
// Partial sums in fixed lanes: frame l of every channel adds into lane l % kLanes, so the
// order depends on the valid frames alone. The compiler vectorises the lanes.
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
                     int64_t sample, int64_t group, int64_t valid, float* y) {
  const int64_t per_group = shape.channels / shape.groups, L = shape.frames;
  const int64_t first = group * per_group;
  const int64_t offset = (sample * shape.channels + first) * L;
  const float* xg = x + offset;
  float* yg = y + offset;
  if (valid <= 0) {
    for (int64_t i = 0; i < per_group * L; ++i) yg[i] = 0.0f;
    return;
  }
  const int64_t full = valid - valid % kLanes;

  // One pass for both moments, about the group's first value: shifted data keeps
  // E[d^2] - E[d]^2 from cancelling when the mean is large against the spread.
  const float pivot = xg[0];
  float sums[kLanes] = {}, squares[kLanes] = {};
  for (int64_t c = 0; c < per_group; ++c) {
    const float* row = xg + c * L;
    for (int64_t l = 0; l < full; l += kLanes)
      for (int k = 0; k < kLanes; ++k) {
        const float d = row[l + k] - pivot;
        sums[k] += d;
        squares[k] += d * d;
      }
    for (int64_t l = full; l < valid; ++l) {
      const float d = row[l] - pivot;
      sums[l - full] += d;
      squares[l - full] += d * d;
    }
  }
  const double count = static_cast<double>(per_group * valid);
  const double shift_mean = Sum(sums) / count;
  const double var = std::max(0.0, Sum(squares) / count - shift_mean * shift_mean);
  const float mean = static_cast<float>(pivot + shift_mean);
  const float rstd = static_cast<float>(1.0 / std::sqrt(var + shape.eps));

  for (int64_t c = 0; c < per_group; ++c) {
    const float* row = xg + c * L;
    float* out = yg + c * L;
    const float scale = rstd * weight[first + c];
    const float shift = bias[first + c];
    for (int64_t l = 0; l < valid; ++l) out[l] = (row[l] - mean) * scale + shift;
    for (int64_t l = valid; l < L; ++l) out[l] = 0.0f;
  }
}

}  // namespace walkgen
