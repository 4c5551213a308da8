// Test skeletons derived from the dataset's (BandaiNamcoSkeleton() in motion/dataset.h): its
// joint names, parents and order, with rest offsets laid out upright (Y up, facing +Z, the
// left side at +X) so that a motion with identity rotations stands on the floor. The
// dataset's own offsets describe a figure lying in its file frame; tests that reason about
// heights, contacts or the direction of travel need the upright ones.
#pragma once

#include <map>
#include <string>
#include <vector>

#include "motion/dataset.h"
#include "motion/skeleton.h"

namespace walkgen::testing {

// `sk` reduced to the joints named in `keep`, in `sk`'s order; a kept joint whose parent
// is dropped hangs from its nearest kept ancestor. Offsets are copied unchanged.
inline Skeleton KeepJoints(const Skeleton& sk, const std::vector<std::string>& keep) {
  Skeleton out;
  std::vector<int> new_index(sk.joints.size(), -1);
  for (size_t i = 0; i < sk.joints.size(); ++i) {
    const Joint& j = sk.joints[i];
    bool kept = false;
    for (const std::string& name : keep) kept = kept || name == j.name;
    if (!kept) continue;
    int parent = j.parent;
    while (parent >= 0 && new_index[parent] < 0) parent = sk.joints[parent].parent;
    Joint copy = j;
    copy.parent = parent >= 0 ? new_index[parent] : -1;
    new_index[i] = out.NumJoints();
    out.joints.push_back(copy);
  }
  return out;
}

// Sets each joint's rest offset from `offsets` (by name; every joint must be listed) and
// clears the End Sites, which the upright variants add back where they need them.
inline void SetUprightOffsets(Skeleton* sk, const std::map<std::string, Vec3>& offsets) {
  for (Joint& j : sk->joints) {
    j.offset = offsets.at(j.name);
    j.has_end_site = false;
    j.end_site = {};
  }
}

// All 22 dataset joints with the dataset's six channels each and no End Sites, upright:
// hips at 90 cm, heels (Foot_*) at 12 cm, toes at 4 cm.
inline Skeleton SyntheticSkeleton() {
  Skeleton sk = BandaiNamcoSkeleton();
  SetUprightOffsets(&sk, {
      {"joint_Root", {0, 0, 0}},        {"Hips", {0, 90, 0}},
      {"Spine", {0, 15, 0}},            {"Chest", {0, 15, 0}},
      {"Neck", {0, 15, 0}},             {"Head", {0, 10, 0}},
      {"Shoulder_L", {5, 12, 0}},       {"UpperArm_L", {12, 0, 0}},
      {"LowerArm_L", {25, 0, 0}},       {"Hand_L", {25, 0, 0}},
      {"Shoulder_R", {-5, 12, 0}},      {"UpperArm_R", {-12, 0, 0}},
      {"LowerArm_R", {-25, 0, 0}},      {"Hand_R", {-25, 0, 0}},
      {"UpperLeg_L", {9, 0, 0}},        {"LowerLeg_L", {0, -40, 0}},
      {"Foot_L", {0, -38, 0}},          {"Toes_L", {0, -8, 12}},
      {"UpperLeg_R", {-9, 0, 0}},       {"LowerLeg_R", {0, -40, 0}},
      {"Foot_R", {0, -38, 0}},          {"Toes_R", {0, -8, 12}},
  });
  return sk;
}

// The 11 dataset joints that FeatureSpec::ForSkeleton needs (no arms, neck or head), upright.
// Standing pose: hips at 90 cm, heels (Foot_*) at 10 cm, toes at 5 cm, i.e. under the
// contact thresholds. joint_Root and Hips keep six channels, the rest rotate only (Z X Y).
//   0 joint_Root (6 ch)
//   1 Hips (6 ch)          offset (0, 90, 0)
//   2 Spine                offset (0, 10, 0)   + end site (0, 20, 0)
//   3 UpperLeg_L           offset (10, 0, 0)
//   4 LowerLeg_L           offset (0, -40, 0)
//   5 Foot_L               offset (0, -40, 0)
//   6 Toes_L               offset (0, -5, 12)  + end site (0, 0, 5)
//   7..10 the right leg, mirrored in X
inline Skeleton BandaiLikeSkeleton() {
  Skeleton sk = KeepJoints(BandaiNamcoSkeleton(), {"joint_Root", "Hips", "Spine", "UpperLeg_L", "LowerLeg_L",
                                                   "Foot_L", "Toes_L", "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R"});
  SetUprightOffsets(&sk, {
      {"joint_Root", {0, 0, 0}},   {"Hips", {0, 90, 0}},        {"Spine", {0, 10, 0}},
      {"UpperLeg_L", {10, 0, 0}},  {"LowerLeg_L", {0, -40, 0}}, {"Foot_L", {0, -40, 0}}, {"Toes_L", {0, -5, 12}},
      {"UpperLeg_R", {-10, 0, 0}}, {"LowerLeg_R", {0, -40, 0}}, {"Foot_R", {0, -40, 0}}, {"Toes_R", {0, -5, 12}},
  });
  for (Joint& j : sk.joints)
    if (j.parent > 0) j.channels = {Channel::kZrotation, Channel::kXrotation, Channel::kYrotation};
  for (const char* name : {"Spine", "Toes_L", "Toes_R"}) {
    Joint& j = sk.joints[sk.Find(name)];
    j.has_end_site = true;
    j.end_site = j.name == "Spine" ? Vec3{0, 20, 0} : Vec3{0, 0, 5};
  }
  return sk;
}

}  // namespace walkgen::testing
