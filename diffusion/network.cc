#include "diffusion/network.h"

#include <atomic>
#include <cmath>
#include <mutex>
#include <stdexcept>
#include <utility>

#include "absl/container/inlined_vector.h"
#include "absl/strings/str_cat.h"
#include "diffusion/group_norm.h"

namespace walkgen {
namespace F = torch::nn::functional;

namespace {
std::atomic<bool> g_unpadded_fast_path{true};
std::atomic<bool> g_packed_convolutions{true};
std::atomic<bool> g_bf16_convolutions{false};
std::atomic<bool> g_parallel_group_norms{true};
std::atomic<bool> g_fused_film{true};
std::atomic<bool> g_fused_norm_silu{true};
std::atomic<bool> g_rows_per_thread{true};

std::atomic<bool> g_channels_last{true};

// h with padded frames zeroed; an undefined mask means the batch has no padding. The result
// keeps h's layout (TensorIterator orders the dimensions by the first operand's strides).
torch::Tensor Masked(const torch::Tensor& h, const torch::Tensor& mask) { return mask.defined() ? h * mask : h; }

// Whether h (B, C, L) is stored channels-last: as a dense (B, L, C), each frame's channels
// contiguous.
bool IsChannelsLast(const torch::Tensor& h) {
  if (h.dim() != 3 || h.size(1) < 2 || h.stride(1) != 1) return false;
  const int64_t C = h.size(1), L = h.size(2);
  return (L == 1 || h.stride(2) == C) && (h.size(0) == 1 || h.stride(0) == C * L);
}

torch::Tensor ToChannelsLast(const torch::Tensor& h) { return h.transpose(1, 2).contiguous().transpose(1, 2); }
}  // namespace

void SetChannelsLast(bool on) { g_channels_last.store(on); }

void SetUnpaddedFastPath(bool on) { g_unpadded_fast_path.store(on); }
void SetPackedConvolutions(bool on) { g_packed_convolutions.store(on); }
void SetParallelGroupNorms(bool on) { g_parallel_group_norms.store(on); }
void SetFusedFilm(bool on) { g_fused_film.store(on); }
void SetFusedNormSilu(bool on) { g_fused_norm_silu.store(on); }
void SetRowsPerThread(bool on) { g_rows_per_thread.store(on); }

absl::StatusOr<ConvPrecision> SetConvPrecision(ConvPrecision requested, absl::string_view field) {
  absl::StatusOr<ConvPrecision> p = ResolveConvPrecision(requested, CpuHasNativeBf16() && at::hasMKLDNN(), field);
  if (p.ok()) g_bf16_convolutions.store(*p == ConvPrecision::kBfloat16);
  return p;
}

absl::StatusOr<ConvPrecision> SetConvPrecisionFlag(absl::string_view value) {
  absl::StatusOr<ConvPrecision> requested = ParseConvPrecision(value, "--precision");
  if (!requested.ok()) return requested.status();
  return SetConvPrecision(*requested, "--precision");
}

ConvPrecision CurrentConvPrecision() {
  return g_bf16_convolutions.load() ? ConvPrecision::kBfloat16 : ConvPrecision::kFloat32;
}

namespace {
// Whether an inference forward of `x` through `weight` can take a packed oneDNN route.
// Inference tensors carry no version counter, so a packed copy of one could go stale.
bool PackedRouteUsable(const torch::Tensor& weight, const torch::Tensor& x, int64_t dim) {
  return g_packed_convolutions.load(std::memory_order_relaxed) && !torch::GradMode::is_enabled() &&
         at::hasMKLDNN() && at::globalContext().userEnabledMkldnn() && !weight.is_inference() && x.device().is_cpu() &&
         (x.scalar_type() == torch::kFloat32 || x.scalar_type() == torch::kBFloat16) && x.dim() == dim;
}

// Whether a channels-last activation may be handed to the next convolution as bf16 (the fused
// norm's output): only where that convolution takes the channels-last bf16 route.
bool Bf16ConvInputs() {
  return g_bf16_convolutions.load(std::memory_order_relaxed) && g_packed_convolutions.load(std::memory_order_relaxed) &&
         at::hasMKLDNN() && at::globalContext().userEnabledMkldnn();
}
}  // namespace

PackedWeight::Copy PackedWeight::Get(const torch::Tensor& weight, const torch::Tensor& bias, bool bf16, int layout,
                                     absl::FunctionRef<Copy(const torch::Tensor&, const torch::Tensor&)> pack) {
  std::lock_guard<std::mutex> lock(mu_);
  const void* from = weight.data_ptr();
  const uint32_t version = weight._version();
  if (!packed_ || from_ != from || version_ != version || bf16_ != bf16 || layout_ != layout) {
    copy_ = pack(weight.detach(), bias.defined() ? bias.detach() : bias);
    packed_ = true;
    from_ = from;
    version_ = version;
    bf16_ = bf16;
    layout_ = layout;
  }
  return copy_;
}

namespace {
enum WeightLayout : int { kBlockedWeights = 0, kChannelsLastConv = 1 };

torch::Tensor Rounded(const torch::Tensor& t, bool bf16) { return bf16 && t.defined() ? t.to(torch::kBFloat16) : t; }
}  // namespace

torch::Tensor PackedConv1dImpl::forward(const torch::Tensor& x) {
  const auto& o = options;
  const auto* padding = c10::get_if<torch::ExpandingArray<1>>(&o.padding());
  if (!PackedRouteUsable(weight, x, 3) || padding == nullptr ||
      !c10::holds_alternative<torch::enumtype::kZeros>(o.padding_mode()))
    return torch::nn::Conv1dImpl::forward(x.scalar_type() == torch::kBFloat16 ? x.to(torch::kFloat32) : x);
  const int64_t pad = (*padding)->front();
  const int64_t stride = o.stride()->front(), dilation = o.dilation()->front();
  const bool bf16 = g_bf16_convolutions.load(std::memory_order_relaxed);
  // A bf16 input is a fused norm's (Bf16ConvInputs), made for the channels-last bf16 route.
  if (x.scalar_type() == torch::kBFloat16 && !(bf16 && IsChannelsLast(x))) return forward(x.to(torch::kFloat32));
  if (IsChannelsLast(x)) {
    // oneDNN's own layout for these activations: no call reorders its input, output or weight
    // (diffusion/channels_last_conv.h).
    const PackedWeight::Copy w =
        packed_.Get(weight, bias, bf16, kChannelsLastConv, [&](const torch::Tensor& dense, const torch::Tensor& b) {
          const torch::Tensor wc = dense.contiguous(), bc = b.defined() ? b.contiguous() : b;
          absl::StatusOr<std::unique_ptr<ChannelsLastConv1d>> conv = ChannelsLastConv1d::Create(
              Conv1dShape{o.in_channels(), o.out_channels(), o.kernel_size()->front(), stride, pad, dilation,
                          o.groups()},
              wc.data_ptr<float>(), bc.defined() ? bc.data_ptr<float>() : nullptr, bf16);
          if (!conv.ok()) throw std::runtime_error(std::string(conv.status().message()));
          return PackedWeight::Copy{{}, {}, std::move(*conv)};
        });
    const int64_t B = x.size(0), L = x.size(2);
    torch::Tensor in = bf16 ? x.to(torch::kBFloat16) : x;
    if (!IsChannelsLast(in)) in = ToChannelsLast(in);
    torch::Tensor y =
        torch::empty({B, w.conv->shape().OutFrames(L), o.out_channels()}, x.options().dtype(torch::kFloat32));
    if (absl::Status s = w.conv->Run(in.data_ptr(), B, L, y.data_ptr<float>()); !s.ok())
      throw std::runtime_error(std::string(s.message()));
    return y.transpose(1, 2);
  }
  const PackedWeight::Copy w =
      packed_.Get(weight, bias, bf16, kBlockedWeights, [&](const torch::Tensor& dense, const torch::Tensor& b) {
        return PackedWeight::Copy{at::mkldnn_reorder_conv2d_weight(Rounded(dense, bf16).unsqueeze(2).to_mkldnn(),
                                                                   {0, pad}, {1, stride}, {1, dilation}, o.groups()),
                                  Rounded(b, bf16), {}};
      });
  // bf16 in, float out: the layers between the convolutions (group norm, SiLU, the skips)
  // stay float, so only the convolutions' inputs and weights are rounded.
  if (bf16)
    return at::mkldnn_convolution(x.unsqueeze(2).to(torch::kBFloat16), w.weight, w.bias, {0, pad}, {1, stride},
                                  {1, dilation}, o.groups())
        .squeeze(2)
        .to(torch::kFloat32);
  return at::mkldnn_convolution(x.unsqueeze(2), w.weight, w.bias, {0, pad}, {1, stride}, {1, dilation}, o.groups())
      .squeeze(2);
}

torch::Tensor PackedLinearImpl::forward(const torch::Tensor& x) {
  if (!PackedRouteUsable(weight, x, 2) || x.scalar_type() != torch::kFloat32) return torch::nn::LinearImpl::forward(x);
  const int64_t out = weight.size(0), in = weight.size(1);
  const PackedWeight::Copy w =
      packed_.Get(weight, bias, /*bf16=*/false, kBlockedWeights, [](const torch::Tensor& dense, const torch::Tensor& b) {
        return PackedWeight::Copy{
            at::mkldnn_reorder_conv2d_weight(dense.unsqueeze(2).unsqueeze(3).to_mkldnn(), {0, 0}, {1, 1}, {1, 1}, 1), b,
            {}};
      });
  return at::mkldnn_convolution(x.contiguous().view({x.size(0), in, 1, 1}), w.weight, w.bias, {0, 0}, {1, 1}, {1, 1},
                                1)
      .view({x.size(0), out});
}

MaskedGroupNormImpl::MaskedGroupNormImpl(int g, int channels) : groups(g) {
  weight = register_parameter("weight", torch::ones({channels}));
  bias = register_parameter("bias", torch::zeros({channels}));
}

namespace {
// Valid frames of each row of a (B, 1, L) mask of a prefix of ones; false if a row is not one.
bool PrefixLengths(const torch::Tensor& mask, int64_t L, absl::InlinedVector<int64_t, 64>* valid) {
  if (!mask.defined()) return true;
  if (mask.scalar_type() != torch::kFloat32 || mask.dim() != 3 || mask.size(2) != L) return false;
  const auto m = mask.accessor<float, 3>();
  for (int64_t b = 0; b < static_cast<int64_t>(valid->size()); ++b) {
    int64_t n = 0;
    while (n < L && m[b][0][n] > 0.5f) ++n;
    for (int64_t l = n; l < L; ++l)
      if (m[b][0][l] != 0.0f) return false;
    (*valid)[b] = n;
  }
  return true;
}

// Runs norm(begin, end) over `units` norm units of `values` each, split over the threads
// (SetParallelGroupNorms). Each unit is computed alone, so the split keeps the bits. A thread's
// share is at least ~64k values: below that (a batch of 1-4) forking the threads cost more than
// it saved (batch 1: 0.92x the time on one thread).
void SplitNorms(int64_t units, int64_t values, absl::FunctionRef<void(int64_t, int64_t)> norm) {
  if (g_parallel_group_norms.load(std::memory_order_relaxed)) {
    at::parallel_for(0, units, std::max<int64_t>(1, (int64_t{1} << 16) / std::max<int64_t>(1, values)),
                     [&](int64_t begin, int64_t end) { norm(begin, end); });
  } else {
    norm(0, units);
  }
}

// The inference norm (diffusion/group_norm.h) of x, with the FiLM rows where given; an
// undefined tensor where it does not apply (training, another dtype, a mask that is not a
// prefix of ones).
torch::Tensor InferenceGroupNorm(const MaskedGroupNormImpl& n, const torch::Tensor& x, const torch::Tensor& mask,
                                 const torch::Tensor& film_scale, const torch::Tensor& film_shift,
                                 NormOutput out = {}) {
  if (torch::GradMode::is_enabled() || !x.device().is_cpu() || x.scalar_type() != torch::kFloat32 || x.dim() != 3 ||
      n.weight.scalar_type() != torch::kFloat32 || n.bias.scalar_type() != torch::kFloat32)
    return {};
  const int64_t B = x.size(0), C = x.size(1), L = x.size(2), groups = n.groups;
  absl::InlinedVector<int64_t, 64> valid(B, L);  // no heap allocation per norm up to 64 rows
  if (!PrefixLengths(mask, L, &valid)) return {};
  torch::Tensor fs, ft;
  FilmRows film;
  if (film_scale.defined()) {
    if (film_scale.scalar_type() != torch::kFloat32 || film_shift.scalar_type() != torch::kFloat32 ||
        film_scale.numel() != B * C || film_shift.numel() != B * C)
      return {};
    fs = film_scale.contiguous();
    ft = film_shift.contiguous();
    film = FilmRows{fs.data_ptr<float>(), ft.data_ptr<float>()};
  }
  const torch::Tensor w = n.weight.contiguous(), b = n.bias.contiguous();
  const GroupNormShape shape{C, L, groups, 1e-5f};
  const float *wp = w.data_ptr<float>(), *bp = b.data_ptr<float>();
  if (IsChannelsLast(x)) {
    torch::Tensor y =
        torch::empty({B, L, C}, x.options().dtype(out.bf16 ? torch::kBFloat16 : torch::kFloat32)).transpose(1, 2);
    const float* xp = x.data_ptr<float>();
    void* yp = y.data_ptr();
    // One unit per sample: every group of it in one pass over its frames.
    SplitNorms(B, C * L, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i)
        GroupNormPrefixChannelsLast(shape, xp, wp, bp, i, valid[i], yp, film, out);
    });
    return y;
  }
  if (out.silu || out.bf16) return {};  // the plain layout's kernel writes the norm alone
  const torch::Tensor xc = x.contiguous();
  torch::Tensor y = torch::empty_like(xc);
  const float* xp = xc.data_ptr<float>();
  float* yp = y.data_ptr<float>();
  // One unit per (sample, group).
  SplitNorms(B * groups, C / groups * L, [&](int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i)
      GroupNormPrefix(shape, xp, wp, bp, i / groups, i % groups, valid[i / groups], yp, film);
  });
  return y;
}
}  // namespace

