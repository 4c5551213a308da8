// The energy distance between a student's samples and a reference sampler's, condition by
// condition (issue 12, the few-step sampler's within-condition spread).
//
// A student regressed on a deterministic teacher's (x_T, sample) pairs inherits that
// teacher's spread, which is wider than the served stochastic DDIM's (models/EVAL.md, "The
// deterministic teacher is where the spread comes from"), and regressing on a stochastic
// teacher teaches the mean of its walks instead (still legs). The energy distance (Szekely and
// Rizzo; Gneiting and Raftery's energy score) compares the two sets of samples as
// distributions, so it needs no pairing: per condition
//     2 E||X - Y|| - E||X - X'|| - E||Y - Y'||,
// zero exactly when the two distributions agree; its gradient pulls each sample towards the
// reference samples and pushes the samples of one condition apart, so it narrows a set that is
// too wide and widens one that has collapsed onto a mean. Torch-free (plain float rows), so it
// is tested without a network; the trainer feeds the gradient back through a surrogate.
#pragma once

#include <vector>

#include "absl/status/statusor.h"
#include "absl/types/span.h"

namespace walkgen {

struct EnergyDistanceResult {
  double value = 0;        // the mean over groups of the unbiased estimate (can be slightly < 0)
  std::vector<float> grad;  // d value / d x, laid out as x
};

// `x`: `groups` groups of `x_per_group` rows, `y`: the same groups of `y_per_group` rows, each
// row `dim` floats, row-major and group by group (group g of x is compared with group g of y
// only). Distances are RMS differences (the Euclidean norm over sqrt(dim)), so the value does
// not grow with the rows' length. Needs at least 2 rows per group on both sides, and finite
// values (InvalidArgument otherwise).
absl::StatusOr<EnergyDistanceResult> GroupedEnergyDistance(absl::Span<const float> x, absl::Span<const float> y,
                                                           int groups, int x_per_group, int y_per_group, int dim);

}  // namespace walkgen
