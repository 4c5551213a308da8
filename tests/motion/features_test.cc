// Model features: layout, invariances, encode/decode round trip (synthetic and every dataset
// clip), foot contacts on a synthetic stepping motion, normalization statistics.
#include "motion/features.h"

#include <cmath>
#include <string>
#include <vector>

#include "gtest/gtest.h"
#include "motion/bvh.h"
#include "motion/dataset.h"
#include "tests/testing/motions.h"
#include "tests/testing/skeletons.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

using ::walkgen::testing::BandaiLikeSkeleton;
using ::walkgen::testing::CurvedWalk;
using ::walkgen::testing::kPi;
using ::walkgen::testing::Rad;
using ::walkgen::testing::RestMotion;

FeatureSpec SpecFor(const Skeleton& sk) {
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
  EXPECT_TRUE(spec.ok()) << spec.status();
  return spec.ok() ? *spec : FeatureSpec{};
}

TEST(FeatureSpec, ForSkeletonFindsJointsAndLayout) {
  const Skeleton sk = BandaiLikeSkeleton();
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
  ASSERT_OK(spec);
  EXPECT_EQ(spec->root, sk.Find("Hips"));
  EXPECT_EQ(spec->left_hip, sk.Find("UpperLeg_L"));
  EXPECT_EQ(spec->right_hip, sk.Find("UpperLeg_R"));
  EXPECT_EQ(spec->contact_joints[0], sk.Find("Foot_L"));
  EXPECT_EQ(spec->contact_joints[1], sk.Find("Toes_L"));
  EXPECT_EQ(spec->contact_joints[2], sk.Find("Foot_R"));
  EXPECT_EQ(spec->contact_joints[3], sk.Find("Toes_R"));
  // The body is the Hips and everything below; joint_Root (above the Hips) is left out.
  ASSERT_EQ(spec->body.size(), 10u);
  EXPECT_EQ(spec->body.front(), sk.Find("Hips"));
  for (int j : spec->body) EXPECT_NE(j, sk.Find("joint_Root"));
  EXPECT_EQ(spec->Dim(), 4 + 6 * 10 + 4);
  EXPECT_EQ(spec->RotationOffset(), 4);
  EXPECT_EQ(spec->ContactOffset(), 64);
}

TEST(FeatureSpec, ForSkeletonNamesTheMissingJoint) {
  Skeleton sk = BandaiLikeSkeleton();
  sk.joints[sk.Find("Toes_R")].name = "RightToeBase";
  EXPECT_STATUS(FeatureSpec::ForSkeleton(sk), absl::StatusCode::kInvalidArgument, "no joint 'Toes_R'");
  sk = BandaiLikeSkeleton();
  sk.joints[sk.Find("Hips")].name = "Pelvis";
  EXPECT_STATUS(FeatureSpec::ForSkeleton(sk), absl::StatusCode::kInvalidArgument, "no joint 'Hips'");
}

TEST(Features, HeadingYaw) {
  // Left hip at +X: facing +Z, yaw 0.
  EXPECT_NEAR(HeadingYaw({10, 90, 0}, {-10, 90, 0}), 0, 1e-12);
  // Left hip at -Z: facing +X, yaw +90 degrees (YawQuat(pi/2) turns +Z into +X).
  EXPECT_NEAR(HeadingYaw({0, 90, -10}, {0, 90, 10}), kPi / 2, 1e-12);
  EXPECT_NEAR(std::abs(HeadingYaw({-10, 90, 0}, {10, 90, 0})), kPi, 1e-12);
  // Hip height differences do not change the heading.
  EXPECT_NEAR(HeadingYaw({10, 95, 0}, {-10, 85, 0}), 0, 1e-12);
}

TEST(Features, EncodeRejectsBadInput) {
  const Skeleton sk = BandaiLikeSkeleton();
  const FeatureSpec spec = SpecFor(sk);
  EXPECT_STATUS(Encode(spec, sk, RestMotion(sk, 1)), absl::StatusCode::kInvalidArgument, "at least 2 frames");
  Motion wrong = RestMotion(sk, 5);
  wrong.Resize(5, sk.NumJoints() - 1);
  EXPECT_STATUS(Encode(spec, sk, wrong), absl::StatusCode::kInvalidArgument, "joints");
}

