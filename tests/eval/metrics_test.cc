#include "eval/metrics.h"

#include <cmath>
#include <random>

#include "gtest/gtest.h"
#include "motion/geometry.h"
#include "tests/testing/motions.h"
#include "tests/testing/skeletons.h"
#include "tests/testing/test_util.h"

namespace walkgen::eval {
namespace {

using ::walkgen::testing::BandaiLikeSkeleton;
using ::walkgen::testing::RestMotion;

Gaussian Diagonal(std::vector<double> mean, std::vector<double> var) {
  Gaussian g;
  const size_t n = mean.size();
  g.mean = std::move(mean);
  g.cov.assign(n * n, 0.0);
  for (size_t i = 0; i < n; ++i) g.cov[i * n + i] = var[i];
  return g;
}

// Conjugates the covariance by a rotation in the (0, 1) plane and rotates the mean.
Gaussian Rotated(const Gaussian& g, double angle) {
  const int n = g.dim();
  std::vector<double> r(n * n, 0.0);
  for (int i = 0; i < n; ++i) r[i * n + i] = 1.0;
  r[0] = std::cos(angle);
  r[1] = -std::sin(angle);
  r[n] = std::sin(angle);
  r[n + 1] = std::cos(angle);
  Gaussian out = g;
  for (int i = 0; i < n; ++i) {
    out.mean[i] = 0;
    for (int k = 0; k < n; ++k) out.mean[i] += r[i * n + k] * g.mean[k];
  }
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      double s = 0;
      for (int a = 0; a < n; ++a)
        for (int b = 0; b < n; ++b) s += r[i * n + a] * g.cov[a * n + b] * r[j * n + b];
      out.cov[i * n + j] = s;
    }
  return out;
}

TEST(SymmetricEigenTest, ReconstructsTheMatrix) {
  const int n = 4;
  std::vector<double> m = {4, 1, 0.5, 0, 1, 3, 0.2, 0.1, 0.5, 0.2, 2, 0.3, 0, 0.1, 0.3, 1};
  std::vector<double> w, v;
  SymmetricEigen(m, n, &w, &v);
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      double s = 0;
      for (int k = 0; k < n; ++k) s += v[i * n + k] * w[k] * v[j * n + k];
      EXPECT_NEAR(s, m[i * n + j], 1e-10);
    }
  double trace = 0;
  for (double x : w) trace += x;
  EXPECT_NEAR(trace, 10.0, 1e-10);
}

TEST(FrechetTest, IdenticalGaussiansAreZero) {
  std::mt19937_64 rng(3);
  std::normal_distribution<double> nd;
  FeatureRows rows(200, std::vector<double>(16));
  for (auto& r : rows)
    for (size_t k = 0; k < r.size(); ++k) r[k] = nd(rng) * (1.0 + k) + (k % 3 == 0 ? r[0] : 0.0);
  absl::StatusOr<Gaussian> g = FitGaussian(rows);
  ASSERT_OK(g);
  absl::StatusOr<double> fd = FrechetDistance(*g, *g);
  ASSERT_OK(fd);
  EXPECT_NEAR(*fd, 0.0, 1e-6);
}

TEST(FrechetTest, ShiftedMeanGivesSquaredShift) {
  const Gaussian a = Rotated(Diagonal({0, 0, 0}, {1.0, 2.0, 0.5}), 0.4);
  Gaussian b = a;
  b.mean = {3.0, -4.0, 1.0};  // |shift|^2 = 26
  absl::StatusOr<double> fd = FrechetDistance(a, b);
  ASSERT_OK(fd);
  EXPECT_NEAR(*fd, 26.0, 1e-8);
}