torch::Tensor MaskedGroupNormImpl::forward_film(const torch::Tensor& x, const torch::Tensor& mask,
                                                const torch::Tensor& scale, const torch::Tensor& shift) {
  if (g_fused_film.load(std::memory_order_relaxed)) {
    torch::Tensor y = InferenceGroupNorm(*this, x, mask, scale, shift);
    if (y.defined()) return y;
  }
  // The FiLM shift must not reach padding.
  return Masked(forward(x, mask) * (1 + scale.unsqueeze(-1)) + shift.unsqueeze(-1), mask);
}

torch::Tensor MaskedGroupNormImpl::forward_silu(const torch::Tensor& x, const torch::Tensor& mask,
                                                const torch::Tensor& scale, const torch::Tensor& shift) {
  const bool film = scale.defined();
  const bool fused = g_fused_norm_silu.load(std::memory_order_relaxed);
  const NormOutput out{true, Bf16ConvInputs()};
  if (fused && (!film || g_fused_film.load(std::memory_order_relaxed))) {
    torch::Tensor y = InferenceGroupNorm(*this, x, mask, scale, shift, out);
    if (y.defined()) return y;
  }
  torch::Tensor v = film ? forward_film(x, mask, scale, shift) : forward(x, mask);
  // FiLM apart (a lever that keeps the bits): SiLU in the fused pass's own arithmetic.
  if (fused && !torch::GradMode::is_enabled() && v.scalar_type() == torch::kFloat32 && IsChannelsLast(v)) {
    const auto dtype = out.bf16 ? torch::kBFloat16 : torch::kFloat32;
    torch::Tensor y = torch::empty({v.size(0), v.size(2), v.size(1)}, v.options().dtype(dtype)).transpose(1, 2);
    SiluValues(v.data_ptr<float>(), v.numel(), y.data_ptr(), out.bf16);
    return y;
  }
  return torch::silu(v);
}

