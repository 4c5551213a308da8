// The joint mapper: what names say, and which source joint plays which model joint on rigs
// named in the common conventions, on an unnamed rig (by shape alone), and the refusals.
#include "retarget/skeleton_map.h"

#include <string>

#include "absl/strings/match.h"
#include "gtest/gtest.h"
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

void ExpectName(const std::string& name, Side side, Part part) {
  const JointName n = ParseJointName(name);
  EXPECT_EQ(n.side, side) << name;
  EXPECT_EQ(n.part, part) << name << " parsed as " << DescribePart(n.part, n.side);
}

TEST(ParseJointName, AliasesPrefixesAndSideMarkers) {
  // The same upper leg in every convention.
  for (const char* n : {"mixamorig:LeftUpLeg", "Bip01 L Thigh", "thigh.L", "DEF-thigh.L", "lfemur", "L_UpperLeg",
                        "UpperLeg_L", "LeftUpperLeg", "leftupleg", "Armature|LeftUpLeg", "CC_Base_L_Thigh", "lThigh"})
    ExpectName(n, Side::kLeft, Part::kUpperLeg);
  for (const char* n : {"mixamorig:RightLeg", "Bip01 R Calf", "shin.R", "rtibia", "R_Knee", "LowerLeg_R", "RightShin"})
    ExpectName(n, Side::kRight, Part::kLowerLeg);
  ExpectName("LeftFoot", Side::kLeft, Part::kFoot);
  ExpectName("Ankle_L", Side::kLeft, Part::kFoot);
  ExpectName("mixamorig:LeftToeBase", Side::kLeft, Part::kToes);
  ExpectName("Bip01 L Toe0", Side::kLeft, Part::kToes);
  ExpectName("Toes_R", Side::kRight, Part::kToes);
  ExpectName("LeftShoulder", Side::kLeft, Part::kShoulder);
  ExpectName("lclavicle", Side::kLeft, Part::kShoulder);
  ExpectName("Collar_R", Side::kRight, Part::kShoulder);
  ExpectName("mixamorig:LeftArm", Side::kLeft, Part::kUpperArm);
  ExpectName("upper_arm.R", Side::kRight, Part::kUpperArm);
  ExpectName("lhumerus", Side::kLeft, Part::kUpperArm);
  ExpectName("LeftForeArm", Side::kLeft, Part::kLowerArm);
  ExpectName("LowerArm_R", Side::kRight, Part::kLowerArm);
  ExpectName("R_Elbow", Side::kRight, Part::kLowerArm);
  ExpectName("Wrist_L", Side::kLeft, Part::kHand);
  ExpectName("mixamorig:Hips", Side::kNone, Part::kHips);
  ExpectName("Bip01 Pelvis", Side::kNone, Part::kHips);
  ExpectName("Spine1", Side::kNone, Part::kSpine);
  ExpectName("Chest", Side::kNone, Part::kSpine);
  ExpectName("lowerback", Side::kNone, Part::kSpine);
  ExpectName("Neck1", Side::kNone, Part::kNeck);
  ExpectName("Head", Side::kNone, Part::kHead);
  ExpectName("joint_Root", Side::kNone, Part::kRoot);
  ExpectName("Bip01", Side::kNone, Part::kUnknown);
}

TEST(ParseJointName, FingersTwistBonesAndEndsAreExtras) {
  for (const char* n : {"mixamorig:LeftHandIndex1", "LThumb", "LeftFingerBase", "RightToe_End", "HeadTop_End",
                        "LeftUpLegRoll", "L_ForeArm_Twist", "Bip01 R Finger01"})
    EXPECT_EQ(ParseJointName(n).part, Part::kExtra) << n;
}

TEST(ParseJointName, NamesThatSayNothingAreUnknown) {
  for (const char* n : {"", "j12", "bone_007", "LeftRightArm", "LHipJoint", "leg", "Foot", "Spine_L", "\xff\xfe"})
    EXPECT_EQ(ParseJointName(n).part, Part::kUnknown) << n;
  // CMU's sided pelvis offsets are not the hips.
  EXPECT_EQ(ParseJointName("RHipJoint").side, Side::kRight);
}

