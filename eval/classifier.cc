#include "eval/classifier.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <map>
#include <random>

#include "absl/strings/str_cat.h"
#include "libtorch/torch_includes.h"

namespace walkgen::eval {

namespace {
constexpr char kFormat[] = "walkgen-classifier";
constexpr int64_t kFormatVersion = 1;
constexpr int kDilations[] = {1, 2, 4, 8};  // receptive field 61 frames, about two steps
constexpr int kKernel = 5;
constexpr int kClassifyBatch = 64;

// Masked dilated convolutions -> average pool over valid frames -> linear embedding ->
// ReLU -> two linear heads. Frames past a motion's length are zeroed after every layer, so
// padding never leaks into the pooled features.
struct ClassifierNetImpl : torch::nn::Module {
  ClassifierNetImpl(int dim, int contents, int styles) {
    int in = dim;
    for (size_t i = 0; i < std::size(kDilations); ++i) {
      const int d = kDilations[i];
      convs.push_back(register_module(
          absl::StrCat("conv", i),
          torch::nn::Conv1d(torch::nn::Conv1dOptions(in, MotionClassifier::kWidth, kKernel).dilation(d).padding(2 * d))));
      in = MotionClassifier::kWidth;
    }
    embed = register_module("embed", torch::nn::Linear(MotionClassifier::kWidth, MotionClassifier::kEmbeddingDim));
    dropout = register_module("dropout", torch::nn::Dropout(0.2));
    content_head = register_module("content_head", torch::nn::Linear(MotionClassifier::kEmbeddingDim, contents));
    style_head = register_module("style_head", torch::nn::Linear(MotionClassifier::kEmbeddingDim, styles));
  }

  // x: (B, D, L) normalised features, mask: (B, 1, L). Returns (B, kEmbeddingDim).
  torch::Tensor Embed(const torch::Tensor& x, const torch::Tensor& mask) {
    torch::Tensor h = x * mask;
    for (auto& conv : convs) h = torch::relu(conv->forward(h)) * mask;
    const torch::Tensor pooled = h.sum(2) / mask.sum(2).clamp_min(1.0);
    return embed->forward(pooled);
  }
  std::pair<torch::Tensor, torch::Tensor> Heads(const torch::Tensor& embedding) {
    const torch::Tensor a = dropout->forward(torch::relu(embedding));
    return {content_head->forward(a), style_head->forward(a)};
  }

  std::vector<torch::nn::Conv1d> convs;
  torch::nn::Linear embed{nullptr}, content_head{nullptr}, style_head{nullptr};
  torch::nn::Dropout dropout{nullptr};
};
TORCH_MODULE(ClassifierNet);

}  // namespace

struct MotionClassifier::Impl {
  int dim = 0, contents = 0, styles = 0, steps = 0;
  std::string key;
  NormStats stats;
  ClassifierNet net{nullptr};

