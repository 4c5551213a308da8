// What the denoiser network of network.h costs, for code that must not include LibTorch
// (the bench, its tests): the padded length it runs at, its operation count per forward and
// its parameter count. The counts are read from the network itself (CountDenoiserFlops
// builds a UNet1D for the config and walks its registered layers), so they cannot drift
// from network.cc.
#pragma once

#include <cstdint>

#include "absl/status/statusor.h"
#include "diffusion/motion_model.h"

namespace walkgen {

// Frames rounded up to what the U-Net needs (a multiple of 4). The trainer pads to this.
inline int PaddedLength(int frames) { return (frames + 3) / 4 * 4; }

// The length MotionModel::Step pads a pass to: a multiple of 8, coarser than the U-Net
// needs, so that traffic of mixed lengths meets half as many pass shapes, each of which makes
// oneDNN kernels the first time (15-35 ms a pass). With this and the larger plan cache
// (ChannelsLastConv1d::kMaxCachedPlans), passes of a new mix each of 1-16 walks of 2-8 s took
// 1.04x the time of the same passes with their shapes made, against 1.46x with multiples of 4
// and 1,024 plans (walkgen-bench --shape_mix_passes, bench/README.md, tenth session). A walk's
// bits do not depend on its padding.
inline int PassLength(int frames) { return (frames + 7) / 8 * 8; }

// Operation counts of one denoiser forward.
//
// What is counted: every convolution and linear layer, a multiply-add being 2 FLOPs (2 x the
// weight count per output frame for a Conv1d, 2 x the weight count per sample for a Linear).
// What is not: biases, group norms, SiLU, FiLM application, masking, concatenation, the
// timestep embedding and the sampler update. Those are element-wise (O(C) per frame,
// against O(C^2) for the convolutions), so the count is a slight under-estimate and
// achieved GFLOP/s a slight under-statement of the machine's work.
struct DenoiserFlops {
  double per_frame = 0;   // FLOPs per padded frame of one sample, one forward
  double per_sample = 0;  // FLOPs per sample, one forward, independent of its length
  int64_t parameters = 0;  // trainable parameters of the same network
};

// InvalidArgument naming the field when feature_dim, base_channels, blocks_per_level,
// embed_dim, num_contents or num_styles is not positive. Builds the network once (for the
// default config, a few MB and some milliseconds); LibTorch's global random generator is
// left as it was.
absl::StatusOr<DenoiserFlops> CountDenoiserFlops(const ModelConfig& config);

}  // namespace walkgen
