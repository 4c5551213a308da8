// The denoiser (x0-predicting, so eps_theta(x_t, t, c, s) follows): a 1D-convolution U-Net over time with FiLM
// conditioning, and the cosine noise schedule. Internal to diffusion/ (includes LibTorch; what
// the network costs, and PaddedLength, are in network_cost.h for code without LibTorch).
//
// Why a conv U-Net: it is translation-equivariant in time, so it generalises from 48-160
// frame training windows to 16-600 frame requests, and convolutions run through oneDNN at
// 130-260 GFLOP/s on this CPU, far above what attention over 600 frames would get.
//
// Exact masking: samples of different lengths share one forward. Every layer zeroes frames
// past a sample's length, and the group norms take their statistics over valid frames only,
// so a sample's output does not depend on how far it was padded (float rounding aside).
#pragma once

#include <cstdint>
#include <memory>
#include <mutex>
#include <utility>
#include <vector>

#include "absl/functional/function_ref.h"
#include "diffusion/channels_last_conv.h"
#include "diffusion/motion_model.h"
#include "diffusion/network_cost.h"
#include "libtorch/torch_includes.h"

namespace walkgen {

// A oneDNN copy of a module's weight (and bias), made on first use and remade when the
// weight changes (an optimiser step, a load: its storage or version counter) or the precision
// asked for does. Thread-safe.
class PackedWeight {
 public:
  struct Copy {
    torch::Tensor weight, bias;
    std::shared_ptr<ChannelsLastConv1d> conv;  // or a channels-last convolution holding both
  };
  // `pack` turns the detached float weight and bias into oneDNN's layout, in bf16 where asked;
  // `layout` names which of its caller's layouts, so that a change remakes the copy.
  // A FunctionRef: every inference convolution calls Get, and a std::function of its
  // capturing lambda would be a heap allocation per call.
  Copy Get(const torch::Tensor& weight, const torch::Tensor& bias, bool bf16, int layout,
           absl::FunctionRef<Copy(const torch::Tensor&, const torch::Tensor&)> pack);

 private:
  std::mutex mu_;
  Copy copy_;
  bool packed_ = false;
  const void* from_ = nullptr;
  uint32_t version_ = 0;
  bool bf16_ = false;
  int layout_ = 0;
};

// A Conv1d whose inference forward runs oneDNN on weights reordered once into its blocked
// layout, instead of LibTorch's per-call choice: channels-last input (SetChannelsLast, the
// default) through ChannelsLastConv1d, whose primitives read and write that layout and whose
// bf16 convolutions write float; plain input through LibTorch's oneDNN call. At batch 1,
// LibTorch sends every convolution whose input has <= 20480 elements (all of walkgen's but the
// widest) to its im2col + BLAS path, and oneDNN calls reorder the weights on every call;
// together that ran the batch-1 convolutions at 75-100 GFLOP/s against 150-170 with packed
// weights (bench/README.md, 2026-12-22). Training (grad mode) takes the ordinary path. The
// parameter names are Conv1d's, so model files are unchanged. With bf16 convolutions
// (SetConvPrecision) the copy is bfloat16.
struct PackedConv1dImpl : torch::nn::Conv1dImpl {
  explicit PackedConv1dImpl(const torch::nn::Conv1dOptions& options) : torch::nn::Conv1dImpl(options) {}
  torch::Tensor forward(const torch::Tensor& x);

 private:
  PackedWeight packed_;
};
TORCH_MODULE(PackedConv1d);

// A Linear whose inference forward is a 1x1 oneDNN convolution over the rows as its
// minibatch, always in float. Not for speed: a row's result must not depend on how many rows
// share the call, or a seed would give one walk alone and another among batch mates. OpenBLAS's
// sgemm changes its kernel with the row count (rows of 16-row products differed from the
// 1-row product in the last bits, and bf16 convolutions downstream turned that into walks
// 17 cm apart), while oneDNN's minibatch loop gives every row the same arithmetic. Parameter
// names are Linear's.
struct PackedLinearImpl : torch::nn::LinearImpl {
  explicit PackedLinearImpl(const torch::nn::LinearOptions& options) : torch::nn::LinearImpl(options) {}
  torch::Tensor forward(const torch::Tensor& x);

