// Synthetic motions on any skeleton, built in code so suites exercise features, contacts and
// metrics without the dataset.
#pragma once

#include <cmath>

#include "motion/geometry.h"
#include "motion/skeleton.h"

namespace walkgen::testing {

inline constexpr double kPi = 3.14159265358979323846;
inline double Rad(double deg) { return deg * kPi / 180.0; }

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
