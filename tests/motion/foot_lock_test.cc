#include "motion/foot_lock.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "absl/strings/str_cat.h"

#include "motion/features.h"
#include "tests/testing/motions.h"
#include "tests/testing/skeletons.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

using ::walkgen::testing::BandaiLikeSkeleton;
using ::walkgen::testing::Rad;
using ::walkgen::testing::RestMotion;

class FootLockTest : public ::testing::Test {
 protected:
  void SetUp() override {
    absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk_);
    ASSERT_OK(spec);
    spec_ = *spec;
  }

  // Standing with bent knees while the hips glide forward 0.5 cm a frame: both feet skate
  // at 15 cm/s, the failure foot locking exists to remove.
  Motion Skating(int frames) const {
    Motion m = RestMotion(sk_, frames);
    const int hips = sk_.Find("Hips");
    for (int f = 0; f < frames; ++f) {
      m.T(f, hips) = Vec3{0, 85, 0.5 * f};
      for (const char* side : {"_L", "_R"}) {
        m.R(f, sk_.Find(std::string("UpperLeg") + side)) = Quat::AxisAngle({1, 0, 0}, Rad(-20));
        m.R(f, sk_.Find(std::string("LowerLeg") + side)) = Quat::AxisAngle({1, 0, 0}, Rad(40));
        m.R(f, sk_.Find(std::string("Foot") + side)) = Quat::AxisAngle({1, 0, 0}, Rad(-20));
      }
    }
    return m;
  }

  Vec3 Position(const Motion& m, int f, int joint) const {
    GlobalPose pose;
    ForwardKinematics(sk_, m, f, &pose);
    return pose.positions[joint];
  }

  // Largest frame-to-frame movement (cm) of `joint` over frames [from, to).
  double MaxStep(const Motion& m, int joint, int from, int to) const {
    double d = 0;
    for (int f = from + 1; f < to; ++f) d = std::max(d, (Position(m, f, joint) - Position(m, f - 1, joint)).Norm());
    return d;
  }

  const Skeleton sk_ = BandaiLikeSkeleton();
  FeatureSpec spec_;
};

TEST_F(FootLockTest, PlantedFeetStayPutWhileTheHipsMove) {
  const int frames = 30;
  Motion m = Skating(frames);
  const std::vector<float> contacts(frames * 4, 1.0f);
  for (int c = 0; c < 4; ++c) ASSERT_GT(MaxStep(m, spec_.contact_joints[c], 0, frames), 0.49);
  const Vec3 hips_before = Position(m, frames - 1, spec_.root);
  ASSERT_OK(LockFeet(spec_, sk_, contacts, FootLockOptions{}, &m));
  for (int c = 0; c < 4; ++c) EXPECT_LT(MaxStep(m, spec_.contact_joints[c], 0, frames), 0.01) << "contact " << c;
  // The root path is the model's, untouched.
  EXPECT_LT((Position(m, frames - 1, spec_.root) - hips_before).Norm(), 1e-9);
}

TEST_F(FootLockTest, ShortOrAbsentContactsChangeNothing) {
  const int frames = 20;
  const Motion before = Skating(frames);
  Motion m = before;
  std::vector<float> contacts(frames * 4, 0.2f);  // under the threshold everywhere
  contacts[5 * 4 + 0] = 0.9f;                     // a one-frame blip: noise, not a step
  ASSERT_OK(LockFeet(spec_, sk_, contacts, FootLockOptions{}, &m));
  for (size_t i = 0; i < m.rotations.size(); ++i) {
    EXPECT_EQ(m.rotations[i].w, before.rotations[i].w);
    EXPECT_EQ(m.rotations[i].x, before.rotations[i].x);
  }
}

TEST_F(FootLockTest, BlendsInAndOutAroundAContact) {
  const int frames = 40;
  const Motion before = Skating(frames);
  Motion m = before;
  std::vector<float> contacts(frames * 4, 0.0f);
  for (int f = 15; f < 25; ++f) contacts[f * 4 + 0] = 1.0f;  // left heel planted 15..24
  FootLockOptions o;
  o.blend_frames = 4;
  o.correction_sigma = 0;  // the ramp alone (SmoothedCorrectionsEaseThePinsInAndOut: with smoothing)
  ASSERT_OK(LockFeet(spec_, sk_, contacts, o, &m));
  const int heel = spec_.contact_joints[0];
  EXPECT_LT(MaxStep(m, heel, 15, 25), 0.01);
  // Outside contact +- blend the pose is the original one.
  for (int f : {0, 10, 29, 39})
    EXPECT_LT((Position(m, f, heel) - Position(before, f, heel)).Norm(), 1e-9) << "frame " << f;
  // No pop: the pin sits ~4.75 cm ahead of where the skating heel is when the ramp starts;
  // a pop would cover that in one frame, the ramp spreads it (measured max 1.4 cm/frame).
  EXPECT_LT(MaxStep(m, heel, 10, 30), 2.0);
  // The right leg had no contact and is untouched.
  EXPECT_LT(MaxStep(m, spec_.contact_joints[2], 0, frames) - MaxStep(before, spec_.contact_joints[2], 0, frames), 1e-9);
}