 private:
  PackedWeight packed_;
};
TORCH_MODULE(PackedLinear);

// Group norm whose statistics ignore masked frames. x: (B, C, L), mask: (B, 1, L).
struct MaskedGroupNormImpl : torch::nn::Module {
  MaskedGroupNormImpl(int groups, int channels);
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& mask);
  // The norm followed by a FiLM, y * (1 + scale) + shift, with scale and shift (B, C): in
  // inference in the norm's own pass (FilmRows), the same bits as the ops one by one.
  torch::Tensor forward_film(const torch::Tensor& x, const torch::Tensor& mask, const torch::Tensor& scale,
                             const torch::Tensor& shift);
  // SiLU of the norm (with the FiLM where scale and shift are given), what every norm of the
  // denoiser feeds into a convolution. In channels-last inference one pass writes it, in bf16
  // where the convolutions take bf16 (SetFusedNormSilu); else the ops one by one.
  torch::Tensor forward_silu(const torch::Tensor& x, const torch::Tensor& mask, const torch::Tensor& scale = {},
                             const torch::Tensor& shift = {});
  int groups;
  torch::Tensor weight, bias;
};
TORCH_MODULE(MaskedGroupNorm);

// GN -> SiLU -> conv -> GN with FiLM (scale, shift from the condition) -> SiLU -> conv, plus
// a skip projection.
struct ResBlockImpl : torch::nn::Module {
  ResBlockImpl(int in, int out, int cond_dim);
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& cond, const torch::Tensor& mask);
  MaskedGroupNorm norm1{nullptr}, norm2{nullptr};
  PackedConv1d conv1{nullptr}, conv2{nullptr}, skip{nullptr};
  PackedLinear film{nullptr};
};
TORCH_MODULE(ResBlock);

struct UNet1DImpl : torch::nn::Module {
  explicit UNet1DImpl(const ModelConfig& config);
  // x: (B, D, L) noisy normalised features; t: (B) int64 step indices in [0, T);
  // content, style: (B) int64, with num_contents / num_styles meaning "null" (dropped);
  // mask: (B, 1, L) 1 for valid frames. L must be a multiple of 4. Returns the predicted
  // clean motion x0 (normalised), (B, D, L); the sampler derives eps from it. style_weights,
  // if defined: (B, num_styles + 1) float rows used instead of `style` (style mixtures).
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& t, const torch::Tensor& content,
                        const torch::Tensor& style, const torch::Tensor& mask,
                        const torch::Tensor& style_weights = {});

  ModelConfig config;
  torch::nn::Embedding content_embed{nullptr}, style_embed{nullptr};
  torch::nn::Sequential cond_mlp{nullptr};
  PackedConv1d in_conv{nullptr}, out_conv{nullptr};
  torch::nn::ModuleList down_blocks{nullptr}, up_blocks{nullptr}, downsamples{nullptr}, upsamples{nullptr};
  ResBlock mid1{nullptr}, mid2{nullptr};
  MaskedGroupNorm out_norm{nullptr};
  std::vector<int> widths;
  // Every length-dependent part as the constructor registers it (in_conv, each ResBlock,
  // each down/upsample conv, out_conv), with the frames it outputs per padded input frame
  // (1, 1/2, 1/4 by level). CountDenoiserFlops walks these to count the convolutions at the
  // lengths they run at.
  std::vector<std::pair<std::shared_ptr<torch::nn::Module>, double>> frame_scale;
};
TORCH_MODULE(UNet1D);

// The network's inference forward with the batch's rows shared out between the compute
// threads: each thread runs its own contiguous share of the rows through the whole network on
// one core, instead of both threads working on every layer of the whole batch. Why: between the
// convolutions a pass is a few hundred small ops, each a fork and join of the OpenMP team (the
// profile of a 16-client run had the threads waiting in libgomp for 18% of the CPU), and
// LibTorch's dispatch of those ops ran on one thread while the other waited. A row's result
// does not depend on its batch mates (every layer is per row), so the shares give the same bits
// as one forward. Batches with fewer rows than threads, and grad mode, take one forward.
torch::Tensor ForwardRowsPerThread(UNet1DImpl& net, const torch::Tensor& x, const torch::Tensor& t,
                                   const torch::Tensor& content, const torch::Tensor& style, const torch::Tensor& mask,
                                   const torch::Tensor& style_weights = {});

// Cosine schedule (Nichol & Dhariwal 2021) with T steps: betas clipped at 0.999.
struct NoiseSchedule {
  explicit NoiseSchedule(int T);
  int T;
  std::vector<double> beta, alpha_bar;  // index t = 0..T-1; alpha_bar[t] = prod_{s<=t} (1 - beta[s])
  double AlphaBarPrev(int t) const { return t > 0 ? alpha_bar[t - 1] : 1.0; }
};

// Number of trainable parameters.
int64_t CountParameters(torch::nn::Module& m);

}  // namespace walkgen
