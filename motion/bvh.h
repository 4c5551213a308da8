// BVH (Biovision Hierarchy) reading and writing.
//
// The reader accepts any skeleton: 3 or 6 channels per joint (or any subset of the six) in
// any order, so any Euler order; End Site blocks; tabs, spaces and CRLF line ends. Input is
// untrusted: every failure is an absl::Status (InvalidArgument) whose message names the
// line and the reason (quoting input bytes escaped, so a file of terminal escapes cannot
// reach a terminal or a log as such), memory grows only with the bytes actually present,
// never with a header's claim, and every number is finite and within max_abs_value. A UTF-8
// byte order mark is skipped; joint names are bytes (Latin-1 names from older tools work).
//
// Position channels replace the joint's OFFSET as its local translation (the common
// convention, and the one the Bandai-Namco files follow: their non-root position channels
// repeat the constant bone offsets).
#pragma once

#include <string>
#include "absl/strings/string_view.h"

#include "absl/status/statusor.h"
#include "motion/skeleton.h"

namespace walkgen {

struct BvhLimits {
  size_t max_bytes = 64u << 20;  // whole file
  int max_joints = 256;
  int max_frames = 100000;
  // Largest magnitude of any number (offsets, positions, angles). No capture unit gets near
  // it (1e8 cm is 1,000 km), and everything downstream works in 32-bit floats, where values
  // past 3.4e38 become infinities that used to reach the model (issue 10).
  double max_abs_value = 1e8;
};

struct BvhClip {
  Skeleton skeleton;
  Motion motion;
};

absl::StatusOr<BvhClip> ParseBvh(absl::string_view text, const BvhLimits& limits = {});
// Reads and parses a file; errors are prefixed with the path.
absl::StatusOr<BvhClip> ReadBvhFile(const std::string& path, const BvhLimits& limits = {});

// Writes the clip with each joint's own channel list and Euler order, 6 decimals.
std::string WriteBvh(const BvhClip& clip);
// Only the HIERARCHY section (used to store a skeleton inside a model file).
std::string WriteBvhHierarchy(const Skeleton& skeleton);
absl::Status WriteBvhFile(const std::string& path, const BvhClip& clip);

}  // namespace walkgen
