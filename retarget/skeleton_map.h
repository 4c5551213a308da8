// Which joint of a foreign humanoid skeleton plays which part of the model's: by name first
// (case, namespaces and rig prefixes, left/right markers, common aliases), then by shape
// where names give no answer (the legs end lowest in the rest pose, the arms reach furthest
// sideways, the hips is where the legs meet, the chest where the arms meet).
//
// The model's parts are the 22 joints of the dataset's skeleton (motion/dataset.h,
// BandaiNamcoSkeleton()). A foreign skeleton must have one root, the hips, two legs (upper
// leg, lower leg, foot) and two arms (upper arm, lower arm) meeting on a spine above the
// hips; a spine joint between them, the neck, head, shoulders, hands and toes are optional.
// Every other joint (fingers, twist and roll bones, end joints, extra spine joints) is left
// unmapped: the retargeter carries its rotations through unchanged.
#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "motion/skeleton.h"

namespace walkgen::retarget {

enum class Side { kNone, kLeft, kRight };

enum class Part {
  kUnknown,  // no alias matched: may still be placed by shape
  kExtra,    // a finger, twist/roll bone or end joint: never mapped
  kRoot,
  kHips,
  kSpine,
  kNeck,
  kHead,
  kShoulder,
  kUpperArm,
  kLowerArm,
  kHand,
  kUpperLeg,
  kLowerLeg,
  kFoot,
  kToes,
};

struct JointName {
  Side side = Side::kNone;
  Part part = Part::kUnknown;
};

// What a joint's name says, e.g. "mixamorig:LeftUpLeg", "Bip01 L Thigh", "thigh.L", "lfemur"
// and "UpperLeg_L" are all {kLeft, kUpperLeg}. Pure function of the bytes; never fails.
JointName ParseJointName(absl::string_view name);

// "left upper leg", "hips", ... for messages.
std::string DescribePart(Part part, Side side);

// The model skeleton's joint indices by part (the model must have all 22 dataset joints).
struct ModelJoints {
  int root = -1, hips = -1, spine = -1, chest = -1, neck = -1, head = -1;
  int shoulder[2] = {-1, -1}, upper_arm[2] = {-1, -1}, lower_arm[2] = {-1, -1}, hand[2] = {-1, -1};
  int upper_leg[2] = {-1, -1}, lower_leg[2] = {-1, -1}, foot[2] = {-1, -1}, toes[2] = {-1, -1};
};
// Index 0 of the sided arrays is left, 1 right. FailedPrecondition if a joint is missing
// (a model file on another skeleton: a bug in the server's set-up, not in a request).
absl::StatusOr<ModelJoints> FindModelJoints(const Skeleton& model);

struct SkeletonMap {
  std::vector<int> source_of;  // per model joint: the source joint playing it, or -1
  std::vector<int> model_of;   // per source joint: the model joint it plays, or -1
  int MappedCount() const;
};

// Maps `source` onto `model`. InvalidArgument listing every part that could not be found or
// is ambiguous (no field prefix; the caller adds "bvh: ").
absl::StatusOr<SkeletonMap> MapSkeleton(const Skeleton& source, const Skeleton& model);

// Global joint positions of the rest pose (offsets only, every rotation zero).
std::vector<Vec3> RestPositions(const Skeleton& sk);

}  // namespace walkgen::retarget
