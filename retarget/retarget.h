// Motion on a foreign humanoid skeleton to the model's skeleton and back.
//
// The dataset's rest pose (every rotation zero) is not a T-pose: its joints' local frames
// have orientations baked in (each bone lies along its local +-X, the legs' frames are turned
// against the hips', ...), while a foreign file's rest pose is usually a T- or A-pose with
// frames aligned to the world. So nothing is copied channel by channel: the retargeter works
// on global rotations. For every mapped joint it builds an anatomical frame on both
// skeletons, from the bone's direction (towards the next mapped joint) and a second body
// axis (the body's left for the trunk and legs, its forward for the arms: the axes that
// flexing a knee or raising an arm in the frontal plane leave fixed, so a T-pose and an
// A-pose give the same frame). A constant rotation per joint then maps the source's global
// rotation onto the model's so that both frames point the same way at every frame: the
// model's bones point where the source's bones point, with the same twist.
//
// Model joints the source lacks get rotations from their neighbours, as rotations away from
// the model's T-pose: a missing spine or neck joint takes half of the bend between the
// joints around it, missing shoulders follow the chest, missing hands the forearms, missing
// toes the feet. Source joints the model lacks (fingers, twist bones, extra spine joints)
// keep the caller's own rotations on the way back.
//
// The root path is carried at the hip joints (the midpoint of the two upper legs), scaled by
// the ratio of leg lengths (hip to ankle), so inches, metres and centimetres all work and a
// pelvis joint placed differently does not lift or sink the model's feet. Frame rates are
// resampled (slerp of rotations, lerp of translations) to the model's and back.
#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "motion/skeleton.h"
#include "retarget/skeleton_map.h"

namespace walkgen::retarget {

// Shortest-path spherical interpolation.
Quat Slerp(const Quat& a, const Quat& b, double t);

// The frame count of the same duration at `fps`: round(frames * frame_time * fps), at least 1
// (600 frames at 120 fps are 150 at 30).
int ResampledFrames(int frames, double frame_time, double fps);

// `in` resampled to `frames` frames of `frame_time`: frame k is in's pose at time
// k * frame_time (local rotations slerped, local translations lerped; past in's last frame,
// that frame). Where the times fall on in's frames (120 fps to 30) they are copied exactly;
// rates within 0.01% of a whole ratio count as that ratio (BVH files round frame times).
Motion Resample(const Motion& in, int frames, double frame_time);

// The model skeleton's T-pose, as every joint's global rotation (world: +Y up, facing +Z,
// the left side at +X): spine and head upright, legs straight down, feet forward, arms
// straight out sideways, each joint twisted as the rig's local axes say (see retarget.cc).
// joint_Root is identity. FailedPrecondition if `model` lacks a dataset joint.
absl::StatusOr<std::vector<Quat>> ModelTPose(const Skeleton& model);

class Retargeter {
 public:
  // InvalidArgument (no field prefix) when `source` cannot be mapped onto `model` or its rest
  // pose does not stand (see skeleton_map.h for what a source needs). `model` is the model's
  // skeleton: the dataset's 22 joints.
  static absl::StatusOr<Retargeter> Create(const Skeleton& source, const Skeleton& model);

  // The source has the model's own joints (names and parents): no mapping, only resampling.
  bool is_model_skeleton() const { return identity_; }
  const SkeletonMap& map() const { return map_; }
  const Skeleton& source() const { return source_; }
  const Skeleton& model() const { return model_; }
  // Model centimetres per source unit.
  double scale() const { return scale_; }

  // The source motion on the model skeleton, resampled to `frames` frames of `frame_time`.
  Motion ToModel(const Motion& source, int frames, double frame_time) const;
  // A model-skeleton motion on the source skeleton, at `like`'s frame time, over the model
  // motion's duration (normally `like`'s own frame count). Joints the model does not drive
  // take `like`'s local rotations and translations frame by frame, so `like` is normally the
  // caller's input; when the durations differ by more than a model frame (a transfer at the
  // new style's pace), `like` is retimed to the model motion's duration first.
  Motion ToSource(const Motion& model, const Motion& like) const;

 private:
  Retargeter() = default;

  bool identity_ = false;
  Skeleton source_, model_;
  SkeletonMap map_;
  ModelJoints mj_;
  double scale_ = 1;
  Quat world_;                 // source world -> model world (the up axis onto +Y)
  std::vector<Quat> correct_;  // per model joint: model global = world * source global * correct
  std::vector<Quat> tpose_;    // per model joint: its global rotation in the model's T-pose
  int carrier_ = -1;           // the source joint whose position channels carry the path
  Vec3 model_hip_mid_;         // midpoint of the model's upper-leg offsets, in the Hips' frame
};

}  // namespace walkgen::retarget