TEST(FrechetTest, DifferentCovariancesMatchTheClosedForm) {
  // Commuting covariances: FD = sum (sqrt(a_i) - sqrt(b_i))^2, whatever common rotation.
  const Gaussian a = Diagonal({0, 0, 0}, {1.0, 4.0, 9.0});
  const Gaussian b = Diagonal({0, 0, 0}, {4.0, 1.0, 9.0});
  const double expected = 1.0 + 1.0 + 0.0;
  absl::StatusOr<double> fd = FrechetDistance(a, b);
  ASSERT_OK(fd);
  EXPECT_NEAR(*fd, expected, 1e-8);
  absl::StatusOr<double> fd_rot = FrechetDistance(Rotated(a, 0.7), Rotated(b, 0.7));
  ASSERT_OK(fd_rot);
  EXPECT_NEAR(*fd_rot, expected, 1e-8);
  // Symmetric in its arguments even when the covariances do not commute.
  absl::StatusOr<double> ab = FrechetDistance(a, Rotated(b, 0.3));
  absl::StatusOr<double> ba = FrechetDistance(Rotated(b, 0.3), a);
  ASSERT_OK(ab);
  ASSERT_OK(ba);
  EXPECT_NEAR(*ab, *ba, 1e-8);
  EXPECT_GT(*ab, 0.0);
}

TEST(FrechetTest, BadInput) {
  EXPECT_STATUS(FitGaussian({{1.0, 2.0}}), absl::StatusCode::kInvalidArgument, "at least 2");
  EXPECT_STATUS(FitGaussian({{1.0, 2.0}, {1.0}}), absl::StatusCode::kInvalidArgument, "differ in size");
  EXPECT_STATUS(FrechetDistance(Diagonal({0}, {1}), Diagonal({0, 0}, {1, 1})), absl::StatusCode::kInvalidArgument,
                "dimension");
}

TEST(FitGaussianTest, UnbiasedCovariance) {
  absl::StatusOr<Gaussian> g = FitGaussian({{0.0}, {2.0}});
  ASSERT_OK(g);
  EXPECT_DOUBLE_EQ(g->mean[0], 1.0);
  EXPECT_DOUBLE_EQ(g->cov[0], 2.0);  // ((-1)^2 + 1^2) / (2 - 1)
}

TEST(DiversityTest, AllPairsWhenFew) {
  const FeatureRows rows = {{0.0}, {1.0}, {3.0}};
  EXPECT_DOUBLE_EQ(Diversity(rows, 200, 1), 2.0);  // (1 + 3 + 2) / 3
  EXPECT_DOUBLE_EQ(Diversity({{5.0}}, 200, 1), 0.0);
}

TEST(DiversityTest, RandomPairsEstimateTheMeanDistance) {
  // Points on a circle of radius 1: the mean chord between two distinct random points is
  // 4 / pi.
  FeatureRows rows;
  for (int i = 0; i < 1000; ++i) rows.push_back({std::cos(i * 0.1), std::sin(i * 0.1)});
  const double d = Diversity(rows, 20000, 7);
  EXPECT_NEAR(d, 4.0 / M_PI, 0.03);
  EXPECT_DOUBLE_EQ(d, Diversity(rows, 20000, 7));  // deterministic in the seed
}

TEST(MultimodalityTest, MeanOverConditionsWithTwoOrMore) {
  const FeatureRows rows = {{0.0}, {2.0}, {0.0}, {10.0}, {100.0}};
  const std::vector<int> labels = {1, 1, 2, 2, 3};
  int used = 0;
  EXPECT_DOUBLE_EQ(Multimodality(rows, labels, 20, 1, &used), 6.0);  // (2 + 10) / 2
  EXPECT_EQ(used, 2);
  // Within-condition spread only: the large gap between conditions does not count.
  EXPECT_GT(Diversity(rows, 200, 1), 6.0);
}

TEST(FootSkatingTest, PlantedFootDoesNotSkate) {
  const Skeleton sk = BandaiLikeSkeleton();
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
  ASSERT_OK(spec);
  const Motion m = RestMotion(sk, 31);  // heels at 10 cm, toes at 5 cm: all in contact
  FootSkating s;
  s.Add(*spec, sk.NumJoints(), JointPositions(sk, m), m.num_frames, 30.0);
  EXPECT_EQ(s.contact_frames, 4 * 30);
  EXPECT_DOUBLE_EQ(s.ContactShare(), 1.0);
  EXPECT_NEAR(s.MeanSpeed(), 0.0, 1e-9);
  EXPECT_DOUBLE_EQ(s.SlidingShare(), 0.0);
}

