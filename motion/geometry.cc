#include "motion/geometry.h"

#include <algorithm>

namespace walkgen {
namespace {
constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = kPi / 180.0;
}  // namespace

Quat Quat::AxisAngle(const Vec3& a, double r) {
  const double s = std::sin(r / 2);
  return {std::cos(r / 2), a.x * s, a.y * s, a.z * s};
}

Quat Quat::operator*(const Quat& o) const {
  return {w * o.w - x * o.x - y * o.y - z * o.z, w * o.x + x * o.w + y * o.z - z * o.y,
          w * o.y - x * o.z + y * o.w + z * o.x, w * o.z + x * o.y - y * o.x + z * o.w};
}

Vec3 Quat::Rotate(const Vec3& v) const {
  // v' = v + 2w(u x v) + 2u x (u x v), u the vector part.
  const Vec3 u{x, y, z};
  const Vec3 t = u.Cross(v) * 2.0;
  return v + t * w + u.Cross(t);
}

Quat Quat::Normalized() const {
  const double n = std::sqrt(w * w + x * x + y * y + z * z);
  if (!(n > 1e-12)) return {};
  return {w / n, x / n, y / n, z / n};
}

Mat3 ToMatrix(const Quat& q) {
  const double w = q.w, x = q.x, y = q.y, z = q.z;
  return {{{1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)},
           {2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)},
           {2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)}}};
}

Quat FromMatrix(const Mat3& m) {
  // Shepperd's method: pick the largest diagonal term for numerical stability.
  const double tr = m[0][0] + m[1][1] + m[2][2];
  Quat q;
  if (tr > 0) {
    const double s = std::sqrt(tr + 1.0) * 2;
    q = {0.25 * s, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s};
  } else if (m[0][0] > m[1][1] && m[0][0] > m[2][2]) {
    const double s = std::sqrt(1.0 + m[0][0] - m[1][1] - m[2][2]) * 2;
    q = {(m[2][1] - m[1][2]) / s, 0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s};
  } else if (m[1][1] > m[2][2]) {
    const double s = std::sqrt(1.0 + m[1][1] - m[0][0] - m[2][2]) * 2;
    q = {(m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s};
  } else {
    const double s = std::sqrt(1.0 + m[2][2] - m[0][0] - m[1][1]) * 2;
    q = {(m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s};
  }
  return q.Normalized();
}

static Vec3 Axis(int i) { return i == 0 ? Vec3{1, 0, 0} : i == 1 ? Vec3{0, 1, 0} : Vec3{0, 0, 1}; }

Quat FromEulerDegrees(const EulerOrder& order, const Vec3& a) {
  return Quat::AxisAngle(Axis(order[0]), a.x * kDeg) * Quat::AxisAngle(Axis(order[1]), a.y * kDeg) *
         Quat::AxisAngle(Axis(order[2]), a.z * kDeg);
}

Vec3 ToEulerDegrees(const EulerOrder& order, const Quat& q) {
  const int i = order[0], j = order[1], k = order[2];
  // Even permutations of (x, y, z) flip no signs; odd ones flip the off-diagonal terms.
  const bool even = (j == (i + 1) % 3);
  const double s = even ? 1.0 : -1.0;
  const Mat3 m = ToMatrix(q);
  const double sb = std::clamp(s * m[i][k], -1.0, 1.0);
  const double b = std::asin(sb);
  double a, c;
  if (std::abs(sb) < 1.0 - 1e-9) {
    a = std::atan2(-s * m[j][k], m[k][k]);
    c = std::atan2(-s * m[i][j], m[i][i]);
  } else {
    // Gimbal lock: only a +/- c is determined; put it all in a.
    c = 0;
    a = std::atan2(s * m[k][j], m[j][j]);
  }
  return {a / kDeg, b / kDeg, c / kDeg};
}

Quat YawQuat(double yaw) { return Quat::AxisAngle({0, 1, 0}, yaw); }

double WrapAngle(double r) {
  r = std::fmod(r + kPi, 2 * kPi);
  if (r <= 0) r += 2 * kPi;
  return r - kPi;
}

std::array<double, 6> ToSixD(const Quat& q) {
  const Mat3 m = ToMatrix(q);
  return {m[0][0], m[1][0], m[2][0], m[0][1], m[1][1], m[2][1]};
}

Quat FromSixD(const double* s) {
  Vec3 a{s[0], s[1], s[2]}, b{s[3], s[4], s[5]};
  const double na = a.Norm();
  if (!(na > 1e-9)) return {};
  a = a * (1.0 / na);
  b = b - a * a.Dot(b);
  const double nb = b.Norm();
  if (!(nb > 1e-9)) return {};
  b = b * (1.0 / nb);
  const Vec3 c = a.Cross(b);
  Mat3 m = {{{a.x, b.x, c.x}, {a.y, b.y, c.y}, {a.z, b.z, c.z}}};
  return FromMatrix(m);
}

}  // namespace walkgen
