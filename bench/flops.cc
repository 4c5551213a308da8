#include "bench/flops.h"

#include <string>
#include <utility>

#include "absl/strings/str_cat.h"

namespace walkgen {
namespace {

// MotionModel::Step pads to a multiple of 4 (PaddedLength in diffusion/network.h, which
// this library cannot include because it pulls in LibTorch).
int Padded(int frames) { return (frames + 3) / 4 * 4; }

absl::Status Positive(const char* field, int value) {
  if (value > 0) return absl::OkStatus();
  return absl::InvalidArgumentError(absl::StrCat(field, ": must be > 0, got ", value));
}

// Accumulates the layers of one forward.
class Walk {
 public:
  explicit Walk(double cond_dim) : cond_dim_(cond_dim) {}

  // Conv1d in -> out, kernel k, producing `len` frames per padded input frame.
  void Conv(double in, double out, double k, double len) {
    f_.per_frame += 2.0 * in * out * k * len;
    f_.parameters += static_cast<int64_t>(in * out * k + out);
  }
  // Linear in -> out, once per sample.
  void Linear(double in, double out) {
    f_.per_sample += 2.0 * in * out;
    f_.parameters += static_cast<int64_t>(in * out + out);
  }
  void Norm(double channels) { f_.parameters += static_cast<int64_t>(2 * channels); }
  void Embedding(double rows, double dim) { f_.parameters += static_cast<int64_t>(rows * dim); }

  // ResBlock: GN, conv k3 in->out, FiLM linear cond->2*out, GN, conv k3 out->out, and a
  // 1x1 skip projection when the widths differ.
  void Block(double in, double out, double len) {
    Norm(in);
    Conv(in, out, 3, len);
    Norm(out);
    Conv(out, out, 3, len);
    Linear(cond_dim_, 2 * out);
    if (in != out) Conv(in, out, 1, len);
  }

  const DenoiserFlops& result() const { return f_; }

 private:
  const double cond_dim_;
  DenoiserFlops f_;
};

}  // namespace

absl::StatusOr<DenoiserFlops> CountDenoiserFlops(const ModelConfig& c) {
  for (auto [field, value] : {std::pair<const char*, int>{"feature_dim", c.feature_dim},
                              {"base_channels", c.base_channels},
                              {"blocks_per_level", c.blocks_per_level},
                              {"embed_dim", c.embed_dim},
                              {"num_contents", c.num_contents},
                              {"num_styles", c.num_styles}}) {
    absl::Status s = Positive(field, value);
    if (!s.ok()) return s;
  }
  const double D = c.feature_dim, E = c.embed_dim;
  const double w[3] = {static_cast<double>(c.base_channels), static_cast<double>(c.base_channels * 3 / 2),
                       static_cast<double>(c.base_channels * 2)};
  const double len[3] = {1.0, 0.5, 0.25};  // level length relative to the padded length
  Walk walk(2 * E);

  // Conditioning: embeddings (with a "null" row each) and the MLP 3E -> 2E -> 2E.
  walk.Embedding(c.num_contents + 1, E);
  walk.Embedding(c.num_styles + 1, E);
  walk.Linear(3 * E, 2 * E);
  walk.Linear(2 * E, 2 * E);

  walk.Conv(D, w[0], 3, len[0]);  // in_conv
  double ch = w[0];
  for (int level = 0; level < 3; ++level) {
    for (int b = 0; b < c.blocks_per_level; ++b) {
      walk.Block(ch, w[level], len[level]);
      ch = w[level];
    }
    if (level < 2) walk.Conv(ch, ch, 3, len[level + 1]);  // stride 2: output at the coarser length
  }
  walk.Block(ch, ch, len[2]);  // mid1
  walk.Block(ch, ch, len[2]);  // mid2
  for (int level = 2; level >= 0; --level) {
    for (int b = 0; b < c.blocks_per_level; ++b) {
      walk.Block(b == 0 ? ch + w[level] : ch, w[level], len[level]);  // the first takes the skip
      ch = w[level];
    }
    if (level > 0) {  // nearest x2, then k3 conv to the finer width at the finer length
      walk.Conv(ch, w[level - 1], 3, len[level - 1]);
      ch = w[level - 1];
    }
  }
  walk.Norm(ch);              // out_norm
  walk.Conv(ch, D, 3, len[0]);  // out_conv
  return walk.result();
}

absl::StatusOr<double> FlopsPerSampleStep(const ModelConfig& config, int frames) {
  if (frames < 1) return absl::InvalidArgumentError(absl::StrCat("frames: must be >= 1, got ", frames));
  absl::StatusOr<DenoiserFlops> f = CountDenoiserFlops(config);
  if (!f.ok()) return f.status();
  return f->per_frame * Padded(frames) + f->per_sample;
}

absl::StatusOr<double> FlopsPerFramePerStep(const ModelConfig& config) {
  absl::StatusOr<DenoiserFlops> f = CountDenoiserFlops(config);
  if (!f.ok()) return f.status();
  return f->per_frame;
}

}  // namespace walkgen
