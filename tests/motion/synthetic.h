// Synthetic skeletons and motions for the motion tests, built in code so the suite exercises
// features and contacts without the dataset.
#pragma once

#include <cmath>
#include <string>
#include <vector>

#include "motion/skeleton.h"

namespace walkgen::testing {

inline constexpr double kPi = 3.14159265358979323846;
inline double Rad(double deg) { return deg * kPi / 180.0; }

// A small skeleton with the Bandai-Namco joint names that FeatureSpec::ForSkeleton needs,
// Y up, facing +Z at rest (the left hip is at +X). Standing pose: hips at 90 cm, heels
// (Foot_*) at 10 cm, toes at 5 cm, i.e. under the contact thresholds.
//   0 joint_Root (6 ch)
//   1 Hips (6 ch)          offset (0, 90, 0)
//   2 Spine                offset (0, 10, 0)   + end site
//   3 UpperLeg_L           offset (10, 0, 0)
//   4 LowerLeg_L           offset (0, -40, 0)
//   5 Foot_L               offset (0, -40, 0)
//   6 Toes_L               offset (0, -5, 12)  + end site
//   7..10 the right leg, mirrored in X
inline Skeleton BandaiLikeSkeleton() {
  const std::vector<Channel> six = {Channel::kXposition, Channel::kYposition, Channel::kZposition,
                                    Channel::kZrotation, Channel::kXrotation, Channel::kYrotation};
  const std::vector<Channel> rot = {Channel::kZrotation, Channel::kXrotation, Channel::kYrotation};
  Skeleton sk;
  auto add = [&](const char* name, int parent, Vec3 offset, const std::vector<Channel>& ch) {
    Joint j;
    j.name = name;
    j.parent = parent;
    j.offset = offset;
    j.channels = ch;
    sk.joints.push_back(j);
    return sk.NumJoints() - 1;
  };
  add("joint_Root", -1, {0, 0, 0}, six);
  const int hips = add("Hips", 0, {0, 90, 0}, six);
  const int spine = add("Spine", hips, {0, 10, 0}, rot);
  sk.joints[spine].has_end_site = true;
  sk.joints[spine].end_site = {0, 20, 0};
  for (int side = 0; side < 2; ++side) {
    const double sx = side == 0 ? 10 : -10;
    const std::string s = side == 0 ? "_L" : "_R";
    const int up = add(("UpperLeg" + s).c_str(), hips, {sx, 0, 0}, rot);
    const int low = add(("LowerLeg" + s).c_str(), up, {0, -40, 0}, rot);
    const int foot = add(("Foot" + s).c_str(), low, {0, -40, 0}, rot);
    const int toes = add(("Toes" + s).c_str(), foot, {0, -5, 12}, rot);
    sk.joints[toes].has_end_site = true;
    sk.joints[toes].end_site = {0, 0, 5};
  }
  return sk;
}

// A motion at rest: every joint at its offset with identity rotation.
inline Motion RestMotion(const Skeleton& sk, int frames, double frame_time = 1.0 / 30.0) {
  Motion m;
  m.frame_time = frame_time;
  m.Resize(frames, sk.NumJoints());
  for (int f = 0; f < frames; ++f)
    for (int j = 0; j < sk.NumJoints(); ++j) m.T(f, j) = sk.joints[j].offset;
  return m;
}

// A walk-like motion: the hips travel along a curve while turning, bob and sway, and the
// legs swing; every body joint rotates on all three axes so the feature round trip has
// something to get wrong.
inline Motion CurvedWalk(const Skeleton& sk, int frames) {
  Motion m = RestMotion(sk, frames);
  const int hips = sk.Find("Hips");
  double yaw = 0.3;
  Vec3 p{5, 90, -3};
  for (int f = 0; f < frames; ++f) {
    const double t = f / 30.0;
    m.T(f, hips) = Vec3{p.x, 90 + 2 * std::sin(4 * t), p.z};
    m.R(f, hips) = YawQuat(yaw) * Quat::AxisAngle({1, 0, 0}, Rad(5 * std::sin(2 * t))) *
                   Quat::AxisAngle({0, 0, 1}, Rad(4 * std::cos(3 * t)));
    for (int j = hips + 1; j < sk.NumJoints(); ++j) {
      const double ph = 0.7 * j;
      m.R(f, j) = FromEulerDegrees({2, 0, 1}, {10 * std::sin(3 * t + ph), 25 * std::sin(2 * t + ph),
                                               8 * std::cos(5 * t + ph)});
    }
    // Step forward along the heading, turning left by 1.5 degrees a frame.
    p = p + YawQuat(yaw).Rotate({0, 0, 4.0});
    yaw += Rad(1.5);
  }
  return m;
}

}  // namespace walkgen::testing