torch::Tensor MaskedGroupNormImpl::forward(const torch::Tensor& x, const torch::Tensor& mask) {
  // Inference: each sample's statistics over its own valid frames, the same bits whatever its
  // batch mates' lengths (diffusion/group_norm.h).
  {
    torch::Tensor y = InferenceGroupNorm(*this, x, mask, {}, {});
    if (y.defined()) return y;
  }
  // Training. Nothing to mask: the fused kernel, one op instead of eleven.
  if (!mask.defined()) return F::group_norm(x, F::GroupNormFuncOptions(groups).weight(weight).bias(bias).eps(1e-5));
  const int64_t B = x.size(0), C = x.size(1), L = x.size(2);
  auto xg = x.contiguous().view({B, groups, C / groups, L});  // contiguous: channels-last input too
  auto m = mask.view({B, 1, 1, L});
  auto count = (m.sum({2, 3}, true) * (C / groups)).clamp_min(1.0);
  auto mean = (xg * m).sum({2, 3}, true) / count;
  auto centered = (xg - mean) * m;
  auto var = centered.pow(2).sum({2, 3}, true) / count;
  auto y = (centered * torch::rsqrt(var + 1e-5)).view({B, C, L});
  // Masked again after the affine part: its bias would otherwise make padded frames
  // non-zero and leak into the valid frames' convolutions.
  return (y * weight.view({1, C, 1}) + bias.view({1, C, 1})) * mask;
}