// Applies a global yaw about the origin and a translation to the whole clip (through the
// Hips, whose parent joint_Root stays at the origin).
Motion Reframe(const Skeleton& sk, Motion m, double yaw, const Vec3& shift) {
  const int hips = sk.Find("Hips");
  const Quat q = YawQuat(yaw);
  for (int f = 0; f < m.num_frames; ++f) {
    m.T(f, hips) = q.Rotate(m.T(f, hips)) + shift;
    m.R(f, hips) = q * m.R(f, hips);
  }
  return m;
}

TEST(Features, VelocitiesAreInTheHeadingFrame) {
  const Skeleton sk = BandaiLikeSkeleton();
  const FeatureSpec spec = SpecFor(sk);
  const int hips = sk.Find("Hips");
  // Forward along +Z at 4 cm/frame while facing +Z, turning 2 degrees a frame.
  Motion m = RestMotion(sk, 20);
  for (int f = 0; f < 20; ++f) m.T(f, hips) = {0, 90, 4.0 * f};
  absl::StatusOr<Features> fwd = Encode(spec, sk, m);
  ASSERT_OK(fwd);
  for (int f = 0; f < 20; ++f) {
    EXPECT_NEAR(fwd->Row(f)[0], 90, 1e-4);
    EXPECT_NEAR(fwd->Row(f)[1], 0, 1e-5);
    EXPECT_NEAR(fwd->Row(f)[2], 4, 1e-5);
    EXPECT_NEAR(fwd->Row(f)[3], 0, 1e-6);
    // Rest pose: the root relative to the heading is the identity, whose 6D is (1,0,0,0,1,0).
    const float* rot = fwd->Row(f) + spec.RotationOffset();
    const float ident[6] = {1, 0, 0, 0, 1, 0};
    for (size_t k = 0; k < 6 * spec.body.size(); ++k) EXPECT_NEAR(rot[k], ident[k % 6], 1e-6) << k;
  }
  // The same walk turned to face +X and moved elsewhere encodes to the same features.
  absl::StatusOr<Features> turned = Encode(spec, sk, Reframe(sk, m, Rad(90), {300, 0, -50}));
  ASSERT_OK(turned);
  for (size_t i = 0; i < fwd->data.size(); ++i) EXPECT_NEAR(turned->data[i], fwd->data[i], 1e-4) << i;

  // Moving toward +X while facing +Z is moving to the character's left: [1] > 0.
  for (int f = 0; f < 20; ++f) m.T(f, hips) = {3.0 * f, 90, 0};
  absl::StatusOr<Features> side = Encode(spec, sk, m);
  ASSERT_OK(side);
  EXPECT_NEAR(side->Row(5)[1], 3, 1e-5);
  EXPECT_NEAR(side->Row(5)[2], 0, 1e-5);

  // Turning on the spot by 2 degrees a frame.
  for (int f = 0; f < 20; ++f) {
    m.T(f, hips) = {0, 90, 0};
    m.R(f, hips) = YawQuat(Rad(2.0 * f));
  }
  absl::StatusOr<Features> turn = Encode(spec, sk, m);
  ASSERT_OK(turn);
  for (int f = 0; f < 20; ++f) EXPECT_NEAR(turn->Row(f)[3], Rad(2), 1e-6) << f;
}

TEST(Features, InvariantToStartPositionAndHeading) {
  const Skeleton sk = BandaiLikeSkeleton();
  const FeatureSpec spec = SpecFor(sk);
  const Motion m = CurvedWalk(sk, 80);
  absl::StatusOr<Features> a = Encode(spec, sk, m);
  absl::StatusOr<Features> b = Encode(spec, sk, Reframe(sk, m, Rad(-130), {-250, 0, 410}));
  ASSERT_OK(a);
  ASSERT_OK(b);
  ASSERT_EQ(a->data.size(), b->data.size());
  for (size_t i = 0; i < a->data.size(); ++i) EXPECT_NEAR(a->data[i], b->data[i], 2e-4) << i;
}

