// Reading back the CLI's JSON motion ("format": "walkgen.motion.v1", written by
// client/pose_io.h MotionToJson): the skeleton, every frame's root position and local
// rotations, and the foot contacts when the file has them. The viewer reads it for the
// contacts, which a BVH file cannot carry.
#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "motion/bvh.h"

namespace walkgen::formats {

struct MotionWithContacts {
  BvhClip clip;
  std::vector<float> contacts;  // frames x 4 (left heel, left toe, right heel, right toe), or empty
};

// InvalidArgument naming the field (and frame) for anything else: not JSON, another format,
// a missing or non-finite number, a parent that does not precede its joint, a frame with the
// wrong number of rotations, no frames. Bounded like BvhLimits (joints, frames).
absl::StatusOr<MotionWithContacts> ParseMotionJson(absl::string_view text, const BvhLimits& limits = {});

}  // namespace walkgen::formats
