// Foreign humanoid skeletons built from a model-skeleton clip, for the retargeting tests:
// no foreign data is stored in the repository. The clip is re-expressed, frame for frame,
// on a rig with other joint names (Mixamo, 3ds Max Biped, Blender, CMU ASF, or none at all),
// other units, a T- or A-pose rest with world-aligned joint frames (as such files have),
// another Euler order, optional finger, spine and root joints, and another frame rate. The
// joints the model knows move exactly as the clip's: global positions equal the clip's
// (times the units), so a correct retarget back returns the clip.
#pragma once

#include <cmath>
#include <map>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "motion/bvh.h"
#include "motion/dataset.h"
#include "retarget/retarget.h"

namespace walkgen::testing {

enum class RigNames { kMixamo, kBiped, kBlender, kCmu, kNumbered };

struct ForeignRig {
  RigNames names = RigNames::kMixamo;
  double units_per_cm = 1.0;  // 1 / 2.54 for inches, 0.01 for metres
  bool a_pose = false;        // the rest pose's arms 45 degrees down (T-pose otherwise)
  bool fingers = false;       // two 3-joint fingers per hand, curling over time; never mapped
  bool extra_spine = false;   // a joint halfway between Spine and Chest, never mapped
  bool root_above_hips = false;  // a root joint carrying the path; the hips only rotate
  bool z_up = false;             // the whole world turned so the figure stands along +Z (3ds Max, Blender scenes)
  double fps = 30;
};

// The rig's name for a model joint ("" for joint_Root, which foreign rigs do not have).
inline std::string ForeignJointName(RigNames names, const std::string& model_name, int index) {
  if (model_name == "joint_Root") return "";
  std::string base = model_name, side;
  if (model_name.size() > 2 && model_name[model_name.size() - 2] == '_') {
    base = model_name.substr(0, model_name.size() - 2);
    side = model_name.substr(model_name.size() - 1);
  }
  const bool left = side == "L";
  switch (names) {
    case RigNames::kMixamo: {
      static const std::map<std::string, std::string> kMap = {
          {"Hips", "Hips"},         {"Spine", "Spine"},     {"Chest", "Spine2"},    {"Neck", "Neck"},
          {"Head", "Head"},         {"Shoulder", "Shoulder"}, {"UpperArm", "Arm"},  {"LowerArm", "ForeArm"},
          {"Hand", "Hand"},         {"UpperLeg", "UpLeg"},  {"LowerLeg", "Leg"},    {"Foot", "Foot"},
          {"Toes", "ToeBase"}};
      return absl::StrCat("mixamorig:", side.empty() ? "" : (left ? "Left" : "Right"), kMap.at(base));
    }
    case RigNames::kBiped: {
      static const std::map<std::string, std::string> kMap = {
          {"Hips", "Pelvis"},       {"Spine", "Spine"},     {"Chest", "Spine2"},    {"Neck", "Neck"},
          {"Head", "Head"},         {"Shoulder", "Clavicle"}, {"UpperArm", "UpperArm"}, {"LowerArm", "Forearm"},
          {"Hand", "Hand"},         {"UpperLeg", "Thigh"},  {"LowerLeg", "Calf"},   {"Foot", "Foot"},
          {"Toes", "Toe0"}};
      // Underscores: a BVH reader takes a JOINT line's first word as the name.
      return absl::StrCat("Bip01_", side.empty() ? "" : (left ? "L_" : "R_"), kMap.at(base));
    }
    case RigNames::kBlender: {
      static const std::map<std::string, std::string> kMap = {
          {"Hips", "pelvis"},       {"Spine", "spine"},     {"Chest", "chest"},     {"Neck", "neck"},
          {"Head", "head"},         {"Shoulder", "shoulder"}, {"UpperArm", "upper_arm"}, {"LowerArm", "forearm"},
          {"Hand", "hand"},         {"UpperLeg", "thigh"},  {"LowerLeg", "shin"},   {"Foot", "foot"},
          {"Toes", "toe"}};
      return absl::StrCat("DEF-", kMap.at(base), side.empty() ? "" : (left ? ".L" : ".R"));
    }
    case RigNames::kCmu: {
      static const std::map<std::string, std::string> kMap = {
          {"Hips", "hips"},         {"Spine", "lowerback"}, {"Chest", "thorax"},    {"Neck", "lowerneck"},
          {"Head", "head"},         {"Shoulder", "clavicle"}, {"UpperArm", "humerus"}, {"LowerArm", "radius"},
          {"Hand", "hand"},         {"UpperLeg", "femur"},  {"LowerLeg", "tibia"},  {"Foot", "foot"},
          {"Toes", "toes"}};
      return absl::StrCat(side.empty() ? "" : (left ? "l" : "r"), kMap.at(base));
    }
    case RigNames::kNumbered:
      return absl::StrCat("j", index);
  }
  return model_name;
}

// `clip` (on the model skeleton, BandaiNamcoSkeleton() names) on the rig. `foreign_of`, when
// given, receives the rig's joint for each model joint (-1 for joint_Root).
inline BvhClip MakeForeignClip(const BvhClip& clip, const ForeignRig& rig, std::vector<int>* foreign_of_out = nullptr) {
  const Skeleton& msk = clip.skeleton;
  const std::vector<Quat> tpose = retarget::ModelTPose(msk).value();
  const double u = rig.units_per_cm;
  const int MJ = msk.NumJoints();
  const auto is_arm = [&](const std::string& n) {
    return n.rfind("UpperArm", 0) == 0 || n.rfind("LowerArm", 0) == 0 || n.rfind("Hand", 0) == 0;
  };
  const auto side_x = [&](const std::string& n) { return n.back() == 'L' ? 1.0 : -1.0; };
  // The rest pose P: the T-pose, with the arms lowered for an A-pose.
  std::vector<Quat> rest_rot = tpose;
  for (int j = 0; j < MJ; ++j)
    if (rig.a_pose && is_arm(msk.joints[j].name))
      rest_rot[j] = Quat::AxisAngle({0, 0, 1}, -side_x(msk.joints[j].name) * M_PI / 4) * tpose[j];
  std::vector<Vec3> rest_pos(MJ);
  for (int j = 0; j < MJ; ++j) {
    const int p = msk.joints[j].parent;
    rest_pos[j] = p < 0 ? Vec3{} : rest_pos[p] + rest_rot[p].Rotate(msk.joints[j].offset);
  }

  BvhClip out;
  Skeleton& sk = out.skeleton;
  std::vector<int> foreign_of(MJ, -1);
  std::vector<int> model_of;  // per foreign joint; -1 for the added ones
  std::vector<int> kind;      // 0 mapped, 1 root, 2 extra spine, 3 finger
  const std::vector<Channel> kRot = {Channel::kZrotation, Channel::kYrotation, Channel::kXrotation};
  const std::vector<Channel> kSix = {Channel::kXposition, Channel::kYposition, Channel::kZposition,
                                     Channel::kZrotation, Channel::kXrotation, Channel::kYrotation};
  const auto add = [&](const std::string& name, int parent, const Vec3& offset, int model, int k) {
    Joint j;
    j.name = name;
    j.parent = parent;
    j.offset = offset;
    j.channels = kRot;
    sk.joints.push_back(j);
    model_of.push_back(model);
    kind.push_back(k);
    return sk.NumJoints() - 1;
  };
  int root = -1;
  if (rig.root_above_hips) {
    root = add(rig.names == RigNames::kBiped ? "Bip01" : "Root", -1, {}, -1, 1);
    sk.joints[root].channels = kSix;
  }
  for (int j = 1; j < MJ; ++j) {
    const Joint& mj = msk.joints[j];
    if (mj.name == "Hips") {
      foreign_of[j] = add(ForeignJointName(rig.names, mj.name, sk.NumJoints()), root, Vec3{0, 95, 0} * u, j, 0);
      if (!rig.root_above_hips) sk.joints[foreign_of[j]].channels = kSix;
      continue;
    }
    int parent = foreign_of[mj.parent];
    Vec3 offset = (rest_pos[j] - rest_pos[mj.parent]) * u;
    if (mj.name == "Chest" && rig.extra_spine) {
      const std::string mid = rig.names == RigNames::kMixamo   ? "mixamorig:Spine1"
                              : rig.names == RigNames::kBiped  ? "Bip01_Spine1"
                              : rig.names == RigNames::kBlender ? "DEF-spine.001"
                              : rig.names == RigNames::kCmu    ? "upperback"
                                                               : absl::StrCat("j", sk.NumJoints());
      parent = add(mid, parent, offset * 0.5, -1, 2);
      offset = offset * 0.5;
    }
    foreign_of[j] = add(ForeignJointName(rig.names, mj.name, sk.NumJoints()), parent, offset, j, 0);
  }

  // End Sites where the rig's leaves point: up from the head, out of the hands, ahead of the toes.
  for (int j = 1; j < MJ; ++j) {
    const std::string& n = msk.joints[j].name;
    Joint& f = sk.joints[foreign_of[j]];
    const Vec3 arm_dir = rest_rot[j].Rotate({side_x(n), 0, 0});
    if (n == "Head") f.has_end_site = true, f.end_site = Vec3{0, 10, 0} * u;
    if (n.rfind("Toes", 0) == 0) f.has_end_site = true, f.end_site = Vec3{0, 0, 4} * u;
    if (n.rfind("Hand", 0) == 0) {
      if (!rig.fingers) {
        f.has_end_site = true;
        f.end_site = arm_dir * (8 * u);
        continue;
      }
      const bool left = n.back() == 'L';
      // Two fingers either side of the hand's axis, so the hand still points along the arm.
      for (int finger = 0; finger < 2; ++finger) {
        const Vec3 side{0, 0, finger == 0 ? 2.0 : -2.0};
        const std::string base = rig.names == RigNames::kMixamo
                                     ? absl::StrCat("mixamorig:", left ? "Left" : "Right", "Hand",
                                                    finger == 0 ? "Index" : "Pinky")
                                     : absl::StrCat(left ? "L_" : "R_", finger == 0 ? "index" : "pinky");
        int parent = foreign_of[j];
        Vec3 offset = arm_dir * (8 * u) + side * u;
        for (int k = 1; k <= 3; ++k) {
          parent = add(absl::StrCat(base, k), parent, offset, -1, 3);
          offset = arm_dir * (3 * u);
        }
        sk.joints[parent].has_end_site = true;
        sk.joints[parent].end_site = arm_dir * (2 * u);
      }
    }
  }

  const int N = retarget::ResampledFrames(clip.motion.num_frames, clip.motion.frame_time, rig.fps);
  const Motion m = retarget::Resample(clip.motion, N, 1.0 / rig.fps);
  Motion& fm = out.motion;
  fm.frame_time = 1.0 / rig.fps;
  fm.Resize(N, sk.NumJoints());
  GlobalPose pose;
  std::vector<Quat> g(sk.joints.size());
  for (int f = 0; f < N; ++f) {
    ForwardKinematics(msk, m, f, &pose);
    for (int j = 0; j < sk.NumJoints(); ++j) {
      const int p = sk.joints[j].parent;
      const int mj = model_of[j];
      Quat local;
      if (mj >= 0) {
        g[j] = pose.rotations[mj] * rest_rot[mj].Conjugate();
        local = p < 0 ? g[j] : g[p].Conjugate() * g[j];
      } else if (kind[j] == 3) {
        local = Quat::AxisAngle({0, 0, 1}, (20 + 15 * std::sin(0.2 * f)) * M_PI / 180);
        g[j] = g[p] * local;
      } else {  // root and extra spine joint: no rotation of their own
        g[j] = p < 0 ? Quat{} : g[p];
      }
      fm.R(f, j) = local.Normalized();
      fm.T(f, j) = sk.joints[j].offset;
    }
    const Vec3 hips = pose.positions[msk.Find("Hips")] * u;
    if (rig.root_above_hips) {
      fm.T(f, root) = hips - sk.joints[foreign_of[msk.Find("Hips")]].offset;
    } else {
      fm.T(f, foreign_of[msk.Find("Hips")]) = hips;
    }
  }
  if (rig.z_up) {
    // W turns +Y onto +Z. Offsets turn with the world and every local rotation R becomes
    // W R W^-1, so each global pose is W times the Y-up one.
    const Quat w = Quat::AxisAngle({1, 0, 0}, M_PI / 2);
    for (Joint& j : sk.joints) {
      j.offset = w.Rotate(j.offset);
      j.end_site = w.Rotate(j.end_site);
    }
    for (int f = 0; f < fm.num_frames; ++f)
      for (int j = 0; j < sk.NumJoints(); ++j) {
        fm.R(f, j) = (w * fm.R(f, j) * w.Conjugate()).Normalized();
        fm.T(f, j) = w.Rotate(fm.T(f, j));
      }
  }
  // Depth-first order, as a BVH file lists its joints (the fingers were appended last).
  std::vector<int> order;
  std::vector<int> stack = {0};
  while (!stack.empty()) {
    const int j = stack.back();
    stack.pop_back();
    order.push_back(j);
    for (int c = sk.NumJoints() - 1; c >= 0; --c)
      if (sk.joints[c].parent == j) stack.push_back(c);
  }
  std::vector<int> new_index(sk.joints.size());
  for (size_t i = 0; i < order.size(); ++i) new_index[order[i]] = static_cast<int>(i);
  BvhClip sorted;
  sorted.motion.frame_time = fm.frame_time;
  sorted.motion.Resize(fm.num_frames, fm.num_joints);
  for (int i = 0; i < sk.NumJoints(); ++i) {
    Joint j = sk.joints[order[i]];
    if (j.parent >= 0) j.parent = new_index[j.parent];
    sorted.skeleton.joints.push_back(j);
    for (int f = 0; f < fm.num_frames; ++f) {
      sorted.motion.R(f, i) = fm.R(f, order[i]);
      sorted.motion.T(f, i) = fm.T(f, order[i]);
    }
  }
  if (foreign_of_out != nullptr) {
    *foreign_of_out = foreign_of;
    for (int& j : *foreign_of_out)
      if (j >= 0) j = new_index[j];
  }
  return sorted;
}

}  // namespace walkgen::testing
