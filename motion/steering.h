// Steering a walk's root trajectory: the constraint math behind placement, paths and
// continuation, on the model's root features (motion/features.h: per frame the planar root
// velocity in the heading frame and the heading change). Plain C++, no tensors: the sampler
// (diffusion/) calls SteerRoot on its clean prediction at every denoising step, and the
// body motion follows because the network sees the steered root in the next step's input.
//
// How a path is followed (inpainting of the root channels, no retraining):
//   1. integrate the model's current root velocities into a world trajectory;
//   2. keep the model's speed profile, rescaled per timed segment so that each waypoint is
//      reached at its frame (untimed paths: the model's own speed, or, when the walk's length
//      was derived from the path, rescaled so the walk ends at the last waypoint);
//   3. place the walk on the path at that arc length: the position follows the path (corners
//      rounded, starting 30 cm before them), the heading follows the path's direction minus the
//      model's own direction of travel in its heading frame (so walk-back walks backwards
//      along it and walk-left sideways), plus the model's high-frequency residuals (the
//      pelvis's sway and twist within a gait cycle, which a smooth path would erase);
//   4. turn in from the start heading over the first frames, and towards a final facing
//      over the last ones;
//   5. write the trajectory back as velocities and heading changes.
#pragma once

#include <optional>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"

#include "absl/status/status.h"
#include "motion/features.h"

namespace walkgen {

// A point on the ground (cm, world frame) the walk passes through; `frame` (optional) is the
// frame of the walk, counted from its first frame (0), at which it is reached.
struct Waypoint {
  double x = 0, z = 0;
  int frame = -1;  // -1: untimed
};

// Ground-plane polyline with an arc-length parameter; beyond either end it continues along
// the end segment's direction.
class Polyline {
 public:
  Polyline() = default;
  explicit Polyline(std::vector<std::pair<double, double>> points);  // (x, z); duplicates dropped
  double length() const { return cumulative_.empty() ? 0 : cumulative_.back(); }
  // Point at arc length s.
  std::pair<double, double> At(double s) const;
  // Heading (yaw about +Y, 0 facing +Z) of the direction of travel at arc length s.
  double DirectionYaw(double s) const;
  // Arc length of input point i (after duplicates were dropped, i counts the kept points).
  double ArcLengthAt(int i) const { return cumulative_[i]; }
  int size() const { return static_cast<int>(points_.size()); }
  // Smallest distance from (x, z) to the polyline (segments only, no extension).
  double Distance(double x, double z) const;

 private:
  int Segment(double s) const;  // index of the segment holding s, clamped to [0, size-2]
  std::vector<std::pair<double, double>> points_;
  std::vector<double> cumulative_;
};

// What SteerRoot needs about one request, fixed when the job is created.
struct SteeringPlan {
  Polyline path;  // from the walk's start position through the waypoints, corners rounded
  // (frame, arc length) the walk must be at: (0, 0) first, then timed waypoints, and
  // (frames, length) when the walk's length was derived from the path.
  std::vector<std::pair<int, double>> knots;
  std::optional<double> final_yaw;
  bool derived_end = false;  // the last knot is the path's end at the walk's last frame
  double speed_scale_min = 0.5, speed_scale_max = 2.0;  // bounds on the model's pace for it
};

// Builds the plan: `start` is the walk's start on the ground, `waypoints` as the caller gave
// them, `frames` the number of frames to steer, `reach_end` whether the walk must end at
// the last waypoint. InvalidArgument naming "path" for non-finite or out-of-order values.
absl::StatusOr<SteeringPlan> MakeSteeringPlan(double start_x, double start_z, const std::vector<Waypoint>& waypoints,
                                              std::optional<double> final_yaw, int frames, bool reach_end);

// Scratch for SteerRoot, sized once per job so the denoising loop does not allocate.
struct SteeringScratch {
  void Reserve(int frames);
  std::vector<double> px, pz, yaw, speed, travel, s, tmp, tmp2, qx, qz, psi, sway;
};

// Root channels of `frames` frames as the model predicts them (denormalised: lateral and
// forward velocity in cm/frame, heading change in rad/frame), each at `stride` floats from
// the previous frame's; rewritten in place so the walk, started at `start`, follows `plan`.
void SteerRoot(const SteeringPlan& plan, const RootStart& start, int frames, float* lateral, float* forward,
               float* turn, int stride, SteeringScratch* scratch);

// Gaussian smoothing of `in` (n values) with standard deviation `sigma` frames, the ends
// extended by point reflection; `out` may not alias `in`.
void GaussianSmooth(const double* in, int n, double sigma, double* out);

}  // namespace walkgen