static int Groups(int channels) {
  for (int g : {32, 16, 8, 4, 2})
    if (channels % g == 0 && channels / g >= 4) return g;
  return 1;
}

ResBlockImpl::ResBlockImpl(int in, int out, int cond_dim) {
  norm1 = register_module("norm1", MaskedGroupNorm(Groups(in), in));
  conv1 = register_module("conv1", PackedConv1d(torch::nn::Conv1dOptions(in, out, 3).padding(1)));
  norm2 = register_module("norm2", MaskedGroupNorm(Groups(out), out));
  conv2 = register_module("conv2", PackedConv1d(torch::nn::Conv1dOptions(out, out, 3).padding(1)));
  film = register_module("film", PackedLinear(torch::nn::LinearOptions(cond_dim, 2 * out)));
  if (in != out) skip = register_module("skip", PackedConv1d(torch::nn::Conv1dOptions(in, out, 1)));
  // Start each block as (nearly) the identity: a standard trick that stabilises deep U-Nets.
  torch::NoGradGuard ng;
  conv2->weight.mul_(0.1);
  film->weight.zero_();
  film->bias.zero_();
}

torch::Tensor ResBlockImpl::forward(const torch::Tensor& x, const torch::Tensor& cond, const torch::Tensor& mask) {
  auto h = Masked(conv1(norm1->forward_silu(x, mask)), mask);
  auto ss = film(cond).chunk(2, 1);  // (B, out) each
  h = Masked(conv2(norm2->forward_silu(h, mask, ss[0], ss[1])), mask);
  auto s = skip ? skip(x) : x;
  return Masked(s + h, mask);
}

