#include "diffusion/trainer.h"

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <random>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "diffusion/energy_distance.h"
#include "diffusion/model_impl.h"
#include "diffusion/outliers.h"
#include "motion/dataset.h"
#include "base/status_macros.h"

namespace walkgen {
namespace {

// LSGAN discriminator over motion windows: strided convolutions, one score per window.
struct DiscriminatorImpl : torch::nn::Module {
  explicit DiscriminatorImpl(int dim) {
    net = register_module(
        "net", torch::nn::Sequential(
                   torch::nn::Conv1d(torch::nn::Conv1dOptions(dim, 128, 5).stride(2).padding(2)),
                   torch::nn::LeakyReLU(torch::nn::LeakyReLUOptions().negative_slope(0.2)),
                   torch::nn::Conv1d(torch::nn::Conv1dOptions(128, 128, 5).stride(2).padding(2)),
                   torch::nn::LeakyReLU(torch::nn::LeakyReLUOptions().negative_slope(0.2)),
                   torch::nn::Conv1d(torch::nn::Conv1dOptions(128, 1, 3).padding(1))));
  }
  // (B, D, L) -> (B): mean score over valid output frames.
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& mask) {
    auto out = net->forward(x * mask);
    auto m = torch::nn::functional::interpolate(
        mask, torch::nn::functional::InterpolateFuncOptions().size(std::vector<int64_t>{out.size(2)}).mode(torch::kNearest));
    return (out * m).sum({1, 2}) / m.sum({1, 2}).clamp_min(1.0);
  }
  torch::nn::Sequential net{nullptr};
};
TORCH_MODULE(Discriminator);

struct Batch {
  torch::Tensor x0, mask, content, style;  // (B,D,L), (B,1,L), (B), (B)
};

// The losses of one training step, as tensors (for the backward passes) on the step's batch.
struct StepLosses {
  torch::Tensor total, eps, x0, vel, contact, root, adv;
  torch::Tensor disc = torch::zeros({});    // set after the discriminator's update
  torch::Tensor spread = torch::zeros({});  // the energy distance, with w_spread > 0
  torch::Tensor x0_pred, weight;          // x0' and the alpha_bar weights, for the discriminator
};

// Running sums of the logged losses between log lines.
struct LossSums {
  double eps = 0, contact = 0, root = 0, adv = 0, disc = 0, x0 = 0, vel = 0, spread = 0;
  int n = 0;
  void Add(const StepLosses& l) {
    eps += l.eps.item<double>();
    contact += l.contact.item<double>();
    root += l.root.item<double>();
    adv += l.adv.item<double>();
    disc += l.disc.item<double>();
    x0 += l.x0.item<double>();
    vel += l.vel.item<double>();
    spread += l.spread.item<double>();
    ++n;
  }
  void Average() {
    for (double* a : {&eps, &contact, &root, &adv, &disc, &x0, &vel, &spread}) *a /= n;
  }
};

// Where training stands after a step, for the progress output.
struct Pace {
  int step = 0;
  double seconds = 0, steps_per_second = 0, eta_seconds = 0, lr = 0;
};

// Distillation pairs of one length: the teacher's sample x0 of each row and the noise eps
// that, with it, reproduces the teacher's starting point x_T = sqrt(ab_T) x0 + sqrt(1-ab_T) eps.
struct PairGroup {
  torch::Tensor eps, x0, content, style;  // (B, D, L), (B, D, L), (B), (B)
};

// The group's samples as a training batch (every frame valid).
Batch AsBatch(const PairGroup& g) {
  return Batch{g.x0, torch::ones({g.x0.size(0), 1, g.x0.size(2)}), g.content, g.style};
}

// A fixed batch with fixed steps and noise, scored before, during and after training.
struct FixedBatches {
  Batch train, val;  // val empty without validation clips
  torch::Tensor t, noise, val_noise;
};

// The style embedding of a model with `from` styles, laid out for `to` (which starts with
// `from`): the shared styles keep their rows, the null row (always the last) moves to its new
// index, and each new style starts from the row of the style it used to be merged into
// (FormerStyle), or from the null row when it had none.
torch::Tensor GrowStyleRows(const torch::Tensor& rows, const std::vector<std::string>& from,
                            const std::vector<std::string>& to) {
  const int64_t old_null = static_cast<int64_t>(from.size());
  torch::Tensor out = torch::empty({static_cast<int64_t>(to.size()) + 1, rows.size(1)}, rows.options());
  out.narrow(0, 0, old_null).copy_(rows.narrow(0, 0, old_null));
  out[static_cast<int64_t>(to.size())].copy_(rows[old_null]);
  for (size_t s = from.size(); s < to.size(); ++s) {
    const auto it = std::find(from.begin(), from.end(), std::string(FormerStyle(to[s])));
    out[static_cast<int64_t>(s)].copy_(it == from.end() ? rows[old_null] : rows[it - from.begin()]);
  }
  return out;
}

class Trainer {
 public:
  Trainer(const TrainOptions& o, LoadedDataset ds, std::vector<int> train, std::vector<int> val)
      : o_(o),
        ds_(std::move(ds)),
        train_(std::move(train)),
        val_(std::move(val)),
        train_windows_(ds_.clips, train_, o.style_balance) {}

  absl::StatusOr<TrainReport> Run();

 private:
  absl::Status CreateModel();
  void CacheTensors();
  absl::Status CreateNetworks();
  absl::StatusOr<int> StartStep();
  FixedBatches MakeFixedBatches();
  absl::StatusOr<std::FILE*> OpenLossLog(int step) const;
  StepLosses TrainStep(int step, double* lr);
  StepLosses Losses(const Batch& b, const torch::Tensor& t, const torch::Tensor& noise, double cond_drop);
  void UpdateDiscriminator(const Batch& real, const torch::Tensor& fake_mask, StepLosses* l);
  // Distillation: the teacher, its pairs (generated, or loaded from an earlier run's file)
  // and one held-out group for the validation column of the loss log.
  absl::Status PreparePairs();
  PairGroup TeacherPairs(int length, std::mt19937_64* rng);
  // `rows` conditions drawn like the training windows' (a quarter of them any (content,
  // style) pair, since the service composes pairs the data lacks), each dropped to null at
  // --cond_drop when `allow_null`.
  void DrawConditions(int rows, int length, bool allow_null, std::mt19937_64* rng, torch::Tensor* content,
                      torch::Tensor* style) const;
  // The teacher's DDIM sample from noise `z` (steps --teacher_steps).
  torch::Tensor TeacherSample(const torch::Tensor& z, const torch::Tensor& content, const torch::Tensor& style,
                              double eta, int last_step) const;
  // The spread term's reference samples (w_spread > 0): loaded or made like the pairs.
  absl::Status PrepareSpreadReferences();
  PairGroup SpreadReferences(int length, std::mt19937_64* rng);
  // The spread term of one step: the student's samples from fresh x_T against a group of
  // reference samples; its gradient flows through a surrogate (the value's own is not
  // LibTorch's).
  torch::Tensor SpreadLoss(const PairGroup& refs, torch::Tensor* value);
  // What the spread term compares, per walk (B, D, L) -> (B, F): --spread_features.
  torch::Tensor SpreadFeatures(const torch::Tensor& x) const;
  // The served few-step sampler's walk from x_T `z` whose first pass (the student's) gave `x0`:
  // the teacher's passes after it, differentiable in x0 (--spread_through sampler).
  torch::Tensor TeacherRefined(const torch::Tensor& z, torch::Tensor x0, const torch::Tensor& content,
                               const torch::Tensor& style, const torch::Tensor& mask) const;
  // Groups saved under `key` at `path`, or loaded from it when an earlier run left the same;
  // group i is named "g<i>", the last one `last_name` where that is given (the pairs files'
  // held-out group, "held_out" since the first students).
  bool LoadGroups(const std::string& path, const std::string& key, int count, const std::string& last_name,
                  std::vector<PairGroup>* groups) const;
  void SaveGroups(const std::string& path, const std::string& key, const std::vector<PairGroup>& groups,
                  const std::string& last_name) const;
  // The real training windows' reference for distill_outlier_margin.
  StyleOutlierReference RealWindowReference() const;
  // Replaces the group's samples beyond distill_outlier_margin (by either of the reference's
  // ratios) by copies of its other rows; the number replaced, or -1 when every row was beyond
  // it. Appends each row's two ratios.
  int DropOutliers(const StyleOutlierReference& ref, PairGroup* g, std::vector<double>* far,
                   std::vector<double>* styled) const;
  absl::Status FilterPairs();
  std::vector<PairGroup*> PairGroups() {
    std::vector<PairGroup*> all;
    for (PairGroup& g : pairs_) all.push_back(&g);
    all.push_back(&held_out_);
    return all;
  }
  bool distilling() const { return !o_.teacher_path.empty(); }
  void UpdateEma(int step);
  void ShowProgressBar(const Pace& p, const StepLosses& l) const;
  void LogInterval(const Pace& p, const FixedBatches& fixed, std::FILE* log, LossSums* sums, TrainReport* report);

