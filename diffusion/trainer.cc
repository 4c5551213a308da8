#include "diffusion/trainer.h"

#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <random>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "diffusion/model_impl.h"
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

class Trainer {
 public:
  Trainer(const TrainOptions& o, LoadedDataset ds, std::vector<int> train, std::vector<int> val)
      : o_(o), ds_(std::move(ds)), train_(std::move(train)), val_(std::move(val)) {}

  absl::StatusOr<TrainReport> Run();

 private:
  Batch MakeBatch(const std::vector<int>& pool, int batch, int length, std::mt19937_64* rng) const;
  // Root positions (B, L, 2) in metres from denormalised velocity channels.
  torch::Tensor RootPath(const torch::Tensor& x_norm, const torch::Tensor& mask) const;
  double FixedLoss(const Batch& b, const torch::Tensor& t, const torch::Tensor& noise);
  void SaveCheckpoint(int step);
  absl::StatusOr<int> LoadCheckpoint();
  absl::Status InitFrom(const std::string& path);

  TrainOptions o_;
  LoadedDataset ds_;
  std::vector<int> train_, val_;
  std::vector<torch::Tensor> clip_tensors_;  // normalised (D, frames) per clip
  std::unique_ptr<MotionModel> model_;       // its net holds the EMA weights
  UNet1D net_{nullptr};
  Discriminator disc_{nullptr};
  std::unique_ptr<torch::optim::Adam> opt_, dopt_;
  torch::Tensor sqrt_ab_, sqrt_1mab_, ab_, mean_, std_;
};

