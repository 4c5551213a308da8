// A synthetic skeleton with the Bandai-Namco joint names (no dataset needed) and helpers
// for small random models.
#pragma once

#include <string>
#include <vector>

#include "diffusion/motion_model.h"
#include "motion/skeleton.h"

namespace walkgen::testing {

inline Skeleton SyntheticSkeleton() {
  struct J {
    const char* name;
    const char* parent;
    Vec3 offset;
  };
  const std::vector<J> joints = {
      {"joint_Root", "", {0, 0, 0}},        {"Hips", "joint_Root", {0, 90, 0}},
      {"Spine", "Hips", {0, 15, 0}},        {"Chest", "Spine", {0, 15, 0}},
      {"Neck", "Chest", {0, 15, 0}},        {"Head", "Neck", {0, 10, 0}},
      {"Shoulder_L", "Chest", {5, 12, 0}},  {"UpperArm_L", "Shoulder_L", {12, 0, 0}},
      {"LowerArm_L", "UpperArm_L", {25, 0, 0}}, {"Hand_L", "LowerArm_L", {25, 0, 0}},
      {"Shoulder_R", "Chest", {-5, 12, 0}}, {"UpperArm_R", "Shoulder_R", {-12, 0, 0}},
      {"LowerArm_R", "UpperArm_R", {-25, 0, 0}}, {"Hand_R", "LowerArm_R", {-25, 0, 0}},
      {"UpperLeg_L", "Hips", {9, 0, 0}},    {"LowerLeg_L", "UpperLeg_L", {0, -40, 0}},
      {"Foot_L", "LowerLeg_L", {0, -38, 0}}, {"Toes_L", "Foot_L", {0, -8, 12}},
      {"UpperLeg_R", "Hips", {-9, 0, 0}},   {"LowerLeg_R", "UpperLeg_R", {0, -40, 0}},
      {"Foot_R", "LowerLeg_R", {0, -38, 0}}, {"Toes_R", "Foot_R", {0, -8, 12}},
  };
  Skeleton sk;
  for (const J& j : joints) {
    Joint out;
    out.name = j.name;
    out.parent = sk.Find(j.parent);
    out.offset = j.offset;
    out.channels = {Channel::kXposition, Channel::kYposition, Channel::kZposition,
                    Channel::kZrotation, Channel::kXrotation, Channel::kYrotation};
    sk.joints.push_back(out);
  }
  return sk;
}

// Identity normalisation for a skeleton's feature size.
inline NormStats UnitStats(int dim) {
  NormStats s;
  s.mean.assign(dim, 0.f);
  s.std.assign(dim, 1.f);
  return s;
}

inline ModelConfig TinyConfig() {
  ModelConfig c;
  c.base_channels = 16;
  c.embed_dim = 16;
  c.blocks_per_level = 1;
  return c;
}

}  // namespace walkgen::testing