UNet1DImpl::UNet1DImpl(const ModelConfig& c) : config(c) {
  const int C = c.base_channels, E = c.embed_dim;
  widths = {C, C * 3 / 2, C * 2};
  // Records a length-dependent part with the frames it outputs per padded input frame.
  auto timed = [this](auto holder, double scale) {
    frame_scale.emplace_back(holder.ptr(), scale);
    return holder;
  };
  auto level_scale = [](size_t level) { return 1.0 / static_cast<double>(1 << level); };
  content_embed = register_module("content_embed", torch::nn::Embedding(c.num_contents + 1, E));
  style_embed = register_module("style_embed", torch::nn::Embedding(c.num_styles + 1, E));
  cond_mlp = register_module("cond_mlp", torch::nn::Sequential(PackedLinear(torch::nn::LinearOptions(3 * E, 2 * E)),
                                                               torch::nn::SiLU(),
                                                               PackedLinear(torch::nn::LinearOptions(2 * E, 2 * E))));
  const int cond_dim = 2 * E;
  in_conv = register_module(
      "in_conv", timed(PackedConv1d(torch::nn::Conv1dOptions(c.feature_dim, C, 3).padding(1)), level_scale(0)));
  down_blocks = register_module("down_blocks", torch::nn::ModuleList());
  up_blocks = register_module("up_blocks", torch::nn::ModuleList());
  downsamples = register_module("downsamples", torch::nn::ModuleList());
  upsamples = register_module("upsamples", torch::nn::ModuleList());
  int ch = C;
  for (size_t level = 0; level < widths.size(); ++level) {
    for (int b = 0; b < c.blocks_per_level; ++b) {
      down_blocks->push_back(timed(ResBlock(ch, widths[level], cond_dim), level_scale(level)));
      ch = widths[level];
    }
    if (level + 1 < widths.size())  // stride 2: its output is at the coarser level's length
      downsamples->push_back(
          timed(PackedConv1d(torch::nn::Conv1dOptions(ch, ch, 3).stride(2).padding(1)), level_scale(level + 1)));
  }
  const size_t coarsest = widths.size() - 1;
  mid1 = register_module("mid1", timed(ResBlock(ch, ch, cond_dim), level_scale(coarsest)));
  mid2 = register_module("mid2", timed(ResBlock(ch, ch, cond_dim), level_scale(coarsest)));
  for (int level = static_cast<int>(widths.size()) - 1; level >= 0; --level) {
    for (int b = 0; b < c.blocks_per_level; ++b) {
      // The first block of each level takes the skip connection from the down path.
      const int in = (b == 0) ? ch + widths[level] : ch;
      up_blocks->push_back(timed(ResBlock(in, widths[level], cond_dim), level_scale(level)));
      ch = widths[level];
    }
    if (level > 0)  // after nearest x2 upsampling: runs at the finer level's length
      upsamples->push_back(timed(PackedConv1d(torch::nn::Conv1dOptions(ch, widths[level - 1], 3).padding(1)),
                                 level_scale(level - 1)));
    if (level > 0) ch = widths[level - 1];
  }
  out_norm = register_module("out_norm", MaskedGroupNorm(Groups(ch), ch));
  out_conv = register_module(
      "out_conv", timed(PackedConv1d(torch::nn::Conv1dOptions(ch, c.feature_dim, 3).padding(1)), level_scale(0)));
  torch::NoGradGuard ng;
  out_conv->weight.zero_();
  out_conv->bias.zero_();
}

