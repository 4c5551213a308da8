// MotionModel's private state, shared by motion_model.cc and the trainer. Includes LibTorch.
#pragma once

#include <string>
#include <vector>

#include "diffusion/motion_model.h"
#include "diffusion/network.h"
#include "motion/dataset.h"

namespace walkgen {

struct MotionModel::Impl {
  ModelConfig config;
  ModelInfo info;
  NormStats stats;
  UNet1D net{nullptr};  // sampling weights (the EMA weights when trained)
  NoiseSchedule schedule{2};
  std::vector<double> sqrt_ab, sqrt_1mab;
  torch::Tensor mean, std;  // (1, D, 1)
  // Batch buffers reused across passes (scheduler thread only): the network inputs, then
  // per job the unguided row's index, the clean prediction, the ancestral noise and the
  // sampler coefficients (A, B, S, G, 1 - G).
  torch::Tensor in_x, in_mask, in_t, in_c, in_s;
  torch::Tensor uncond_row, x0_buf, noise_buf, coef;

  // Derives the schedule, tensors and info fields after config/stats/net are set.
  void Finish(const std::string& version);
  absl::Status StepBatch(absl::Span<DenoiseJob* const> jobs);
};

std::vector<std::string> ContentNamesForModel(int n);
std::vector<std::string> StyleNamesForModel(int n);

}  // namespace walkgen