TEST_F(FootLockTest, TwoBoneIkReachesReachableTargetsAndStretchesTowardOthers) {
  const Motion m = Skating(1);
  GlobalPose pose;
  ForwardKinematics(sk_, m, 0, &pose);
  const int hip = sk_.Find("UpperLeg_L"), knee = sk_.Find("LowerLeg_L"), ankle = sk_.Find("Foot_L");
  auto ankle_after = [&](const Vec3& target) {
    Quat hg, kg;
    SolveTwoBoneIk(pose, hip, knee, ankle, target, &hg, &kg);
    // The bones keep their lengths because only rotations change.
    return pose.positions[hip] + hg.Rotate(m.T(0, knee)) + kg.Rotate(m.T(0, ankle));
  };
  const Vec3 reachable = pose.positions[ankle] + Vec3{3, 4, -5};
  EXPECT_LT((ankle_after(reachable) - reachable).Norm(), 1e-6);
  // 200 cm below the hip is out of an 80 cm leg's reach: straight down, fully extended.
  const Vec3 far = pose.positions[hip] + Vec3{0, -200, 0};
  const Vec3 got = ankle_after(far);
  EXPECT_NEAR((got - pose.positions[hip]).Norm(), 80.0, 1e-3);
  EXPECT_LT(std::abs(got.x - pose.positions[hip].x) + std::abs(got.z - pose.positions[hip].z), 1e-3);
}

// Smoothing the correction (not the motion) spreads the pin's onset over more frames: the
// heel's largest third difference around the ramps falls, the middle of the contact still
// holds, and played frames are still left as they are.
TEST_F(FootLockTest, SmoothedCorrectionsEaseThePinsInAndOut) {
  const int frames = 40;
  const Motion raw = Skating(frames);
  std::vector<float> contacts(frames * 4, 0.0f);
  for (int f = 15; f < 25; ++f) contacts[f * 4 + 0] = 1.0f;
  const int heel = spec_.contact_joints[0];
  auto max_jerk = [&](const Motion& m) {
    double worst = 0;
    for (int f = 8; f + 3 < 32; ++f) {
      const Vec3 d3 = Position(m, f + 3, heel) - Position(m, f + 2, heel) * 3.0 + Position(m, f + 1, heel) * 3.0 -
                      Position(m, f, heel);
      worst = std::max(worst, d3.Norm());
    }
    return worst;
  };
  FootLockOptions sharp;
  sharp.max_knee_change = 180;
  sharp.correction_sigma = 0;
  FootLockOptions smooth = sharp;
  smooth.correction_sigma = 1.5;
  Motion a = raw, b = raw;
  ASSERT_OK(LockFeet(spec_, sk_, contacts, sharp, &a));
  ASSERT_OK(LockFeet(spec_, sk_, contacts, smooth, &b));
  EXPECT_LT(max_jerk(b), 0.7 * max_jerk(a)) << max_jerk(b) << " vs " << max_jerk(a) << " cm/frame^3";
  EXPECT_LT(MaxStep(b, heel, 18, 22), 0.05) << "the middle of the contact stays planted";
  // Played frames: untouched with smoothing too.
  smooth.fixed_frames = 12;
  Motion c = raw;
  ASSERT_OK(LockFeet(spec_, sk_, contacts, smooth, &c));
  for (int f = 0; f < 12; ++f)
    for (int j = 0; j < sk_.NumJoints(); ++j) ASSERT_EQ(c.R(f, j).x, raw.R(f, j).x) << f;
  for (double sigma : {-1.0, 10.5, 1e308, std::nan(""), std::numeric_limits<double>::infinity()}) {
    FootLockOptions bad;
    bad.correction_sigma = sigma;
    EXPECT_STATUS(LockFeet(spec_, sk_, contacts, bad, &c), absl::StatusCode::kInvalidArgument, "correction_sigma");
  }
}

TEST_F(FootLockTest, RejectsBadInput) {
  Motion m = Skating(10);
  const std::vector<float> contacts(10 * 4, 1.0f);
  EXPECT_STATUS(LockFeet(spec_, sk_, absl::MakeConstSpan(contacts).subspan(1), FootLockOptions{}, &m),
                absl::StatusCode::kInvalidArgument, "contact values");
  FootLockOptions bad;
  bad.threshold = 1.5;
  EXPECT_STATUS(LockFeet(spec_, sk_, contacts, bad, &m), absl::StatusCode::kInvalidArgument, "threshold");
  bad = FootLockOptions{};
  bad.blend_frames = -1;
  EXPECT_STATUS(LockFeet(spec_, sk_, contacts, bad, &m), absl::StatusCode::kInvalidArgument, "blend_frames");
  // A skeleton whose toes hang off the hips has no leg chain to bend.
  Skeleton odd = sk_;
  odd.joints[spec_.contact_joints[1]].parent = spec_.root;
  EXPECT_STATUS(LockFeet(spec_, odd, contacts, FootLockOptions{}, &m), absl::StatusCode::kInvalidArgument, "left leg");
}