TEST(MapSkeleton, ModelSkeletonMapsOntoItself) {
  const Skeleton model = BandaiNamcoSkeleton();
  // Its own rest pose lies flat, so map the upright test layout of the same joints.
  const Skeleton upright = testing::SyntheticSkeleton();
  absl::StatusOr<SkeletonMap> map = MapSkeleton(upright, model);
  ASSERT_OK(map);
  for (int j = 1; j < model.NumJoints(); ++j) EXPECT_EQ(map->source_of[j], j) << model.joints[j].name;
  EXPECT_EQ(map->source_of[0], -1);  // joint_Root: the model's own, never a source's
  EXPECT_EQ(map->MappedCount(), 21);
}

BvhClip ShortClip() {
  BvhClip clip;
  clip.skeleton = BandaiNamcoSkeleton();
  clip.motion = testing::RestMotion(clip.skeleton, 3);
  return clip;
}

void ExpectMapsLikeTheModel(const ForeignRig& rig) {
  const Skeleton model = BandaiNamcoSkeleton();
  std::vector<int> want;
  const BvhClip foreign = MakeForeignClip(ShortClip(), rig, &want);
  absl::StatusOr<SkeletonMap> map = MapSkeleton(foreign.skeleton, model);
  ASSERT_OK(map);
  for (int j = 1; j < model.NumJoints(); ++j) {
    const int s = map->source_of[j];
    ASSERT_GE(s, 0) << model.joints[j].name << " unmapped";
    EXPECT_EQ(foreign.skeleton.joints[s].name, foreign.skeleton.joints[want[j]].name) << model.joints[j].name;
  }
  int extras = 0;
  for (int s = 0; s < foreign.skeleton.NumJoints(); ++s) extras += map->model_of[s] < 0;
  EXPECT_EQ(extras, foreign.skeleton.NumJoints() - 21);
}

TEST(MapSkeleton, CommonRigConventions) {
  for (RigNames names : {RigNames::kMixamo, RigNames::kBiped, RigNames::kBlender, RigNames::kCmu}) {
    SCOPED_TRACE(static_cast<int>(names));
    ForeignRig rig;
    rig.names = names;
    ExpectMapsLikeTheModel(rig);
    rig.fingers = rig.extra_spine = rig.root_above_hips = rig.a_pose = true;
    rig.units_per_cm = 1 / 2.54;
    ExpectMapsLikeTheModel(rig);
  }
}

TEST(MapSkeleton, UnnamedRigByShape) {
  // "j0", "j1", ...: only the rest pose says which joint is which, and which side is left
  // (the feet point forward).
  for (bool a_pose : {false, true}) {
    ForeignRig rig;
    rig.names = RigNames::kNumbered;
    rig.a_pose = a_pose;
    rig.fingers = true;
    rig.extra_spine = true;
    ExpectMapsLikeTheModel(rig);
  }
}

TEST(MapSkeleton, ShapeFillsWhatNamesMiss) {
  // Named arms, unnamed legs.
  BvhClip foreign = MakeForeignClip(ShortClip(), ForeignRig{});
  for (Joint& j : foreign.skeleton.joints)
    if (absl::StrContains(j.name, "Leg") || absl::StrContains(j.name, "Foot") || absl::StrContains(j.name, "Toe"))
      j.name = "bone" + std::to_string(&j - &foreign.skeleton.joints[0]);
  absl::StatusOr<SkeletonMap> map = MapSkeleton(foreign.skeleton, BandaiNamcoSkeleton());
  ASSERT_OK(map);
  const Skeleton model = BandaiNamcoSkeleton();
  EXPECT_EQ(map->MappedCount(), 21);
  const int ul = map->source_of[model.Find("UpperLeg_L")];
  ASSERT_GE(ul, 0);
  // The left leg is at +X in the rest pose (facing +Z).
  EXPECT_GT(RestPositions(foreign.skeleton)[ul].x, 0);
}

