// Skeletons, pose sequences and forward kinematics, independent of any file format.
#pragma once

#include <string>
#include "absl/strings/string_view.h"
#include <vector>

#include "motion/geometry.h"

namespace walkgen {

enum class Channel { kXposition, kYposition, kZposition, kXrotation, kYrotation, kZrotation };

struct Joint {
  std::string name;
  int parent = -1;  // index into Skeleton::joints; parents always precede children
  Vec3 offset;      // rest translation from the parent, used when there are no position channels
  std::vector<Channel> channels;  // in file order
  bool has_end_site = false;
  Vec3 end_site;

  bool HasPosition() const;
  // The rotation axes in channel order (e.g. {2,0,1} for Z X Y). Joints with fewer than
  // three rotation channels get the missing axes appended, so the order is always complete.
  EulerOrder RotationOrder() const;
};

struct Skeleton {
  std::vector<Joint> joints;

  int NumJoints() const { return static_cast<int>(joints.size()); }
  int NumChannels() const;
  // Index of the joint with this exact name, or -1.
  int Find(absl::string_view name) const;
  // True when `ancestor` is `joint` or on the path from `joint` to the root.
  bool IsAncestor(int ancestor, int joint) const;
};

// A pose sequence: per frame and joint, the local translation (the position channels where
// the joint has them, else its offset) and the local rotation. Row-major: frame * joints + j.
struct Motion {
  double frame_time = 1.0 / 30.0;
  int num_frames = 0;
  int num_joints = 0;
  std::vector<Vec3> translations;
  std::vector<Quat> rotations;

  void Resize(int frames, int joints);
  Vec3& T(int f, int j) { return translations[static_cast<size_t>(f) * num_joints + j]; }
  Quat& R(int f, int j) { return rotations[static_cast<size_t>(f) * num_joints + j]; }
  const Vec3& T(int f, int j) const { return translations[static_cast<size_t>(f) * num_joints + j]; }
  const Quat& R(int f, int j) const { return rotations[static_cast<size_t>(f) * num_joints + j]; }
};

// Global joint transforms for one frame.
struct GlobalPose {
  std::vector<Vec3> positions;
  std::vector<Quat> rotations;
};
void ForwardKinematics(const Skeleton& skeleton, const Motion& motion, int frame, GlobalPose* out);

// For skeletons rebuilt from a joint list (the catalog, a JSON file): every joint gets the
// dataset's six channels (position, then Z X Y rotation), and every leaf an End Site at its
// origin, as in the dataset files, so BVH viewers draw the leaves.
void SetPoseChannelsAndEndSites(Skeleton* sk);
// Global positions of every joint for every frame, row-major frame * joints + j.
std::vector<Vec3> JointPositions(const Skeleton& skeleton, const Motion& motion);

}  // namespace walkgen