Batch Trainer::MakeBatch(const std::vector<int>& pool, int batch, int length, std::mt19937_64* rng) const {
  const int D = model_->config().feature_dim;
  Batch b;
  b.x0 = torch::zeros({batch, D, length});
  b.mask = torch::zeros({batch, 1, length});
  b.content = torch::empty({batch}, torch::kInt64);
  b.style = torch::empty({batch}, torch::kInt64);
  for (int i = 0; i < batch; ++i) {
    const Window w = SampleWindow(ds_.clips, pool, length, rng);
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
  const ModelConfig& a = init->config();
  const ModelConfig& b = model_->config();
  if (a.feature_dim != b.feature_dim || a.num_contents != b.num_contents || a.num_styles != b.num_styles ||
      a.base_channels != b.base_channels || a.blocks_per_level != b.blocks_per_level || a.embed_dim != b.embed_dim ||
      a.diffusion_steps != b.diffusion_steps)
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
  auto src = init->impl()->net->parameters();
  auto dst = net_->parameters();
  auto ema = model_->impl()->net->parameters();
  if (src.size() != dst.size()) return absl::InternalError("--init: parameter lists differ");
  for (size_t i = 0; i < src.size(); ++i) {
    dst[i].copy_(src[i]);
    ema[i].copy_(src[i]);
  }
  std::fprintf(stderr, "initialised from %s (%s)\n", path.c_str(), init->info().version.c_str());
  return absl::OkStatus();
}

absl::StatusOr<TrainReport> Trainer::Run() {
  SetComputeThreads(o_.threads);
  std::vector<const Features*> train_feats;
  for (int i : train_) train_feats.push_back(&ds_.clips[i].features);
  const NormStats stats = NormStats::Compute(train_feats);
  ModelConfig cfg = o_.model;
  cfg.num_contents = static_cast<int>(ContentNames().size());
  cfg.num_styles = static_cast<int>(StyleNames().size());
  ASSIGN_OR_RETURN(model_, MotionModel::CreateRandom(cfg, ds_.skeleton, stats, o_.seed));
  cfg = model_->config();
  const int D = cfg.feature_dim, T = cfg.diffusion_steps;

  for (ClipFeatures& c : ds_.clips) {
    Features f = c.features;
    stats.Normalize(&f);
    clip_tensors_.push_back(
        torch::from_blob(f.data.data(), {f.num_frames, f.dim}, torch::kFloat32).t().contiguous());
  }
  MotionModel::Impl* impl = model_->impl();
  sqrt_ab_ = torch::tensor(std::vector<float>(impl->sqrt_ab.begin(), impl->sqrt_ab.end()));
  sqrt_1mab_ = torch::tensor(std::vector<float>(impl->sqrt_1mab.begin(), impl->sqrt_1mab.end()));
  ab_ = torch::tensor(std::vector<float>(impl->schedule.alpha_bar.begin(), impl->schedule.alpha_bar.end()));
  mean_ = impl->mean;
  std_ = impl->std;

  torch::manual_seed(o_.seed);
  net_ = UNet1D(cfg);
  {
    // Start the EMA copy equal to the trained network.
    torch::NoGradGuard ng;
    auto src = net_->parameters();
    auto dst = impl->net->parameters();
    for (size_t i = 0; i < src.size(); ++i) dst[i].copy_(src[i]);
  }
  if (!o_.init_path.empty()) RETURN_IF_ERROR(InitFrom(o_.init_path));
  disc_ = Discriminator(D);
  opt_ = std::make_unique<torch::optim::Adam>(net_->parameters(), torch::optim::AdamOptions(o_.lr));
  dopt_ = std::make_unique<torch::optim::Adam>(disc_->parameters(),
                                               torch::optim::AdamOptions(o_.lr).betas({0.5, 0.999}));
  int step = 0;
  if (o_.resume) {
    std::ifstream probe(o_.checkpoint_path);
    if (!probe) return absl::NotFoundError(absl::StrCat("--resume: no checkpoint at ", o_.checkpoint_path));
    ASSIGN_OR_RETURN(step, LoadCheckpoint());
    std::fprintf(stderr, "resumed from %s at step %d\n", o_.checkpoint_path.c_str(), step);
  }

  // Fixed batches (train and validation) for honest loss tracking.
  std::mt19937_64 fixed_rng(o_.seed ^ 0x5eedULL);
  torch::manual_seed(o_.seed + 7);
  const int fixed_n = std::min(o_.batch, 32);
  const Batch fixed = MakeBatch(train_, fixed_n, 120, &fixed_rng);
  const auto fixed_t = torch::randint(0, T, {fixed_n}, torch::kInt64);
  const auto fixed_noise = torch::randn_like(fixed.x0);
  Batch fixed_val;
  if (!val_.empty()) fixed_val = MakeBatch(val_, fixed_n, 120, &fixed_rng);

  TrainReport report;
  report.fixed_batch_loss_before = FixedLoss(fixed, fixed_t, fixed_noise);
  std::FILE* log = nullptr;
  if (!o_.loss_log.empty()) {
    log = std::fopen(o_.loss_log.c_str(), step > 0 ? "a" : "w");
    if (!log) return absl::PermissionDeniedError(absl::StrCat("cannot write loss log ", o_.loss_log));
    if (step == 0) std::fprintf(log, "step,seconds,lr,eps,x0,contact,root,adv_g,disc,fixed_train_x0,fixed_val_x0,vel\n");
  }
  const bool tty = o_.progress && isatty(2);
  const auto t0 = std::chrono::steady_clock::now();
  const int start_step = step;
  double acc[7] = {0, 0, 0, 0, 0, 0, 0};
  int acc_n = 0;
  net_->train();
  const int contact_off = D - 4;
  while (step < o_.steps) {
    // Per-step seeding makes a resumed run identical to an uninterrupted one.
    std::mt19937_64 rng(o_.seed * 1000003ULL + step);
    torch::manual_seed(o_.seed * 1000003ULL + step);
    std::uniform_int_distribution<int> len_dist(o_.window_min, o_.window_max);
    const int L = PaddedLength(len_dist(rng));
    Batch b = MakeBatch(train_, o_.batch, L, &rng);
    const int B = o_.batch;
    auto t = torch::randint(0, T, {B}, torch::kInt64);
    auto noise = torch::randn_like(b.x0) * b.mask;
    auto drop_c = torch::rand({B}) < o_.cond_drop;
    auto drop_s = torch::rand({B}) < o_.cond_drop;
    auto c_in = torch::where(drop_c, torch::full_like(b.content, cfg.num_contents), b.content);
    auto s_in = torch::where(drop_s, torch::full_like(b.style, cfg.num_styles), b.style);
    auto sa = sqrt_ab_.index({t}).view({-1, 1, 1}), s1 = sqrt_1mab_.index({t}).view({-1, 1, 1});
    auto xt = (sa * b.x0 + s1 * noise) * b.mask;
    // The network predicts the clean motion x0'; eps' follows analytically. Predicting eps
    // directly made the 134 white-noise channels squeeze through 128-channel layers, a floor
    // of ~0.23 on the eps error at every step that left samples noisy (measured, run v1).
    auto x0p = net_->forward(xt, t, c_in, s_in, b.mask) * b.mask;
    auto eps = (xt - sa * x0p) / s1;
    const auto valid = b.mask.sum().clamp_min(1.0);
    // The paper's eps-MSE, with min-SNR-5 weighting (Hang et al. 2023) so the nearly
    // noise-free steps, where eps' = SNR-amplified x0 error, do not dominate.
    auto snr = (sa * sa) / (s1 * s1);
    auto l_eps = (snr.clamp_max(5.0) / snr * (eps - noise).pow(2) * b.mask).sum() / (valid * D);
    // MDM's plain x0 reconstruction: it trains the high-noise steps, which the eps loss all
    // but ignores (their weight there is SNR -> 0) yet which lay out the whole walk.
    auto l_x0 = ((x0p - b.x0).pow(2) * b.mask).sum() / (valid * D);
    // Frame-to-frame differences of x0' against the data's: the per-frame losses above let
    // each frame's error be independent of its neighbours'. Tried against the samples' jitter
    // (1.7x the real clips' jerk): at weight 1 it left the jitter unchanged (models/EVAL.md),
    // so it is off by default. Only pairs of frames that are both inside the window count.
    torch::Tensor l_vel = torch::zeros({});
    if (o_.w_vel > 0) {
      const int64_t n = x0p.size(2);
      auto pair = b.mask.narrow(2, 1, n - 1) * b.mask.narrow(2, 0, n - 1);
      auto dp = x0p.narrow(2, 1, n - 1) - x0p.narrow(2, 0, n - 1);
      auto dt = b.x0.narrow(2, 1, n - 1) - b.x0.narrow(2, 0, n - 1);
      l_vel = ((dp - dt).pow(2) * pair).sum() / (pair.sum().clamp_min(1.0) * D);
    }
    auto w = ab_.index({t}).view({-1, 1, 1});  // alpha_bar weighting of the adversarial terms
    auto c_pred = x0p.narrow(1, contact_off, 4) * std_.narrow(1, contact_off, 4) + mean_.narrow(1, contact_off, 4);
    auto c_true = b.x0.narrow(1, contact_off, 4) * std_.narrow(1, contact_off, 4) + mean_.narrow(1, contact_off, 4);
    auto l_contact = ((c_pred - c_true).pow(2) * b.mask).sum() / (valid * 4);
    auto l_root = (RootPath(x0p, b.mask) - RootPath(b.x0, b.mask)).pow(2).sum() / (valid * 2);
    torch::Tensor l_adv = torch::zeros({});
    torch::Tensor l_disc = torch::zeros({});
    if (o_.w_adv > 0) {
      l_adv = (w.view({-1}) * 0.5 * (disc_->forward(x0p, b.mask) - 1).pow(2)).mean();
    }
    auto loss = o_.w_eps * l_eps + o_.w_x0 * l_x0 + o_.w_contact * l_contact + o_.w_root * l_root + o_.w_adv * l_adv +
                o_.w_vel * l_vel;

    const double warm = std::min(1.0, (step + 1.0) / std::max(1, o_.warmup));
    const double progress = static_cast<double>(step) / std::max(1, o_.steps);
    const double lr = o_.lr * warm * (0.1 + 0.9 * 0.5 * (1 + std::cos(M_PI * progress)));
    for (auto& g : opt_->param_groups()) static_cast<torch::optim::AdamOptions&>(g.options()).lr(lr);
    opt_->zero_grad();
    loss.backward();
    torch::nn::utils::clip_grad_norm_(net_->parameters(), o_.grad_clip);
    opt_->step();

    if (o_.w_adv > 0) {
      // 1/2 ||D(x0) - 1||^2 + 1/2 ||D(x0')||^2 on the detached prediction.
      auto xf = x0p.detach();
      auto wd = w.view({-1});
      l_disc = (wd * 0.5 * ((disc_->forward(b.x0, b.mask) - 1).pow(2) + disc_->forward(xf, b.mask).pow(2))).mean();
      dopt_->zero_grad();
      l_disc.backward();
      dopt_->step();
    }
    {
      torch::NoGradGuard ng;
      const double d = std::min(o_.ema_decay, (1.0 + step) / (10.0 + step));
      auto src = net_->parameters();
      auto dst = impl->net->parameters();
      for (size_t i = 0; i < src.size(); ++i) dst[i].mul_(d).add_(src[i], 1 - d);
    }
    ++step;
    acc[0] += l_eps.item<double>();
    acc[1] += l_contact.item<double>();
    acc[2] += l_root.item<double>();
    acc[3] += l_adv.item<double>();
    acc[4] += l_disc.item<double>();
    acc[5] += l_x0.item<double>();
    acc[6] += l_vel.item<double>();
    ++acc_n;
    const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const double rate = (step - start_step) / std::max(secs, 1e-9);
    const double eta = (o_.steps - step) / std::max(rate, 1e-9);
    if (tty) {
      const int width = 24, filled = static_cast<int>(width * static_cast<double>(step) / o_.steps);
      std::fprintf(stderr, "\r[%s%s] %d/%d %.2f steps/s eps %.4f contact %.4f root %.4f adv %.3f D %.3f ETA %dm%02ds ",
                   std::string(filled, '#').c_str(), std::string(width - filled, '.').c_str(), step, o_.steps, rate,
                   l_eps.item<double>(), l_contact.item<double>(), l_root.item<double>(), l_adv.item<double>(),
                   l_disc.item<double>(), static_cast<int>(eta) / 60, static_cast<int>(eta) % 60);
    }
    if (step % o_.log_every == 0 || step == o_.steps) {
      for (double& a : acc) a /= acc_n;
      net_->eval();
      const double ft = FixedLoss(fixed, fixed_t, fixed_noise);
      const double fv = val_.empty() ? NAN : FixedLoss(fixed_val, fixed_t, fixed_noise);
      net_->train();
      if (!tty && o_.progress)
        std::fprintf(stderr, "step %d/%d %.2f steps/s lr %.2e eps %.4f x0 %.4f contact %.4f root %.4f adv %.3f D %.3f "
                     "fixed-x0 train %.4f val %.4f ETA %dm%02ds\n",
                     step, o_.steps, rate, lr, acc[0], acc[5], acc[1], acc[2], acc[3], acc[4], ft, fv,
                     static_cast<int>(eta) / 60, static_cast<int>(eta) % 60);
      if (log) {
        std::fprintf(log, "%d,%.1f,%.3e,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f\n", step, secs, lr, acc[0], acc[5],
                     acc[1], acc[2], acc[3], acc[4], ft, fv, acc[6]);
        std::fflush(log);
      }
      report.last_eps = acc[0];
      report.last_contact = acc[1];
      report.last_root = acc[2];
      report.last_adv = acc[3];
      report.last_disc = acc[4];
      report.last_vel = acc[6];
      for (double& a : acc) a = 0;
      acc_n = 0;
    }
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
  report.fixed_batch_loss_after = FixedLoss(fixed, fixed_t, fixed_noise);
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
  if (o.resume && !o.init_path.empty())
    return absl::InvalidArgumentError("init: --init starts a new run and --resume continues one; pass one of them");
  if (o.w_eps < 0 || o.w_x0 < 0 || o.w_contact < 0 || o.w_root < 0 || o.w_adv < 0 || o.w_vel < 0)
    return absl::InvalidArgumentError("loss weights must be >= 0");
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