TEST(MapSkeleton, RefusesWithoutLegsNamingWhatIsMissing) {
  Skeleton sk = MakeForeignClip(ShortClip(), ForeignRig{}).skeleton;
  sk = testing::KeepJoints(sk, [&] {
    std::vector<std::string> keep;
    for (const Joint& j : sk.joints)
      if (!absl::StrContains(j.name, "Leg") && !absl::StrContains(j.name, "Foot") && !absl::StrContains(j.name, "Toe"))
        keep.push_back(j.name);
    return keep;
  }());
  const absl::StatusOr<SkeletonMap> map = MapSkeleton(sk, BandaiNamcoSkeleton());
  EXPECT_STATUS(map, absl::StatusCode::kInvalidArgument, "no left upper leg");
  EXPECT_STATUS(map, absl::StatusCode::kInvalidArgument, "no right upper leg, lower leg, foot");
}

TEST(MapSkeleton, RefusesLegsThatDoNotMeetAtHips) {
  // The right leg hangs from the left upper leg: there is no joint where the legs meet.
  Skeleton sk = MakeForeignClip(ShortClip(), ForeignRig{}).skeleton;
  sk.joints[sk.Find("mixamorig:RightUpLeg")].parent = sk.Find("mixamorig:LeftUpLeg");
  EXPECT_STATUS(MapSkeleton(sk, BandaiNamcoSkeleton()), absl::StatusCode::kInvalidArgument,
                "do not meet at a hips joint");
}

TEST(MapSkeleton, RefusesAmbiguousNames) {
  // Two left hands on different branches.
  Skeleton sk = MakeForeignClip(ShortClip(), ForeignRig{}).skeleton;
  Joint extra = sk.joints[sk.Find("mixamorig:LeftHand")];
  extra.name = "L_Hand";
  extra.parent = sk.Find("mixamorig:Head");
  sk.joints.push_back(extra);
  EXPECT_STATUS(MapSkeleton(sk, BandaiNamcoSkeleton()), absl::StatusCode::kInvalidArgument,
                "left hand is ambiguous: 'mixamorig:LeftHand', 'L_Hand'");
}

TEST(MapSkeleton, RefusesLimbsInTheWrongOrder) {
  Skeleton sk = MakeForeignClip(ShortClip(), ForeignRig{}).skeleton;
  // Swap the names of the left knee and foot.
  sk.joints[sk.Find("mixamorig:LeftLeg")].name = "tmp";
  sk.joints[sk.Find("mixamorig:LeftFoot")].name = "mixamorig:LeftLeg";
  sk.joints[sk.Find("tmp")].name = "mixamorig:LeftFoot";
  EXPECT_STATUS(MapSkeleton(sk, BandaiNamcoSkeleton()), absl::StatusCode::kInvalidArgument,
                "'mixamorig:LeftFoot' (left foot) does not hang below 'mixamorig:LeftLeg'");
}

TEST(MapSkeleton, RefusesDegenerateSkeletonsWithoutCrashing) {
  Skeleton sk = MakeForeignClip(ShortClip(), ForeignRig{}).skeleton;
  for (Joint& j : sk.joints) j.offset = {};
  EXPECT_STATUS(MapSkeleton(sk, BandaiNamcoSkeleton()), absl::StatusCode::kInvalidArgument, "same point");
  Skeleton tiny;
  Joint hips;
  hips.name = "Hips";
  tiny.joints.push_back(hips);
  EXPECT_STATUS(MapSkeleton(tiny, BandaiNamcoSkeleton()), absl::StatusCode::kInvalidArgument, "at least 9");
  // A chain of unnamed joints: no legs or arms by any reading.
  Skeleton chain;
  for (int i = 0; i < 20; ++i) {
    Joint j;
    j.name = "b" + std::to_string(i);
    j.parent = i - 1;
    j.offset = {0, i == 0 ? 0.0 : 5.0, 0};
    chain.joints.push_back(j);
  }
  EXPECT_STATUS(MapSkeleton(chain, BandaiNamcoSkeleton()), absl::StatusCode::kInvalidArgument, "no left upper leg");
}

TEST(MapSkeleton, ModelWithoutTheDatasetJointsIsAServerError) {
  EXPECT_STATUS(MapSkeleton(testing::SyntheticSkeleton(), testing::BandaiLikeSkeleton()),
                absl::StatusCode::kFailedPrecondition, "lacks the dataset joints");
}

}  // namespace
}  // namespace walkgen::retarget
