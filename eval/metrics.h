// Evaluation metrics for generated motion, in plain C++ (no tensors) so they are cheap to
// test. Definitions follow the action-to-motion / MDM evaluation protocol where one exists
// (Fréchet distance, diversity, multimodality); the physical metrics (foot skating, jitter)
// are measured on forward kinematics so real and generated motion go through the same code.
#pragma once

#include <cstdint>
#include <vector>

#include "absl/status/statusor.h"
#include "motion/features.h"
#include "motion/skeleton.h"

namespace walkgen::eval {

// A set of feature vectors (rows), all of the same dimension.
using FeatureRows = std::vector<std::vector<double>>;

// Mean and covariance (unbiased, divided by n - 1) of a set of feature vectors.
struct Gaussian {
  std::vector<double> mean;
  std::vector<double> cov;  // dim x dim, row-major
  int dim() const { return static_cast<int>(mean.size()); }
};
// InvalidArgument with fewer than 2 rows or rows of differing dimension.
absl::StatusOr<Gaussian> FitGaussian(const FeatureRows& rows);

// ||mu1 - mu2||^2 + tr(S1 + S2 - 2 (S1^1/2 S2 S1^1/2)^1/2), in double precision; the matrix
// square roots come from symmetric eigendecompositions (negative eigenvalues from rounding
// are clamped to 0). InvalidArgument when the dimensions differ.
absl::StatusOr<double> FrechetDistance(const Gaussian& a, const Gaussian& b);

// Eigenvalues and eigenvectors of a symmetric matrix (n x n, row-major) by cyclic Jacobi
// rotations. `vectors` gets the eigenvectors as columns. Exposed for the tests.
void SymmetricEigen(const std::vector<double>& matrix, int n, std::vector<double>* values,
                    std::vector<double>* vectors);

// Diversity: the mean Euclidean distance between `pairs` random pairs of distinct rows
// (all distinct pairs when there are no more than `pairs` of them). Deterministic in `seed`.
// Returns 0 with fewer than 2 rows.
double Diversity(const FeatureRows& rows, int pairs, uint64_t seed);

// Multimodality: for each condition (label) with at least 2 rows, the mean distance of up to
// `pairs_per_condition` random pairs of distinct rows of that condition; the result is the
// mean over those conditions. `conditions_used` (optional) gets their number.
double Multimodality(const FeatureRows& rows, const std::vector<int>& labels, int pairs_per_condition,
                     uint64_t seed, int* conditions_used = nullptr);

// Foot skating over the contact joints (Foot_L, Toes_L, Foot_R, Toes_R). A joint is in
// contact on frame f when its height is under the FeatureSpec's threshold (heel_height for
// Foot_*, toe_height for Toes_*); its sliding speed there is the horizontal distance to
// frame f + 1 times the frame rate. Accumulates over motions with Add().
struct FootSkating {
  double speed_sum = 0;  // cm/s, summed over contact frames
  int64_t contact_frames = 0;
  int64_t sliding_frames = 0;  // contact frames faster than the sliding threshold
  int64_t joint_frames = 0;    // all (joint, frame) pairs looked at

  static constexpr double kSlidingSpeed = 10.0;  // cm/s

  // `positions`: JointPositions(skeleton, motion).
  void Add(const FeatureSpec& spec, int num_joints, const std::vector<Vec3>& positions, int frames, double fps);
  double MeanSpeed() const { return contact_frames ? speed_sum / contact_frames : 0.0; }
  double SlidingShare() const { return contact_frames ? static_cast<double>(sliding_frames) / contact_frames : 0.0; }
  double ContactShare() const { return joint_frames ? static_cast<double>(contact_frames) / joint_frames : 0.0; }
};

// Jitter: mean magnitude of the third finite difference of the body joints' global positions,
// |p[f+3] - 3 p[f+2] + 3 p[f+1] - p[f]| * fps^3 (cm/s^3). Accumulates over motions.
struct Jitter {
  double sum = 0;
  int64_t count = 0;
  void Add(const FeatureSpec& spec, int num_joints, const std::vector<Vec3>& positions, int frames, double fps);
  double Mean() const { return count ? sum / count : 0.0; }
};

// Knee flexion: per motion and knee, the range (max - min, degrees) of the angle between
// thigh and shin (0 = straight) over the motion's frames; Mean() averages the ranges over
// motions and both knees. Foot locking's leg IK can widen it beyond real (issue 13).
struct KneeFlexion {
  double range_sum = 0;
  int count = 0;
  // `positions`: JointPositions(skeleton, motion). Uses the contact joints' chains (Foot_*'s
  // parent is the knee, its parent the hip).
  void Add(const FeatureSpec& spec, const Skeleton& skeleton, const std::vector<Vec3>& positions, int frames);
  double Mean() const { return count ? range_sum / count : 0.0; }
};

// A window's pose statistics, a second feature space for spread (issue 13) that no network
// learned: for every body joint below the hips, its position relative to the hips in the
// heading frame, averaged over the frames and its standard deviation over them (cm), then
// the hips' mean height and ground speed (cm/frame). Phase-free, so two walks of one
// condition differ only where their poses or gait amplitude do. `positions` are
// JointPositions of `frames` frames.
std::vector<double> PoseStatistics(const FeatureSpec& spec, const Skeleton& skeleton, const std::vector<Vec3>& positions,
                                   int frames);

// A window's gait, the part of a walk that pose statistics leave out (issue 12: fast 3's
// embedding spread is wide where its pose statistics are narrow): {turn rate (deg/s, + to
// the left), ground speed (cm/s), cadence (steps/s)}. The turn compares the circular mean
// heading of the last quarter of the frames with the first quarter's, so the hips' sway
// within a stride does not count; a step is a change of which foot is ahead along the
// heading, with 2 cm of hysteresis so that jitter of feet side by side is not counted, and
// cadence is the steps between the first and last such change over the time between them.
// Zeros for fewer than 8 frames or fps <= 0.
std::vector<double> GaitStatistics(const FeatureSpec& spec, const std::vector<Vec3>& positions, int num_joints,
                                   int frames, double fps);

// Per column, the pooled within-condition standard deviation: the root of the mean over
// the conditions with at least 2 rows of that condition's (population) variance. Empty when
// no condition has 2 rows or the rows differ in length.
std::vector<double> WithinConditionSd(const FeatureRows& rows, const std::vector<int>& labels);

// Each column of `rows` divided by that column's standard deviation over `reference`
// (columns that do not vary there are left as they are), so every statistic weighs alike.
FeatureRows Standardized(const FeatureRows& rows, const FeatureRows& reference);

// Mean horizontal distance (cm) between the root (Hips) paths of two motions on one
// skeleton, over their common frames.
double RootTrajectoryDeviation(const FeatureSpec& spec, const Skeleton& skeleton, const Motion& a, const Motion& b);
// The same, but frame f of `b` is compared with `a` at the same fraction of its duration
// (positions interpolated), so walking a's path at another pace costs nothing: the path
// alone, for a transfer whose length follows the new style's pace. Equal lengths give
// RootTrajectoryDeviation.
double RootPathDeviation(const FeatureSpec& spec, const Skeleton& skeleton, const Motion& a, const Motion& b);

}  // namespace walkgen::eval