TEST(Features, RoundTripSynthetic) {
  Skeleton sk = BandaiLikeSkeleton();
  for (const Vec3& root_offset : {Vec3{0, 0, 0}, Vec3{3, 0, -2}}) {
    sk.joints[0].offset = root_offset;  // joint_Root above the Hips, as in the dataset
    const FeatureSpec spec = SpecFor(sk);
    const Motion m = CurvedWalk(sk, 150);
    absl::StatusOr<Features> f = Encode(spec, sk, m);
    ASSERT_OK(f);
    EXPECT_EQ(f->num_frames, 150);
    EXPECT_EQ(f->dim, spec.Dim());
    const Motion back = Decode(spec, sk, *f, InitialRoot(spec, sk, m), m.frame_time);
    EXPECT_EQ(back.num_frames, 150);
    EXPECT_DOUBLE_EQ(back.frame_time, m.frame_time);
    const double err = MaxBodyJointError(spec, sk, m, back);
    EXPECT_LT(err, 0.05) << "cm";
    // A wrong start shows up as exactly that offset.
    RootStart moved = InitialRoot(spec, sk, m);
    moved.position = moved.position + Vec3{2, 0, 0};
    EXPECT_NEAR(MaxBodyJointError(spec, sk, m, Decode(spec, sk, *f, moved, m.frame_time)), 2.0, 0.05);
  }
}

// Retimed to twice (or half) the frames, a walk decodes onto nearly the same ground path,
// ending where it ended and turning as far, and its frames keep the motion's order.
TEST(Features, RetimedKeepsThePathAndTheTurn) {
  const Skeleton sk = BandaiLikeSkeleton();
  const FeatureSpec spec = SpecFor(sk);
  const Motion m = CurvedWalk(sk, 90);
  absl::StatusOr<Features> f = Encode(spec, sk, m);
  ASSERT_OK(f);
  const RootStart start = InitialRoot(spec, sk, m);
  const Motion orig = Decode(spec, sk, *f, start, m.frame_time);
  const int hips = sk.Find("Hips");
  for (int frames : {180, 45}) {
    SCOPED_TRACE(frames);
    const Features r = Retimed(*f, frames);
    ASSERT_EQ(r.num_frames, frames);
    ASSERT_EQ(r.dim, f->dim);
    const Motion back = Decode(spec, sk, r, start, m.frame_time);
    const Vec3 a = orig.T(orig.num_frames - 1, hips), b = back.T(frames - 1, hips);
    const double travelled = std::hypot(a.x - start.position.x, a.z - start.position.z);
    EXPECT_LT(std::hypot(a.x - b.x, a.z - b.z), 0.03 * travelled) << "cm from the original end";
    double turn = 0, retimed_turn = 0;
    for (int i = 0; i < f->num_frames; ++i) turn += f->Row(i)[3];
    for (int i = 0; i < frames; ++i) retimed_turn += r.Row(i)[3];
    EXPECT_NEAR(retimed_turn, turn, 0.03 * std::abs(turn) + 1e-6);
    // Heights and rotations are interpolated, not scaled.
    EXPECT_NEAR(r.Row(frames - 1)[0], f->Row(f->num_frames - 1)[0], 1.0);
    EXPECT_NEAR(r.Row(0)[5], f->Row(0)[5], 0.05);
  }
  const Features same = Retimed(*f, 90);
  for (size_t i = 0; i < same.data.size(); ++i) ASSERT_FLOAT_EQ(same.data[i], f->data[i]);
}

TEST(Features, MaxBodyJointErrorMeasuresTheWorstJoint) {
  const Skeleton sk = BandaiLikeSkeleton();
  const FeatureSpec spec = SpecFor(sk);
  EXPECT_EQ(MaxBodyJointError(spec, sk, CurvedWalk(sk, 30), CurvedWalk(sk, 30)), 0.0);
  const Motion a = RestMotion(sk, 30);
  Motion b = a;
  // Bend the left knee of the rest pose 90 degrees about X in one frame: the joint farthest
  // from the knee's axis is the toe, at (0, -45, 12) from the knee, so it moves the most, by
  // |(0, -45, 12)| * sqrt(2).
  const int knee = sk.Find("LowerLeg_L");
  b.R(17, knee) = a.R(17, knee) * Quat::AxisAngle({1, 0, 0}, Rad(90));
  EXPECT_NEAR(MaxBodyJointError(spec, sk, a, b), std::sqrt(45.0 * 45 + 12 * 12) * std::sqrt(2.0), 1e-9);
  // joint_Root itself is not compared, but moving it moves the body.
  Motion c = a;
  c.T(3, 0) = c.T(3, 0) + Vec3{0, 1.5, 0};
  EXPECT_NEAR(MaxBodyJointError(spec, sk, a, c), 1.5, 1e-9);
}