TEST(FootSkatingTest, SlidingFootSkates) {
  const Skeleton sk = BandaiLikeSkeleton();
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
  ASSERT_OK(spec);
  const int hips = sk.Find("Hips");
  Motion fast = RestMotion(sk, 31), slow = RestMotion(sk, 31), lifted = RestMotion(sk, 31);
  for (int f = 0; f < 31; ++f) {
    fast.T(f, hips) = Vec3{0.6 * f, 90, 0.8 * f};  // 1 cm/frame = 30 cm/s, feet still low
    slow.T(f, hips) = Vec3{0, 90, 0.2 * f};        // 6 cm/s: under the 10 cm/s threshold
    lifted.T(f, hips) = Vec3{0, 150, 1.0 * f};     // feet in the air: no contact at all
  }
  FootSkating a, b, c;
  a.Add(*spec, sk.NumJoints(), JointPositions(sk, fast), 31, 30.0);
  b.Add(*spec, sk.NumJoints(), JointPositions(sk, slow), 31, 30.0);
  c.Add(*spec, sk.NumJoints(), JointPositions(sk, lifted), 31, 30.0);
  EXPECT_NEAR(a.MeanSpeed(), 30.0, 1e-9);
  EXPECT_DOUBLE_EQ(a.SlidingShare(), 1.0);
  EXPECT_NEAR(b.MeanSpeed(), 6.0, 1e-9);
  EXPECT_DOUBLE_EQ(b.SlidingShare(), 0.0);
  EXPECT_EQ(c.contact_frames, 0);
  EXPECT_DOUBLE_EQ(c.MeanSpeed(), 0.0);
}

TEST(FootSkatingTest, HeelAndToeUseTheirOwnThresholds) {
  const Skeleton sk = BandaiLikeSkeleton();
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
  ASSERT_OK(spec);
  Motion m = RestMotion(sk, 11);
  // Raise the body 4 cm: heels at 14 cm (< 15, contact), toes at 9 cm (> 7, no contact).
  for (int f = 0; f < 11; ++f) m.T(f, sk.Find("Hips")) = Vec3{0, 94, 0};
  FootSkating s;
  s.Add(*spec, sk.NumJoints(), JointPositions(sk, m), 11, 30.0);
  EXPECT_EQ(s.contact_frames, 2 * 10);
}

TEST(JitterTest, ZeroForConstantVelocityLargeForCubic) {
  const Skeleton sk = BandaiLikeSkeleton();
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
  ASSERT_OK(spec);
  const int hips = sk.Find("Hips");
  Motion linear = RestMotion(sk, 40), cubic = RestMotion(sk, 40);
  for (int f = 0; f < 40; ++f) {
    linear.T(f, hips) = Vec3{0.5 * f, 90, 3.0 * f};
    cubic.T(f, hips) = Vec3{0, 90, 0.001 * f * f * f};  // third difference 0.006 cm per frame^3
  }
  Jitter a, b;
  a.Add(*spec, sk.NumJoints(), JointPositions(sk, linear), 40, 30.0);
  b.Add(*spec, sk.NumJoints(), JointPositions(sk, cubic), 40, 30.0);
  EXPECT_EQ(a.count, 37 * static_cast<int64_t>(spec->body.size()));
  EXPECT_NEAR(a.Mean(), 0.0, 1e-6);
  EXPECT_NEAR(b.Mean(), 0.006 * 27000.0, 1e-4);
}

TEST(RootTrajectoryTest, MeanHorizontalOffset) {
  const Skeleton sk = BandaiLikeSkeleton();
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
  ASSERT_OK(spec);
  const int hips = sk.Find("Hips");
  Motion a = RestMotion(sk, 10), b = RestMotion(sk, 12);
  for (int f = 0; f < 12; ++f) {
    if (f < 10) a.T(f, hips) = Vec3{f * 1.0, 90, 0};
    b.T(f, hips) = Vec3{f * 1.0 + 3.0, 80, 4.0};  // height differences do not count
  }
  EXPECT_NEAR(RootTrajectoryDeviation(*spec, sk, a, b), 5.0, 1e-9);
  EXPECT_NEAR(RootTrajectoryDeviation(*spec, sk, a, a), 0.0, 1e-12);
}