  // Packs frames [start, start + frames) of each motion, normalised, into (B, D, L) plus
  // its mask.
  void Pack(const std::vector<const Features*>& motions, const std::vector<int>& starts,
            const std::vector<int>& lengths, torch::Tensor* x, torch::Tensor* mask) const {
    const int64_t B = static_cast<int64_t>(motions.size());
    const int L = *std::max_element(lengths.begin(), lengths.end());
    *x = torch::zeros({B, L, dim});
    *mask = torch::zeros({B, 1, L});
    auto xa = x->accessor<float, 3>();
    auto ma = mask->accessor<float, 3>();
    for (int64_t b = 0; b < B; ++b) {
      for (int f = 0; f < lengths[b]; ++f) {
        const float* row = motions[b]->Row(starts[b] + f);
        for (int k = 0; k < dim; ++k) xa[b][f][k] = (row[k] - stats.mean[k]) / stats.std[k];
        ma[b][0][f] = 1.0f;
      }
    }
    *x = x->permute({0, 2, 1}).contiguous();
  }
};

MotionClassifier::MotionClassifier(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
MotionClassifier::~MotionClassifier() = default;
int MotionClassifier::feature_dim() const { return impl_->dim; }
int MotionClassifier::num_contents() const { return impl_->contents; }
int MotionClassifier::num_styles() const { return impl_->styles; }
int MotionClassifier::trained_steps() const { return impl_->steps; }
const std::string& MotionClassifier::key() const { return impl_->key; }

absl::StatusOr<std::unique_ptr<MotionClassifier>> MotionClassifier::Train(
    const std::vector<ClipFeatures>& clips, const std::vector<int>& pool, int num_contents, int num_styles,
    const ClassifierOptions& o, const std::function<void(int, double)>& progress) {
  Labels labels;
  for (int i : pool) {
    if (i < 0 || i >= static_cast<int>(clips.size())) return absl::InvalidArgumentError("classifier: pool index out of range");
    labels.content.push_back(clips[i].info.content);
    labels.style.push_back(clips[i].info.style);
  }
  return Train(clips, pool, labels, num_contents, num_styles, o, progress);
}

absl::StatusOr<std::unique_ptr<MotionClassifier>> MotionClassifier::Train(
    const std::vector<ClipFeatures>& clips, const std::vector<int>& pool, const Labels& labels, int num_contents,
    int num_styles, const ClassifierOptions& o, const std::function<void(int, double)>& progress) {
  if (pool.empty()) return absl::InvalidArgumentError("classifier: no training clips");
  if (labels.content.size() != pool.size() || labels.style.size() != pool.size())
    return absl::InvalidArgumentError("classifier: one content and one style label per pool clip");
  if (num_contents < 1 || num_styles < 1) return absl::InvalidArgumentError("classifier: need at least one class per head");
  if (o.steps < 1 || o.batch < 1 || o.window_min < 1 || o.window_max < o.window_min || !(o.lr > 0))
    return absl::InvalidArgumentError("classifier: steps, batch, lr must be positive and window_min <= window_max");
  // Clips grouped by style: each window first draws a style uniformly, so the nine styles
  // that only dataset-1 has (5 clips each, against ~90 per dataset-2 style) are learnt too.
  std::map<int, std::vector<int>> by_style;
  std::map<int, std::pair<int, int>> label_of;  // clip -> (content, style)
  for (int i : pool)
    if (i < 0 || i >= static_cast<int>(clips.size())) return absl::InvalidArgumentError("classifier: pool index out of range");
  const int dim = clips[pool[0]].features.dim;
  std::vector<const Features*> feats;
  for (size_t k = 0; k < pool.size(); ++k) {
    const int i = pool[k];
    const ClipInfo& info = clips[i].info;
    const int content = labels.content[k], style = labels.style[k];
    if (content < 0 || content >= num_contents || style < 0 || style >= num_styles)
      return absl::InvalidArgumentError(absl::StrCat("classifier: clip ", info.name, " has labels out of range"));
    if (clips[i].features.dim != dim || clips[i].features.num_frames < 1)
      return absl::InvalidArgumentError(absl::StrCat("classifier: clip ", info.name, " has a different feature size"));
    const auto [it, inserted] = label_of.emplace(i, std::make_pair(content, style));
    if (!inserted) {
      if (it->second != std::make_pair(content, style))
        return absl::InvalidArgumentError(absl::StrCat("classifier: clip ", info.name, " is given two labels"));
      continue;
    }
    by_style[style].push_back(i);
    feats.push_back(&clips[i].features);
  }
  std::vector<int> styles;
  for (const auto& [s, members] : by_style) styles.push_back(s);

  auto impl = std::make_unique<Impl>();
  impl->dim = dim;
  impl->contents = num_contents;
  impl->styles = num_styles;
  impl->steps = o.steps;
  impl->stats = NormStats::Compute(feats);
  try {
    torch::manual_seed(o.seed);
    impl->net = ClassifierNet(dim, num_contents, num_styles);
    impl->net->train();
    torch::optim::Adam opt(impl->net->parameters(), torch::optim::AdamOptions(o.lr));
    std::mt19937_64 rng(o.seed);
    std::uniform_int_distribution<int> pick_len(o.window_min, o.window_max);
    std::uniform_int_distribution<size_t> pick_style(0, styles.size() - 1);
    double loss_sum = 0;
    int loss_count = 0;
    for (int step = 1; step <= o.steps; ++step) {
      // Constant rate for the first half, then linear decay to 10%.
      const double frac = static_cast<double>(step) / o.steps;
      const double lr = o.lr * (frac < 0.5 ? 1.0 : std::max(0.1, 2.0 * (1.0 - frac)));
      for (auto& group : opt.param_groups()) static_cast<torch::optim::AdamOptions&>(group.options()).lr(lr);
      const int length = pick_len(rng);
      std::vector<const Features*> motions;
      std::vector<int> starts, lengths;
      std::vector<int64_t> c_labels, s_labels;
      for (int b = 0; b < o.batch; ++b) {
        const std::vector<int>& members = by_style[styles[pick_style(rng)]];
        const Window w = SampleWindow(clips, members, length, &rng);
        motions.push_back(&clips[w.clip].features);
        starts.push_back(w.start);
        lengths.push_back(w.valid_frames);
        const std::pair<int, int>& label = label_of.at(w.clip);
        c_labels.push_back(label.first);
        s_labels.push_back(label.second);
      }
      torch::Tensor x, mask;
      impl->Pack(motions, starts, lengths, &x, &mask);
      auto [c_logits, s_logits] = impl->net->Heads(impl->net->Embed(x, mask));
      torch::Tensor loss = torch::nn::functional::cross_entropy(c_logits, torch::tensor(c_labels)) +
                           torch::nn::functional::cross_entropy(s_logits, torch::tensor(s_labels));
      opt.zero_grad();
      loss.backward();
      opt.step();
      loss_sum += loss.item<double>();
      ++loss_count;
      if (progress && (step % std::max(1, o.log_every) == 0 || step == o.steps)) {
        progress(step, loss_sum / loss_count);
        loss_sum = 0;
        loss_count = 0;
      }
    }
    impl->net->eval();
  } catch (const std::exception& e) {
    std::string what = e.what();
    return absl::InternalError(absl::StrCat("classifier training failed: ", what.substr(0, what.find('\n'))));
  }
  return std::unique_ptr<MotionClassifier>(new MotionClassifier(std::move(impl)));
}

absl::Status MotionClassifier::Save(const std::string& path, const std::string& key) const {
  try {
    torch::serialize::OutputArchive ar;
    ar.write("format", c10::IValue(std::string(kFormat)));
    ar.write("format_version", c10::IValue(kFormatVersion));
    // Optional (files without it read as ""), so version 1 files stay readable.
    if (!key.empty()) ar.write("key", c10::IValue(key));
    ar.write("shape", torch::tensor(std::vector<int64_t>{impl_->dim, impl_->contents, impl_->styles, kEmbeddingDim,
                                                         kWidth, impl_->steps}));
    ar.write("mean", torch::tensor(impl_->stats.mean));
    ar.write("std", torch::tensor(impl_->stats.std));
    torch::serialize::OutputArchive weights;
    impl_->net->save(weights);
    ar.write("model", weights);
    // Write to a temporary name and rename, so a reader never sees half a file.
    const std::string tmp = path + ".tmp";
    ar.save_to(tmp);
    std::error_code ec;
    std::filesystem::rename(tmp, path, ec);
    if (ec) return absl::InternalError(absl::StrCat("saving classifier to ", path, " failed: ", ec.message()));
  } catch (const std::exception& e) {
    std::string what = e.what();
    return absl::InternalError(absl::StrCat("saving classifier to ", path, " failed: ", what.substr(0, what.find('\n'))));
  }
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<MotionClassifier>> MotionClassifier::Load(const std::string& path) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec))
    return absl::NotFoundError(absl::StrCat("classifier file '", path, "' does not exist"));
  auto impl = std::make_unique<Impl>();
  try {
    torch::serialize::InputArchive ar;
    ar.load_from(path);
    c10::IValue v;
    if (!ar.try_read("format", v) || !v.isString() || v.toStringRef() != kFormat)
      return absl::InvalidArgumentError(absl::StrCat("'", path, "' is not a walkgen classifier file"));
    if (!ar.try_read("format_version", v) || !v.isInt() || v.toInt() != kFormatVersion)
      return absl::InvalidArgumentError(absl::StrCat("'", path, "': unsupported classifier format version"));
    if (ar.try_read("key", v) && v.isString()) impl->key = v.toStringRef();
    torch::Tensor shape, mean, std;
    ar.read("shape", shape);
    if (shape.numel() != 6) return absl::InvalidArgumentError(absl::StrCat("'", path, "': bad shape record"));
    shape = shape.to(torch::kInt64);
    impl->dim = shape[0].item<int>();
    impl->contents = shape[1].item<int>();
    impl->styles = shape[2].item<int>();
    impl->steps = shape[5].item<int>();
    if (shape[3].item<int>() != kEmbeddingDim || shape[4].item<int>() != kWidth)
      return absl::InvalidArgumentError(absl::StrCat("'", path, "' was written for another classifier architecture"));
    if (impl->dim <= 0 || impl->dim > 100000 || impl->contents <= 0 || impl->contents > 1000 || impl->styles <= 0 ||
        impl->styles > 1000)
      return absl::InvalidArgumentError(absl::StrCat("'", path, "': shape out of range"));
    ar.read("mean", mean);
    ar.read("std", std);
    if (mean.numel() != impl->dim || std.numel() != impl->dim)
      return absl::InvalidArgumentError(absl::StrCat("'", path, "': normalisation statistics do not match"));
    mean = mean.to(torch::kFloat32).contiguous();
    std = std.to(torch::kFloat32).contiguous();
    impl->stats.mean.assign(mean.data_ptr<float>(), mean.data_ptr<float>() + impl->dim);
    impl->stats.std.assign(std.data_ptr<float>(), std.data_ptr<float>() + impl->dim);
    impl->net = ClassifierNet(impl->dim, impl->contents, impl->styles);
    torch::serialize::InputArchive weights;
    ar.read("model", weights);
    impl->net->load(weights);
    impl->net->eval();
  } catch (const std::exception& e) {
    std::string what = e.what();
    return absl::InvalidArgumentError(absl::StrCat("'", path, "' is truncated, corrupt or not a classifier file: ",
                                                   what.substr(0, what.find('\n'))));
  }
  return std::unique_ptr<MotionClassifier>(new MotionClassifier(std::move(impl)));
}

