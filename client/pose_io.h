// Turning the server's poses into files: a walkgen Motion on the catalog's skeleton, then
// BVH, JSON or CSV.
//
// The wire Pose carries the root (Hips) global position and every joint's local rotation;
// bone lengths come from Catalog.skeleton. The motion built here gives every joint the six
// channels the dataset files use (Xposition Yposition Zposition Zrotation Xrotation
// Yrotation), non-root position channels repeating the bone offsets, so the BVH reads back
// into the same skeleton the model was trained on.
#pragma once

#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "google/protobuf/repeated_field.h"
#include "motion/bvh.h"
#include "walkgen/v1/walkgen.pb.h"

namespace walkgen {

// A motion ready to write: skeleton, poses and (when known) foot contacts.
struct ClientMotion {
  BvhClip clip;
  // frames x 4 (left heel, left toe, right heel, right toe) contact probabilities; empty
  // when the source has none.
  std::vector<float> contacts;
};

// InvalidArgument (naming the joint) for an empty skeleton, a parent that does not precede
// its child, or a duplicate name.
absl::StatusOr<Skeleton> SkeletonFromCatalog(const v1::Catalog& catalog);

// Index of the joint that Pose.root_position places: "Hips" when present, else joint 0.
int RootJoint(const Skeleton& skeleton);

// InvalidArgument naming the frame when a pose has the wrong number of rotations, a
// non-finite value, or the wrong number of foot contacts (0 or 4 are accepted). Rotations
// are normalised; an all-zero quaternion is rejected.
absl::StatusOr<ClientMotion> MotionFromPoses(const Skeleton& skeleton,
                                             const google::protobuf::RepeatedPtrField<v1::Pose>& poses,
                                             double fps);

// A BVH file read for preview: contacts estimated from the feet when the skeleton has the
// Bandai-Namco foot joints, else empty.
absl::StatusOr<ClientMotion> ClientMotionFromBvh(BvhClip clip);

// glb and gltf are glTF 2.0 (formats/gltf.h: skin, animation and a box figure, in metres,
// +Y up); gltf writes its buffer beside it as <name>.bin.
enum class OutputFormat { kBvh, kJson, kCsv, kGlb, kGltf };

// "bvh", "json", "csv", "glb", "gltf" (any case). InvalidArgument otherwise.
absl::StatusOr<OutputFormat> ParseOutputFormat(absl::string_view name);
// From the path's extension; InvalidArgument naming the path when it has none we know.
absl::StatusOr<OutputFormat> FormatFromPath(const std::string& path);

// Request metadata recorded in JSON output (optional).
struct MotionMetadata {
  const v1::Header* header = nullptr;
};

// JSON document (format "walkgen.motion.v1"):
//   {"format", "fps", "frames", "joints", "header": {...} (when given),
//    "skeleton": [{"name", "parent", "offset": [x,y,z]}...],
//    "frames_data": [{"frame", "root_position": [x,y,z], "rotations": [[w,x,y,z]...],
//                     "positions": [[x,y,z]...], "foot_contacts": [4 floats] (when known)}]}
// Positions are global joint positions in cm from forward kinematics.
std::string MotionToJson(const ClientMotion& motion, const MotionMetadata& meta = {});
// CSV with a header row: frame,time,joint,x,y,z (global positions, cm), one row per frame
// and joint. Joint names are quoted when they need it (RFC 4180).
std::string MotionToCsv(const ClientMotion& motion);

// Writes the motion in the format; errors name the path: NotFound or PermissionDenied for
// an unwritable path, Internal for a failed write (disk full).
absl::Status WriteMotionFile(const std::string& path, OutputFormat format, const ClientMotion& motion,
                             const MotionMetadata& meta = {});

// Reads a motion file by its extension: .bvh (contacts estimated as ClientMotionFromBvh
// does) or .json as MotionToJson writes it (with its foot contacts). Errors name the path.
absl::StatusOr<ClientMotion> ReadMotionFile(const std::string& path);

// Fails fast, before any work, when `path` cannot be written: its folder is missing or not
// writable, or it names a folder. Does not create the file.
absl::Status CheckWritable(const std::string& path);

// Writes `data` to `path` atomically enough for a CLI (temp file + rename in the same folder).
absl::Status WriteTextFile(const std::string& path, absl::string_view data);

}  // namespace walkgen
