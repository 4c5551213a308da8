// Small rigid-body math for poses: vectors, unit quaternions, rotation matrices and Euler
// angles in any of the six Tait-Bryan orders. Doubles throughout, because forward
// kinematics over 20+ joints and root integration over hundreds of frames must stay well
// under a millimetre of error.
#pragma once

#include <array>
#include <cmath>

namespace walkgen {

struct Vec3 {
  double x = 0, y = 0, z = 0;
  Vec3 operator+(const Vec3& o) const { return {x + o.x, y + o.y, z + o.z}; }
  Vec3 operator-(const Vec3& o) const { return {x - o.x, y - o.y, z - o.z}; }
  Vec3 operator*(double s) const { return {x * s, y * s, z * s}; }
  double Dot(const Vec3& o) const { return x * o.x + y * o.y + z * o.z; }
  Vec3 Cross(const Vec3& o) const {
    return {y * o.z - z * o.y, z * o.x - x * o.z, x * o.y - y * o.x};
  }
  double Norm() const { return std::sqrt(Dot(*this)); }
};

// Unit quaternion, w first. Composition a * b applies b first, then a (column vectors).
struct Quat {
  double w = 1, x = 0, y = 0, z = 0;
  static Quat AxisAngle(const Vec3& unit_axis, double radians);
  Quat operator*(const Quat& o) const;
  Quat Conjugate() const { return {w, -x, -y, -z}; }
  Vec3 Rotate(const Vec3& v) const;
  Quat Normalized() const;
};

// Row-major 3x3 rotation matrix.
using Mat3 = std::array<std::array<double, 3>, 3>;
Mat3 ToMatrix(const Quat& q);
Quat FromMatrix(const Mat3& m);

// Euler order as the axes in application order of the BVH channel list: {2,0,1} is
// "Zrotation Xrotation Yrotation", meaning R = Rz(a) * Rx(b) * Ry(c).
using EulerOrder = std::array<int, 3>;
Quat FromEulerDegrees(const EulerOrder& order, const Vec3& angles_in_order);
// Returns the three angles (degrees) in channel order. Inverse of FromEulerDegrees away from
// gimbal lock; at gimbal lock it still returns angles that reproduce the rotation.
Vec3 ToEulerDegrees(const EulerOrder& order, const Quat& q);

// Rotation about +Y (up) by `yaw` radians.
Quat YawQuat(double yaw);
// Wraps an angle into (-pi, pi].
double WrapAngle(double radians);

// 6D rotation representation (Zhou et al. 2019): the first two columns of the matrix.
std::array<double, 6> ToSixD(const Quat& q);
// Gram-Schmidt back to a rotation; any 6 numbers give a valid rotation (degenerate input
// yields identity rather than NaN).
Quat FromSixD(const double* six);

}  // namespace walkgen