// Pose statistics are in the heading frame: the same pose walked in another direction gives
// the same numbers; a still pose has no spread over time, and the speed is the hips'.
TEST(PoseStatisticsTest, HeadingFreeMeansSpreadsHeightAndSpeed) {
  const Skeleton sk = BandaiLikeSkeleton();
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
  ASSERT_OK(spec);
  const int hips = sk.Find("Hips");
  auto walk = [&](double yaw) {
    Motion m = RestMotion(sk, 20);
    const Quat q = YawQuat(yaw);
    for (int f = 0; f < 20; ++f) {
      m.T(f, hips) = q.Rotate(Vec3{0, 0, 2.0 * f}) + Vec3{0, 90, 0};
      m.R(f, hips) = q * m.R(f, hips);
    }
    return PoseStatistics(*spec, sk, JointPositions(sk, m), 20);
  };
  const std::vector<double> a = walk(0), b = walk(1.2);
  ASSERT_EQ(a.size(), b.size());
  const size_t joints = spec->body.size() - 1;
  ASSERT_EQ(a.size(), joints * 6 + 2);
  for (size_t i = 0; i < a.size(); ++i) EXPECT_NEAR(a[i], b[i], 1e-6) << i;
  for (size_t i = joints * 3; i < joints * 6; ++i) EXPECT_NEAR(a[i], 0.0, 1e-6) << "spread of a still pose";
  EXPECT_NEAR(a[joints * 6], 90.0, 1e-6);
  EXPECT_NEAR(a[joints * 6 + 1], 2.0, 1e-9);
  // Standardising divides each column by its spread over the reference.
  const FeatureRows ref = {{1, 5, 3}, {3, 5, 7}};
  const FeatureRows z = Standardized({{2, 5, 10}}, ref);
  EXPECT_NEAR(z[0][0], 2.0, 1e-12);   // sd 1
  EXPECT_NEAR(z[0][1], 5.0, 1e-12);   // sd 0: left as it is
  EXPECT_NEAR(z[0][2], 5.0, 1e-12);   // sd 2
}

// A walk on an arc: the hips turn at a known rate while moving along their heading at a
// known speed, and the thighs swing in opposition at 1 stride a second (2 steps). The rest
// skeleton faces +Z with its left hip at +X, so a growing yaw turns to the left.
Motion ArcWalk(const Skeleton& sk, int frames, double fps, double turn_deg_per_s, double cm_per_s) {
  Motion m = RestMotion(sk, frames);
  const int hips = sk.Find("Hips"), left = sk.Find("UpperLeg_L"), right = sk.Find("UpperLeg_R");
  Vec3 at{0, 90, 0};
  for (int f = 0; f < frames; ++f) {
    const double t = f / fps, yaw = turn_deg_per_s * M_PI / 180.0 * t;
    const Quat q = YawQuat(yaw);
    m.T(f, hips) = at;
    m.R(f, hips) = q;
    at = at + q.Rotate(Vec3{0, 0, cm_per_s / fps});
    const double swing = 0.35 * std::sin(2 * M_PI * t);
    m.R(f, left) = Quat::AxisAngle({1, 0, 0}, swing);
    m.R(f, right) = Quat::AxisAngle({1, 0, 0}, -swing);
  }
  return m;
}

TEST(GaitStatisticsTest, TurnRateSpeedAndCadenceOfAnArcWalk) {
  const Skeleton sk = BandaiLikeSkeleton();
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
  ASSERT_OK(spec);
  ASSERT_GT(sk.joints[sk.Find("UpperLeg_L")].offset.x, 0);  // the premise of "+ to the left"
  constexpr double kFps = 30;
  constexpr int kFrames = 120;
  const std::vector<double> left = GaitStatistics(*spec, JointPositions(sk, ArcWalk(sk, kFrames, kFps, 20, 110)),
                                                  sk.NumJoints(), kFrames, kFps);
  ASSERT_EQ(left.size(), 3u);
  EXPECT_NEAR(left[0], 20.0, 0.5);   // deg/s, to the left
  EXPECT_NEAR(left[1], 110.0, 0.5);  // cm/s
  EXPECT_NEAR(left[2], 2.0, 0.05);   // steps/s
  const std::vector<double> right = GaitStatistics(*spec, JointPositions(sk, ArcWalk(sk, kFrames, kFps, -35, 60)),
                                                   sk.NumJoints(), kFrames, kFps);
  EXPECT_NEAR(right[0], -35.0, 0.5);
  EXPECT_NEAR(right[1], 60.0, 0.5);
  EXPECT_NEAR(right[2], 2.0, 0.05);
  // Feet side by side within the hysteresis take no steps, however they jitter.
  Motion still = RestMotion(sk, kFrames);
  for (int f = 0; f < kFrames; ++f)
    still.R(f, sk.Find("UpperLeg_L")) = Quat::AxisAngle({1, 0, 0}, 0.01 * ((f % 2) ? 1 : -1));
  const std::vector<double> none = GaitStatistics(*spec, JointPositions(sk, still), sk.NumJoints(), kFrames, kFps);
  EXPECT_NEAR(none[0], 0.0, 1e-9);
  EXPECT_NEAR(none[1], 0.0, 1e-9);
  EXPECT_EQ(none[2], 0.0);
}