// The stepping motion (40 frames):
//   frames 0-9:   both feet planted (hips still at 90 cm)
//   frames 10-19: the left leg swings forward and back (hip angle 0 -> 40 -> 0 degrees)
//   frames 20-30: both feet planted in pose but the body slides 3 cm/frame (too fast)
//   frames 30-39: body still, right foot planted, left leg held up at 40 degrees (too high)
Motion SteppingMotion(const Skeleton& sk) {
  Motion m = RestMotion(sk, 40);
  const int hips = sk.Find("Hips"), left = sk.Find("UpperLeg_L");
  for (int f = 0; f < 40; ++f) {
    const double z = f <= 20 ? 0.0 : f <= 30 ? 3.0 * (f - 20) : 30.0;
    m.T(f, hips) = {0, 90, z};
    double hip_angle = 0;
    if (f >= 10 && f < 20) hip_angle = 40 * std::sin(kPi * (f - 10) / 10.0);
    if (f >= 30) hip_angle = 40;
    m.R(f, left) = Quat::AxisAngle({1, 0, 0}, Rad(hip_angle));
  }
  return m;
}

TEST(Features, ContactLabelsOnSteppingMotion) {
  const Skeleton sk = BandaiLikeSkeleton();
  const FeatureSpec spec = SpecFor(sk);
  const Motion m = SteppingMotion(sk);
  const std::vector<float> labels = ContactLabels(spec, sk, m);
  ASSERT_EQ(labels.size(), 40u * 4);
  for (int f = 0; f < 40; ++f) {
    // Forward differences: a frame is planted when it is low and does not move to the next.
    const float left = f <= 9 ? 1.f : 0.f;
    const float right = (f <= 19 || f >= 30) ? 1.f : 0.f;
    EXPECT_EQ(labels[f * 4 + 0], left) << "left heel, frame " << f;
    EXPECT_EQ(labels[f * 4 + 1], left) << "left toe, frame " << f;
    EXPECT_EQ(labels[f * 4 + 2], right) << "right heel, frame " << f;
    EXPECT_EQ(labels[f * 4 + 3], right) << "right toe, frame " << f;
  }
  // Encode stores the same labels in the last four features.
  absl::StatusOr<Features> feat = Encode(spec, sk, m);
  ASSERT_OK(feat);
  for (int f = 0; f < 40; ++f)
    for (int c = 0; c < 4; ++c) EXPECT_EQ(feat->Row(f)[spec.ContactOffset() + c], labels[f * 4 + c]);
}

TEST(Features, ContactThresholdsAreConfigurable) {
  const Skeleton sk = BandaiLikeSkeleton();
  FeatureSpec spec = SpecFor(sk);
  const Motion m = SteppingMotion(sk);
  // A planted heel sits at 10 cm here: a 9 cm threshold calls it airborne, toes (5 cm) stay.
  spec.contact.heel_height = 9;
  std::vector<float> labels = ContactLabels(spec, sk, m);
  EXPECT_EQ(labels[0 * 4 + 0], 0.f);
  EXPECT_EQ(labels[0 * 4 + 1], 1.f);
  // A 5 cm/frame speed limit accepts the 3 cm/frame slide.
  spec = SpecFor(sk);
  spec.contact.max_speed = 5;
  labels = ContactLabels(spec, sk, m);
  EXPECT_EQ(labels[25 * 4 + 2], 1.f);
  EXPECT_EQ(labels[25 * 4 + 3], 1.f);
  // One frame: no velocity, no contacts claimed.
  EXPECT_EQ(ContactLabels(spec, sk, RestMotion(sk, 1)), std::vector<float>(4, 0.f));
}

