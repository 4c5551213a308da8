// Analytic operation counts for the denoiser U-Net of diffusion/network.cc, so the bench
// can turn a timed MotionModel::Step into achieved GFLOP/s.
//
// What is counted: every convolution and linear layer, a multiply-add being 2 FLOPs.
// What is not: biases, group norms, SiLU, FiLM application, masking, concatenation and
// the sampler update. Those are element-wise (O(C) per frame, against O(C^2) for the
// convolutions), so the count is a slight under-estimate and achieved GFLOP/s a slight
// under-statement of the machine's work.
//
// The architecture mirrored here (keep in sync with UNet1DImpl):
//   widths C, 1.5C, 2C at lengths L, L/2, L/4 (L = frames padded to a multiple of 4);
//   in_conv D->C (k3); per level blocks_per_level ResBlocks (conv k3 in->out, conv k3
//   out->out, 1x1 skip when in != out), then a stride-2 k3 downsample (not after the last);
//   two mid ResBlocks at 2C; up path from the coarsest level, whose first block takes the
//   down path's skip concatenated (in = ch + width), each level but the finest ending in a
//   k3 conv to the next finer width after nearest upsampling; out_conv C->D (k3).
//   Per sample (independent of length): the conditioning MLP (3E->2E->2E) and one FiLM
//   linear (2E -> 2*out) per ResBlock.
#pragma once

#include <cstdint>

#include "absl/status/statusor.h"
#include "diffusion/motion_model.h"

namespace walkgen {

struct DenoiserFlops {
  double per_frame = 0;   // FLOPs per padded frame of one sample, one forward
  double per_sample = 0;  // FLOPs per sample, one forward, independent of its length
  // Trainable parameters implied by the same walk over the layers (weights, biases, norm
  // affines, embeddings). Equal to MotionModel::info().parameters exactly when this walk
  // mirrors the real network, which is how the tests catch drift from network.cc.
  int64_t parameters = 0;
};

// InvalidArgument naming the field when feature_dim, base_channels, blocks_per_level or
// embed_dim is not positive. The middle width is base_channels * 3 / 2 rounded down, as in
// UNet1DImpl.
absl::StatusOr<DenoiserFlops> CountDenoiserFlops(const ModelConfig& config);

// FLOPs of one forward for one sample of `frames` frames (padded to a multiple of 4, as
// MotionModel::Step does), per-sample terms included. InvalidArgument for frames < 1.
absl::StatusOr<double> FlopsPerSampleStep(const ModelConfig& config, int frames);

// The length-proportional part per frame (CountDenoiserFlops().per_frame), the number the
// bench prints as "FLOPs per denoising step per frame".
absl::StatusOr<double> FlopsPerFramePerStep(const ModelConfig& config);

}  // namespace walkgen
