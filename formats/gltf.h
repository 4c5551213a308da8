// glTF 2.0 export of a walk: the form game engines import natively (Godot, Unreal 5, Unity
// with glTFast, three.js, Blender), skeleton and animation included, where BVH needs a plugin.
//
// What the file holds, for a clip on any skeleton:
//   - one node per joint (node i is joint i, same name), translation = the joint's local
//     translation (its rest offset, or its position channel), in metres;
//   - a skin over all joints with inverse bind matrices. The bind pose is the clip's first
//     frame: the dataset's rest pose (all rotations identity) lies on the floor with the arms
//     above the head, which is not what an editor or a static thumbnail should show;
//   - a skinned mesh of boxes, one per bone below the root joint plus a head and tips, each
//     bound rigidly to its bone's joint, coloured left / right / centre, so engines that
//     ignore bare skins still show a figure;
//   - one animation: a rotation channel for every joint and a translation channel for the
//     root and any joint whose translation changes, keyed at the frame times (LINEAR).
// Units: metres (the motion is in cm), +Y up; walkgen's frame already matches glTF's
// (+Z forward, +X the character's left), so only the scale changes.
#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "motion/bvh.h"

namespace walkgen::formats {

inline constexpr double kCmToMetres = 0.01;

struct GltfOptions {
  std::string animation_name = "walk";
  // Skip the box figure (a bare skeleton and animation).
  bool mesh = true;
  // Recorded in asset.generator.
  std::string generator = "walkgen";
};

// The joint whose translation carries the walk: "Hips" when present, else joint 0 (as
// Pose.root_position in the API). Joints above it get no geometry.
int GltfRootJoint(const Skeleton& skeleton);

// InvalidArgument (naming the frame and joint) for a clip the format cannot represent:
// no joints, no frames, a non-positive or non-finite frame time, a non-finite translation
// or offset, a degenerate or non-finite rotation.
absl::Status CheckClipForExport(const BvhClip& clip);

// A binary glTF (.glb) file's bytes.
absl::StatusOr<std::string> ClipToGlb(const BvhClip& clip, const GltfOptions& options = {});

// A .gltf JSON document whose one buffer is the file `bin_uri` (relative to the .gltf), and
// that buffer's bytes.
struct GltfFiles {
  std::string json;
  std::string bin;
};
absl::StatusOr<GltfFiles> ClipToGltf(const BvhClip& clip, const std::string& bin_uri,
                                     const GltfOptions& options = {});

}  // namespace walkgen::formats
