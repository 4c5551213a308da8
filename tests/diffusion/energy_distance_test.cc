#include "diffusion/energy_distance.h"

#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include "gtest/gtest.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

// `groups` groups of `rows` rows of `dim` values, group g's values ~ N(means[g], sd).
std::vector<float> Gaussian(int groups, int rows, int dim, const std::vector<double>& means, double sd,
                            uint32_t seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> n(0, 1);
  std::vector<float> v;
  for (int g = 0; g < groups; ++g)
    for (int i = 0; i < rows * dim; ++i) v.push_back(static_cast<float>(means[g] + sd * n(rng)));
  return v;
}

double Value(const std::vector<float>& x, const std::vector<float>& y, int groups, int m, int n, int dim) {
  absl::StatusOr<EnergyDistanceResult> r = GroupedEnergyDistance(x, y, groups, m, n, dim);
  EXPECT_TRUE(r.ok()) << r.status();
  return r.ok() ? r->value : std::nan("");
}

// RMS distance of group g's rows from their own mean: how widely the group spreads.
double Spread(const std::vector<float>& x, int g, int rows, int dim) {
  double s = 0;
  for (int k = 0; k < dim; ++k) {
    double mean = 0;
    for (int i = 0; i < rows; ++i) mean += x[(static_cast<size_t>(g) * rows + i) * dim + k];
    mean /= rows;
    for (int i = 0; i < rows; ++i) {
      const double d = x[(static_cast<size_t>(g) * rows + i) * dim + k] - mean;
      s += d * d;
    }
  }
  return std::sqrt(s / (rows * dim));
}

TEST(GroupedEnergyDistance, NearZeroForOneDistributionAndLargerTheMoreTheyDiffer) {
  const int m = 64, dim = 8;
  const std::vector<float> y = Gaussian(2, m, dim, {0, 3}, 1.0, 1);
  const double same = Value(Gaussian(2, m, dim, {0, 3}, 1.0, 2), y, 2, m, m, dim);
  const double wider = Value(Gaussian(2, m, dim, {0, 3}, 2.0, 3), y, 2, m, m, dim);
  const double widest = Value(Gaussian(2, m, dim, {0, 3}, 4.0, 4), y, 2, m, m, dim);
  const double shifted = Value(Gaussian(2, m, dim, {1, 4}, 1.0, 5), y, 2, m, m, dim);
  EXPECT_LT(std::abs(same), 0.02);
  EXPECT_GT(wider, 0.1);
  EXPECT_GT(widest, wider);
  EXPECT_GT(shifted, 0.2);
}

// Group g of x is compared with group g of y only: the same rows in swapped groups are far.
TEST(GroupedEnergyDistance, ComparesEachGroupWithItsOwn) {
  const int m = 32, dim = 4;
  const std::vector<float> y = Gaussian(2, m, dim, {0, 5}, 1.0, 1);
  const double in_order = Value(Gaussian(2, m, dim, {0, 5}, 1.0, 2), y, 2, m, m, dim);
  const double swapped = Value(Gaussian(2, m, dim, {5, 0}, 1.0, 2), y, 2, m, m, dim);
  EXPECT_LT(std::abs(in_order), 0.05);
  EXPECT_GT(swapped, 2.0);
  // Different numbers of rows a group on the two sides.
  EXPECT_LT(std::abs(Value(Gaussian(2, 8, dim, {0, 5}, 1.0, 3), y, 2, 8, m, dim)), 0.3);
}

TEST(GroupedEnergyDistance, GradientIsTheValuesDerivative) {
  const int groups = 2, m = 3, n = 4, dim = 5;
  std::vector<float> x = Gaussian(groups, m, dim, {0, 1}, 1.0, 7);
  const std::vector<float> y = Gaussian(groups, n, dim, {0.5, 1}, 0.5, 8);
  absl::StatusOr<EnergyDistanceResult> r = GroupedEnergyDistance(x, y, groups, m, n, dim);
  ASSERT_OK(r);
  ASSERT_EQ(r->grad.size(), x.size());
  const float h = 1e-3f;
  for (size_t i = 0; i < x.size(); ++i) {
    SCOPED_TRACE(i);
    const float keep = x[i];
    x[i] = keep + h;
    const double up = Value(x, y, groups, m, n, dim);
    x[i] = keep - h;
    const double down = Value(x, y, groups, m, n, dim);
    x[i] = keep;
    EXPECT_NEAR(r->grad[i], (up - down) / (2 * h), 2e-4);
  }
}

// Descending the gradient moves a too-wide set and a nearly collapsed one both towards the
// reference's spread (1), which regressing each sample on one target cannot do.
TEST(GroupedEnergyDistance, DescentBringsTheSpreadToTheReferences) {
  const int m = 16, dim = 6;
  const std::vector<float> y = Gaussian(1, 256, dim, {2}, 1.0, 1);
  for (const double start : {3.0, 0.05}) {
    SCOPED_TRACE(start);
    std::vector<float> x = Gaussian(1, m, dim, {2}, start, 2);
    const double before = Value(x, y, 1, m, 256, dim);
    for (int step = 0; step < 400; ++step) {
      absl::StatusOr<EnergyDistanceResult> r = GroupedEnergyDistance(x, y, 1, m, 256, dim);
      ASSERT_OK(r);
      for (size_t i = 0; i < x.size(); ++i) x[i] -= 0.5f * m * r->grad[i];
    }
    EXPECT_LT(Value(x, y, 1, m, 256, dim), before);
    EXPECT_GT(Spread(x, 0, m, dim), 0.6);
    EXPECT_LT(Spread(x, 0, m, dim), 1.4);
  }
}

TEST(GroupedEnergyDistance, RejectsBadShapesAndNonFiniteValues) {
  const std::vector<float> x(2 * 3 * 4, 0.5f), y(2 * 2 * 4, 0.25f);
  EXPECT_OK(GroupedEnergyDistance(x, y, 2, 3, 2, 4));
  EXPECT_STATUS(GroupedEnergyDistance(x, y, 2, 3, 3, 4), absl::StatusCode::kInvalidArgument, "y has 16 (expected 24)");
  EXPECT_STATUS(GroupedEnergyDistance(x, y, 2, 2, 2, 4), absl::StatusCode::kInvalidArgument,
                "x has 24 floats (expected 16)");
  EXPECT_STATUS(GroupedEnergyDistance(x, y, 2, 1, 2, 12), absl::StatusCode::kInvalidArgument, ">= 2 rows");
  EXPECT_STATUS(GroupedEnergyDistance(x, y, 0, 3, 2, 4), absl::StatusCode::kInvalidArgument, "groups");
  EXPECT_STATUS(GroupedEnergyDistance({}, {}, 1, 2, 2, 0), absl::StatusCode::kInvalidArgument, "dim");
  for (const float bad : {std::nanf(""), std::numeric_limits<float>::infinity(), -std::numeric_limits<float>::infinity()}) {
    std::vector<float> b = x;
    b[5] = bad;
    EXPECT_STATUS(GroupedEnergyDistance(b, y, 2, 3, 2, 4), absl::StatusCode::kInvalidArgument, "x[5] is not finite");
    b = y;
    b[7] = bad;
    EXPECT_STATUS(GroupedEnergyDistance(x, b, 2, 3, 2, 4), absl::StatusCode::kInvalidArgument, "y[7] is not finite");
  }
}

}  // namespace
}  // namespace walkgen