namespace {
// a and b (B, *, L) side by side in channels, in a's layout.
torch::Tensor CatChannels(const torch::Tensor& a, const torch::Tensor& b) {
  if (IsChannelsLast(a) && IsChannelsLast(b)) return torch::cat({a.transpose(1, 2), b.transpose(1, 2)}, 2).transpose(1, 2);
  return torch::cat({a, b}, 1);
}

// Each frame of h twice, cut to `frames` frames, in h's layout.
torch::Tensor UpsampleNearest2x(const torch::Tensor& h, int64_t frames) {
  if (IsChannelsLast(h)) {
    const int64_t B = h.size(0), C = h.size(1), L = h.size(2);
    return h.transpose(1, 2).unsqueeze(2).expand({B, L, 2, C}).reshape({B, 2 * L, C}).narrow(1, 0, frames)
        .contiguous()
        .transpose(1, 2);
  }
  return F::interpolate(h, F::InterpolateFuncOptions().scale_factor(std::vector<double>{2.0}).mode(torch::kNearest))
      .narrow(2, 0, frames);
}
}  // namespace

static torch::Tensor TimestepEmbedding(const torch::Tensor& t, int dim) {
  const int half = dim / 2;
  auto freqs = torch::exp(-std::log(10000.0) * torch::arange(half, torch::kFloat32) / half);
  auto args = t.to(torch::kFloat32).unsqueeze(1) * freqs.unsqueeze(0);
  return torch::cat({torch::sin(args), torch::cos(args)}, 1);
}