// A continued walk: the played frames stay as they are, and a foot planted across the seam
// stays where the last played frame has it.
TEST_F(FootLockTest, FixedFramesAreKeptAndAContactRunningOnFromThemStaysPut) {
  const int frames = 30;
  Motion m = Skating(frames);
  const Motion before = m;
  const std::vector<float> contacts(frames * 4, 1.0f);
  FootLockOptions o;
  o.fixed_frames = 10;
  o.max_knee_change = 180;  // reach every pin exactly: this test is about where they are
  ASSERT_OK(LockFeet(spec_, sk_, contacts, o, &m));
  for (int f = 0; f < 10; ++f)
    for (int j = 0; j < sk_.NumJoints(); ++j) EXPECT_EQ(m.R(f, j).x, before.R(f, j).x) << f;
  const int heel = spec_.contact_joints[0];
  const Vec3 played = Position(before, 9, heel);
  for (int f = 10; f < frames; ++f) EXPECT_LT((Position(m, f, heel) - played).Norm(), 0.05) << f;
}

// A contact that starts right after the played frames fades in instead of snapping the
// foot to its pin on the first new frame.
TEST_F(FootLockTest, APinStartingAfterFixedFramesFadesIn) {
  const int frames = 30;
  Motion m = Skating(frames);
  const Motion raw = m;
  std::vector<float> contacts(frames * 4, 0.0f);
  for (int f = 10; f < frames; ++f) contacts[f * 4 + 0] = 1.0f;  // left heel planted from frame 10
  FootLockOptions o;
  o.fixed_frames = 10;
  ASSERT_OK(LockFeet(spec_, sk_, contacts, o, &m));
  const int heel = spec_.contact_joints[0];
  // The first new frame moves the heel little; later frames hold it.
  EXPECT_LT((Position(m, 10, heel) - Position(raw, 10, heel)).Norm(), 1.5);
  EXPECT_LT(MaxStep(m, heel, 16, frames), 0.01);
  // Without played frames the same contact pins at full weight from its first frame.
  Motion free = raw;
  ASSERT_OK(LockFeet(spec_, sk_, contacts, FootLockOptions{}, &free));
  EXPECT_GT((Position(free, 10, heel) - Position(raw, 10, heel)).Norm(), 2.0);
}

// The knee's bend changes by at most max_knee_change from the given pose; the hip and a
// shorter reach take the rest (issue 13: exact reaching bent the knees beyond real).
TEST_F(FootLockTest, TheKneeBendChangesAtMostTheBound) {
  const int frames = 30;
  const Motion raw = Skating(frames);
  const std::vector<float> contacts(frames * 4, 1.0f);
  auto knee_angle = [&](const Motion& m, int f, int side) {
    const int heel = spec_.contact_joints[2 * side];
    const int knee = sk_.joints[heel].parent, hip = sk_.joints[knee].parent;
    const Vec3 thigh = Position(m, f, knee) - Position(m, f, hip), shin = Position(m, f, heel) - Position(m, f, knee);
    return std::acos(std::clamp(thigh.Dot(shin) / (thigh.Norm() * shin.Norm()), -1.0, 1.0)) * 180 / M_PI;
  };
  for (double bound : {2.5, 10.0}) {
    Motion m = raw;
    FootLockOptions o;
    o.max_knee_change = bound;
    ASSERT_OK(LockFeet(spec_, sk_, contacts, o, &m));
    double worst = 0;
    for (int f = 0; f < frames; ++f)
      for (int side = 0; side < 2; ++side) worst = std::max(worst, std::abs(knee_angle(m, f, side) - knee_angle(raw, f, side)));
    EXPECT_LE(worst, bound + 0.01) << "bound " << bound;
    EXPECT_GT(worst, 1.0) << "the IK still bends the knee within the bound";
  }
  FootLockOptions bad;
  bad.max_knee_change = -1;
  Motion m = raw;
  EXPECT_STATUS(LockFeet(spec_, sk_, contacts, bad, &m), absl::StatusCode::kInvalidArgument, "max_knee_change");
}

// The replica-stalling input of issue 10: a NaN contact once spun PinsFor for ever.
TEST_F(FootLockTest, NonFiniteContactsOrPosesAreRefusedAtOnce) {
  const int frames = 20;
  for (float bad : {std::nanf(""), INFINITY, -INFINITY}) {
    for (int where : {0, 7, frames * 4 - 1}) {
      Motion m = Skating(frames);
      std::vector<float> contacts(frames * 4, 1.0f);
      contacts[where] = bad;
      EXPECT_STATUS(LockFeet(spec_, sk_, contacts, FootLockOptions{}, &m), absl::StatusCode::kInvalidArgument,
                    absl::StrCat("contact ", where % 4, " of frame ", where / 4, " is not a finite number"));
    }
  }
  Motion m = Skating(frames);
  m.T(5, spec_.root).x = std::nan("");
  const std::vector<float> contacts(frames * 4, 1.0f);
  EXPECT_STATUS(LockFeet(spec_, sk_, contacts, FootLockOptions{}, &m), absl::StatusCode::kInvalidArgument,
                "of frame 5 has a non-finite position");
}

}  // namespace
}  // namespace walkgen