TEST(GaitStatisticsTest, TooFewFramesOrNoFrameRateGiveZeros) {
  const Skeleton sk = BandaiLikeSkeleton();
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
  ASSERT_OK(spec);
  const std::vector<Vec3> p = JointPositions(sk, ArcWalk(sk, 40, 30, 20, 110));
  const std::vector<double> zeros = {0.0, 0.0, 0.0};
  EXPECT_EQ(GaitStatistics(*spec, p, sk.NumJoints(), 7, 30), zeros);
  EXPECT_EQ(GaitStatistics(*spec, p, sk.NumJoints(), 40, 0), zeros);
  EXPECT_EQ(GaitStatistics(*spec, p, sk.NumJoints(), 40, -30), zeros);
  EXPECT_EQ(GaitStatistics(*spec, p, sk.NumJoints(), 41, 30), zeros);  // more frames than positions
  EXPECT_NE(GaitStatistics(*spec, p, sk.NumJoints(), 40, 30), zeros);
}

TEST(WithinConditionSdTest, PoolsTheConditionsWithTwoOrMoreRows) {
  // Condition 1: {0, 2} and {10, 10} (variances 1 and 0); condition 2: constant; condition 3:
  // one row, left out.
  const FeatureRows rows = {{0, 10}, {2, 10}, {5, 1}, {5, 3}, {100, 100}};
  const std::vector<int> labels = {1, 1, 2, 2, 3};
  const std::vector<double> sd = WithinConditionSd(rows, labels);
  ASSERT_EQ(sd.size(), 2u);
  EXPECT_NEAR(sd[0], std::sqrt(0.5), 1e-12);
  EXPECT_NEAR(sd[1], std::sqrt(0.5), 1e-12);
  EXPECT_TRUE(WithinConditionSd({{1, 2}, {3, 4}}, {1, 2}).empty());
  EXPECT_TRUE(WithinConditionSd({}, {}).empty());
  EXPECT_TRUE(WithinConditionSd({{0, 1}, {2}}, {1, 1}).empty());  // rows of two lengths
}

// Along the path, a walk of the same path at half the pace costs nothing, where the
// time-aligned measure counts the lag; at equal lengths the two agree.
TEST(RootTrajectoryTest, AlongThePathIgnoresThePace) {
  const Skeleton sk = BandaiLikeSkeleton();
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
  ASSERT_OK(spec);
  const int hips = sk.Find("Hips");
  Motion a = RestMotion(sk, 11), slow = RestMotion(sk, 21), off = RestMotion(sk, 11);
  for (int f = 0; f < 11; ++f) a.T(f, hips) = Vec3{f * 2.0, 90, 0};
  for (int f = 0; f < 21; ++f) slow.T(f, hips) = Vec3{f * 1.0, 90, 0};
  for (int f = 0; f < 11; ++f) off.T(f, hips) = Vec3{f * 2.0, 90, 3.0};
  EXPECT_NEAR(RootPathDeviation(*spec, sk, a, slow), 0.0, 1e-9);
  EXPECT_GT(RootTrajectoryDeviation(*spec, sk, a, slow), 4.0);
  EXPECT_NEAR(RootPathDeviation(*spec, sk, a, off), 3.0, 1e-9);
  EXPECT_NEAR(RootPathDeviation(*spec, sk, a, off), RootTrajectoryDeviation(*spec, sk, a, off), 1e-12);
}

}  // namespace
}  // namespace walkgen::eval
