// The retargeter: resampling, the model's T-pose, and round trips through foreign rigs built
// from model-skeleton motion (synthetic here; the dataset's clips where present).
#include "retarget/retarget.h"

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <string>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "gtest/gtest.h"
#include "motion/bvh.h"
#include "motion/dataset.h"
#include "tests/testing/foreign_skeletons.h"
#include "tests/testing/motions.h"
#include "tests/testing/skeletons.h"
#include "tests/testing/test_util.h"

namespace walkgen::retarget {
namespace {

using testing::ForeignRig;
using testing::MakeForeignClip;
using testing::RigNames;

// The angle of a^-1 b, accurate near zero (acos of the dot product is not).
double AngleBetween(const Quat& a, const Quat& b) {
  const Quat d = a.Conjugate() * b;
  return 2 * std::atan2(std::sqrt(d.x * d.x + d.y * d.y + d.z * d.z), std::abs(d.w));
}

TEST(Resample, FrameCountsKeepTheTimeSpan) {
  EXPECT_EQ(ResampledFrames(600, 1.0 / 120, 30), 150);
  EXPECT_EQ(ResampledFrames(200, 1.0 / 24, 30), 250);
  EXPECT_EQ(ResampledFrames(200, 0.0416667, 30), 250);  // as a BVH file writes 1/24
  EXPECT_EQ(ResampledFrames(91, 1.0 / 60, 30), 46);
  EXPECT_EQ(ResampledFrames(273, 1.0 / 30, 30), 273);
  EXPECT_EQ(ResampledFrames(1, 1.0 / 24, 30), 1);
  EXPECT_EQ(ResampledFrames(1, 1.0 / 120, 30), 1);
  EXPECT_EQ(ResampledFrames(0, 1.0 / 24, 30), 0);
}

TEST(Resample, SlerpsRotationsAndLerpsTranslations) {
  Motion m;
  m.frame_time = 1.0 / 30;
  m.Resize(3, 1);
  for (int f = 0; f < 3; ++f) {
    m.R(f, 0) = Quat::AxisAngle({0, 1, 0}, testing::Rad(40.0 * f));
    m.T(f, 0) = {10.0 * f, 0, -2.0 * f * f};
  }
  const Motion up = Resample(m, 6, 1.0 / 60);
  ASSERT_EQ(up.num_frames, 6);
  EXPECT_DOUBLE_EQ(up.frame_time, 1.0 / 60);
  EXPECT_NEAR(AngleBetween(up.R(1, 0), Quat::AxisAngle({0, 1, 0}, testing::Rad(20))), 0, 1e-9);
  EXPECT_NEAR(AngleBetween(up.R(3, 0), Quat::AxisAngle({0, 1, 0}, testing::Rad(60))), 0, 1e-9);
  EXPECT_NEAR(up.T(3, 0).x, 15, 1e-9);
  EXPECT_NEAR(up.T(3, 0).z, -5, 1e-9);  // between -2 and -8
  EXPECT_NEAR(AngleBetween(up.R(5, 0), m.R(2, 0)), 0, 1e-9);  // past the end: the last frame
  // Down again: the original frames exactly.
  const Motion down = Resample(up, 3, 1.0 / 30);
  for (int f = 0; f < 3; ++f) {
    EXPECT_NEAR(AngleBetween(down.R(f, 0), m.R(f, 0)), 0, 1e-9);
    EXPECT_NEAR((down.T(f, 0) - m.T(f, 0)).Norm(), 0, 1e-9);
  }
  // The short way round, whatever the quaternions' signs.
  const Quat a = Quat::AxisAngle({0, 0, 1}, testing::Rad(10));
  const Quat b = Quat::AxisAngle({0, 0, 1}, testing::Rad(30));
  const Quat minus_b{-b.w, -b.x, -b.y, -b.z};
  EXPECT_NEAR(AngleBetween(Slerp(a, minus_b, 0.5), Quat::AxisAngle({0, 0, 1}, testing::Rad(20))), 0, 1e-9);
}

TEST(ModelTPose, StandsInATPose) {
  const Skeleton sk = BandaiNamcoSkeleton();
  absl::StatusOr<std::vector<Quat>> tpose = ModelTPose(sk);
  ASSERT_OK(tpose);
  std::vector<Vec3> p(sk.joints.size());
  for (int j = 1; j < sk.NumJoints(); ++j) {
    const int parent = sk.joints[j].parent;
    p[j] = p[parent] + (*tpose)[parent].Rotate(sk.joints[j].offset);
  }
  const auto dir = [&](const char* a, const char* b) {
    const Vec3 d = p[sk.Find(b)] - p[sk.Find(a)];
    return d * (1.0 / d.Norm());
  };
  for (const auto& [a, b] : std::vector<std::pair<const char*, const char*>>{
           {"Hips", "Spine"}, {"Spine", "Chest"}, {"Chest", "Neck"}, {"Neck", "Head"}})
    EXPECT_GT(dir(a, b).y, 0.99) << a << " -> " << b;
  for (const char* s : {"_L", "_R"}) {
    const double x = std::string(s) == "_L" ? 1 : -1;
    const auto n = [&](const char* base) { return absl::StrCat(base, s); };
    EXPECT_LT(dir(n("UpperLeg").c_str(), n("LowerLeg").c_str()).y, -0.999);
    EXPECT_LT(dir(n("LowerLeg").c_str(), n("Foot").c_str()).y, -0.999);
    const Vec3 foot = dir(n("Foot").c_str(), n("Toes").c_str());
    EXPECT_GT(foot.z, 0.9);  // feet forward (+Z), dipping to the ball
    EXPECT_LT(foot.y, -0.2);
    EXPECT_GT(dir(n("UpperArm").c_str(), n("LowerArm").c_str()).x * x, 0.999);
    EXPECT_GT(dir(n("LowerArm").c_str(), n("Hand").c_str()).x * x, 0.999);
    EXPECT_GT(p[sk.Find(n("UpperLeg"))].x * x, 0);  // the left side at +X
  }
}

// The synthetic walk on the model skeleton (every joint turning on all axes), a multiple of 5
// frames so 24 fps resamples onto whole frames.
BvhClip SyntheticClip(int frames = 30) {
  BvhClip clip;
  clip.skeleton = BandaiNamcoSkeleton();
  clip.motion = testing::CurvedWalk(clip.skeleton, frames);
  return clip;
}

struct Errors {
  double position_cm = 0;   // worst global joint position over joints and frames
  double rotation_rad = 0;  // worst global joint rotation
};

// `got` against `want`, both on the model skeleton, over the joints below joint_Root.
Errors Compare(const Skeleton& sk, const Motion& want, const Motion& got) {
  Errors e;
  EXPECT_EQ(got.num_frames, want.num_frames);
  GlobalPose a, b;
  for (int f = 0; f < std::min(want.num_frames, got.num_frames); ++f) {
    ForwardKinematics(sk, want, f, &a);
    ForwardKinematics(sk, got, f, &b);
    for (int j = 1; j < sk.NumJoints(); ++j) {
      e.position_cm = std::max(e.position_cm, (a.positions[j] - b.positions[j]).Norm());
      e.rotation_rad = std::max(e.rotation_rad, AngleBetween(a.rotations[j], b.rotations[j]));
    }
  }
  return e;
}

std::vector<ForeignRig> Rigs() {
  std::vector<ForeignRig> rigs;
  ForeignRig r;
  rigs.push_back(r);  // Mixamo names, cm, T-pose, 30 fps
  r.units_per_cm = 1 / 2.54;
  r.a_pose = true;
  r.fingers = true;
  r.fps = 60;
  rigs.push_back(r);  // inches, A-pose, fingers, 60 fps
  r = ForeignRig{};
  r.names = RigNames::kBiped;
  r.units_per_cm = 0.01;
  r.root_above_hips = true;
  r.fps = 120;
  rigs.push_back(r);  // metres, a root carrying the path, 120 fps
  r = ForeignRig{};
  r.names = RigNames::kBlender;
  r.extra_spine = true;
  r.fps = 24;
  rigs.push_back(r);  // three spine joints, 24 fps
  r = ForeignRig{};
  r.names = RigNames::kCmu;
  r.a_pose = true;
  rigs.push_back(r);
  r = ForeignRig{};
  r.names = RigNames::kNumbered;
  r.fingers = true;
  rigs.push_back(r);  // no names at all
  r = ForeignRig{};
  r.z_up = true;
  r.units_per_cm = 0.01;
  rigs.push_back(r);  // a Z-up scene in metres
  return rigs;
}

std::string Describe(const ForeignRig& r) {
  return absl::StrCat("names ", static_cast<int>(r.names), ", ", r.units_per_cm, " units/cm, ",
                      r.a_pose ? "A" : "T", "-pose, ", r.fps, " fps", r.fingers ? ", fingers" : "",
                      r.extra_spine ? ", extra spine" : "", r.root_above_hips ? ", root above hips" : "", r.z_up ? ", Z-up" : "");
}

// The clip through each rig and back: the model's joints where they were. Exact (to float
// rounding) at frame rates that are multiples of 30; at 24 fps the two resamplings
// interpolate (a 24 fps copy of a 30 fps clip has lost detail), so joints move by up to
// `interpolated_cm` and 0.25 rad (measured: 2.4 cm and 1.9 degrees on the synthetic walk,
// whose every joint swings faster than a walk's; up to 1.9 cm and 10.6 degrees, at a toe, on the
// dataset clips).
void ExpectRoundTrips(const BvhClip& clip, double interpolated_cm) {
  for (const ForeignRig& rig : Rigs()) {
    SCOPED_TRACE(Describe(rig));
    const BvhClip foreign = MakeForeignClip(clip, rig);
    absl::StatusOr<Retargeter> r = Retargeter::Create(foreign.skeleton, clip.skeleton);
    ASSERT_OK(r);
    EXPECT_FALSE(r->is_model_skeleton());
    EXPECT_NEAR(r->scale(), 1 / rig.units_per_cm, 1e-6 / rig.units_per_cm);
    const int frames = ResampledFrames(foreign.motion.num_frames, foreign.motion.frame_time, 30);
    ASSERT_EQ(frames, clip.motion.num_frames);
    const Motion back = r->ToModel(foreign.motion, frames, 1.0 / 30);
    const Errors e = Compare(clip.skeleton, clip.motion, back);
    const bool exact = std::fmod(rig.fps, 30) == 0;
    EXPECT_LT(e.position_cm, exact ? 1e-6 : interpolated_cm);
    EXPECT_LT(e.rotation_rad, exact ? 1e-8 : 0.25);
    std::cout << "  " << Describe(rig) << ": to the model, worst joint " << e.position_cm << " cm, "
              << e.rotation_rad * 180 / M_PI << " deg\n";

    // And back onto the rig: the caller's motion again, extras (fingers) untouched.
    const Motion again = r->ToSource(back, foreign.motion);
    ASSERT_EQ(again.num_frames, foreign.motion.num_frames);
    EXPECT_DOUBLE_EQ(again.frame_time, foreign.motion.frame_time);
    double worst_rot = 0, worst_pos = 0;
    const std::vector<Vec3> pa = JointPositions(foreign.skeleton, foreign.motion);
    const std::vector<Vec3> pb = JointPositions(foreign.skeleton, again);
    for (size_t i = 0; i < pa.size(); ++i) worst_pos = std::max(worst_pos, (pa[i] - pb[i]).Norm() / rig.units_per_cm);
    for (size_t i = 0; i < again.rotations.size(); ++i)
      worst_rot = std::max(worst_rot, AngleBetween(again.rotations[i], foreign.motion.rotations[i]));
    EXPECT_LT(worst_pos, exact ? 1e-6 : interpolated_cm);
    EXPECT_LT(worst_rot, exact ? 1e-8 : 0.25);
    for (int j = 0; j < foreign.skeleton.NumJoints(); ++j) {
      if (r->map().model_of[j] >= 0) continue;
      for (int f = 0; f < again.num_frames; ++f)
        ASSERT_NEAR(AngleBetween(again.R(f, j), foreign.motion.R(f, j)), 0, 1e-12) << foreign.skeleton.joints[j].name;
    }
  }
}

TEST(Retargeter, RoundTripsThroughForeignRigs) { ExpectRoundTrips(SyntheticClip(), 3.0); }

TEST(Retargeter, ModelMotionOntoTheRigAndBack) {
  // A different model motion than the rig's input: ToSource puts it on the rig (the input
  // only lends its extras), and reading that back gives the model motion.
  const BvhClip clip = SyntheticClip();
  BvhClip other = clip;
  other.motion = testing::CurvedWalk(clip.skeleton, 30);
  for (int f = 0; f < other.motion.num_frames; ++f)
    for (int j = 2; j < other.motion.num_joints; ++j)
      other.motion.R(f, j) = Quat::AxisAngle({0, 1, 0}, testing::Rad(7 * j)) * other.motion.R(f, j);
  for (const ForeignRig& rig : Rigs()) {
    SCOPED_TRACE(Describe(rig));
    const BvhClip foreign = MakeForeignClip(clip, rig);
    absl::StatusOr<Retargeter> r = Retargeter::Create(foreign.skeleton, clip.skeleton);
    ASSERT_OK(r);
    const Motion on_rig = r->ToSource(other.motion, foreign.motion);
    const Motion back = r->ToModel(on_rig, other.motion.num_frames, 1.0 / 30);
    const Errors e = Compare(clip.skeleton, other.motion, back);
    const bool exact = std::fmod(rig.fps, 30) == 0;
    EXPECT_LT(e.position_cm, exact ? 1e-6 : 3.0);
  }
}

// A transfer at the new style's own pace lasts longer than its input: ToSource then plays the
// rig's input retimed over the model motion's duration, at the rig's own frame rate.
TEST(Retargeter, AModelMotionOfAnotherDurationKeepsItsDurationOnTheRig) {
  const BvhClip clip = SyntheticClip();
  const Motion longer = testing::CurvedWalk(clip.skeleton, 2 * clip.motion.num_frames);
  for (const ForeignRig& rig : Rigs()) {
    SCOPED_TRACE(Describe(rig));
    const BvhClip foreign = MakeForeignClip(clip, rig);
    absl::StatusOr<Retargeter> r = Retargeter::Create(foreign.skeleton, clip.skeleton);
    ASSERT_OK(r);
    const Motion on_rig = r->ToSource(longer, foreign.motion);
    EXPECT_EQ(on_rig.num_frames, ResampledFrames(longer.num_frames, longer.frame_time, 1.0 / foreign.motion.frame_time));
    EXPECT_DOUBLE_EQ(on_rig.frame_time, foreign.motion.frame_time);
    const Motion back = r->ToModel(on_rig, longer.num_frames, 1.0 / 30);
    const bool exact = std::fmod(rig.fps, 30) == 0;
    EXPECT_LT(Compare(clip.skeleton, longer, back).position_cm, exact ? 1e-6 : 3.0);
  }
}

TEST(Retargeter, ModelSkeletonIsOnlyResampled) {
  const BvhClip clip = SyntheticClip();
  absl::StatusOr<Retargeter> r = Retargeter::Create(clip.skeleton, clip.skeleton);
  ASSERT_OK(r);
  EXPECT_TRUE(r->is_model_skeleton());
  const Motion same = r->ToModel(clip.motion, clip.motion.num_frames, clip.motion.frame_time);
  EXPECT_EQ(same.rotations.size(), clip.motion.rotations.size());
  for (size_t i = 0; i < same.rotations.size(); ++i) {
    ASSERT_EQ(same.rotations[i].w, clip.motion.rotations[i].w);
    ASSERT_EQ(same.translations[i].y, clip.motion.translations[i].y);
  }
}

// The mixamo rig reduced to what a minimal humanoid has: no spine joint below the chest, no
// neck, shoulders, hands or toes. Offsets re-derived from the rest positions.
BvhClip Minimal(const BvhClip& foreign) {
  const std::vector<Vec3> rest = RestPositions(foreign.skeleton);
  std::vector<std::string> keep;
  for (const Joint& j : foreign.skeleton.joints)
    if (!absl::StrContains(j.name, "Shoulder") && !absl::StrContains(j.name, "Hand") &&
        !absl::StrContains(j.name, "Toe") && j.name != "mixamorig:Spine" && j.name != "mixamorig:Neck")
      keep.push_back(j.name);
  BvhClip out;
  out.skeleton = testing::KeepJoints(foreign.skeleton, keep);
  for (Joint& j : out.skeleton.joints) {
    const int old = foreign.skeleton.Find(j.name);
    j.offset = j.parent < 0 ? rest[old] : rest[old] - rest[foreign.skeleton.Find(out.skeleton.joints[j.parent].name)];
  }
  out.motion = testing::RestMotion(out.skeleton, 2);
  out.motion.T(0, 0) = out.motion.T(1, 0) = {0, 95, 0};
  return out;
}

TEST(Retargeter, MissingModelJointsTakeTheirNeighboursRotations) {
  const BvhClip minimal = Minimal(MakeForeignClip(SyntheticClip(), ForeignRig{}));
  const Skeleton model = BandaiNamcoSkeleton();
  absl::StatusOr<Retargeter> r = Retargeter::Create(minimal.skeleton, model);
  ASSERT_OK(r);
  for (const char* unmapped : {"Spine", "Neck", "Shoulder_L", "Hand_R", "Toes_L"})
    EXPECT_EQ(r->map().source_of[model.Find(unmapped)], -1) << unmapped;
  // Bend the chest 30 degrees forward (about the body's left, +X): the model's spine takes
  // half of it and its chest all of it; the rest stays in the T-pose.
  Motion m = minimal.motion;
  const int chest = minimal.skeleton.Find("mixamorig:Spine2");
  m.R(1, chest) = Quat::AxisAngle({1, 0, 0}, testing::Rad(30));
  const Motion out = r->ToModel(m, 2, 1.0 / 30);
  const std::vector<Quat> tpose = ModelTPose(model).value();
  GlobalPose g;
  ForwardKinematics(model, out, 1, &g);
  const auto bend = [&](const char* joint) {
    const int j = model.Find(joint);
    return AngleBetween(g.rotations[j] * tpose[j].Conjugate(), Quat{}) * 180 / M_PI;
  };
  EXPECT_NEAR(bend("Hips"), 0, 1e-6);
  EXPECT_NEAR(bend("Spine"), 15, 1e-6);
  EXPECT_NEAR(bend("Chest"), 30, 1e-6);
  EXPECT_NEAR(bend("Neck"), 30, 1e-6);  // follows the chest when the head does
  EXPECT_NEAR(bend("Shoulder_L"), 30, 1e-6);
  EXPECT_NEAR(bend("Toes_R"), 0, 1e-6);
  for (const Quat& q : out.rotations) ASSERT_NEAR(std::sqrt(q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z), 1, 1e-9);
  // Back on the minimal rig: its own joints as they were.
  const Motion again = r->ToSource(out, m);
  for (size_t i = 0; i < again.rotations.size(); ++i) EXPECT_LT(AngleBetween(again.rotations[i], m.rotations[i]), 1e-8);
}

TEST(Retargeter, RefusesRestPosesThatDoNotStand) {
  // The dataset's own rest pose (every bone along its local X) under Mixamo names: the legs
  // lie along the spine.
  Skeleton sk = BandaiNamcoSkeleton();
  for (Joint& j : sk.joints)
    if (j.name != "joint_Root") j.name = testing::ForeignJointName(RigNames::kMixamo, j.name, 0);
  sk.joints[0].name = "Reference";
  EXPECT_STATUS(Retargeter::Create(sk, BandaiNamcoSkeleton()), absl::StatusCode::kInvalidArgument,
                "must stand upright");
}

TEST(Retargeter, RefusesARigWithoutPositionChannels) {
  BvhClip foreign = MakeForeignClip(SyntheticClip(), ForeignRig{});
  for (Joint& j : foreign.skeleton.joints) j.channels = {Channel::kZrotation, Channel::kXrotation, Channel::kYrotation};
  EXPECT_STATUS(Retargeter::Create(foreign.skeleton, BandaiNamcoSkeleton()), absl::StatusCode::kInvalidArgument,
                "no joint at or above the hips 'mixamorig:Hips' has position channels");
}

TEST(Retargeter, ZeroLengthBonesStayFinite) {
  // Toes at the foot, the head at the neck, hands at the wrists: nothing to take a direction
  // from, so the T-pose's directions stand in.
  BvhClip foreign = MakeForeignClip(SyntheticClip(), ForeignRig{});
  for (Joint& j : foreign.skeleton.joints)
    if (absl::StrContains(j.name, "Toe") || j.name == "mixamorig:Head" || absl::StrContains(j.name, "Hand")) {
      j.offset = {};
      j.has_end_site = false;
    }
  absl::StatusOr<Retargeter> r = Retargeter::Create(foreign.skeleton, BandaiNamcoSkeleton());
  ASSERT_OK(r);
  const Motion out = r->ToModel(foreign.motion, 30, 1.0 / 30);
  for (const Quat& q : out.rotations) ASSERT_TRUE(std::isfinite(q.w) && std::isfinite(q.x) && std::isfinite(q.z));
  for (const Vec3& t : out.translations) ASSERT_TRUE(std::isfinite(t.x) && std::isfinite(t.y) && std::isfinite(t.z));
}

// --- On the dataset's clips, where present ---

std::vector<BvhClip> DataClips() {
  std::vector<BvhClip> clips;
  const std::string dir = testing::DataDir();
  for (const char* name : {"dataset-2/data/dataset-2_walk_normal_001.bvh",
                           "dataset-1/data/dataset-1_walk_masculinity_002.bvh"}) {
    absl::StatusOr<BvhClip> clip = ReadBvhFile(dir + "/" + name);
    if (!clip.ok()) {
      ADD_FAILURE() << clip.status();
      continue;
    }
    // A multiple of 5 frames, so 24 fps resamples onto whole frames.
    const int keep = std::min(clip->motion.num_frames, 150);
    clip->motion.num_frames = keep;
    clip->motion.rotations.resize(static_cast<size_t>(keep) * clip->motion.num_joints);
    clip->motion.translations.resize(static_cast<size_t>(keep) * clip->motion.num_joints);
    // The files' non-root position channels repeat the bone offsets to within ~0.003 cm of
    // capture noise; the rigs are built from the offsets, so compare against those.
    for (int f = 0; f < keep; ++f)
      for (int j = 0; j < clip->motion.num_joints; ++j)
        if (clip->skeleton.joints[j].name != "Hips" && j > 0) clip->motion.T(f, j) = clip->skeleton.joints[j].offset;
    clips.push_back(*std::move(clip));
  }
  return clips;
}

TEST(RetargeterData, DatasetClipsRoundTripThroughForeignRigs) {
  SKIP_WITHOUT_DATA();
  for (const BvhClip& clip : DataClips()) ExpectRoundTrips(clip, 3.0);
}

TEST(RetargeterData, RigAxesMatchTheWalks) {
  // The table of the rig's local axes (retarget.cc: the body's left or forward in each joint's
  // frame) against the walk data, through the T-pose it defines: in every walk frame, each
  // joint's body axis from the T-pose rotation should be near the body's left (or forward)
  // measured from the hip joints.
  SKIP_WITHOUT_DATA();
  const Skeleton model = BandaiNamcoSkeleton();
  const std::vector<Quat> tpose = ModelTPose(model).value();
  const std::vector<BvhClip> clips = DataClips();
  ASSERT_FALSE(clips.empty());
  for (const char* joint : {"Hips", "Spine", "Chest", "Neck", "UpperLeg_L", "LowerLeg_R", "Foot_L", "UpperArm_L",
                            "Shoulder_R"}) {
    const int j = model.Find(joint);
    const bool arm = absl::StrContains(joint, "Arm") || absl::StrContains(joint, "Shoulder");
    // The T-pose rotation maps the joint's local axis onto world left (+X) or forward (+Z).
    const Vec3 world_axis = arm ? Vec3{0, 0, 1} : Vec3{1, 0, 0};
    const Vec3 local_axis = tpose[j].Conjugate().Rotate(world_axis);
    Vec3 sum;
    for (const BvhClip& clip : clips) {
      GlobalPose g;
      for (int f = 0; f < clip.motion.num_frames; f += 5) {
        ForwardKinematics(clip.skeleton, clip.motion, f, &g);
        Vec3 left = g.positions[clip.skeleton.Find("UpperLeg_L")] - g.positions[clip.skeleton.Find("UpperLeg_R")];
        left.y = 0;
        left = left * (1.0 / left.Norm());
        const Vec3 body = arm ? left.Cross(Vec3{0, 1, 0}) : left;
        sum = sum + g.rotations[j].Conjugate().Rotate(body);
      }
    }
    const double cosine = sum.Dot(local_axis) / sum.Norm();
    EXPECT_GT(cosine, std::cos(testing::Rad(35))) << joint << ": " << std::acos(cosine) * 180 / M_PI << " deg";
  }
}

}  // namespace
}  // namespace walkgen::retarget

namespace walkgen::retarget {
namespace {

// Not a check: writes an example file on another skeleton for the README's
// `walkgen transfer` walk-through. WALKGEN_FOREIGN_IN names a model-skeleton BVH (a
// `walkgen synth` output), WALKGEN_FOREIGN_OUT the file to write: the same motion on a
// Mixamo-named rig in inches, A-pose rest, two fingers per hand, at 60 fps.
TEST(ForeignRig, WriteFile) {
  const char* in = std::getenv("WALKGEN_FOREIGN_IN");
  const char* out = std::getenv("WALKGEN_FOREIGN_OUT");
  if (in == nullptr || out == nullptr) GTEST_SKIP() << "set WALKGEN_FOREIGN_IN and WALKGEN_FOREIGN_OUT to write one";
  absl::StatusOr<BvhClip> clip = ReadBvhFile(in);
  ASSERT_OK(clip);
  ForeignRig rig;
  rig.units_per_cm = 1 / 2.54;
  rig.a_pose = rig.fingers = true;
  rig.fps = 60;
  ASSERT_OK(WriteBvhFile(out, MakeForeignClip(*clip, rig)));
}

}  // namespace
}  // namespace walkgen::retarget
