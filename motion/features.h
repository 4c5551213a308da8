// The per-frame feature vector the diffusion model learns, with encode and decode.
//
// Layout of one frame (D = 4 + 6 * body joints + 4):
//   [0]      root (Hips) height, cm
//   [1..2]   planar root velocity to the next frame in the heading frame, cm/frame
//            ([1] to the character's left, [2] forward)
//   [3]      heading (yaw) change to the next frame, radians/frame
//   [4..]    6D rotation per body joint: the root relative to the heading, the rest
//            relative to their parents, in skeleton order
//   [D-4..]  foot contacts (0/1) for left heel, left toe, right heel, right toe
// Velocities are invariant to where the clip starts and which way it faces, so random
// training windows need no canonicalisation; Decode integrates them back from a start.
#pragma once

#include <array>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "motion/skeleton.h"

namespace walkgen {

struct ContactThresholds {
  // Measured on the dataset: a planted heel (Foot_*) sits at 11.7 cm, a planted toe at
  // 4.2 cm (5th percentile of slow frames); the thresholds leave ~3 cm of margin.
  double heel_height = 15.0;  // cm, Foot_* joint height above the floor (y = 0)
  double toe_height = 7.0;    // cm, Toes_* joint
  double max_speed = 1.0;     // cm/frame horizontal (30 cm/s at 30 fps)
};

// Which joints the features use; derived from a skeleton with the Bandai-Namco joint names.
struct FeatureSpec {
  int root = -1;                    // Hips
  std::vector<int> body;            // root and its descendants, skeleton order
  int left_hip = -1, right_hip = -1;
  std::array<int, 4> contact_joints{};  // Foot_L, Toes_L, Foot_R, Toes_R
  ContactThresholds contact;

  static absl::StatusOr<FeatureSpec> ForSkeleton(const Skeleton& skeleton);
  int Dim() const { return 4 + 6 * static_cast<int>(body.size()) + 4; }
  int RotationOffset() const { return 4; }
  int ContactOffset() const { return 4 + 6 * static_cast<int>(body.size()); }
};

// Frames x Dim, row-major.
struct Features {
  int num_frames = 0;
  int dim = 0;
  std::vector<float> data;
  float* Row(int f) { return data.data() + static_cast<size_t>(f) * dim; }
  const float* Row(int f) const { return data.data() + static_cast<size_t>(f) * dim; }
};

struct RootStart {
  Vec3 position;     // root (Hips) global position at frame 0
  double yaw = 0.0;  // heading at frame 0, radians about +Y (0 faces +Z)
};

// Heading of a global hip pose: yaw of the horizontal direction perpendicular to the
// right-to-left hip vector.
double HeadingYaw(const Vec3& left_hip, const Vec3& right_hip);

// Needs at least 2 frames. InvalidArgument naming the frame and feature when a value does
// not fit a finite float (e.g. a root position of 1e38 cm).
absl::StatusOr<Features> Encode(const FeatureSpec& spec, const Skeleton& skeleton, const Motion& motion);
// A readable name for feature `index`: "root velocity", "rotation of 'Knee_L'", ...
std::string FeatureName(const FeatureSpec& spec, const Skeleton& skeleton, int index);
// InvalidArgument naming the first frame and joint with a non-finite translation or rotation.
absl::Status CheckFinite(const Skeleton& skeleton, const Motion& motion);
RootStart InitialRoot(const FeatureSpec& spec, const Skeleton& skeleton, const Motion& motion);
// The same motion played over `frames` frames (>= 1) at the same frame rate: slowed down or
// sped up. Every channel is interpolated linearly in time; the per-frame root velocities and
// heading change are rescaled so the path and the turn stay the same (6D rotations are left
// unnormalised, as the network sees them).
Features Retimed(const Features& in, int frames);
// Rebuilds local rotations and the root trajectory. Joints above the root get identity
// rotations and their offsets; non-root body joints get their skeleton offsets.
Motion Decode(const FeatureSpec& spec, const Skeleton& skeleton, const Features& features,
              const RootStart& start, double frame_time);
// Largest distance (cm) between the FK positions of the body joints (the root and its
// descendants) of two motions on one skeleton, over all frames. Joints above the root (the
// dataset's joint_Root) carry no geometry and are not compared.
double MaxBodyJointError(const FeatureSpec& spec, const Skeleton& skeleton, const Motion& a, const Motion& b);
// Foot contact labels (frames x 4) from joint heights and speeds.
std::vector<float> ContactLabels(const FeatureSpec& spec, const Skeleton& skeleton, const Motion& motion);

// Per-feature mean and standard deviation over a set of clips.
struct NormStats {
  std::vector<float> mean, std;
  static NormStats Compute(const std::vector<const Features*>& clips);
  void Normalize(Features* f) const;
  void Denormalize(Features* f) const;
};

}  // namespace walkgen
