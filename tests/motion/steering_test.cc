#include "motion/steering.h"

#include <algorithm>
#include <cmath>
#include <vector>

#include "gtest/gtest.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

// A model's root channels for a walk: forward at `speed` cm/frame with a 1 Hz-ish sway and
// pelvis twist, drifting `drift` rad/frame, as a denoiser might predict them.
struct Root {
  std::vector<float> lat, fwd, turn;
  explicit Root(int frames, double speed = 4.0, double drift = 0.004, double sideways = 0.0) {
    for (int f = 0; f < frames; ++f) {
      const double phase = 2 * M_PI * f / 32.0;
      lat.push_back(static_cast<float>(0.5 * std::cos(phase) + sideways));
      fwd.push_back(static_cast<float>(speed * (1 + 0.15 * std::sin(2 * phase))));
      turn.push_back(static_cast<float>(drift + 0.02 * std::cos(phase)));
    }
  }
};

struct Track {
  std::vector<double> x, z, yaw;
};

// Integrates the root channels exactly as features.cc's Decode does.
Track Integrate(const Root& r, const RootStart& start) {
  Track t{{start.position.x}, {start.position.z}, {start.yaw}};
  for (size_t f = 0; f < r.lat.size(); ++f) {
    const Vec3 v = YawQuat(t.yaw.back()).Rotate({r.lat[f], 0.0, r.fwd[f]});
    t.x.push_back(t.x.back() + v.x);
    t.z.push_back(t.z.back() + v.z);
    t.yaw.push_back(WrapAngle(t.yaw.back() + r.turn[f]));
  }
  return t;
}

void Steer(const SteeringPlan& plan, const RootStart& start, Root* r) {
  SteeringScratch scratch;
  scratch.Reserve(static_cast<int>(r->lat.size()));
  SteerRoot(plan, start, static_cast<int>(r->lat.size()), r->lat.data(), r->fwd.data(), r->turn.data(), 1, &scratch);
}

TEST(Polyline, ArcLengthPointsDirectionsAndDistance) {
  Polyline p({{0, 0}, {0, 0}, {300, 0}, {300, 400}});
  ASSERT_EQ(p.size(), 3);  // the duplicate is dropped
  EXPECT_DOUBLE_EQ(p.length(), 700);
  EXPECT_DOUBLE_EQ(p.ArcLengthAt(2), 700);
  EXPECT_NEAR(p.At(150).first, 150, 1e-9);
  EXPECT_NEAR(p.At(500).second, 200, 1e-9);
  EXPECT_NEAR(p.At(800).second, 500, 1e-9);  // continues past the end
  EXPECT_NEAR(p.DirectionYaw(10), M_PI / 2, 1e-9);  // +X
  EXPECT_NEAR(p.DirectionYaw(650), 0, 1e-9);        // +Z
  EXPECT_NEAR(p.Distance(150, 30), 30, 1e-9);
  EXPECT_NEAR(p.Distance(320, 200), 20, 1e-9);
}

TEST(Steering, FollowsARightAngleAndEndsAtTheLastWaypoint) {
  const RootStart start{{0, 90, 0}, M_PI / 2};  // facing +X, the first leg's direction
  const int frames = 180;
  absl::StatusOr<SteeringPlan> plan = MakeSteeringPlan(0, 0, {{300, 0}, {300, 400}}, std::nullopt, frames, true);
  ASSERT_OK(plan);
  Root r(frames);
  Steer(*plan, start, &r);
  const Track t = Integrate(r, start);
  double sum = 0, worst = 0;
  for (size_t f = 0; f < t.x.size(); ++f) {
    const double d = plan->path.Distance(t.x[f], t.z[f]);
    sum += d;
    worst = std::max(worst, d);
  }
  EXPECT_LT(sum / t.x.size(), 6.0) << "mean cm from the path";
  EXPECT_LT(worst, 30.0) << "at the rounded corner";
  EXPECT_LT(std::hypot(t.x.back() - 300, t.z.back() - 400), 5.0);
  // Heading along the second leg at the end (+Z), the start heading kept at frame 0.
  EXPECT_LT(std::abs(WrapAngle(t.yaw[frames - 10] - 0.0)), 0.25);
  // The model's within-cycle detail survives: the heading still twists from frame to frame.
  double twist = 0;
  for (int f = 20; f < 80; ++f) twist = std::max(twist, std::abs(static_cast<double>(r.turn[f])));
  EXPECT_GT(twist, 0.01);
}

// An arc given as many short chords keeps its shape (corner rounding once collapsed such a
// path into the straight line from its start to its end).
TEST(Steering, AFinelySampledArcIsFollowed) {
  std::vector<Waypoint> arc;
  std::vector<std::pair<double, double>> points = {{0, 0}};
  for (int i = 1; i <= 18; ++i) {
    const double a = M_PI * i / 18;
    arc.push_back({150 - 150 * std::cos(a), 150 * std::sin(a)});
    points.emplace_back(arc.back().x, arc.back().z);
  }
  const RootStart start{{0, 90, 0}, 0};
  absl::StatusOr<SteeringPlan> plan = MakeSteeringPlan(0, 0, arc, std::nullopt, 130, true);
  ASSERT_OK(plan);
  EXPECT_GT(plan->path.length(), 0.95 * M_PI * 150);
  Root r(130);
  Steer(*plan, start, &r);
  const Track t = Integrate(r, start);
  const Polyline given(points);
  double worst = 0;
  for (size_t f = 0; f < t.x.size(); ++f) worst = std::max(worst, given.Distance(t.x[f], t.z[f]));
  EXPECT_LT(worst, 8.0);
  EXPECT_LT(std::hypot(t.x.back() - 300, t.z.back()), 5.0);
}

