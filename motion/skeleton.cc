#include "motion/skeleton.h"

#include <algorithm>

namespace walkgen {

bool Joint::HasPosition() const {
  return std::any_of(channels.begin(), channels.end(), [](Channel c) {
    return c == Channel::kXposition || c == Channel::kYposition || c == Channel::kZposition;
  });
}

EulerOrder Joint::RotationOrder() const {
  EulerOrder order{};
  bool seen[3] = {false, false, false};
  int n = 0;
  for (Channel c : channels) {
    int axis = -1;
    if (c == Channel::kXrotation) axis = 0;
    if (c == Channel::kYrotation) axis = 1;
    if (c == Channel::kZrotation) axis = 2;
    if (axis >= 0 && !seen[axis] && n < 3) {
      seen[axis] = true;
      order[n++] = axis;
    }
  }
  for (int a = 0; a < 3; ++a)
    if (!seen[a]) order[n++] = a;
  return order;
}

int Skeleton::NumChannels() const {
  int n = 0;
  for (const Joint& j : joints) n += static_cast<int>(j.channels.size());
  return n;
}

int Skeleton::Find(absl::string_view name) const {
  for (int i = 0; i < NumJoints(); ++i)
    if (joints[i].name == name) return i;
  return -1;
}

bool Skeleton::IsAncestor(int ancestor, int joint) const {
  for (int j = joint; j >= 0; j = joints[j].parent)
    if (j == ancestor) return true;
  return false;
}

void Motion::Resize(int frames, int joints) {
  num_frames = frames;
  num_joints = joints;
  translations.assign(static_cast<size_t>(frames) * joints, Vec3{});
  rotations.assign(static_cast<size_t>(frames) * joints, Quat{});
}

void ForwardKinematics(const Skeleton& skeleton, const Motion& motion, int frame, GlobalPose* out) {
  const int n = skeleton.NumJoints();
  out->positions.resize(n);
  out->rotations.resize(n);
  for (int j = 0; j < n; ++j) {
    const int p = skeleton.joints[j].parent;
    const Vec3& t = motion.T(frame, j);
    const Quat& r = motion.R(frame, j);
    if (p < 0) {
      out->positions[j] = t;
      out->rotations[j] = r;
    } else {
      out->positions[j] = out->positions[p] + out->rotations[p].Rotate(t);
      out->rotations[j] = out->rotations[p] * r;
    }
  }
}

std::vector<Vec3> JointPositions(const Skeleton& skeleton, const Motion& motion) {
  std::vector<Vec3> all(static_cast<size_t>(motion.num_frames) * skeleton.NumJoints());
  GlobalPose pose;
  for (int f = 0; f < motion.num_frames; ++f) {
    ForwardKinematics(skeleton, motion, f, &pose);
    std::copy(pose.positions.begin(), pose.positions.end(),
              all.begin() + static_cast<size_t>(f) * skeleton.NumJoints());
  }
  return all;
}

void SetPoseChannelsAndEndSites(Skeleton* sk) {
  std::vector<bool> has_child(sk->joints.size(), false);
  for (const Joint& j : sk->joints)
    if (j.parent >= 0) has_child[j.parent] = true;
  for (size_t j = 0; j < sk->joints.size(); ++j) {
    sk->joints[j].channels = {Channel::kXposition, Channel::kYposition, Channel::kZposition,
                              Channel::kZrotation, Channel::kXrotation, Channel::kYrotation};
    sk->joints[j].has_end_site = !has_child[j];
  }
}

}  // namespace walkgen
