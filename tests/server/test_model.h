// The Bandai-Namco skeleton (joint names, parents, offsets and channels as in the dataset
// files), a small randomly initialised MotionModel on it, and in-process server options, for
// tests that need a real model and server without the trained weights or the dataset.
#pragma once

#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "diffusion/motion_model.h"
#include "motion/features.h"
#include "motion/skeleton.h"
#include "server/server.h"
#include "tests/diffusion/synthetic.h"

namespace walkgen::testing {

// 22 joints, every one with the dataset's six channels (Xposition Yposition Zposition
// Zrotation Xrotation Yrotation) and the offsets of dataset-2 (cm).
inline Skeleton BandaiNamcoSkeleton() {
  struct Def {
    const char* name;
    const char* parent;
    double x, y, z;
    bool end_site;
  };
  static const Def kJoints[] = {
      {"joint_Root", nullptr, 0, 0, 0, false},
      {"Hips", "joint_Root", 4.5925, 91.4895, -427.239, false},
      {"Spine", "Hips", 15.7357, 0, 0, false},
      {"Chest", "Spine", 8.98455, -0.406207, 0, false},
      {"Neck", "Chest", 16.3773, 0, 0, false},
      {"Head", "Neck", 6.45672, 0, 0, true},
      {"Shoulder_L", "Chest", 12.9942, -0.242716, 4.98039, false},
      {"UpperArm_L", "Shoulder_L", 5.34809, 0, 0, false},
      {"LowerArm_L", "UpperArm_L", 24.3286, 1.87007e-05, 0, false},
      {"Hand_L", "LowerArm_L", 22.2916, 0, 0, true},
      {"Shoulder_R", "Chest", 12.9945, -0.242716, -4.98039, false},
      {"UpperArm_R", "Shoulder_R", -5.34813, 0, 0, false},
      {"LowerArm_R", "UpperArm_R", -24.3289, 0.000322201, 0, false},
      {"Hand_R", "LowerArm_R", -22.2915, -0.000108084, 0, true},
      {"UpperLeg_L", "Hips", -2.19248, -6.46944, 0, false},
      {"LowerLeg_L", "UpperLeg_L", 39.0811, 0, -1.23785e-05, false},
      {"Foot_L", "LowerLeg_L", 40.9854, 0, -1.26872e-05, false},
      {"Toes_L", "Foot_L", 11.7543, 0, 0, true},
      {"UpperLeg_R", "Hips", -2.19251, 6.46944, 0, false},
      {"LowerLeg_R", "UpperLeg_R", -39.0811, -0.00228153, -0.0401928, false},
      {"Foot_R", "LowerLeg_R", -40.9854, 0, 0, false},
      {"Toes_R", "Foot_R", -11.7543, 0, 0, true},
  };
  Skeleton sk;
  for (const Def& d : kJoints) {
    Joint j;
    j.name = d.name;
    j.parent = d.parent ? sk.Find(d.parent) : -1;
    j.offset = {d.x, d.y, d.z};
    j.channels = {Channel::kXposition, Channel::kYposition, Channel::kZposition,
                  Channel::kZrotation, Channel::kXrotation, Channel::kYrotation};
    j.has_end_site = d.end_site;
    sk.joints.push_back(j);
  }
  return sk;
}

struct TestModelOptions {
  int diffusion_steps = 50;
  uint64_t seed = 1;
};

// A tiny U-Net (base 16 channels, 32-wide embeddings, one block per level) with identity
// normalisation except a 90 cm mean root height, so decoded figures stand near the floor.
inline absl::StatusOr<std::shared_ptr<MotionModel>> MakeTestModel(const TestModelOptions& o = {}) {
  const Skeleton sk = BandaiNamcoSkeleton();
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
  if (!spec.ok()) return spec.status();
  NormStats stats = UnitStats(spec->Dim());
  stats.mean[0] = 90.0f;
  ModelConfig config = TinyConfig();
  config.feature_dim = spec->Dim();
  config.embed_dim = 32;
  config.diffusion_steps = o.diffusion_steps;
  absl::StatusOr<std::unique_ptr<MotionModel>> model = MotionModel::CreateRandom(config, sk, stats, o.seed);
  if (!model.ok()) return model.status();
  return std::shared_ptr<MotionModel>(std::move(model).value());
}

// A server for in-process tests: an ephemeral 127.0.0.1 port, one compute thread, no
// metrics endpoint; tests set the rest.
inline ServerOptions InProcessServerOptions(std::shared_ptr<MotionModel> model) {
  ServerOptions o;
  o.listen = "127.0.0.1:0";
  o.model = std::move(model);
  o.threads = 1;
  o.metrics_port = -1;
  return o;
}

}  // namespace walkgen::testing
