// Small randomly initialised models, for tests that need a real MotionModel without the
// trained weights or the dataset.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <utility>

#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "gtest/gtest.h"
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

// One MakeTestModel per (steps, seed) for the whole test binary: building one takes a
// moment, and suites start many servers on the same model. Null (with a test failure) when
// it cannot be built.
inline std::shared_ptr<MotionModel> SharedTestModel(int diffusion_steps, uint64_t seed) {
  static absl::Mutex mu;
  static auto* models = new std::map<std::pair<int, uint64_t>, std::shared_ptr<MotionModel>>();
  absl::MutexLock lock(&mu);
  std::shared_ptr<MotionModel>& m = (*models)[{diffusion_steps, seed}];
  if (m == nullptr) {
    absl::StatusOr<std::shared_ptr<MotionModel>> made = MakeTestModel({diffusion_steps, seed});
    if (!made.ok()) {
      ADD_FAILURE() << made.status();
      return nullptr;
    }
    m = *made;
  }
  return m;
}

// ModelInfo as a model on the dataset's skeleton reports it, without building a model: for
// request-validation tests.
inline ModelInfo TestModelInfo(int diffusion_steps = 100) {
  ModelInfo info;
  info.contents = ContentNames();
  info.styles = StyleNames();
  info.skeleton = BandaiNamcoSkeleton();
  info.spec = FeatureSpec::ForSkeleton(info.skeleton).value();
  info.fps = 30;
  info.min_frames = 16;
  info.max_frames = 600;
  info.diffusion_steps = diffusion_steps;
  info.version = "test-model";
  return info;
}

}  // namespace walkgen::testing