torch::Tensor UNet1DImpl::forward(const torch::Tensor& x, const torch::Tensor& t, const torch::Tensor& content,
                                  const torch::Tensor& style, const torch::Tensor& mask,
                                  const torch::Tensor& style_weights) {
  // A style mixture conditions on the weighted mean of the style embeddings; one-hot rows
  // give exactly the rows the lookup would (x * 1 and + 0 are exact), so batch mates that do
  // not mix are unaffected.
  const torch::Tensor s = style_weights.defined() ? style_weights.mm(style_embed->weight) : style_embed(style);
  auto cond = cond_mlp->forward(torch::cat({TimestepEmbedding(t, config.embed_dim), content_embed(content), s}, 1));
  cond = torch::silu(cond);

  // A batch without padding (every batch of one, and batches of equal lengths) needs no
  // masking at all: the undefined mask skips several hundred small elementwise ops per pass
  // (bench/README.md, "Single-request efficiency"). The group norms give the same bits either
  // way (GroupNormPrefix).
  const bool unpadded = g_unpadded_fast_path.load(std::memory_order_relaxed) && mask.min().item<float>() > 0.5f;
  std::vector<torch::Tensor> masks = {unpadded ? torch::Tensor() : mask};
  std::vector<torch::Tensor> skips;
  const bool channels_last = g_channels_last.load(std::memory_order_relaxed) && !torch::GradMode::is_enabled();
  auto h = Masked(in_conv(channels_last ? ToChannelsLast(x) : x), masks[0]);
  size_t bi = 0;
  const size_t levels = widths.size();
  for (size_t level = 0; level < levels; ++level) {
    const auto& m = masks[level];
    for (int b = 0; b < config.blocks_per_level; ++b) h = down_blocks[bi++]->as<ResBlock>()->forward(h, cond, m);
    skips.push_back(h);
    if (level + 1 < levels) {
      h = downsamples[level]->as<PackedConv1d>()->forward(h);
      // Frame j of the coarser level covers frames 2j and 2j+1; it is valid if 2j is.
      masks.push_back(unpadded ? torch::Tensor()
                               : masks[level].index({torch::indexing::Slice(), torch::indexing::Slice(),
                                                     torch::indexing::Slice(0, torch::indexing::None, 2)}));
      h = Masked(h, masks.back());
    }
  }
  h = mid1(h, cond, masks.back());
  h = mid2(h, cond, masks.back());
  bi = 0;
  size_t ui = 0;
  for (int level = static_cast<int>(levels) - 1; level >= 0; --level) {
    const auto& m = masks[level];
    for (int b = 0; b < config.blocks_per_level; ++b) {
      if (b == 0) h = CatChannels(h, skips[level]);
      h = up_blocks[bi++]->as<ResBlock>()->forward(h, cond, m);
    }
    if (level > 0) {
      const auto& finer = masks[level - 1];
      h = UpsampleNearest2x(h, skips[level - 1].size(2));
      h = Masked(upsamples[ui++]->as<PackedConv1d>()->forward(h), finer);
    }
  }
  return Masked(out_conv(out_norm->forward_silu(h, masks[0])), masks[0]).contiguous();
}

