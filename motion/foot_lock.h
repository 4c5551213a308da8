// Foot locking: the clean-up pass animation pipelines run on generated or retargeted walks.
//
// A diffusion sample's feet drift a few centimetres while planted (the network predicts
// per-frame rotations and root velocity independently, and small errors integrate into
// sliding). The model also predicts foot contacts, so the pass pins each planted joint where
// the contact says it is planted and bends the leg to reach it:
//   - a contact of a heel (Foot_*) or toe (Toes_*) channel above `threshold` for at least
//     `min_contact_frames` frames pins that joint at its mean position over the contact;
//   - the ankle goes to the pinned heel, or moves with the pinned toe while only the toe is
//     down (heel-off), and analytic two-bone IK on UpperLeg/LowerLeg reaches it with the
//     knee kept in its own bend plane;
//   - the foot keeps its global orientation, then turns about the ankle to reach a pinned toe;
//   - pins blend in and out over `blend_frames` frames on either side, so nothing pops.
// Root motion and the upper body are untouched. Plain C++, no tensors.
#pragma once

#include <cmath>

#include "absl/status/status.h"
#include "absl/types/span.h"
#include "motion/features.h"
#include "motion/skeleton.h"

namespace walkgen {

struct FootLockOptions {
  double threshold = 0.5;      // contact value above which a joint is planted
  int min_contact_frames = 2;  // shorter contacts are noise, not steps
  // Ramp length before and after each contact. Longer ramps drag the swinging foot towards
  // the next pin: on the shipped model (DDIM 20, 210 samples) 4 frames moved the Fréchet
  // distance from 338 (raw) to 454, 2 frames to 328.
  int blend_frames = 2;
  // Frames already played (a continued walk's history): left as they are, and a contact that
  // runs on from them keeps the foot where they left it rather than at the contact's mean,
  // so the first new frames do not jump.
  int fixed_frames = 0;
  // The most the IK may change a knee's bend from the pose it was given, degrees; the hip
  // then does the rest and the ankle may stop short. Reaching every pin exactly widened the
  // knees' flexion range 8 degrees beyond real (issue 13). Measured on the shipped model
  // (DDIM 20, 210 samples; real 62.1 deg): no bound 70.0 deg, FD 366, sliding 30.1%;
  // 10 deg: 67.0, 347, 30.2%; 5: 64.3, 330, 30.5%; 2.5: 62.6, 323, 30.7% (raw feet: 61.2,
  // 485, 91.9%). 180: no bound.
  double max_knee_change = 2.5;
  // Standard deviation (frames) of a Gaussian over time applied to each leg joint's
  // correction (its new local rotation times the inverse of its old one), not to the motion:
  // the pins' short ramps and the knee bound switch the correction on and off within a frame
  // or two, which raised jitter (third differences) by 15% over raw feet (issue 13). Measured
  // on the shipped model (DDIM 20, 210 samples; real: jitter 13,410, sliding contact frames
  // 42.7%): 0 (off): jitter 15,904, sliding 30.5%, FD 395; 0.5: 14,734, 32.2%, 388; 0.75:
  // 13,940, 38.5%, 380; 1: 13,786, 47.2%, 374; 2: 13,845, 71.8%, 346. Wider ones let the
  // planted feet slide again.
  double correction_sigma = 0.75;
};

// InvalidArgument naming the option that is out of range.
absl::Status ValidateFootLockOptions(const FootLockOptions& options);

// Checks the options, that `contacts` holds frames x 4 values (left heel, left toe, right
// heel, right toe) for `motion`, and that the skeleton has the leg chains (toe -> foot ->
// knee -> hip, all below the root). InvalidArgument naming what is wrong otherwise.
absl::Status LockFeet(const FeatureSpec& spec, const Skeleton& skeleton, absl::Span<const float> contacts,
                      const FootLockOptions& options, Motion* motion);

// Two-bone IK: new global rotations for `hip` and `knee` (a chain hip -> knee -> ankle)
// that bring the ankle to `target`, or as close as the leg's length allows. The knee stays a
// hinge: it bends in the plane it already bends in, carried along by the hip. `pose` is the
// frame's global pose before the change.
// `max_knee_change` (radians) bounds how much the knee's bend may change; the ankle then
// stops short of (or beyond) the target.
void SolveTwoBoneIk(const GlobalPose& pose, int hip, int knee, int ankle, const Vec3& target, Quat* hip_global,
                    Quat* knee_global, double max_knee_change = M_PI);

}  // namespace walkgen
