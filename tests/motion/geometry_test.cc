// Rotation math and forward kinematics against hand-computed values.
#include "motion/geometry.h"

#include <cmath>
#include <random>

#include "gtest/gtest.h"
#include "motion/bvh.h"
#include "motion/skeleton.h"
#include "tests/testing/motions.h"
#include "tests/testing/skeletons.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

using ::walkgen::testing::kPi;
using ::walkgen::testing::Rad;

constexpr EulerOrder kOrders[] = {{0, 1, 2}, {0, 2, 1}, {1, 0, 2}, {1, 2, 0}, {2, 0, 1}, {2, 1, 0}};

// Rotations are equal when q == +/- q'.
double RotationDistance(const Quat& a, const Quat& b) {
  return 1.0 - std::abs(a.w * b.w + a.x * b.x + a.y * b.y + a.z * b.z);
}

void ExpectVec(const Vec3& got, const Vec3& want, double tol) {
  EXPECT_NEAR(got.x, want.x, tol);
  EXPECT_NEAR(got.y, want.y, tol);
  EXPECT_NEAR(got.z, want.z, tol);
}

Quat RandomQuat(std::mt19937_64* rng) {
  std::normal_distribution<double> n;
  return Quat{n(*rng), n(*rng), n(*rng), n(*rng)}.Normalized();
}

TEST(Geometry, QuaternionBasics) {
  const Quat z90 = Quat::AxisAngle({0, 0, 1}, Rad(90));
  ExpectVec(z90.Rotate({1, 0, 0}), {0, 1, 0}, 1e-12);
  ExpectVec(z90.Rotate({0, 1, 0}), {-1, 0, 0}, 1e-12);
  const Quat x90 = Quat::AxisAngle({1, 0, 0}, Rad(90));
  ExpectVec(x90.Rotate({0, 1, 0}), {0, 0, 1}, 1e-12);
  // a * b applies b first.
  ExpectVec((z90 * x90).Rotate({0, 1, 0}), z90.Rotate(x90.Rotate({0, 1, 0})), 1e-12);
  ExpectVec((z90 * x90).Rotate({0, 1, 0}), {0, 0, 1}, 1e-12);
  ExpectVec((x90 * z90).Rotate({1, 0, 0}), {0, 0, 1}, 1e-12);
  // Conjugate inverts; Normalized of zero is identity, not NaN.
  EXPECT_LT(RotationDistance(z90 * z90.Conjugate(), Quat{}), 1e-15);
  const Quat zero = Quat{0, 0, 0, 0}.Normalized();
  EXPECT_EQ(zero.w, 1.0);
  // YawQuat turns +Z (the rest heading) toward +X.
  ExpectVec(YawQuat(Rad(90)).Rotate({0, 0, 1}), {1, 0, 0}, 1e-12);
}

TEST(Geometry, MatrixRoundTrip) {
  std::mt19937_64 rng(1);
  for (int i = 0; i < 1000; ++i) {
    const Quat q = RandomQuat(&rng);
    const Mat3 m = ToMatrix(q);
    // The matrix rotates vectors as the quaternion does.
    const Vec3 v{0.3, -1.2, 2.0};
    const Vec3 mv{m[0][0] * v.x + m[0][1] * v.y + m[0][2] * v.z, m[1][0] * v.x + m[1][1] * v.y + m[1][2] * v.z,
                  m[2][0] * v.x + m[2][1] * v.y + m[2][2] * v.z};
    ExpectVec(mv, q.Rotate(v), 1e-12);
    EXPECT_LT(RotationDistance(FromMatrix(m), q), 1e-12);
  }
  // 180-degree turns exercise each branch of Shepperd's method.
  for (const Vec3& axis : {Vec3{1, 0, 0}, Vec3{0, 1, 0}, Vec3{0, 0, 1}}) {
    const Quat q = Quat::AxisAngle(axis, kPi);
    EXPECT_LT(RotationDistance(FromMatrix(ToMatrix(q)), q), 1e-12);
  }
}