torch::Tensor ForwardRowsPerThread(UNet1DImpl& net, const torch::Tensor& x, const torch::Tensor& t,
                                   const torch::Tensor& content, const torch::Tensor& style, const torch::Tensor& mask,
                                   const torch::Tensor& style_weights) {
  const int64_t rows = x.size(0);
  const int64_t shares = std::min<int64_t>(at::get_num_threads(), rows);
  if (!g_rows_per_thread.load(std::memory_order_relaxed) || shares < 2 || torch::GradMode::is_enabled() ||
      at::in_parallel_region())
    return net.forward(x, t, content, style, mask, style_weights);
  absl::InlinedVector<torch::Tensor, 4> parts(shares);
  auto rows_of = [&](const torch::Tensor& v, int64_t begin, int64_t n) { return v.defined() ? v.narrow(0, begin, n) : v; };
  // Inside the parallel region every LibTorch op, and oneDNN, runs on the calling thread alone.
  at::parallel_for(0, shares, 1, [&](int64_t first, int64_t last) {
    c10::InferenceMode guard;  // thread-local: the team's other threads do not inherit it
    for (int64_t k = first; k < last; ++k) {
      const int64_t begin = rows * k / shares, n = rows * (k + 1) / shares - begin;
      parts[k] = net.forward(rows_of(x, begin, n), rows_of(t, begin, n), rows_of(content, begin, n),
                             rows_of(style, begin, n), rows_of(mask, begin, n), rows_of(style_weights, begin, n));
    }
  });
  return torch::cat(at::TensorList(parts.data(), parts.size()), 0);
}

NoiseSchedule::NoiseSchedule(int steps) : T(steps) {
  auto f = [&](double t) {
    const double s = 0.008;
    const double c = std::cos((t / T + s) / (1 + s) * M_PI / 2);
    return c * c;
  };
  beta.resize(T);
  alpha_bar.resize(T);
  double prod = 1.0;
  for (int t = 0; t < T; ++t) {
    beta[t] = std::min(1.0 - f(t + 1) / f(t), 0.999);
    prod *= 1.0 - beta[t];
    alpha_bar[t] = prod;
  }
}

int64_t CountParameters(torch::nn::Module& m) {
  int64_t n = 0;
  for (const auto& p : m.parameters()) n += p.numel();
  return n;
}

absl::StatusOr<DenoiserFlops> CountDenoiserFlops(const ModelConfig& c) {
  for (auto [field, value] : {std::pair<const char*, int>{"feature_dim", c.feature_dim},
                              {"base_channels", c.base_channels},
                              {"blocks_per_level", c.blocks_per_level},
                              {"embed_dim", c.embed_dim},
                              {"num_contents", c.num_contents},
                              {"num_styles", c.num_styles}}) {
    if (value <= 0) return absl::InvalidArgumentError(absl::StrCat(field, ": must be > 0, got ", value));
  }
  // Building the network draws its initial weights from LibTorch's global generator; put its
  // state back so that counting leaves every later draw as it would have been.
  at::Generator gen = at::detail::getDefaultCPUGenerator();
  torch::Tensor rng_state;
  {
    std::lock_guard<std::mutex> lock(gen.mutex());
    rng_state = gen.get_state();
  }
  UNet1D net(c);
  {
    std::lock_guard<std::mutex> lock(gen.mutex());
    gen.set_state(rng_state);
  }

  DenoiserFlops f;
  f.parameters = CountParameters(*net);
  // Linear layers (the conditioning MLP, each block's FiLM) run once per sample.
  int64_t convs = 0;
  for (const auto& m : net->modules(/*include_self=*/false)) {
    if (const auto* linear = m->as<torch::nn::Linear>()) f.per_sample += 2.0 * linear->weight.numel();
    if (m->as<torch::nn::Conv1d>() != nullptr) ++convs;
  }
  // Convolutions run once per output frame, at the length recorded for their part.
  int64_t counted = 0;
  for (const auto& [part, scale] : net->frame_scale) {
    for (const auto& m : part->modules(/*include_self=*/true)) {
      if (const auto* conv = m->as<torch::nn::Conv1d>()) {
        f.per_frame += 2.0 * conv->weight.numel() * scale;
        ++counted;
      }
    }
  }
  if (counted != convs)
    return absl::InternalError(absl::StrCat("CountDenoiserFlops: ", convs - counted,
                                            " convolutions of UNet1D have no recorded length (frame_scale)"));
  return f;
}

}  // namespace walkgen
