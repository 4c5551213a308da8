#include "diffusion/energy_distance.h"

#include <cmath>

#include "absl/strings/str_cat.h"

namespace walkgen {
namespace {

double Rms(const float* a, const float* b, int dim) {
  double s = 0;
  for (int k = 0; k < dim; ++k) {
    const double d = static_cast<double>(a[k]) - b[k];
    s += d * d;
  }
  return std::sqrt(s / dim);
}

// grad_a += scale * d Rms(a, b) / d a = scale * (a - b) / (dim * Rms); nothing where a == b,
// whose subgradient 0 is what keeps two equal samples equal.
void AddRmsGrad(const float* a, const float* b, double rms, double scale, int dim, float* grad_a) {
  if (!(rms > 0)) return;
  const double f = scale / (dim * rms);
  for (int k = 0; k < dim; ++k) grad_a[k] += static_cast<float>(f * (static_cast<double>(a[k]) - b[k]));
}

}  // namespace

absl::StatusOr<EnergyDistanceResult> GroupedEnergyDistance(absl::Span<const float> x, absl::Span<const float> y,
                                                           int groups, int x_per_group, int y_per_group, int dim) {
  if (groups < 1 || dim < 1 || x_per_group < 2 || y_per_group < 2)
    return absl::InvalidArgumentError(absl::StrCat("energy distance: need groups, dim >= 1 and >= 2 rows a group; got ",
                                                   groups, " groups of ", x_per_group, " and ", y_per_group,
                                                   " rows of ", dim));
  const size_t xs = static_cast<size_t>(groups) * x_per_group * dim, ys = static_cast<size_t>(groups) * y_per_group * dim;
  if (x.size() != xs || y.size() != ys)
    return absl::InvalidArgumentError(absl::StrCat("energy distance: x has ", x.size(), " floats (expected ", xs,
                                                   "), y has ", y.size(), " (expected ", ys, ")"));
  // A non-finite sample would make every distance of its group NaN or infinite, and the
  // gradient with them: better a clear error than weights quietly ruined.
  for (absl::Span<const float> v : {x, y})
    for (size_t i = 0; i < v.size(); ++i)
      if (!std::isfinite(v[i]))
        return absl::InvalidArgumentError(absl::StrCat("energy distance: ", v.data() == x.data() ? "x" : "y",
                                                       "[", i, "] is not finite (", v[i], ")"));
  EnergyDistanceResult r;
  r.grad.assign(xs, 0.0f);
  const int m = x_per_group, n = y_per_group;
  const double cross = 2.0 / (static_cast<double>(m) * n) / groups;
  const double within_x = 1.0 / (static_cast<double>(m) * (m - 1)) / groups;
  const double within_y = 1.0 / (static_cast<double>(n) * (n - 1)) / groups;
  for (int g = 0; g < groups; ++g) {
    const float* xg = x.data() + static_cast<size_t>(g) * m * dim;
    const float* yg = y.data() + static_cast<size_t>(g) * n * dim;
    float* gg = r.grad.data() + static_cast<size_t>(g) * m * dim;
    for (int i = 0; i < m; ++i) {
      const float* xi = xg + static_cast<size_t>(i) * dim;
      for (int j = 0; j < n; ++j) {
        const double d = Rms(xi, yg + static_cast<size_t>(j) * dim, dim);
        r.value += cross * d;
        AddRmsGrad(xi, yg + static_cast<size_t>(j) * dim, d, cross, dim, gg + static_cast<size_t>(i) * dim);
      }
      // Each unordered pair once, counted twice in the sum over i != i'.
      for (int k = i + 1; k < m; ++k) {
        const float* xk = xg + static_cast<size_t>(k) * dim;
        const double d = Rms(xi, xk, dim);
        r.value -= 2 * within_x * d;
        AddRmsGrad(xi, xk, d, -2 * within_x, dim, gg + static_cast<size_t>(i) * dim);
        AddRmsGrad(xk, xi, d, -2 * within_x, dim, gg + static_cast<size_t>(k) * dim);
      }
    }
    for (int j = 0; j < n; ++j)
      for (int k = j + 1; k < n; ++k)
        r.value -= 2 * within_y * Rms(yg + static_cast<size_t>(j) * dim, yg + static_cast<size_t>(k) * dim, dim);
  }
  return r;
}

}  // namespace walkgen