  Batch MakeBatch(const WindowSampler& windows, int batch, int length, std::mt19937_64* rng) const;
  // Root positions (B, L, 2) in metres from denormalised velocity channels.
  torch::Tensor RootPath(const torch::Tensor& x_norm, const torch::Tensor& mask) const;
  double FixedLoss(const Batch& b, const torch::Tensor& t, const torch::Tensor& noise);
  void SaveCheckpoint(int step);
  absl::StatusOr<int> LoadCheckpoint();
  absl::Status InitFrom(const std::string& path);
  // The network and its EMA copy take `init`'s weights (read from `path`).
  absl::Status InitFrom(MotionModel& init, const std::string& path);

  TrainOptions o_;
  LoadedDataset ds_;
  std::vector<int> train_, val_;
  WindowSampler train_windows_;  // by --style_balance
  ModelConfig cfg_;                          // model_'s, with the feature size filled in
  NormStats stats_;                          // of the training clips
  std::vector<torch::Tensor> clip_tensors_;  // normalised (D, frames) per clip
  std::unique_ptr<MotionModel> model_;       // its net holds the EMA weights
  UNet1D net_{nullptr};
  Discriminator disc_{nullptr};
  std::unique_ptr<torch::optim::Adam> opt_, dopt_;
  torch::Tensor sqrt_ab_, sqrt_1mab_, ab_, mean_, std_;
  std::unique_ptr<MotionModel> teacher_;
  std::vector<PairGroup> pairs_;
  PairGroup held_out_;
  std::vector<PairGroup> spread_refs_;  // kSpreadSamplesPerCondition rows a condition
};

Batch Trainer::MakeBatch(const WindowSampler& windows, int batch, int length, std::mt19937_64* rng) const {
  const int D = model_->config().feature_dim;
  Batch b;
  b.x0 = torch::zeros({batch, D, length});
  b.mask = torch::zeros({batch, 1, length});
  b.content = torch::empty({batch}, torch::kInt64);
  b.style = torch::empty({batch}, torch::kInt64);
  for (int i = 0; i < batch; ++i) {
    const Window w = windows.Sample(length, rng);
    b.x0[i].narrow(1, 0, w.valid_frames).copy_(clip_tensors_[w.clip].narrow(1, w.start, w.valid_frames));
    b.mask[i].narrow(1, 0, w.valid_frames).fill_(1.0f);
    b.content[i] = ds_.clips[w.clip].info.content;
    b.style[i] = ds_.clips[w.clip].info.style;
  }
  return b;
}

torch::Tensor Trainer::RootPath(const torch::Tensor& x, const torch::Tensor& mask) const {
  auto raw = (x * std_ + mean_) * mask;  // padded frames contribute no motion
  auto lat = raw.select(1, 1), fwd = raw.select(1, 2), dyaw = raw.select(1, 3);
  // Heading before each frame's step: exclusive cumulative sum of yaw changes.
  auto yaw = torch::cumsum(dyaw, 1) - dyaw;
  auto vx = torch::cos(yaw) * lat + torch::sin(yaw) * fwd;
  auto vz = -torch::sin(yaw) * lat + torch::cos(yaw) * fwd;
  return torch::stack({torch::cumsum(vx, 1), torch::cumsum(vz, 1)}, 2) / 100.0;
}

double Trainer::FixedLoss(const Batch& b, const torch::Tensor& t, const torch::Tensor& noise) {
  torch::NoGradGuard ng;
  auto xt = sqrt_ab_.index({t}).view({-1, 1, 1}) * b.x0 + sqrt_1mab_.index({t}).view({-1, 1, 1}) * noise;
  auto x0p = net_->forward(xt * b.mask, t, b.content, b.style, b.mask);
  return (((x0p - b.x0) * b.mask).pow(2).sum() / (b.mask.sum() * b.x0.size(1))).item<double>();
}

void Trainer::SaveCheckpoint(int step) {
  torch::serialize::OutputArchive ar;
  ar.write("step", c10::IValue(static_cast<int64_t>(step)));
  torch::serialize::OutputArchive n, e, d, on, od;
  net_->save(n);
  model_->impl()->net->save(e);
  disc_->save(d);
  opt_->save(on);
  dopt_->save(od);
  ar.write("net", n);
  ar.write("ema", e);
  ar.write("disc", d);
  ar.write("opt", on);
  ar.write("dopt", od);
  const std::string path = o_.checkpoint_path;
  ar.save_to(path + ".tmp");
  std::rename((path + ".tmp").c_str(), path.c_str());
}

absl::StatusOr<int> Trainer::LoadCheckpoint() {
  try {
    torch::serialize::InputArchive ar;
    ar.load_from(o_.checkpoint_path);
    c10::IValue step;
    ar.read("step", step);
    torch::serialize::InputArchive n, e, d, on, od;
    ar.read("net", n);
    ar.read("ema", e);
    ar.read("disc", d);
    ar.read("opt", on);
    ar.read("dopt", od);
    net_->load(n);
    model_->impl()->net->load(e);
    disc_->load(d);
    opt_->load(on);
    dopt_->load(od);
    return static_cast<int>(step.toInt());
  } catch (const std::exception& ex) {
    return absl::InvalidArgumentError(absl::StrCat("cannot resume from ", o_.checkpoint_path, ": ", ex.what()));
  }
}

absl::Status Trainer::InitFrom(const std::string& path) {
  ASSIGN_OR_RETURN(std::unique_ptr<MotionModel> init, MotionModel::Load(path));
  return InitFrom(*init, path);
}

absl::Status Trainer::InitFrom(MotionModel& init_model, const std::string& path) {
  MotionModel* init = &init_model;
  // A model from before a style was added (issue 18) is still a valid start: its styles are
  // a prefix of ours, and everything else must match.
  ModelConfig grown = init->config();
  const std::vector<std::string>& init_styles = init->info().styles;
  const std::vector<std::string>& our_styles = model_->info().styles;
  const bool prefix = init_styles.size() <= our_styles.size() &&
                      std::equal(init_styles.begin(), init_styles.end(), our_styles.begin());
  if (prefix) grown.num_styles = model_->config().num_styles;
  if (!SameArchitecture(grown, model_->config()))
    return absl::InvalidArgumentError(absl::StrCat("--init: ", path, " has another architecture than the one asked for"));
  const NormStats& s = init->impl()->stats;
  const NormStats& d = model_->impl()->stats;
  for (size_t i = 0; i < s.mean.size(); ++i) {
    if (std::abs(s.mean[i] - d.mean[i]) > 1e-3 * std::max(1.0f, d.std[i]) ||
        std::abs(s.std[i] - d.std[i]) > 1e-3 * std::max(1.0f, d.std[i]))
      return absl::InvalidArgumentError(
          absl::StrCat("--init: ", path, " was trained on other data (feature ", i, "'s normalisation differs)"));
  }
  torch::NoGradGuard ng;
  auto src = init->impl()->net->named_parameters();
  auto dst = net_->named_parameters();
  auto ema = model_->impl()->net->named_parameters();
  if (src.size() != dst.size()) return absl::InternalError("--init: parameter lists differ");
  for (const auto& item : src) {
    torch::Tensor from = item.value();
    if (item.key() == "style_embed.weight" && from.size(0) != dst[item.key()].size(0))
      from = GrowStyleRows(from, init_styles, our_styles);
    dst[item.key()].copy_(from);
    ema[item.key()].copy_(from);
  }
  std::fprintf(stderr, "initialised from %s (%s)%s\n", path.c_str(), init->info().version.c_str(),
               init_styles.size() < our_styles.size()
                   ? absl::StrCat(", ", our_styles.size() - init_styles.size(), " new styles").c_str()
                   : "");
  return absl::OkStatus();
}

// The model on the training clips' normalisation, with the catalogue's label counts.
absl::Status Trainer::CreateModel() {
  std::vector<const Features*> train_feats;
  for (int i : train_) train_feats.push_back(&ds_.clips[i].features);
  stats_ = NormStats::Compute(train_feats);
  ModelConfig cfg = o_.model;
  cfg.num_contents = static_cast<int>(ContentNames().size());
  cfg.num_styles = static_cast<int>(StyleNames().size());
  ASSIGN_OR_RETURN(model_, MotionModel::CreateRandom(cfg, ds_.skeleton, stats_, o_.seed));
  cfg_ = model_->config();
  return absl::OkStatus();
}

// Normalised clips and the noise schedule as tensors, so batches and losses need no copies.
void Trainer::CacheTensors() {
  for (ClipFeatures& c : ds_.clips) {
    Features f = c.features;
    stats_.Normalize(&f);
    clip_tensors_.push_back(
        torch::from_blob(f.data.data(), {f.num_frames, f.dim}, torch::kFloat32).t().contiguous());
  }
  MotionModel::Impl* impl = model_->impl();
  sqrt_ab_ = torch::tensor(std::vector<float>(impl->sqrt_ab.begin(), impl->sqrt_ab.end()));
  sqrt_1mab_ = torch::tensor(std::vector<float>(impl->sqrt_1mab.begin(), impl->sqrt_1mab.end()));
  ab_ = torch::tensor(std::vector<float>(impl->schedule.alpha_bar.begin(), impl->schedule.alpha_bar.end()));
  mean_ = impl->mean;
  std_ = impl->std;
}

// The trained network (its EMA copy starting equal to it, or both from --init), the
// discriminator and their optimisers.
absl::Status Trainer::CreateNetworks() {
  torch::manual_seed(o_.seed);
  net_ = UNet1D(cfg_);
  {
    torch::NoGradGuard ng;
    auto src = net_->parameters();
    auto dst = model_->impl()->net->parameters();
    for (size_t i = 0; i < src.size(); ++i) dst[i].copy_(src[i]);
  }
  if (distilling()) {
    ASSIGN_OR_RETURN(teacher_, MotionModel::Load(o_.teacher_path));
    // Frozen: the spread term backpropagates through it to the student, never into it.
    for (torch::Tensor& p : teacher_->impl()->net->parameters()) p.set_requires_grad(false);
    model_->impl()->info.distilled_from =
        absl::StrCat(teacher_->info().version, " ddim-", o_.teacher_steps,
                     o_.teacher_last_step > 0 ? absl::StrCat(" to step ", o_.teacher_last_step) : "",
                     o_.teacher_eta > 0 ? absl::StrCat(" eta ", o_.teacher_eta) : "",
                     o_.teacher_temperature != 1.0 ? absl::StrCat(" temperature ", o_.teacher_temperature) : "",
                     o_.distill_outlier_margin > 0 ? absl::StrCat(" outliers ", o_.distill_outlier_margin) : "",
                     o_.w_spread > 0 ? absl::StrCat(" spread ", o_.w_spread, " ", o_.spread_features,
                                                     o_.spread_through == "sampler" ? " sampler" : "")
                                    : "");
    // A student starts from its teacher, or from an earlier student given as --init.
    if (o_.init_path.empty()) RETURN_IF_ERROR(InitFrom(*teacher_, o_.teacher_path));
  }
  if (!o_.init_path.empty()) RETURN_IF_ERROR(InitFrom(o_.init_path));
  disc_ = Discriminator(cfg_.feature_dim);
  opt_ = std::make_unique<torch::optim::Adam>(net_->parameters(), torch::optim::AdamOptions(o_.lr));
  dopt_ = std::make_unique<torch::optim::Adam>(disc_->parameters(),
                                               torch::optim::AdamOptions(o_.lr).betas({0.5, 0.999}));
  return absl::OkStatus();
}

// 0, or with --resume the checkpoint's step (and its weights and optimiser state).
absl::StatusOr<int> Trainer::StartStep() {
  if (!o_.resume) return 0;
  std::ifstream probe(o_.checkpoint_path);
  if (!probe) return absl::NotFoundError(absl::StrCat("--resume: no checkpoint at ", o_.checkpoint_path));
  ASSIGN_OR_RETURN(int step, LoadCheckpoint());
  std::fprintf(stderr, "resumed from %s at step %d\n", o_.checkpoint_path.c_str(), step);
  return step;
}

// Fixed batches (train and validation) for honest loss tracking, free of minibatch noise.
FixedBatches Trainer::MakeFixedBatches() {
  std::mt19937_64 fixed_rng(o_.seed ^ 0x5eedULL);
  torch::manual_seed(o_.seed + 7);
  const int fixed_n = std::min(o_.batch, 32);
  FixedBatches f;
  if (distilling()) {
    // The student's one-step error against the teacher, on a trained-on group and on the
    // held-out one (both start from x_T, where a one-step sampler starts).
    f.train = AsBatch(pairs_[0]);
    f.val = AsBatch(held_out_);
    f.t = torch::full({f.train.x0.size(0)}, cfg_.diffusion_steps - 1, torch::kInt64);
    f.noise = pairs_[0].eps;
    f.val_noise = held_out_.eps;
    return f;
  }
  // By length, whatever --style_balance says, so the fixed columns compare across runs.
  const WindowSampler by_length(ds_.clips, train_, 0.0), val_by_length(ds_.clips, val_, 0.0);
  f.train = MakeBatch(by_length, fixed_n, 120, &fixed_rng);
  f.t = torch::randint(0, cfg_.diffusion_steps, {fixed_n}, torch::kInt64);
  f.noise = torch::randn_like(f.train.x0);
  if (!val_.empty()) f.val = MakeBatch(val_by_length, fixed_n, 120, &fixed_rng);
  f.val_noise = f.noise;
  return f;
}

// The CSV loss log: appended to when resuming, else started with its header. Null without one.
absl::StatusOr<std::FILE*> Trainer::OpenLossLog(int step) const {
  if (o_.loss_log.empty()) return nullptr;
  std::FILE* log = std::fopen(o_.loss_log.c_str(), step > 0 ? "a" : "w");
  if (!log) return absl::PermissionDeniedError(absl::StrCat("cannot write loss log ", o_.loss_log));
  if (step == 0) std::fprintf(log, "step,seconds,lr,eps,x0,contact,root,adv_g,disc,fixed_train_x0,fixed_val_x0,vel,spread\n");
  return log;
}

// One optimisation step of the network, the discriminator and the EMA weights; *lr is the
// learning rate it used.
StepLosses Trainer::TrainStep(int step, double* lr) {
  // Per-step seeding makes a resumed run identical to an uninterrupted one.
  std::mt19937_64 rng(o_.seed * 1000003ULL + step);
  torch::manual_seed(o_.seed * 1000003ULL + step);
  std::uniform_int_distribution<int> len_dist(o_.window_min, o_.window_max);
  Batch b, real;
  torch::Tensor t, noise;
  StepLosses l;
  if (distilling()) {
    // A group of pairs (one length), each row at a step on its own line from the teacher's
    // x_T to its sample: x_t = sqrt(ab_t) x0 + sqrt(1 - ab_t) eps. A student that maps every
    // point of that line to the line's x0 gives the teacher's sample after any number of
    // DDIM steps; x_T itself, where every few-step sample starts, gets distill_start_share of
    // the rows.
    const PairGroup& g = pairs_[std::uniform_int_distribution<size_t>(0, pairs_.size() - 1)(rng)];
    const int T = cfg_.diffusion_steps;
    b = AsBatch(g);
    t = torch::where(torch::rand({o_.batch}) < o_.distill_start_share, torch::full({o_.batch}, T - 1, torch::kInt64),
                     torch::randint(0, T - 1, {o_.batch}, torch::kInt64));
    noise = g.eps;
    l = Losses(b, t, noise, /*cond_drop=*/0.0);  // the pairs' conditions already include the null ones
    if (o_.w_spread > 0) {
      const PairGroup& refs = spread_refs_[std::uniform_int_distribution<size_t>(0, spread_refs_.size() - 1)(rng)];
      l.total = l.total + o_.w_spread * SpreadLoss(refs, &l.spread);
    }
    if (o_.w_adv > 0) real = MakeBatch(train_windows_, o_.batch, static_cast<int>(g.x0.size(2)), &rng);
  } else {
    const int L = PaddedLength(len_dist(rng));
    b = MakeBatch(train_windows_, o_.batch, L, &rng);
    t = torch::randint(0, cfg_.diffusion_steps, {o_.batch}, torch::kInt64);
    noise = torch::randn_like(b.x0) * b.mask;
    l = Losses(b, t, noise, o_.cond_drop);
    real = b;
  }

  // Linear warm-up, then cosine decay to a tenth.
  const double warm = std::min(1.0, (step + 1.0) / std::max(1, o_.warmup));
  const double progress = static_cast<double>(step) / std::max(1, o_.steps);
  *lr = o_.lr * warm * (0.1 + 0.9 * 0.5 * (1 + std::cos(M_PI * progress)));
  for (auto& g : opt_->param_groups()) static_cast<torch::optim::AdamOptions&>(g.options()).lr(*lr);
  opt_->zero_grad();
  l.total.backward();
  torch::nn::utils::clip_grad_norm_(net_->parameters(), o_.grad_clip);
  opt_->step();

  if (o_.w_adv > 0) UpdateDiscriminator(real, b.mask, &l);
  UpdateEma(step);
  return l;
}

// Every loss term on batch `b` noised to steps `t`, with conditions dropped at the
// --cond_drop rate (classifier-free guidance trains the unconditional model alongside).
StepLosses Trainer::Losses(const Batch& b, const torch::Tensor& t, const torch::Tensor& noise, double cond_drop) {
  const int B = o_.batch, D = cfg_.feature_dim;
  auto drop_c = torch::rand({B}) < cond_drop;
  auto drop_s = torch::rand({B}) < cond_drop;
  auto c_in = torch::where(drop_c, torch::full_like(b.content, cfg_.num_contents), b.content);
  auto s_in = torch::where(drop_s, torch::full_like(b.style, cfg_.num_styles), b.style);
  auto sa = sqrt_ab_.index({t}).view({-1, 1, 1}), s1 = sqrt_1mab_.index({t}).view({-1, 1, 1});
  auto xt = (sa * b.x0 + s1 * noise) * b.mask;
  StepLosses l;
  // The network predicts the clean motion x0'; eps' follows analytically. Predicting eps
  // directly made the 134 white-noise channels squeeze through 128-channel layers, a floor
  // of ~0.23 on the eps error at every step that left samples noisy (measured, run v1).
  auto x0p = net_->forward(xt, t, c_in, s_in, b.mask) * b.mask;
  auto eps = (xt - sa * x0p) / s1;
  const auto valid = b.mask.sum().clamp_min(1.0);
  // The paper's eps-MSE, with min-SNR-5 weighting (Hang et al. 2023) so the nearly
  // noise-free steps, where eps' = SNR-amplified x0 error, do not dominate.
  auto snr = (sa * sa) / (s1 * s1);
  l.eps = (snr.clamp_max(5.0) / snr * (eps - noise).pow(2) * b.mask).sum() / (valid * D);
  // MDM's plain x0 reconstruction: it trains the high-noise steps, which the eps loss all
  // but ignores (their weight there is SNR -> 0) yet which lay out the whole walk.
  l.x0 = ((x0p - b.x0).pow(2) * b.mask).sum() / (valid * D);
  // Frame-to-frame differences of x0' against the data's: the per-frame losses above let
  // each frame's error be independent of its neighbours'. Tried against the samples' jitter
  // (1.7x the real clips' jerk): at weight 1 it left the jitter unchanged (models/EVAL.md),
  // so it is off by default. Only pairs of frames that are both inside the window count.
  l.vel = torch::zeros({});
  if (o_.w_vel > 0) {
    const int64_t n = x0p.size(2);
    auto pair = b.mask.narrow(2, 1, n - 1) * b.mask.narrow(2, 0, n - 1);
    auto dp = x0p.narrow(2, 1, n - 1) - x0p.narrow(2, 0, n - 1);
    auto dt = b.x0.narrow(2, 1, n - 1) - b.x0.narrow(2, 0, n - 1);
    l.vel = ((dp - dt).pow(2) * pair).sum() / (pair.sum().clamp_min(1.0) * D);
  }
  // alpha_bar weighting of the adversarial terms; a student's prediction from x_T is already
  // its one-step sample, so there every step's prediction should look real.
  l.weight = distilling() ? torch::ones({B, 1, 1}) : ab_.index({t}).view({-1, 1, 1});
  const int contact_off = D - 4;
  auto c_pred = x0p.narrow(1, contact_off, 4) * std_.narrow(1, contact_off, 4) + mean_.narrow(1, contact_off, 4);
  auto c_true = b.x0.narrow(1, contact_off, 4) * std_.narrow(1, contact_off, 4) + mean_.narrow(1, contact_off, 4);
  l.contact = ((c_pred - c_true).pow(2) * b.mask).sum() / (valid * 4);
  l.root = (RootPath(x0p, b.mask) - RootPath(b.x0, b.mask)).pow(2).sum() / (valid * 2);
  l.adv = torch::zeros({});
  if (o_.w_adv > 0) l.adv = (l.weight.view({-1}) * 0.5 * (disc_->forward(x0p, b.mask) - 1).pow(2)).mean();
  l.total = o_.w_eps * l.eps + o_.w_x0 * l.x0 + o_.w_contact * l.contact + o_.w_root * l.root + o_.w_adv * l.adv +
            o_.w_vel * l.vel;
  l.x0_pred = x0p;
  return l;
}

// LSGAN: 1/2 ||D(x0) - 1||^2 + 1/2 ||D(x0')||^2 on the detached prediction; `real` is the
// batch the prediction was made from, or (distilling) real windows of the same length.
void Trainer::UpdateDiscriminator(const Batch& real, const torch::Tensor& fake_mask, StepLosses* l) {
  auto xf = l->x0_pred.detach();
  auto wd = l->weight.view({-1});
  l->disc =
      (wd * 0.5 * ((disc_->forward(real.x0, real.mask) - 1).pow(2) + disc_->forward(xf, fake_mask).pow(2))).mean();
  dopt_->zero_grad();
  l->disc.backward();
  dopt_->step();
}

void Trainer::DrawConditions(int rows, int length, bool allow_null, std::mt19937_64* rng, torch::Tensor* content,
                             torch::Tensor* style) const {
  Batch w = MakeBatch(train_windows_, rows, length, rng);
  *content = w.content.clone();
  *style = w.style.clone();
  std::uniform_real_distribution<double> u(0, 1);
  for (int i = 0; i < rows; ++i) {
    if (u(*rng) < 0.25) {
      (*content)[i] = std::uniform_int_distribution<int>(0, cfg_.num_contents - 1)(*rng);
      (*style)[i] = std::uniform_int_distribution<int>(0, cfg_.num_styles - 1)(*rng);
    }
    if (!allow_null) continue;
    if (u(*rng) < o_.cond_drop) (*content)[i] = cfg_.num_contents;
    if (u(*rng) < o_.cond_drop) (*style)[i] = cfg_.num_styles;
  }
}

torch::Tensor Trainer::TeacherSample(const torch::Tensor& z, const torch::Tensor& content, const torch::Tensor& style,
                                     double eta, int last_step) const {
  torch::NoGradGuard ng;
  MotionModel::Impl* ti = teacher_->impl();
  const int64_t B = z.size(0), T = cfg_.diffusion_steps;
  auto mask = torch::ones({B, 1, z.size(2)});
  auto x = z;
  const int steps = std::clamp(o_.teacher_steps, 1, static_cast<int>(T));
  // The served DDIM (x0 clipped, eps re-derived from it) over its schedule, whose last pass's
  // clean prediction is the sample; a last step of 0 spreads the steps down to 0.
  SamplingLimits limits;
  limits.ddim_last_step = last_step;
  const std::vector<int> ts = SamplerTimesteps(SamplerKind::kDdim, T - 1, steps, limits);
  for (size_t k = 0; k < ts.size(); ++k) {
    const int t = ts[k];
    const int t_prev = k + 1 < ts.size() ? ts[k + 1] : -1;
    auto x0 = ti->net->forward(x, torch::full({B}, t, torch::kInt64), content, style, mask).clamp(-6.0, 6.0);
    if (t_prev < 0) return x0.contiguous();
    const MotionModel::Impl::DdimCoefficients c = ti->Ddim(t, t_prev, eta);
    x = c.a * x0 + c.b * x;
    if (c.sigma > 0) x = x + c.sigma * torch::randn_like(x);
  }
  return x.contiguous();
}

// A group of the teacher's DDIM samples of one length, from fresh noise, for the pairs.
PairGroup Trainer::TeacherPairs(int length, std::mt19937_64* rng) {
  const int B = o_.batch, T = cfg_.diffusion_steps;
  PairGroup g;
  DrawConditions(B, length, /*allow_null=*/true, rng, &g.content, &g.style);
  MotionModel::Impl* ti = teacher_->impl();
  auto z = torch::randn({B, cfg_.feature_dim, length}) * o_.teacher_temperature;
  g.x0 = TeacherSample(z, g.content, g.style, o_.teacher_eta, o_.teacher_last_step);
  g.eps = ((z - ti->sqrt_ab[T - 1] * g.x0) / ti->sqrt_1mab[T - 1]).contiguous();
  return g;
}

// batch / kSpreadSamplesPerCondition conditions (never null: the few-step sampler serves
// them unguided), each sampled that many times by the served DDIM; `eps` holds their noise.
PairGroup Trainer::SpreadReferences(int length, std::mt19937_64* rng) {
  const int per = TrainOptions::kSpreadSamplesPerCondition, conditions = o_.batch / per;
  PairGroup g;
  torch::Tensor content, style;
  DrawConditions(conditions, length, /*allow_null=*/false, rng, &content, &style);
  g.content = content.repeat_interleave(per);
  g.style = style.repeat_interleave(per);
  const SamplingLimits served;
  g.eps = torch::randn({conditions * per, cfg_.feature_dim, length}) * served.default_temperature;
  g.x0 = TeacherSample(g.eps, g.content, g.style, served.default_ddim_eta, served.ddim_last_step);
  return g;
}

StyleOutlierReference Trainer::RealWindowReference() const {
  // Windows as short as the shortest pair: their means vary the most, so the reference errs
  // on the side of keeping a sample.
  const int w = std::max(1, o_.window_min), stride = std::max(1, w / 2);
  std::vector<float> rows;
  std::vector<int> styles;
  torch::NoGradGuard ng;
  for (int c : train_) {
    const torch::Tensor& x = clip_tensors_[c];
    const int frames = static_cast<int>(x.size(1));
    for (int start = 0; start == 0 || start + w <= frames; start += stride) {
      torch::Tensor m = x.narrow(1, start, std::min(w, frames - start)).mean(1).contiguous();
      rows.insert(rows.end(), m.data_ptr<float>(), m.data_ptr<float>() + m.numel());
      styles.push_back(ds_.clips[c].info.style);
      if (frames <= w) break;
    }
  }
  return StyleOutlierReference(cfg_.feature_dim, cfg_.num_styles, rows, styles);
}

int Trainer::DropOutliers(const StyleOutlierReference& ref, PairGroup* g, std::vector<double>* far,
                          std::vector<double>* styled) const {
  const torch::Tensor means = g->x0.mean(2).contiguous();  // (B, D)
  const int B = static_cast<int>(means.size(0)), D = static_cast<int>(means.size(1));
  const float* p = means.data_ptr<float>();
  std::vector<double> r(B), c(B);
  for (int i = 0; i < B; ++i) {
    const absl::Span<const float> row(p + static_cast<size_t>(i) * D, D);
    const int style = g->style[i].item<int>();
    r[i] = ref.Ratio(row, style);
    c[i] = ref.StyleRatio(row, style);
  }
  far->insert(far->end(), r.begin(), r.end());
  styled->insert(styled->end(), c.begin(), c.end());
  const std::vector<int> from = ReplacementRows(r, c, o_.distill_outlier_margin);
  if (from.empty()) return -1;
  int replaced = 0;
  for (int i = 0; i < B; ++i) {
    if (from[i] == i) continue;
    for (torch::Tensor* t : {&g->x0, &g->eps, &g->content, &g->style}) (*t)[i].copy_((*t)[from[i]]);
    ++replaced;
  }
  return replaced;
}

std::string GroupName(size_t i, size_t count, const std::string& last_name) {
  return i + 1 == count && !last_name.empty() ? last_name : absl::StrCat("g", i);
}

bool Trainer::LoadGroups(const std::string& path, const std::string& key, int count, const std::string& last_name,
                         std::vector<PairGroup>* groups) const {
  try {
    torch::serialize::InputArchive ar;
    ar.load_from(path);
    c10::IValue v;
    if (!ar.try_read("key", v) || !v.isString() || v.toStringRef() != key) return false;
    groups->assign(count, PairGroup{});
    for (int i = 0; i < count; ++i) {
      PairGroup& g = (*groups)[i];
      const std::string name = GroupName(i, count, last_name);
      ar.read(name + "/eps", g.eps);
      ar.read(name + "/x0", g.x0);
      ar.read(name + "/content", g.content);
      ar.read(name + "/style", g.style);
    }
    return true;
  } catch (const std::exception&) {
    // No file yet (or another run's): the caller makes the groups.
    return false;
  }
}

void Trainer::SaveGroups(const std::string& path, const std::string& key, const std::vector<PairGroup>& groups,
                         const std::string& last_name) const {
  torch::serialize::OutputArchive ar;
  ar.write("key", c10::IValue(key));
  for (size_t i = 0; i < groups.size(); ++i) {
    const std::string name = GroupName(i, groups.size(), last_name);
    ar.write(name + "/eps", groups[i].eps);
    ar.write(name + "/x0", groups[i].x0);
    ar.write(name + "/content", groups[i].content);
    ar.write(name + "/style", groups[i].style);
  }
  ar.save_to(path + ".tmp");
  std::rename((path + ".tmp").c_str(), path.c_str());
}

// The distillation pairs: loaded when an earlier run of the same teacher left them next to
// the checkpoint, otherwise generated (DDIM at the teacher's steps) and saved there. The
// held-out group is saved last.
absl::Status Trainer::PreparePairs() {
  const std::string path = o_.checkpoint_path + ".pairs";
  const int groups = std::max(1, (o_.distill_pairs + o_.batch - 1) / o_.batch);
  const std::string key = absl::StrCat(teacher_->info().version, "/", o_.teacher_steps, "/", groups, "/", o_.batch,
                                       "/", o_.seed, o_.teacher_last_step > 0 ? absl::StrCat("/last", o_.teacher_last_step) : "",
                                       o_.teacher_eta > 0 ? absl::StrCat("/eta", o_.teacher_eta) : "",
                                       o_.teacher_temperature != 1.0 ? absl::StrCat("/temp", o_.teacher_temperature) : "");
  if (LoadGroups(path, key, groups + 1, "held_out", &pairs_)) {
    held_out_ = std::move(pairs_.back());
    pairs_.pop_back();
    std::fprintf(stderr, "loaded %d distillation pairs from %s\n", groups * o_.batch, path.c_str());
    return FilterPairs();
  }
  std::mt19937_64 rng(o_.seed ^ 0xd157111ULL);
  torch::manual_seed(o_.seed ^ 0xd157111ULL);
  std::uniform_int_distribution<int> len_dist(o_.window_min, o_.window_max);
  const auto t0 = std::chrono::steady_clock::now();
  pairs_.clear();
  for (int i = 0; i <= groups; ++i) {
    pairs_.push_back(TeacherPairs(PaddedLength(len_dist(rng)), &rng));
    if (o_.progress)
      std::fprintf(stderr, "\rteacher samples: %d/%d groups of %d (%.0f s)", i + 1, groups + 1, o_.batch,
                   std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  if (o_.progress) std::fprintf(stderr, "\n");
  SaveGroups(path, key, pairs_, "held_out");
  held_out_ = std::move(pairs_.back());
  pairs_.pop_back();
  return FilterPairs();
}

absl::Status Trainer::PrepareSpreadReferences() {
  const std::string path = o_.checkpoint_path + ".spread";
  const int groups = std::max(1, (o_.spread_refs + o_.batch - 1) / o_.batch);
  const SamplingLimits served;
  const std::string key =
      absl::StrCat(teacher_->info().version, "/", o_.teacher_steps, "/", groups, "/", o_.batch, "/", o_.seed, "/eta",
                   served.default_ddim_eta, "/temp", served.default_temperature, "/last", served.ddim_last_step);
  if (LoadGroups(path, key, groups, "", &spread_refs_)) {
    std::fprintf(stderr, "loaded %d spread reference samples from %s\n", groups * o_.batch, path.c_str());
    return absl::OkStatus();
  }
  std::mt19937_64 rng(o_.seed ^ 0x59eadULL);
  torch::manual_seed(o_.seed ^ 0x59eadULL);
  std::uniform_int_distribution<int> len_dist(o_.window_min, o_.window_max);
  const auto t0 = std::chrono::steady_clock::now();
  spread_refs_.clear();
  for (int i = 0; i < groups; ++i) {
    spread_refs_.push_back(SpreadReferences(PaddedLength(len_dist(rng)), &rng));
    if (o_.progress)
      std::fprintf(stderr, "\rspread references: %d/%d groups of %d (%.0f s)", i + 1, groups, o_.batch,
                   std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  if (o_.progress) std::fprintf(stderr, "\n");
  SaveGroups(path, key, spread_refs_, "");
  return absl::OkStatus();
}

torch::Tensor Trainer::SpreadLoss(const PairGroup& refs, torch::Tensor* value) {
  const int per = TrainOptions::kSpreadSamplesPerCondition;
  const int64_t B = refs.x0.size(0), T = cfg_.diffusion_steps;
  // x_T as the few-step sampler draws it; its first pass (the student's, from x_T) is what
  // fixes how far a condition's walks spread.
  auto z = torch::randn_like(refs.x0) * o_.teacher_temperature;
  const torch::Tensor mask = torch::ones({B, 1, refs.x0.size(2)});
  auto x0 = net_->forward(z, torch::full({B}, T - 1, torch::kInt64), refs.content, refs.style, mask);
  if (o_.spread_through == "sampler") x0 = TeacherRefined(z, x0, refs.content, refs.style, mask);
  const torch::Tensor fx = SpreadFeatures(x0), fy = SpreadFeatures(refs.x0);
  const torch::Tensor xs = fx.detach().contiguous(), ys = fy.contiguous();
  const int dim = static_cast<int>(xs[0].numel());
  absl::StatusOr<EnergyDistanceResult> ed =
      GroupedEnergyDistance(absl::MakeConstSpan(xs.data_ptr<float>(), xs.numel()),
                            absl::MakeConstSpan(ys.data_ptr<float>(), ys.numel()), static_cast<int>(B / per), per, per,
                            dim);
  if (!ed.ok()) throw std::runtime_error(std::string(ed.status().message()));
  *value = torch::tensor(ed->value);
  // d/dx0 of sum(x0 * grad) is grad: the energy distance's own gradient, through the network.
  const torch::Tensor grad = torch::from_blob(ed->grad.data(), xs.sizes(), torch::kFloat32).clone();
  return (fx * grad).sum();
}

torch::Tensor Trainer::TeacherRefined(const torch::Tensor& z, torch::Tensor x0, const torch::Tensor& content,
                                      const torch::Tensor& style, const torch::Tensor& mask) const {
  MotionModel::Impl* ti = teacher_->impl();
  const int64_t B = z.size(0), T = cfg_.diffusion_steps;
  const SamplingLimits served;
  const std::vector<int> ts = SamplerTimesteps(SamplerKind::kFast, T - 1, served.default_fast_steps, served);
  // As MotionModel's step: every pass's clean prediction clipped, the next point on its DDIM path.
  torch::Tensor x = z;
  for (size_t k = 0;; ++k) {
    x0 = x0.clamp(-6.0, 6.0);
    if (k + 1 == ts.size()) return x0;
    const MotionModel::Impl::DdimCoefficients c = ti->Ddim(ts[k], ts[k + 1], served.fast_eta);
    x = c.a * x0 + c.b * x;
    if (c.sigma > 0) x = x + c.sigma * torch::randn_like(x);
    x0 = ti->net->forward(x, torch::full({B}, ts[k + 1], torch::kInt64), content, style, mask);
  }
}

torch::Tensor Trainer::SpreadFeatures(const torch::Tensor& x) const {
  if (o_.spread_features == "frames") return x.flatten(1);
  // Each channel's mean and spread over the walk: what kind of walk it is, the same at any
  // phase of the gait, where frame by frame two walks a half step apart differ the most.
  return torch::cat({x.mean(2), x.std(2, /*unbiased=*/false)}, 1);
}

// After the pairs file is written or read, so that another margin reuses the same teacher
// samples.
absl::Status Trainer::FilterPairs() {
  if (o_.distill_outlier_margin <= 0) return absl::OkStatus();
  const StyleOutlierReference ref = RealWindowReference();
  std::vector<double> far, styled;
  int replaced = 0, rows = 0;
  for (PairGroup* g : PairGroups()) {
    const int n = DropOutliers(ref, g, &far, &styled);
    if (n < 0)
      return absl::FailedPreconditionError(absl::StrCat(
          "distill_outlier_margin: every teacher sample of a group lay beyond ", o_.distill_outlier_margin,
          " times its style's most extreme real window; raise it"));
    replaced += n;
    rows += static_cast<int>(g->x0.size(0));
  }
  if (o_.progress) {
    auto quantiles = [](std::vector<double> v) {
      std::sort(v.begin(), v.end());
      auto at = [&](double q) { return v[std::min(v.size() - 1, static_cast<size_t>(q * v.size()))]; };
      return absl::StrFormat("p50 %.2f, p99 %.2f, p99.9 %.2f, max %.2f", at(0.5), at(0.99), at(0.999), v.back());
    };
    std::fprintf(stderr,
                 "outliers: replaced %d of %d teacher samples beyond %.2f times their style's most extreme real "
                 "window (distance %s; leaning to another style %s)\n",
                 replaced, rows, o_.distill_outlier_margin, quantiles(far).c_str(), quantiles(styled).c_str());
  }
  return absl::OkStatus();
}

// The sampling weights: an exponential moving average, its decay ramped up over early steps.
void Trainer::UpdateEma(int step) {
  torch::NoGradGuard ng;
  const double d = std::min(o_.ema_decay, (1.0 + step) / (10.0 + step));
  auto src = net_->parameters();
  auto dst = model_->impl()->net->parameters();
  for (size_t i = 0; i < src.size(); ++i) dst[i].mul_(d).add_(src[i], 1 - d);
}

void Trainer::ShowProgressBar(const Pace& p, const StepLosses& l) const {
  const int width = 24, filled = static_cast<int>(width * static_cast<double>(p.step) / o_.steps);
  const double eta = p.eta_seconds;
  std::fprintf(stderr, "\r[%s%s] %d/%d %.2f steps/s eps %.4f contact %.4f root %.4f adv %.3f D %.3f ETA %dm%02ds ",
               std::string(filled, '#').c_str(), std::string(width - filled, '.').c_str(), p.step, o_.steps, p.steps_per_second,
               l.eps.item<double>(), l.contact.item<double>(), l.root.item<double>(), l.adv.item<double>(),
               l.disc.item<double>(), static_cast<int>(eta) / 60, static_cast<int>(eta) % 60);
}

// At a log interval: the interval's mean losses and the fixed batches' x0 error, to stderr
// (without a progress bar), the loss log and the report; then the sums restart.
void Trainer::LogInterval(const Pace& p, const FixedBatches& fixed, std::FILE* log, LossSums* sums,
                          TrainReport* report) {
  LossSums& a = *sums;
  const double eta = p.eta_seconds;
  a.Average();
  net_->eval();
  const double ft = FixedLoss(fixed.train, fixed.t, fixed.noise);
  const double fv = fixed.val.x0.defined() ? FixedLoss(fixed.val, fixed.t, fixed.val_noise) : NAN;
  net_->train();
  const bool tty = o_.progress && isatty(2);
  if (!tty && o_.progress)
    std::fprintf(stderr, "step %d/%d %.2f steps/s lr %.2e eps %.4f x0 %.4f contact %.4f root %.4f adv %.3f D %.3f "
                 "spread %.4f fixed-x0 train %.4f val %.4f ETA %dm%02ds\n",
                 p.step, o_.steps, p.steps_per_second, p.lr, a.eps, a.x0, a.contact, a.root, a.adv, a.disc, a.spread,
                 ft, fv, static_cast<int>(eta) / 60, static_cast<int>(eta) % 60);
  if (log) {
    std::fprintf(log, "%d,%.1f,%.3e,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f\n", p.step, p.seconds, p.lr, a.eps,
                 a.x0, a.contact, a.root, a.adv, a.disc, ft, fv, a.vel, a.spread);
    std::fflush(log);
  }
  report->last_eps = a.eps;
  report->last_contact = a.contact;
  report->last_root = a.root;
  report->last_adv = a.adv;
  report->last_disc = a.disc;
  report->last_vel = a.vel;
  report->last_spread = a.spread;
  a = LossSums{};
}

absl::StatusOr<TrainReport> Trainer::Run() {
  SetComputeThreads(o_.threads);
  RETURN_IF_ERROR(CreateModel());
  CacheTensors();
  RETURN_IF_ERROR(CreateNetworks());
  ASSIGN_OR_RETURN(int step, StartStep());
  if (o_.progress && o_.style_balance > 0) {
    double lo = 1, hi = 0;
    for (int st = 0; st < cfg_.num_styles; ++st) {
      const double share = train_windows_.StyleShare(st);
      if (share > 0) lo = std::min(lo, share), hi = std::max(hi, share);
    }
    std::fprintf(stderr, "style balance %.2f: each style gets %.1f%% to %.1f%% of the windows\n", o_.style_balance,
                 100 * lo, 100 * hi);
  }
  if (distilling()) RETURN_IF_ERROR(PreparePairs());
  if (distilling() && o_.w_spread > 0) RETURN_IF_ERROR(PrepareSpreadReferences());
  const FixedBatches fixed = MakeFixedBatches();

  TrainReport report;
  report.fixed_batch_loss_before = FixedLoss(fixed.train, fixed.t, fixed.noise);
  ASSIGN_OR_RETURN(std::FILE* log, OpenLossLog(step));
  const bool tty = o_.progress && isatty(2);
  const auto t0 = std::chrono::steady_clock::now();
  const int start_step = step;
  LossSums sums;
  net_->train();
  while (step < o_.steps) {
    Pace p;
    const StepLosses l = TrainStep(step, &p.lr);
    p.step = ++step;
    sums.Add(l);
    p.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    p.steps_per_second = (step - start_step) / std::max(p.seconds, 1e-9);
    p.eta_seconds = (o_.steps - step) / std::max(p.steps_per_second, 1e-9);
    if (tty) ShowProgressBar(p, l);
    if (step % o_.log_every == 0 || step == o_.steps) LogInterval(p, fixed, log, &sums, &report);
    if (step % o_.checkpoint_every == 0 || step == o_.steps) {
      SaveCheckpoint(step);
      RETURN_IF_ERROR(model_->Save(o_.out_path));
    }
  }
  if (tty) std::fprintf(stderr, "\n");
  if (log) std::fclose(log);
  // Also when resuming an already finished run: rewrites the model in the current format.
  RETURN_IF_ERROR(model_->Save(o_.out_path));
  net_->eval();
  report.fixed_batch_loss_after = FixedLoss(fixed.train, fixed.t, fixed.noise);
  report.steps_done = step;
  report.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return report;
}

}  // namespace

absl::StatusOr<TrainReport> Train(const TrainOptions& options) {
  TrainOptions o = options;
  if (o.out_path.empty()) return absl::InvalidArgumentError("out: an output model path is required");
  if (o.checkpoint_path.empty()) o.checkpoint_path = o.out_path + ".ckpt";
  if (o.steps < 1) return absl::InvalidArgumentError("steps: must be >= 1");
  if (o.batch < 1 || o.batch > 4096) return absl::InvalidArgumentError("batch: must be in [1, 4096]");
  if (o.window_min < 16 || o.window_max < o.window_min || o.window_max > 600)
    return absl::InvalidArgumentError("window: need 16 <= window_min <= window_max <= 600");
  if (!(o.lr > 0)) return absl::InvalidArgumentError("lr: must be > 0");
  if (!(o.style_balance >= 0 && o.style_balance <= 1))
    return absl::InvalidArgumentError("style_balance: must be in [0, 1]");
  if (o.resume && !o.init_path.empty())
    return absl::InvalidArgumentError("init: --init starts a new run and --resume continues one; pass one of them");
  if (!o.teacher_path.empty() && (o.teacher_steps < 1 || o.distill_pairs < 1))
    return absl::InvalidArgumentError("teacher_steps and distill_pairs must be >= 1");
  if (!(o.teacher_eta >= 0 && o.teacher_eta <= 1))
    return absl::InvalidArgumentError(absl::StrCat("teacher_eta: must be in [0, 1], got ", o.teacher_eta));
  if (o.teacher_last_step < 0 || o.teacher_last_step >= o.model.diffusion_steps)
    return absl::InvalidArgumentError(absl::StrCat("teacher_last_step: must be in [0, ", o.model.diffusion_steps - 1,
                                                   "], got ", o.teacher_last_step));
  if (!(o.teacher_temperature > 0 && o.teacher_temperature <= 1))
    return absl::InvalidArgumentError(
        absl::StrCat("teacher_temperature: must be in (0, 1], got ", o.teacher_temperature));
  if (!(o.distill_outlier_margin == 0 || (o.distill_outlier_margin >= 0.25 && o.distill_outlier_margin <= 1e6)))
    return absl::InvalidArgumentError(absl::StrCat(
        "distill_outlier_margin: must be 0 (keep every sample) or in [0.25, 1e6], got ", o.distill_outlier_margin));
  if (!(o.distill_start_share >= 0 && o.distill_start_share <= 1))
    return absl::InvalidArgumentError("distill_start_share: must be in [0, 1]");
  for (const double w : {o.w_eps, o.w_x0, o.w_contact, o.w_root, o.w_adv, o.w_vel, o.w_spread})
    if (!(w >= 0 && w <= 1e6))
      return absl::InvalidArgumentError(absl::StrCat("loss weights must be in [0, 1e6], got ", w));
  if (o.w_spread > 0) {
    constexpr int per = TrainOptions::kSpreadSamplesPerCondition;
    if (o.teacher_path.empty())
      return absl::InvalidArgumentError("w_spread: the spread term needs --teacher (it compares a student with it)");
    if (o.batch < 2 * per || o.batch % per != 0)
      return absl::InvalidArgumentError(absl::StrCat("w_spread: needs a batch that is a multiple of ", per,
                                                     " samples a condition and at least ", 2 * per, ", got ", o.batch));
    if (o.spread_features != "summary" && o.spread_features != "frames")
      return absl::InvalidArgumentError(
          absl::StrCat("spread_features: must be \"summary\" or \"frames\", got \"", o.spread_features, "\""));
    if (o.spread_through != "student" && o.spread_through != "sampler")
      return absl::InvalidArgumentError(
          absl::StrCat("spread_through: must be \"student\" or \"sampler\", got \"", o.spread_through, "\""));
    if (o.spread_refs < 1 || o.spread_refs > 1 << 20)
      return absl::InvalidArgumentError(absl::StrCat("spread_refs: must be in [1, 1048576], got ", o.spread_refs));
  }
  ASSIGN_OR_RETURN(std::vector<ClipInfo> all, IndexDataset(o.data_dir));
  std::vector<ClipInfo> chosen;
  if (o.max_clips > 0) {
    // Spread a small subset over the catalogue rather than taking the first files.
    const size_t stride = std::max<size_t>(1, all.size() / o.max_clips);
    for (size_t i = 0; i < all.size() && static_cast<int>(chosen.size()) < o.max_clips; i += stride)
      chosen.push_back(all[i]);
  } else {
    chosen = all;
  }
  ASSIGN_OR_RETURN(LoadedDataset ds, LoadDataset(chosen));
  std::vector<int> train, val;
  for (size_t i = 0; i < ds.clips.size(); ++i)
    (ds.clips[i].info.split == Split::kTrain ? train : val).push_back(static_cast<int>(i));
  if (train.empty()) return absl::InvalidArgumentError("no training clips");
  try {
    Trainer trainer(o, std::move(ds), std::move(train), std::move(val));
    return trainer.Run();
  } catch (const std::exception& e) {
    std::string what = e.what();
    return absl::InternalError(absl::StrCat("training failed: ", what.substr(0, what.find('\n'))));
  }
}

}  // namespace walkgen