TEST(Steering, TimedWaypointsAreReachedAtTheirFrames) {
  const RootStart start{{100, 90, -50}, 0};
  absl::StatusOr<SteeringPlan> plan =
      MakeSteeringPlan(100, -50, {{100, 150, 40}, {100, 250, 100}}, std::nullopt, 120, false);
  ASSERT_OK(plan);
  Root r(120);
  Steer(*plan, start, &r);
  const Track t = Integrate(r, start);
  EXPECT_LT(std::hypot(t.x[40] - 100, t.z[40] - 150), 5.0);
  EXPECT_LT(std::hypot(t.x[100] - 100, t.z[100] - 250), 5.0);
  // After the last timed waypoint it keeps its last pace along the final direction.
  EXPECT_GT(t.z[120], 260);
}

TEST(Steering, ABackwardWalkGoesBackwardsAlongThePath) {
  const RootStart start{{0, 90, 0}, M_PI};  // facing -Z, walking backwards towards +Z
  absl::StatusOr<SteeringPlan> plan = MakeSteeringPlan(0, 0, {{0, 200}, {150, 350}}, std::nullopt, 150, true);
  ASSERT_OK(plan);
  Root r(150, -2.5, 0.0);
  Steer(*plan, start, &r);
  const Track t = Integrate(r, start);
  EXPECT_LT(std::hypot(t.x.back() - 150, t.z.back() - 350), 5.0);
  for (int f = 30; f < 60; ++f) {
    EXPECT_LT(r.fwd[f], 0) << f;  // still backwards
    EXPECT_LT(std::abs(WrapAngle(t.yaw[f] - M_PI)), 0.4) << f;  // facing away from the direction of travel
  }
}

TEST(Steering, FinalFacingIsReached) {
  const RootStart start{{0, 90, 0}, 0};
  absl::StatusOr<SteeringPlan> plan = MakeSteeringPlan(0, 0, {{0, 300}}, M_PI / 2, 100, true);
  ASSERT_OK(plan);
  Root r(100);
  Steer(*plan, start, &r);
  const Track t = Integrate(r, start);
  EXPECT_LT(std::abs(WrapAngle(t.yaw.back() - M_PI / 2)), 0.1);
}

TEST(Steering, PlanValidationNamesTheField) {
  EXPECT_STATUS(MakeSteeringPlan(0, 0, {}, std::nullopt, 60, true), absl::StatusCode::kInvalidArgument,
                "path: needs at least one waypoint");
  EXPECT_STATUS(MakeSteeringPlan(0, 0, {{1, NAN}}, std::nullopt, 60, true), absl::StatusCode::kInvalidArgument,
                "path.waypoints[0]: not a finite position");
  EXPECT_STATUS(MakeSteeringPlan(0, 0, {{0, 100, 30}, {0, 200, 20}}, std::nullopt, 60, true),
                absl::StatusCode::kInvalidArgument, "path.waypoints[1].frame: 20 must be after");
  EXPECT_STATUS(MakeSteeringPlan(0, 0, {{0, 100, 90}}, std::nullopt, 60, true), absl::StatusCode::kInvalidArgument,
                "at most the walk's 60 frames");
  EXPECT_STATUS(MakeSteeringPlan(0, 0, {{0, 100}}, INFINITY, 60, true), absl::StatusCode::kInvalidArgument,
                "path.final_yaw");
}

TEST(Steering, GaussianSmoothKeepsConstantsAndLowersNoise) {
  std::vector<double> c(50, 3.0), out(50);
  GaussianSmooth(c.data(), 50, 4.0, out.data());
  for (double v : out) EXPECT_NEAR(v, 3.0, 1e-12);
  std::vector<double> alt(50);
  for (int i = 0; i < 50; ++i) alt[i] = i % 2 ? 1 : -1;
  GaussianSmooth(alt.data(), 50, 4.0, out.data());
  for (int i = 10; i < 40; ++i) EXPECT_LT(std::abs(out[i]), 0.01);
}

// The kernel is computed once per call (and on the fly past its cached radius): the same
// weighted mean of reflected neighbours as the formula, for narrow, wide and very wide
// kernels and for signals shorter than the kernel.
TEST(Steering, GaussianSmoothIsTheReflectedGaussianMean) {
  for (int n : {1, 5, 120}) {
    std::vector<double> x(n), out(n);
    for (int i = 0; i < n; ++i) x[i] = std::sin(0.37 * i) + 0.01 * i * i;
    for (double sigma : {0.75, 0.85, 4.0, 15.0, 30.0}) {
      GaussianSmooth(x.data(), n, sigma, out.data());
      const int r = std::max(1, static_cast<int>(std::ceil(3 * sigma)));
      for (int i = 0; i < n; ++i) {
        double sum = 0, wsum = 0;
        for (int k = i - r; k <= i + r; ++k) {
          const double v = k < 0 ? 2 * x[0] - x[std::min(-k, n - 1)]
                                 : k >= n ? 2 * x[n - 1] - x[std::max(2 * (n - 1) - k, 0)] : x[k];
          const double w = std::exp(-0.5 * (k - i) * (k - i) / (sigma * sigma));
          sum += w * v;
          wsum += w;
        }
        EXPECT_NEAR(out[i], sum / wsum, 1e-9 * (1 + std::abs(sum / wsum))) << "n " << n << " sigma " << sigma << " i " << i;
      }
    }
  }
}

}  // namespace
}  // namespace walkgen
