// Small randomly initialised models, for tests that need a real MotionModel without the
// trained weights or the dataset.
#pragma once

#include <cstdint>
#include <memory>

#include "absl/status/statusor.h"
#include "diffusion/motion_model.h"
#include "motion/dataset.h"
#include "motion/features.h"

namespace walkgen::testing {

// Identity normalisation for a skeleton's feature size.
inline NormStats UnitStats(int dim) {
  NormStats s;
  s.mean.assign(dim, 0.f);
  s.std.assign(dim, 1.f);
  return s;
}

// A tiny U-Net: 16 base channels, 16-wide embeddings, one block per level.
inline ModelConfig TinyConfig() {
  ModelConfig c;
  c.base_channels = 16;
  c.embed_dim = 16;
  c.blocks_per_level = 1;
  return c;
}

struct TestModelOptions {
  int diffusion_steps = 50;
  uint64_t seed = 1;
};

// TinyConfig() with 32-wide embeddings on the dataset's skeleton (BandaiNamcoSkeleton()),
// with identity normalisation except a 90 cm mean root height, so decoded figures stand near
// the floor.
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

}  // namespace walkgen::testing