absl::StatusOr<std::vector<Classification>> MotionClassifier::Classify(const std::vector<const Features*>& motions) const {
  for (const Features* m : motions) {
    if (m == nullptr || m->dim != impl_->dim)
      return absl::InvalidArgumentError(absl::StrCat("classify: motion features have dimension ", m ? m->dim : 0,
                                                     "; the classifier expects ", impl_->dim));
    if (m->num_frames < 1) return absl::InvalidArgumentError("classify: a motion has no frames");
  }
  std::vector<Classification> out;
  out.reserve(motions.size());
  try {
    c10::InferenceMode guard;
    for (size_t begin = 0; begin < motions.size(); begin += kClassifyBatch) {
      const size_t end = std::min(motions.size(), begin + kClassifyBatch);
      std::vector<const Features*> batch(motions.begin() + begin, motions.begin() + end);
      std::vector<int> starts(batch.size(), 0), lengths;
      for (const Features* m : batch) lengths.push_back(m->num_frames);
      torch::Tensor x, mask;
      impl_->Pack(batch, starts, lengths, &x, &mask);
      const torch::Tensor emb = impl_->net->Embed(x, mask).to(torch::kFloat64).contiguous();
      auto [c_logits, s_logits] = impl_->net->Heads(emb.to(torch::kFloat32));
      const torch::Tensor c = c_logits.argmax(1).contiguous(), s = s_logits.argmax(1).contiguous();
      const double* e = emb.data_ptr<double>();
      for (size_t b = 0; b < batch.size(); ++b) {
        Classification r;
        r.content = static_cast<int>(c[b].item<int64_t>());
        r.style = static_cast<int>(s[b].item<int64_t>());
        r.embedding.assign(e + b * kEmbeddingDim, e + (b + 1) * kEmbeddingDim);
        out.push_back(std::move(r));
      }
    }
  } catch (const std::exception& e) {
    std::string what = e.what();
    return absl::InternalError(absl::StrCat("classification failed: ", what.substr(0, what.find('\n'))));
  }
  return out;
}

}  // namespace walkgen::eval
