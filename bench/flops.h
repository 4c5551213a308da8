// FLOPs per denoising step for the bench, on top of diffusion's CountDenoiserFlops
// (diffusion/network_cost.h), which counts the layers of the real U-Net, so the bench can
// turn a timed MotionModel::Step into achieved GFLOP/s. What is and is not counted: see
// DenoiserFlops.
#pragma once

#include "absl/status/statusor.h"
#include "diffusion/motion_model.h"
#include "diffusion/network_cost.h"

namespace walkgen {

// FLOPs of one forward for one sample of `frames` frames (padded with PassLength, as
// MotionModel::Step does), per-sample terms included. InvalidArgument for frames < 1 or a
// config CountDenoiserFlops rejects.
absl::StatusOr<double> FlopsPerSampleStep(const ModelConfig& config, int frames);

// The length-proportional part per frame (CountDenoiserFlops().per_frame), the number the
// bench prints as "FLOPs per denoising step per frame".
absl::StatusOr<double> FlopsPerFramePerStep(const ModelConfig& config);

}  // namespace walkgen