TEST(NormStats, ComputeNormalizeDenormalize) {
  Features a, b;
  a.num_frames = 2;
  a.dim = 3;
  a.data = {1, 5, 7, 3, 5, -1};
  b.num_frames = 1;
  b.dim = 3;
  b.data = {5, 5, 3};
  const NormStats s = NormStats::Compute({&a, &b});
  ASSERT_EQ(s.mean.size(), 3u);
  EXPECT_NEAR(s.mean[0], 3, 1e-6);
  EXPECT_NEAR(s.std[0], std::sqrt(8.0 / 3), 1e-6);
  EXPECT_NEAR(s.mean[1], 5, 1e-6);
  EXPECT_NEAR(s.std[1], 1e-2, 1e-9);  // constant feature: the floor, not zero
  EXPECT_NEAR(s.mean[2], 3, 1e-6);
  Features c = a;
  s.Normalize(&c);
  EXPECT_NEAR(c.Row(0)[0], (1 - 3) / std::sqrt(8.0 / 3), 1e-5);
  EXPECT_NEAR(c.Row(0)[1], 0, 1e-6);
  s.Denormalize(&c);
  for (size_t i = 0; i < a.data.size(); ++i) EXPECT_NEAR(c.data[i], a.data[i], 1e-5);
  EXPECT_TRUE(NormStats::Compute({}).mean.empty());
}

// Every clip of the dataset: FK of decode(encode(clip)) within 0.5 cm of the clip, starting
// from the clip's own first root position and heading.
TEST(FeaturesRealData, RoundTripEveryClip) {
  SKIP_WITHOUT_DATA();
  absl::StatusOr<std::vector<ClipInfo>> clips = IndexDataset(walkgen::testing::DataDir());
  ASSERT_OK(clips);
  ASSERT_EQ(clips->size(), 662u);
  double worst = 0;
  std::string worst_clip;
  for (const ClipInfo& c : *clips) {
    absl::StatusOr<BvhClip> bvh = ReadBvhFile(c.path);
    ASSERT_OK(bvh);
    absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(bvh->skeleton);
    ASSERT_OK(spec);
    ASSERT_EQ(spec->Dim(), 134);  // 21 body joints (README's feature table)
    absl::StatusOr<Features> f = Encode(*spec, bvh->skeleton, bvh->motion);
    ASSERT_OK(f);
    const Motion back = Decode(*spec, bvh->skeleton, *f, InitialRoot(*spec, bvh->skeleton, bvh->motion),
                               bvh->motion.frame_time);
    const double err = MaxBodyJointError(*spec, bvh->skeleton, bvh->motion, back);
    EXPECT_LT(err, 0.5) << c.name;
    if (err > worst) {
      worst = err;
      worst_clip = c.name;
    }
  }
  std::printf("worst round-trip joint error over %zu clips: %.6f cm (%s)\n", clips->size(), worst,
              worst_clip.c_str());
}

// Walking clips plant each foot for part of the time and lift it for the rest.
TEST(FeaturesRealData, ContactsAlternateInWalkingClips) {
  SKIP_WITHOUT_DATA();
  absl::StatusOr<std::vector<ClipInfo>> clips = IndexDataset(walkgen::testing::DataDir());
  ASSERT_OK(clips);
  int checked = 0;
  for (const ClipInfo& c : *clips) {
    if (c.dataset != 2 || c.content != ContentId("walk") || c.style != StyleId("normal")) continue;
    absl::StatusOr<BvhClip> bvh = ReadBvhFile(c.path);
    ASSERT_OK(bvh);
    const FeatureSpec spec = SpecFor(bvh->skeleton);
    const std::vector<float> labels = ContactLabels(spec, bvh->skeleton, bvh->motion);
    const int n = bvh->motion.num_frames;
    for (int k = 0; k < 4; ++k) {
      double on = 0;
      for (int f = 0; f < n; ++f) on += labels[f * 4 + k];
      EXPECT_GT(on / n, 0.1) << c.name << " contact " << k;
      EXPECT_LT(on / n, 0.9) << c.name << " contact " << k;
    }
    ++checked;
  }
  EXPECT_GT(checked, 0);
}

}  // namespace
}  // namespace walkgen
