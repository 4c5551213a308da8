// For the eval suites that run on the real clips: a random tiny model on the data's own
// skeleton (the first clip's), saved to a file.
#pragma once

#include <cstdint>
#include <string>

#include "absl/status/status.h"
#include "base/status_macros.h"
#include "diffusion/motion_model.h"
#include "motion/bvh.h"
#include "motion/dataset.h"
#include "tests/testing/random_model.h"

namespace walkgen::eval {

// Writes a random walkgen::testing::TinyConfig() model on the skeleton of the first clip
// under `data` to `path`; `num_styles` > 0 sets its style count (names: StyleNamesForModel).
inline absl::Status SaveRandomModelOnDataSkeleton(const std::string& data, uint64_t seed, const std::string& path,
                                                  int num_styles = 0) {
  ModelConfig config = walkgen::testing::TinyConfig();
  if (num_styles > 0) config.num_styles = num_styles;
  ASSIGN_OR_RETURN(std::vector<ClipInfo> index, IndexDataset(data));
  ASSIGN_OR_RETURN(BvhClip first, ReadBvhFile(index.front().path));
  ASSIGN_OR_RETURN(FeatureSpec spec, FeatureSpec::ForSkeleton(first.skeleton));
  ASSIGN_OR_RETURN(std::unique_ptr<MotionModel> model,
                   MotionModel::CreateRandom(config, first.skeleton,
                                             walkgen::testing::UnitStats(spec.Dim()), seed));
  return model->Save(path);
}

}  // namespace walkgen::eval