TEST(Geometry, EulerComposesInChannelOrder) {
  for (const EulerOrder& o : kOrders) {
    const Vec3 axes[3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
    const Quat want = Quat::AxisAngle(axes[o[0]], Rad(30)) * Quat::AxisAngle(axes[o[1]], Rad(-40)) *
                      Quat::AxisAngle(axes[o[2]], Rad(75));
    EXPECT_LT(RotationDistance(FromEulerDegrees(o, {30, -40, 75}), want), 1e-15);
  }
  // A single 90-degree Z rotation, whichever slot Z sits in.
  ExpectVec(FromEulerDegrees({2, 0, 1}, {90, 0, 0}).Rotate({1, 0, 0}), {0, 1, 0}, 1e-12);
  ExpectVec(FromEulerDegrees({0, 1, 2}, {0, 0, 90}).Rotate({1, 0, 0}), {0, 1, 0}, 1e-12);
}

// Angles away from gimbal lock survive Euler -> quaternion -> Euler in all six orders, and
// the quaternion survives the trip back.
TEST(Geometry, EulerRoundTripAllOrders) {
  std::mt19937_64 rng(42);
  std::uniform_real_distribution<double> outer(-179.0, 179.0), middle(-85.0, 85.0);
  for (const EulerOrder& o : kOrders) {
    SCOPED_TRACE(::testing::PrintToString(o));
    double worst_angle = 0, worst_rot = 0;
    for (int i = 0; i < 2000; ++i) {
      const Vec3 a{outer(rng), middle(rng), outer(rng)};
      const Quat q = FromEulerDegrees(o, a);
      const Vec3 back = ToEulerDegrees(o, q);
      worst_angle = std::max({worst_angle, std::abs(back.x - a.x), std::abs(back.y - a.y), std::abs(back.z - a.z)});
      worst_rot = std::max(worst_rot, RotationDistance(FromEulerDegrees(o, back), q));
      // Any rotation, including a negated quaternion, maps to angles reproducing it.
      const Quat r = RandomQuat(&rng);
      const Quat neg{-r.w, -r.x, -r.y, -r.z};
      worst_rot = std::max(worst_rot, RotationDistance(FromEulerDegrees(o, ToEulerDegrees(o, r)), r));
      worst_rot = std::max(worst_rot, RotationDistance(FromEulerDegrees(o, ToEulerDegrees(o, neg)), r));
    }
    EXPECT_LT(worst_angle, 1e-8);
    EXPECT_LT(worst_rot, 1e-12);
  }
}

TEST(Geometry, EulerAtGimbalLockStillReproducesRotation) {
  for (const EulerOrder& o : kOrders) {
    for (double mid : {90.0, -90.0}) {
      const Quat q = FromEulerDegrees(o, {35, mid, -20});
      const Vec3 back = ToEulerDegrees(o, q);
      EXPECT_TRUE(std::isfinite(back.x) && std::isfinite(back.y) && std::isfinite(back.z));
      EXPECT_NEAR(back.y, mid, 1e-5);  // asin is ill-conditioned at +/-1
      EXPECT_LT(RotationDistance(FromEulerDegrees(o, back), q), 1e-12) << ::testing::PrintToString(o) << " " << mid;
    }
  }
}

TEST(Geometry, SixDRoundTrip) {
  std::mt19937_64 rng(3);
  for (int i = 0; i < 1000; ++i) {
    const Quat q = RandomQuat(&rng);
    const std::array<double, 6> six = ToSixD(q);
    EXPECT_LT(RotationDistance(FromSixD(six.data()), q), 1e-12);
    // The two columns are the images of +X and +Y.
    ExpectVec({six[0], six[1], six[2]}, q.Rotate({1, 0, 0}), 1e-12);
    ExpectVec({six[3], six[4], six[5]}, q.Rotate({0, 1, 0}), 1e-12);
    // Scaled and skewed columns (what a network outputs) still give the nearest frame:
    // the first column's direction is kept exactly.
    double noisy[6];
    for (int k = 0; k < 3; ++k) noisy[k] = 2.5 * six[k];
    for (int k = 3; k < 6; ++k) noisy[k] = 0.7 * six[k] + 0.2 * six[k - 3];
    const Quat r = FromSixD(noisy);
    EXPECT_NEAR(r.w * r.w + r.x * r.x + r.y * r.y + r.z * r.z, 1.0, 1e-12);
    EXPECT_LT(RotationDistance(r, q), 1e-12);
  }
  const double zeros[6] = {0, 0, 0, 0, 0, 0};
  EXPECT_LT(RotationDistance(FromSixD(zeros), Quat{}), 1e-15);
  const double parallel[6] = {1, 0, 0, 2, 0, 0};
  EXPECT_LT(RotationDistance(FromSixD(parallel), Quat{}), 1e-15);
  const double nan6[6] = {NAN, 0, 0, 0, 1, 0};
  const Quat n = FromSixD(nan6);
  EXPECT_FALSE(std::isnan(n.w));
}

TEST(Geometry, WrapAngle) {
  EXPECT_DOUBLE_EQ(WrapAngle(0), 0);
  EXPECT_DOUBLE_EQ(WrapAngle(0.5), 0.5);
  EXPECT_DOUBLE_EQ(WrapAngle(-0.5), -0.5);
  EXPECT_DOUBLE_EQ(WrapAngle(kPi), kPi);    // (-pi, pi]: pi stays
  EXPECT_DOUBLE_EQ(WrapAngle(-kPi), kPi);   // and -pi becomes pi
  EXPECT_NEAR(std::abs(WrapAngle(3 * kPi)), kPi, 1e-12);  // pi or -pi + epsilon: the same angle
  EXPECT_NEAR(WrapAngle(2 * kPi + 0.1), 0.1, 1e-12);
  EXPECT_NEAR(WrapAngle(-2 * kPi - 0.1), -0.1, 1e-12);
  EXPECT_NEAR(WrapAngle(kPi + 0.25), -kPi + 0.25, 1e-12);
  EXPECT_NEAR(WrapAngle(-kPi - 0.25), kPi - 0.25, 1e-12);
  EXPECT_NEAR(WrapAngle(1000.0), std::remainder(1000.0, 2 * kPi), 1e-9);
  for (double a = -20; a < 20; a += 0.37) {
    const double w = WrapAngle(a);
    EXPECT_GT(w, -kPi);
    EXPECT_LE(w, kPi);
    EXPECT_NEAR(std::cos(w), std::cos(a), 1e-12);
    EXPECT_NEAR(std::sin(w), std::sin(a), 1e-12);
  }
}

// A 3-joint chain: root at (1,2,3), child 10 cm along +X, grandchild 5 cm along +Y.
constexpr char kChain[] =
    "HIERARCHY\n"
    "ROOT Base\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
    " JOINT Mid\n {\n  OFFSET 10 0 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n"
    "  JOINT Tip\n  {\n   OFFSET 0 5 0\n   CHANNELS 3 Zrotation Xrotation Yrotation\n"
    "   End Site\n   {\n    OFFSET 0 1 0\n   }\n  }\n }\n}\n"
    "MOTION\nFrames: 4\nFrame Time: 0.0333333\n"
    "1 2 3 0 0 0 0 0 0 0 0 0\n"     // rest
    "1 2 3 90 0 0 0 0 0 0 0 0\n"    // root Z 90
    "1 2 3 90 0 0 0 90 0 0 0 0\n"   // root Z 90, Mid X 90
    "1 2 3 0 0 90 0 0 -90 0 0 0\n";  // root Y 90, Mid Y -90

TEST(ForwardKinematics, HandComputedChain) {
  absl::StatusOr<BvhClip> clip = ParseBvh(kChain);
  ASSERT_OK(clip);
  const Skeleton& sk = clip->skeleton;
  const Motion& m = clip->motion;
  GlobalPose pose;

  // Rest: offsets add up.
  ForwardKinematics(sk, m, 0, &pose);
  ExpectVec(pose.positions[0], {1, 2, 3}, 1e-12);
  ExpectVec(pose.positions[1], {11, 2, 3}, 1e-12);
  ExpectVec(pose.positions[2], {11, 7, 3}, 1e-12);

  // Root Z 90 turns +X into +Y and +Y into -X: Mid = (1,2,3) + (0,10,0); Tip = Mid + (-5,0,0).
  ForwardKinematics(sk, m, 1, &pose);
  ExpectVec(pose.positions[1], {1, 12, 3}, 1e-12);
  ExpectVec(pose.positions[2], {-4, 12, 3}, 1e-12);
  EXPECT_LT(RotationDistance(pose.rotations[2], Quat::AxisAngle({0, 0, 1}, Rad(90))), 1e-15);

  // Then Mid X 90: the Tip's +Y offset goes to +Z in Mid's frame, and the root's Z turn
  // leaves +Z alone: Tip = (1,12,3) + (0,0,5).
  ForwardKinematics(sk, m, 2, &pose);
  ExpectVec(pose.positions[1], {1, 12, 3}, 1e-12);
  ExpectVec(pose.positions[2], {1, 12, 8}, 1e-12);
  ExpectVec(pose.rotations[2].Rotate({0, 1, 0}), {0, 0, 1}, 1e-12);

  // Root Y 90 turns +X into -Z: Mid = (1,2,-7); Mid Y -90 cancels it, so Tip = Mid + (0,5,0)
  // and the Tip's global rotation is the identity.
  ForwardKinematics(sk, m, 3, &pose);
  ExpectVec(pose.positions[1], {1, 2, -7}, 1e-12);
  ExpectVec(pose.positions[2], {1, 7, -7}, 1e-12);
  EXPECT_LT(RotationDistance(pose.rotations[2], Quat{}), 1e-15);

  // JointPositions agrees with per-frame FK, row-major frame * joints + j.
  const std::vector<Vec3> all = JointPositions(sk, m);
  ASSERT_EQ(all.size(), 12u);
  ExpectVec(all[2 * 3 + 2], {1, 12, 8}, 1e-12);
  ExpectVec(all[3 * 3 + 1], {1, 2, -7}, 1e-12);
}

// Position channels on a non-root joint replace its offset in FK.
TEST(ForwardKinematics, PositionChannelsReplaceOffset) {
  absl::StatusOr<BvhClip> clip = ParseBvh(
      "HIERARCHY\nROOT R\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
      " JOINT C\n {\n  OFFSET 10 0 0\n  CHANNELS 3 Xposition Yposition Zposition\n"
      "  End Site\n  {\n   OFFSET 0 1 0\n  }\n }\n}\n"
      "MOTION\nFrames: 1\nFrame Time: 0.0333333\n0 1 0 0 0 4\n");
  ASSERT_OK(clip);
  GlobalPose pose;
  ForwardKinematics(clip->skeleton, clip->motion, 0, &pose);
  ExpectVec(pose.positions[1], {0, 1, 4}, 1e-12);
}

TEST(ForwardKinematics, SyntheticSkeletonRestPose) {
  const Skeleton sk = testing::BandaiLikeSkeleton();
  const Motion m = testing::RestMotion(sk, 1);
  GlobalPose pose;
  ForwardKinematics(sk, m, 0, &pose);
  ExpectVec(pose.positions[sk.Find("Hips")], {0, 90, 0}, 1e-12);
  ExpectVec(pose.positions[sk.Find("Foot_L")], {10, 10, 0}, 1e-12);
  ExpectVec(pose.positions[sk.Find("Toes_R")], {-10, 5, 12}, 1e-12);
}

}  // namespace
}  // namespace walkgen
