#include "diffusion/motion_model.h"

#include <dlfcn.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <fstream>
#include <mutex>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "diffusion/model_impl.h"
#include "motion/bvh.h"
#include "motion/foot_lock.h"
#include "base/status_macros.h"

namespace walkgen {

namespace {
constexpr char kFormat[] = "walkgen-model";
// 2: the network predicts x0 (version 1 files predicted eps and are not loadable).
constexpr int64_t kFormatVersion = 2;
constexpr double kTypicalWalkSpeed = 3.8;  // cm/frame at 30 fps: 114 cm/s
// A continued walk's first frames ease from the history's continuation into the sample.
constexpr int kSeamFrames = 10;
double SeamWeight(int i, int frames) {
  const double x = static_cast<double>(i + 1) / (frames + 1);
  return x * x * (3 - 2 * x);
}

uint64_t Fnv1a(const unsigned char* p, size_t n, uint64_t h = 1469598103934665603ull) {
  for (size_t i = 0; i < n; ++i) {
    h ^= p[i];
    h *= 1099511628211ull;
  }
  return h;
}
uint64_t Fnv1a(const std::string& bytes) {
  return Fnv1a(reinterpret_cast<const unsigned char*>(bytes.data()), bytes.size());
}

// LibTorch archives store tensors uncompressed and do not verify the zip CRCs, so flipped
// bytes in the weights would load silently; the model file carries its own checksum.
int64_t WeightsChecksum(torch::nn::Module& net) {
  uint64_t h = 1469598103934665603ull;
  for (const auto& p : net.named_parameters()) {
    const torch::Tensor t = p.value().detach().contiguous();
    h = Fnv1a(reinterpret_cast<const unsigned char*>(p.key().data()), p.key().size(), h);
    h = Fnv1a(static_cast<const unsigned char*>(t.data_ptr()), t.numel() * t.element_size(), h);
  }
  return static_cast<int64_t>(h);
}

// LibTorch's CPU generator (mt19937) keeps only the low 32 bits of its seed, so seeds 1 and
// 1 + 2^32 gave the same walk, and walkgen-eval's --seed (in the high bits) changed nothing.
// Seeds below 2^32 keep their walks; the high bits of larger ones are folded in (the
// SplitMix64 finaliser), so every bit of a caller's seed counts.
at::Generator SeededGenerator(uint64_t seed) {
  uint64_t hi = seed >> 32;
  if (hi != 0) {
    hi = (hi ^ (hi >> 30)) * 0xbf58476d1ce4e5b9ULL;
    hi = (hi ^ (hi >> 27)) * 0x94d049bb133111ebULL;
    hi ^= hi >> 31;
    seed = (seed & 0xffffffffULL) ^ (hi & 0xffffffffULL) ^ (hi >> 32);
    seed &= 0xffffffffULL;
  }
  return at::detail::createCPUGenerator(seed);
}

// `steps` indices spread evenly over [end, start], descending, repeats dropped.
std::vector<int> Spread(int start, int end, int steps) {
  std::vector<int> ts;
  for (int i = steps - 1; i >= 0; --i) {
    const int t = steps == 1 ? start
                             : end + static_cast<int>(std::lround(static_cast<double>(i) * (start - end) / (steps - 1)));
    if (ts.empty() || ts.back() != t) ts.push_back(t);
  }
  return ts;
}
}  // namespace

std::vector<int> SamplerTimesteps(SamplerKind sampler, int start, int steps, const SamplingLimits& limits) {
  std::vector<int> ts;
  if (sampler == SamplerKind::kDdpm || steps > start) {
    for (int t = start; t >= 0; --t) ts.push_back(t);
    return ts;
  }
  if (sampler == SamplerKind::kDdim) return Spread(start, std::clamp(limits.ddim_last_step, 0, start), steps);
  ts.push_back(start);
  if (steps <= 1 || start == 0) return ts;
  const int from = std::clamp(static_cast<int>(std::lround(limits.fast_refine_from * start)), 0, start - 1);
  for (int t : Spread(from, std::clamp(limits.fast_last_step, 0, from), steps - 1)) ts.push_back(t);
  return ts;
}

absl::Status ValidateSamplingLimits(const SamplingLimits& l, int T) {
  const auto in = [](double v, double lo, double hi) { return std::isfinite(v) && v >= lo && v <= hi; };
  if (l.default_ddim_steps < 1)  // capped at T where it is used
    return absl::InvalidArgumentError(absl::StrCat("default_ddim_steps: ", l.default_ddim_steps, " is below 1"));
  if (l.ddim_last_step < 0 || l.ddim_last_step >= T)
    return absl::InvalidArgumentError(absl::StrCat("ddim_last_step: ", l.ddim_last_step, " is not in [0, ", T - 1, "]"));
  if (l.transfer_ddim_last_step < 0 || l.transfer_ddim_last_step >= T)
    return absl::InvalidArgumentError(
        absl::StrCat("transfer_ddim_last_step: ", l.transfer_ddim_last_step, " is not in [0, ", T - 1, "]"));
  if (!in(l.default_ddim_eta, 0, 1))
    return absl::InvalidArgumentError(absl::StrCat("default_ddim_eta: ", l.default_ddim_eta, " is not in [0, 1]"));
  if (!(std::isfinite(l.max_guidance) && l.max_guidance > 0))
    return absl::InvalidArgumentError(absl::StrCat("max_guidance: ", l.max_guidance, " is not finite and positive"));
  if (l.max_fast_steps < 1 || l.max_fast_steps > T)
    return absl::InvalidArgumentError(absl::StrCat("max_fast_steps: ", l.max_fast_steps, " is not in [1, ", T, "]"));
  if (l.default_fast_steps < 1 || l.default_fast_steps > l.max_fast_steps)
    return absl::InvalidArgumentError(
        absl::StrCat("default_fast_steps: ", l.default_fast_steps, " is not in [1, ", l.max_fast_steps, "]"));
  if (!(in(l.fast_refine_from, 0, 1) && l.fast_refine_from > 0))
    return absl::InvalidArgumentError(absl::StrCat("fast_refine_from: ", l.fast_refine_from, " is not in (0, 1]"));
  if (l.fast_last_step < 0 || l.fast_last_step >= T)
    return absl::InvalidArgumentError(absl::StrCat("fast_last_step: ", l.fast_last_step, " is not in [0, ", T - 1, "]"));
  if (!in(l.fast_eta, 0, 1))
    return absl::InvalidArgumentError(absl::StrCat("fast_eta: ", l.fast_eta, " is not in [0, 1]"));
  if (!in(l.fast_noise_mean_scale, 0, 1))
    return absl::InvalidArgumentError(
        absl::StrCat("fast_noise_mean_scale: ", l.fast_noise_mean_scale, " is not in [0, 1]"));
  RETURN_IF_ERROR(ValidateTemperature(l.default_temperature, "default_temperature"));
  RETURN_IF_ERROR(ValidateTemperature(l.fast_default_temperature, "fast_default_temperature"));
  RETURN_IF_ERROR(ValidateTemperature(l.transfer_temperature, "transfer_temperature"));
  RETURN_IF_ERROR(ValidateSmoothSigma(l.smooth_sigma, "smooth_sigma"));
  return ValidateSmoothSigma(l.fast_smooth_sigma, "fast_smooth_sigma");
}

void ScaleRowMeans(float* x, int channels, int frames, double scale) {
  if (frames <= 0) return;
  for (int c = 0; c < channels; ++c) {
    float* row = x + static_cast<size_t>(c) * frames;
    double sum = 0;
    for (int i = 0; i < frames; ++i) sum += row[i];
    const float shift = static_cast<float>((scale - 1.0) * sum / frames);
    for (int i = 0; i < frames; ++i) row[i] += shift;
  }
}

absl::Status ValidateTemperature(double temperature, absl::string_view field) {
  if (!(std::isfinite(temperature) && temperature >= kMinTemperature && temperature <= 1))
    return absl::InvalidArgumentError(absl::StrCat(field, ": must be in [", kMinTemperature, ", 1], got ", temperature));
  return absl::OkStatus();
}

absl::Status ValidateSmoothSigma(double sigma, absl::string_view field) {
  if (!(std::isfinite(sigma) && sigma >= 0 && sigma <= 30))
    return absl::InvalidArgumentError(absl::StrCat(field, ": ", sigma, " frames is not in [0, 30]"));
  return absl::OkStatus();
}

const char* SamplerName(SamplerKind s) {
  switch (s) {
    case SamplerKind::kDdim:
      return "DDIM";
    case SamplerKind::kFast:
      return "FAST";
    case SamplerKind::kDdpm:
      break;
  }
  return "DDPM";
}

bool ParseSamplerName(const std::string& name, SamplerKind* out) {
  if (name == "ddpm") *out = SamplerKind::kDdpm;
  else if (name == "ddim") *out = SamplerKind::kDdim;
  else if (name == "fast") *out = SamplerKind::kFast;
  else return false;
  return true;
}

bool SameArchitecture(const ModelConfig& a, const ModelConfig& b) {
  return a.feature_dim == b.feature_dim && a.num_contents == b.num_contents && a.num_styles == b.num_styles &&
         a.base_channels == b.base_channels && a.blocks_per_level == b.blocks_per_level && a.embed_dim == b.embed_dim &&
         a.diffusion_steps == b.diffusion_steps;
}

// One request's sampling state. Every random draw comes from `gen`, seeded from the
// request's seed, so a sample depends only on (model, spec), never on its batch mates.
class SampleJob : public DenoiseJob {
 public:
  int total_steps() const override { return static_cast<int>(timesteps.size()); }
  int steps_done() const override { return done_steps; }
  // Whether this step's pass needs the extra (unconditional) row.
  bool GuidedNow() const { return guidance != 1.0f && timesteps[done_steps] >= guidance_min_t; }

  int frames = 0;
  int content = 0, style = 0;
  float guidance = 1.0f;
  // Guidance applies only while t >= guidance_min_t, and its unconditional branch keeps the
  // content when guide_style_only (TransferSpec explains both).
  int guidance_min_t = 0;
  bool guide_style_only = false;
  SamplerKind sampler = SamplerKind::kDdpm;
  float eta = 0.0f;  // DDIM's stochasticity
  float temperature = 1.0f;  // the standard deviation of every noise the job draws
  // Whether this step's pass runs on the student: the few-step sampler's first step only.
  bool StudentNow() const { return sampler == SamplerKind::kFast && done_steps == 0; }
  int network() const override { return StudentNow() ? 1 : 0; }
  std::vector<int> timesteps;
  int done_steps = 0;
  at::Generator gen;
  torch::Tensor x;       // (1, D, frames): x_t, then x_0 when done
  torch::Tensor x0_hat;  // (1, D, frames): latest clean prediction
  RootStart start;       // where decoding starts (frame 0, history included)
  // Mixed styles: per style weights summing to 1, plus a 0 for the null style; empty when
  // conditioned on `style` alone.
  std::vector<float> style_weights;

  // Continuation: the first `history` frames are given, not generated, and not returned.
  int history = 0;
  std::vector<float> known;  // (D, history) row-major, normalised
  // Path following: the generated frames' root channels are steered at every step.
  std::optional<SteeringPlan> plan;
  RootStart steer_start;  // where the generated frames begin
  SteeringScratch steer_scratch;
  std::vector<float> lat, fwd, turn;  // the generated frames' root channels, denormalised
};

MotionModel::MotionModel(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
MotionModel::~MotionModel() = default;
const ModelInfo& MotionModel::info() const { return impl_->info; }
const NormStats& MotionModel::normalisation() const { return impl_->stats; }
const ModelConfig& MotionModel::config() const { return impl_->config; }

absl::Status MotionModel::SetSampling(const SamplingLimits& limits) {
  RETURN_IF_ERROR(ValidateSamplingLimits(limits, impl_->config.diffusion_steps));
  impl_->info.sampling = limits;
  return absl::OkStatus();
}

namespace {
// Looked up at run time: which BLAS LibTorch ends up with is the system's choice
// (update-alternatives), and only OpenBLAS has these entry points.
template <typename Fn>
Fn BlasEntry(const char* name) {
  return reinterpret_cast<Fn>(dlsym(RTLD_DEFAULT, name));
}
}  // namespace

int BlasThreads() {
  static const auto get = BlasEntry<int (*)()>("openblas_get_num_threads");
  return get != nullptr ? get() : -1;
}

bool SetBlasThreads(int threads) {
  static const auto set = BlasEntry<void (*)(int)>("openblas_set_num_threads");
  if (set == nullptr || threads < 1) return false;
  set(threads);
  return true;
}

void SetComputeThreads(int threads) {
  static std::once_flag once;
  std::call_once(once, [] {
    // Inter-op parallelism is unused (one forward at a time) and may only be set once.
    at::set_num_interop_threads(1);
    SetBlasThreads(1);
  });
  // Threads started later (a scheduler's lanes) take this count when they first compute.
  if (threads > 0) at::set_num_threads(threads);
}

namespace {
std::atomic<bool> g_parallel_step_prep{true};
}  // namespace

void SetParallelStepPrep(bool on) { g_parallel_step_prep.store(on); }

void ParallelFor(int n, absl::FunctionRef<void(int)> fn) {
  if (n <= 0) return;
  at::parallel_for(0, n, 1, [&](int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i) fn(static_cast<int>(i));
  });
}

absl::StatusOr<std::unique_ptr<MotionModel>> MotionModel::CreateRandom(const ModelConfig& config,
                                                                       const Skeleton& skeleton,
                                                                       const NormStats& stats, uint64_t seed) {
  auto impl = std::make_unique<Impl>();
  ASSIGN_OR_RETURN(impl->info.spec, FeatureSpec::ForSkeleton(skeleton));
  impl->config = config;
  impl->config.feature_dim = impl->info.spec.Dim();
  if (static_cast<int>(stats.mean.size()) != impl->config.feature_dim || stats.std.size() != stats.mean.size())
    return absl::InvalidArgumentError(absl::StrCat("normalisation statistics have ", stats.mean.size(),
                                                   " features; the skeleton needs ", impl->config.feature_dim));
  if (config.base_channels < 8 || config.base_channels % 4 != 0 || config.embed_dim < 4 ||
      config.embed_dim % 2 != 0 || config.blocks_per_level < 1 || config.diffusion_steps < 2)
    return absl::InvalidArgumentError("invalid model config");
  try {
    torch::manual_seed(seed);
    impl->net = UNet1D(impl->config);
    // The network starts its output and FiLM layers at zero (right for training, which
    // overwrites these weights); a model used untrained, in tests, needs a response that
    // depends on its inputs and conditions.
    torch::NoGradGuard ng;
    for (auto& p : impl->net->named_parameters())
      if (p.value().abs().sum().item<double>() == 0.0) p.value().normal_(0.0, 0.05);
    impl->net->eval();
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("creating the network failed: ", e.what()));
  }
  impl->info.skeleton = skeleton;
  impl->info.contents = ContentNamesForModel(impl->config.num_contents);
  impl->info.styles = StyleNamesForModel(impl->config.num_styles);
  impl->stats = stats;
  impl->Finish("walkgen-random");
  return std::unique_ptr<MotionModel>(new MotionModel(std::move(impl)));
}

std::vector<std::string> ContentNamesForModel(int n) {
  std::vector<std::string> names = ContentNames();
  names.resize(n, "");
  for (int i = 0; i < n; ++i)
    if (names[i].empty()) names[i] = absl::StrCat("content-", i);
  return names;
}

std::vector<std::string> StyleNamesForModel(int n) {
  std::vector<std::string> names = StyleNames();
  names.resize(n, "");
  for (int i = 0; i < n; ++i)
    if (names[i].empty()) names[i] = absl::StrCat("style-", i);
  return names;
}

double ModelInfo::WalkSpeed(int content, int style, const StyleMix& mix) const {
  const int S = static_cast<int>(styles.size());
  auto at = [&](int s) {
    const size_t i = static_cast<size_t>(content) * S + s;
    return i < walk_speed.size() ? walk_speed[i] : kTypicalWalkSpeed;
  };
  if (mix.empty()) return at(style);
  double sum = 0, w = 0;
  for (const auto& [s, weight] : mix) {
    sum += weight * at(s);
    w += weight;
  }
  return w > 0 ? sum / w : kTypicalWalkSpeed;
}

void MotionModel::Impl::Finish(const std::string& version) {
  info.walk_speed.assign(info.contents.size() * info.styles.size(), kTypicalWalkSpeed);
  schedule = NoiseSchedule(config.diffusion_steps);
  info.diffusion_steps = config.diffusion_steps;
  info.version = version;
  info.parameters = CountParameters(*net);
  const int D = config.feature_dim;
  mean = torch::from_blob(stats.mean.data(), {1, D, 1}, torch::kFloat32).clone();
  std = torch::from_blob(stats.std.data(), {1, D, 1}, torch::kFloat32).clone();
  sqrt_ab.clear();
  sqrt_1mab.clear();
  for (double ab : schedule.alpha_bar) {
    sqrt_ab.push_back(std::sqrt(ab));
    sqrt_1mab.push_back(std::sqrt(1 - ab));
  }
}

absl::Status MotionModel::Save(const std::string& path) const {
  try {
    torch::serialize::OutputArchive ar;
    ar.write("format", c10::IValue(std::string(kFormat)));
    ar.write("format_version", c10::IValue(kFormatVersion));
    const ModelConfig& c = impl_->config;
    ar.write("config", torch::tensor(std::vector<int64_t>{c.feature_dim, c.num_contents, c.num_styles, c.base_channels,
                                                          c.blocks_per_level, c.embed_dim, c.diffusion_steps}));
    ar.write("mean", impl_->mean.flatten());
    ar.write("std", impl_->std.flatten());
    ar.write("contents", c10::IValue(absl::StrJoin(impl_->info.contents, "\n")));
    ar.write("styles", c10::IValue(absl::StrJoin(impl_->info.styles, "\n")));
    ar.write("skeleton_bvh", c10::IValue(WriteBvhHierarchy(impl_->info.skeleton)));
    torch::serialize::OutputArchive weights;
    impl_->net->save(weights);
    ar.write("model", weights);
    ar.write("weights_checksum", c10::IValue(WeightsChecksum(*impl_->net)));
    if (!impl_->info.distilled_from.empty()) ar.write("distilled_from", c10::IValue(impl_->info.distilled_from));
    if (impl_->info.walk_speed_measured)
      ar.write("walk_speed", torch::tensor(impl_->info.walk_speed, torch::kFloat64));
    ar.save_to(path);
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("saving model to ", path, " failed: ", e.what()));
  }
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<MotionModel>> MotionModel::Load(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("model file '", path, "' cannot be opened"));
  std::stringstream buf;
  buf << in.rdbuf();
  const std::string bytes = buf.str();
  if (bytes.size() < 4 || bytes.compare(0, 2, "PK") != 0)
    return absl::InvalidArgumentError(absl::StrCat("'", path, "' is not a walkgen model (not a LibTorch archive)"));
  auto impl = std::make_unique<Impl>();
  std::vector<double> speeds;
  try {
    torch::serialize::InputArchive ar;
    std::istringstream is(bytes);
    ar.load_from(is);
    c10::IValue v;
    if (!ar.try_read("format", v) || !v.isString() || v.toStringRef() != kFormat)
      return absl::InvalidArgumentError(absl::StrCat("'", path, "' is a LibTorch archive but not a walkgen model"));
    if (!ar.try_read("format_version", v) || !v.isInt() || v.toInt() != kFormatVersion)
      return absl::InvalidArgumentError(absl::StrCat("'", path, "': unsupported walkgen model format version"));
    torch::Tensor cfg, mean, std;
    ar.read("config", cfg);
    if (cfg.numel() != 7) return absl::InvalidArgumentError(absl::StrCat("'", path, "': bad config record"));
    auto c = cfg.to(torch::kInt64);
    ModelConfig& mc = impl->config;
    mc.feature_dim = c[0].item<int>();
    mc.num_contents = c[1].item<int>();
    mc.num_styles = c[2].item<int>();
    mc.base_channels = c[3].item<int>();
    mc.blocks_per_level = c[4].item<int>();
    mc.embed_dim = c[5].item<int>();
    mc.diffusion_steps = c[6].item<int>();
    if (mc.feature_dim <= 0 || mc.num_contents <= 0 || mc.num_styles <= 0 || mc.base_channels < 8 ||
        mc.base_channels > 4096 || mc.blocks_per_level < 1 || mc.blocks_per_level > 16 || mc.embed_dim < 4 ||
        mc.embed_dim > 4096 || mc.diffusion_steps < 2 || mc.diffusion_steps > 10000)
      return absl::InvalidArgumentError(absl::StrCat("'", path, "': config out of range"));
    ar.read("mean", mean);
    ar.read("std", std);
    if (mean.numel() != mc.feature_dim || std.numel() != mc.feature_dim)
      return absl::InvalidArgumentError(absl::StrCat("'", path, "': normalisation statistics do not match the config"));
    mean = mean.to(torch::kFloat32).contiguous();
    std = std.to(torch::kFloat32).contiguous();
    impl->stats.mean.assign(mean.data_ptr<float>(), mean.data_ptr<float>() + mc.feature_dim);
    impl->stats.std.assign(std.data_ptr<float>(), std.data_ptr<float>() + mc.feature_dim);
    ar.read("contents", v);
    impl->info.contents = absl::StrSplit(v.toStringRef(), '\n');
    ar.read("styles", v);
    impl->info.styles = absl::StrSplit(v.toStringRef(), '\n');
    if (static_cast<int>(impl->info.contents.size()) != mc.num_contents ||
        static_cast<int>(impl->info.styles.size()) != mc.num_styles)
      return absl::InvalidArgumentError(absl::StrCat("'", path, "': label lists do not match the config"));
    ar.read("skeleton_bvh", v);
    absl::StatusOr<BvhClip> sk = ParseBvh(v.toStringRef() + "MOTION\nFrames: 0\nFrame Time: 0.0333333\n");
    if (!sk.ok()) return absl::InvalidArgumentError(absl::StrCat("'", path, "': bad skeleton: ", sk.status().message()));
    impl->info.skeleton = sk->skeleton;
    ASSIGN_OR_RETURN(impl->info.spec, FeatureSpec::ForSkeleton(impl->info.skeleton));
    if (impl->info.spec.Dim() != mc.feature_dim)
      return absl::InvalidArgumentError(absl::StrCat("'", path, "': skeleton does not match the feature size"));
    impl->net = UNet1D(mc);
    torch::serialize::InputArchive weights;
    ar.read("model", weights);
    impl->net->load(weights);
    impl->net->eval();
    if (!ar.try_read("weights_checksum", v) || !v.isInt() || v.toInt() != WeightsChecksum(*impl->net))
      return absl::InvalidArgumentError(absl::StrCat("'", path, "' is corrupt: weights checksum mismatch"));
    if (ar.try_read("distilled_from", v) && v.isString()) impl->info.distilled_from = v.toStringRef();
    // Optional (older files measure at serving start instead, CalibrateWalkSpeeds).
    torch::Tensor t;
    if (ar.try_read("walk_speed", t)) {
      t = t.to(torch::kFloat64).contiguous();
      speeds.assign(t.data_ptr<double>(), t.data_ptr<double>() + t.numel());
    }
  } catch (const std::exception& e) {
    std::string what = e.what();
    what = what.substr(0, what.find('\n'));
    return absl::InvalidArgumentError(
        absl::StrCat("'", path, "' is truncated, corrupt or not a walkgen model: ", what));
  }
  impl->Finish(absl::StrFormat("walkgen-v1-%08x", static_cast<uint32_t>(Fnv1a(bytes))));
  if (!speeds.empty()) {
    std::unique_ptr<MotionModel> model(new MotionModel(std::move(impl)));
    if (absl::Status st = model->SetWalkSpeeds(std::move(speeds)); !st.ok())
      return absl::InvalidArgumentError(absl::StrCat("'", path, "': ", st.message()));
    return model;
  }
  return std::unique_ptr<MotionModel>(new MotionModel(std::move(impl)));
}

namespace {
// Where decoding starts for a placed walk; InvalidArgument for a placement out of range.
absl::StatusOr<RootStart> PlacedStart(const Placement& p, double height) {
  if (!std::isfinite(p.x) || !std::isfinite(p.z) || !std::isfinite(p.yaw) || std::abs(p.x) > 1e8 ||
      std::abs(p.z) > 1e8)
    return absl::InvalidArgumentError("start: x, z and yaw must be finite, |x| and |z| at most 1e8 cm");
  return RootStart{{p.x, height, p.z}, WrapAngle(p.yaw)};
}
}  // namespace

absl::StatusOr<float> ResolveTemperature(const ModelInfo& info, SamplerKind sampler, std::optional<float> temperature) {
  if (!temperature) return info.sampling.DefaultTemperature(sampler);
  RETURN_IF_ERROR(ValidateTemperature(*temperature, "temperature"));
  return *temperature;
}

absl::StatusOr<float> ResolveEta(const ModelInfo& info, SamplerKind sampler, std::optional<float> eta) {
  if (sampler != SamplerKind::kDdim) {
    if (eta) return absl::InvalidArgumentError("eta: only the DDIM sampler takes eta");
    return sampler == SamplerKind::kFast ? info.sampling.fast_eta : 0.0f;
  }
  if (!eta) return info.sampling.default_ddim_eta;
  if (!std::isfinite(*eta) || *eta < 0 || *eta > 1)
    return absl::InvalidArgumentError(absl::StrCat("eta: must be in [0, 1], got ", *eta));
  return *eta;
}

absl::Status ValidateCommon(const ModelInfo& info, int style, float guidance, SamplerKind sampler) {
  if (style < 0 || style >= static_cast<int>(info.styles.size()))
    return absl::InvalidArgumentError(absl::StrCat("style: id ", style, " out of range [0, ", info.styles.size(), ")"));
  const float max_guidance = info.sampling.max_guidance;
  if (!std::isfinite(guidance) || guidance < 0 || guidance > max_guidance)
    return absl::InvalidArgumentError(absl::StrCat("guidance: must be finite in [0, ", max_guidance, "], got ", guidance));
  if (sampler != SamplerKind::kDdpm && sampler != SamplerKind::kDdim && sampler != SamplerKind::kFast)
    return absl::InvalidArgumentError("sampler: unknown sampler");
  if (sampler == SamplerKind::kFast && !info.HasFastSampler())
    return absl::InvalidArgumentError("sampler: this model has no few-step student attached (use DDIM or DDPM)");
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<DenoiseJob>> MotionModel::NewJob(const SampleSpec& s) const {
  const ModelInfo& info = impl_->info;
  const int T = impl_->config.diffusion_steps;
  if (s.content < 0 || s.content >= static_cast<int>(info.contents.size()))
    return absl::InvalidArgumentError(absl::StrCat("content: id ", s.content, " out of range [0, ", info.contents.size(), ")"));
  RETURN_IF_ERROR(ValidateCommon(info, s.style, s.guidance, s.sampler));
  const bool frames_from_path = s.frames == 0 && !s.steering.path.empty();
  if (!frames_from_path && (s.frames < info.min_frames || s.frames > info.max_frames))
    return absl::InvalidArgumentError(
        absl::StrCat("frames: ", s.frames, " out of range [", info.min_frames, ", ", info.max_frames, "]"));
  int steps = s.steps;
  if (s.sampler == SamplerKind::kDdpm) {
    if (steps != 0 && steps != T)
      return absl::InvalidArgumentError(absl::StrCat("steps: DDPM runs all ", T, " steps; got ", steps, " (use DDIM for fewer)"));
    steps = T;
  } else if (s.sampler == SamplerKind::kFast) {
    const int max = info.sampling.max_fast_steps;
    if (steps == 0) steps = info.DefaultFastSteps();
    if (steps < 1 || steps > max)
      return absl::InvalidArgumentError(absl::StrCat("steps: the few-step sampler needs 1 to ", max, ", got ", steps));
  } else {
    if (steps == 0) steps = info.DefaultDdimSteps();
    if (steps < 1 || steps > T) return absl::InvalidArgumentError(absl::StrCat("steps: DDIM needs 1 to ", T, ", got ", steps));
  }
  auto job = std::make_unique<SampleJob>();
  job->frames = s.frames;
  job->content = s.content;
  job->style = s.style;
  job->guidance = s.guidance;
  job->sampler = s.sampler;
  ASSIGN_OR_RETURN(job->eta, ResolveEta(info, s.sampler, s.eta));
  ASSIGN_OR_RETURN(job->temperature, ResolveTemperature(info, s.sampler, s.temperature));
  job->timesteps = SamplerTimesteps(s.sampler, T - 1, steps, info.sampling);
  ASSIGN_OR_RETURN(job->style_weights, StyleWeights(info, s.style_mix));
  RETURN_IF_ERROR(SetUpSteering(s, job.get()));
  try {
    job->gen = SeededGenerator(s.seed);
    const int D = impl_->config.feature_dim;
    job->x = torch::randn({1, D, job->frames}, job->gen);
    if (s.sampler == SamplerKind::kFast && info.sampling.fast_noise_mean_scale != 1.0)
      ScaleRowMeans(job->x.data_ptr<float>(), D, job->frames, info.sampling.fast_noise_mean_scale);
    if (job->temperature != 1.0f) job->x.mul_(job->temperature);
    job->x0_hat = torch::zeros_like(job->x);
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("creating a sample failed: ", e.what()));
  }
  return std::unique_ptr<DenoiseJob>(std::move(job));
}

absl::StatusOr<std::vector<float>> MotionModel::StyleWeights(const ModelInfo& info, const StyleMix& mix) {
  if (mix.empty()) return std::vector<float>();
  const int S = static_cast<int>(info.styles.size());
  std::vector<float> w(S + 1, 0.0f);
  double sum = 0;
  for (size_t i = 0; i < mix.size(); ++i) {
    const auto [style, weight] = mix[i];
    if (style < 0 || style >= S)
      return absl::InvalidArgumentError(absl::StrCat("style_mix[", i, "].style: id ", style, " out of range"));
    if (!std::isfinite(weight) || weight < 0)
      return absl::InvalidArgumentError(absl::StrCat("style_mix[", i, "].weight: must be finite and >= 0, got ", weight));
    w[style] += weight;
    sum += weight;
  }
  if (!(sum > 0)) return absl::InvalidArgumentError("style_mix: the weights must sum to more than 0");
  for (float& v : w) v = static_cast<float>(v / sum);
  return w;
}

absl::Status MotionModel::SetUpSteering(const SampleSpec& s, SampleJob* job) const {
  const ModelInfo& info = impl_->info;
  const SteeringSpec& st = s.steering;
  const int D = impl_->config.feature_dim;
  if (st.start && st.history.num_frames > 0)
    return absl::InvalidArgumentError("start: a continued walk starts where its history ends; give one of them");
  if (st.start) {
    ASSIGN_OR_RETURN(job->start, PlacedStart(*st.start, 0));
  }
  job->steer_start = job->start;
  if (st.history.num_frames > 0) {
    const Motion& h = st.history;
    if (h.num_frames < 2 || h.num_frames > info.max_history_frames)
      return absl::InvalidArgumentError(absl::StrCat("history: ", h.num_frames, " frames; give 2 to ",
                                                     info.max_history_frames));
    if (h.num_joints != info.skeleton.NumJoints())
      return absl::InvalidArgumentError(absl::StrCat("history: poses have ", h.num_joints,
                                                     " joints; the model skeleton has ", info.skeleton.NumJoints()));
    if (absl::Status finite = CheckFinite(info.skeleton, h); !finite.ok())
      return absl::InvalidArgumentError(absl::StrCat("history: ", finite.message()));
    absl::StatusOr<Features> f = Encode(info.spec, info.skeleton, h);
    if (!f.ok()) return absl::InvalidArgumentError(absl::StrCat("history: ", f.status().message()));
    job->history = h.num_frames;
    job->start = InitialRoot(info.spec, info.skeleton, h);
    // The generated frames begin one frame after the last given one: integrate the given
    // root channels as decoding will.
    RootStart end = job->start;
    for (int i = 0; i < h.num_frames; ++i) {
      const float* row = f->Row(i);
      end.position = end.position + YawQuat(end.yaw).Rotate({row[1], 0.0, row[2]});
      end.yaw = WrapAngle(end.yaw + row[3]);
    }
    job->steer_start = end;
    impl_->stats.Normalize(&*f);
    job->known.resize(static_cast<size_t>(D) * h.num_frames);
    for (int i = 0; i < h.num_frames; ++i)
      for (int d = 0; d < D; ++d)
        // Not clipped like predictions: these are real frames, and a sharp turn's heading
        // change can lie many deviations out; decoding must reproduce them exactly.
        job->known[static_cast<size_t>(d) * h.num_frames + i] = f->Row(i)[d];
  }
  int frames = s.frames;
  if (!st.path.empty()) {
    if (static_cast<int>(st.path.size()) > info.max_waypoints)
      return absl::InvalidArgumentError(absl::StrCat("path: ", st.path.size(), " waypoints; at most ",
                                                     info.max_waypoints));
    const double x0 = job->steer_start.position.x, z0 = job->steer_start.position.z;
    const bool derive = frames == 0;
    if (derive) {
      // As long as this style takes to walk the path at its own pace.
      ASSIGN_OR_RETURN(SteeringPlan probe, MakeSteeringPlan(x0, z0, st.path, st.final_yaw, info.max_frames, false));
      const double speed = info.WalkSpeed(s.content, s.style, s.style_mix);
      frames = static_cast<int>(std::lround(probe.path.length() / speed));
      if (frames > info.max_frames)
        return absl::InvalidArgumentError(absl::StrFormat(
            "path: %.0f cm at this style's pace (%.0f cm/s) takes %d frames, more than the %d a walk may have; "
            "send it as several continued segments",
            probe.path.length(), speed * info.fps, frames, info.max_frames));
      frames = std::max(frames, info.min_frames);
    }
    ASSIGN_OR_RETURN(SteeringPlan plan, MakeSteeringPlan(x0, z0, st.path, st.final_yaw, frames, derive));
    // A timed stretch faster than a walk cannot be walked: say which waypoint asks for it.
    for (size_t k = 1; k < plan.knots.size(); ++k) {
      const auto [fa, sa] = plan.knots[k - 1];
      const auto [fb, sb] = plan.knots[k];
      const double speed = (sb - sa) / std::max(1, fb - fa) * info.fps;
      if (speed > info.max_path_speed && !(plan.derived_end && k + 1 == plan.knots.size()))
        return absl::InvalidArgumentError(absl::StrFormat(
            "path: reaching the waypoint timed at frame %d needs %.0f cm/s; a walk goes at most %.0f cm/s", fb, speed,
            info.max_path_speed));
    }
    job->plan = std::move(plan);
    const int n = frames;
    job->steer_scratch.Reserve(n);
    job->lat.assign(n, 0.0f);
    job->fwd.assign(n, 0.0f);
    job->turn.assign(n, 0.0f);
  } else if (st.final_yaw) {
    return absl::InvalidArgumentError("path.final_yaw: needs a path");
  }
  job->frames = frames + job->history;
  return absl::OkStatus();
}

MotionModel::JobShape MotionModel::Shape(const DenoiseJob& j) const {
  const auto& job = static_cast<const SampleJob&>(j);
  return {job.frames - job.history, job.steer_start};
}

int MotionModel::InferContent(const Motion& motion) const {
  // A rule on the root trajectory, in the character's own frame: total turn beyond 60
  // degrees is a turn; otherwise the dominant direction of travel picks walk, walk-back,
  // walk-left or walk-right. Mirrors how the dataset's contents differ.
  const ModelInfo& info = impl_->info;
  absl::StatusOr<Features> f = Encode(info.spec, info.skeleton, motion);
  if (!f.ok()) return 0;
  double turn = 0, lateral = 0, forward = 0;
  for (int i = 0; i + 1 < f->num_frames; ++i) {
    turn += f->Row(i)[3];
    lateral += f->Row(i)[1];
    forward += f->Row(i)[2];
  }
  auto id = [&](const char* name) {
    for (size_t i = 0; i < info.contents.size(); ++i)
      if (info.contents[i] == name) return static_cast<int>(i);
    return 0;
  };
  constexpr double kTurn = 60.0 * M_PI / 180.0;
  if (turn > kTurn) return id("walk-turn-left");
  if (turn < -kTurn) return id("walk-turn-right");
  if (std::abs(lateral) > std::abs(forward)) return lateral > 0 ? id("walk-left") : id("walk-right");
  return forward < 0 ? id("walk-back") : id("walk");
}

absl::Status MotionModel::CalibrateWalkSpeeds() {
  absl::Status result;
  std::call_once(impl_->calibrated, [&] {
    ModelInfo& info = impl_->info;
    if (info.walk_speed_measured) return;
    const int C = static_cast<int>(info.contents.size()), S = static_cast<int>(info.styles.size());
    // Short, few-step samples: the mean speed of a walk settles within two seconds, and the
    // slow structure is what the first DDIM steps decide.
    constexpr int kFrames = 48, kSteps = 3, kBatch = 16;
    std::vector<std::unique_ptr<DenoiseJob>> jobs;
    for (int c = 0; c < C; ++c)
      for (int st = 0; st < S; ++st) {
        SampleSpec spec;
        spec.content = c;
        spec.style = st;
        spec.seed = 1000 + c * S + st;
        spec.frames = std::max(kFrames, info.min_frames);
        spec.sampler = SamplerKind::kDdim;
        spec.steps = std::min(kSteps, info.diffusion_steps);
        absl::StatusOr<std::unique_ptr<DenoiseJob>> job = NewJob(spec);
        if (!job.ok()) {
          result = job.status();
          return;
        }
        jobs.push_back(std::move(job).value());
      }
    for (size_t b = 0; b < jobs.size(); b += kBatch) {
      std::vector<DenoiseJob*> batch;
      for (size_t i = b; i < std::min(jobs.size(), b + kBatch); ++i) batch.push_back(jobs[i].get());
      while (!batch.front()->done())
        if (absl::Status st = Step(absl::MakeSpan(batch)); !st.ok()) {
          result = st;
          return;
        }
    }
    try {
      c10::InferenceMode guard;
      for (size_t i = 0; i < jobs.size(); ++i) {
        const auto& job = static_cast<const SampleJob&>(*jobs[i]);
        auto x = (job.x0_hat * impl_->std + impl_->mean)[0];  // (D, frames)
        const double speed = (x[1].square() + x[2].square()).sqrt().mean().item<double>();
        if (std::isfinite(speed) && speed > 0.1) info.walk_speed[i] = speed;
      }
      info.walk_speed_measured = true;
    } catch (const std::exception& e) {
      result = absl::InternalError(absl::StrCat("measuring walk speeds failed: ", e.what()));
    }
  });
  return result;
}

absl::Status MotionModel::SetWalkSpeeds(std::vector<double> speeds) {
  ModelInfo& info = impl_->info;
  if (speeds.size() != info.contents.size() * info.styles.size())
    return absl::InvalidArgumentError(absl::StrCat("walk speeds: ", speeds.size(), " values for ", info.contents.size(),
                                                   " contents x ", info.styles.size(), " styles"));
  for (double v : speeds)
    if (!std::isfinite(v) || v <= 0) return absl::InvalidArgumentError("walk speeds: must be finite and positive");
  info.walk_speed = std::move(speeds);
  info.walk_speed_measured = true;
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<DenoiseJob>> MotionModel::NewTransferJob(const TransferSpec& s) const {
  const ModelInfo& info = impl_->info;
  const int T = impl_->config.diffusion_steps;
  RETURN_IF_ERROR(ValidateCommon(info, s.style, s.guidance, s.sampler));
  if (!std::isfinite(s.strength) || s.strength <= 0 || s.strength > 1)
    return absl::InvalidArgumentError(absl::StrCat("strength: must be in (0, 1], got ", s.strength));
  if (!std::isfinite(s.guidance_from) || s.guidance_from < 0 || s.guidance_from > 1)
    return absl::InvalidArgumentError(absl::StrCat("guidance_from: must be in [0, 1], got ", s.guidance_from));
  if (!std::isfinite(s.pace_bound) || (s.pace_bound != 0 && (s.pace_bound < 1 || s.pace_bound > 4)))
    return absl::InvalidArgumentError(absl::StrCat("pace_bound: must be 0 or in [1, 4], got ", s.pace_bound));
  if (s.input.num_joints != info.skeleton.NumJoints())
    return absl::InvalidArgumentError(absl::StrCat("input: motion has ", s.input.num_joints, " joints; the model skeleton has ",
                                                   info.skeleton.NumJoints()));
  if (s.input.num_frames < info.min_frames || s.input.num_frames > info.max_frames)
    return absl::InvalidArgumentError(absl::StrCat("input: ", s.input.num_frames, " frames, out of range [", info.min_frames,
                                                   ", ", info.max_frames, "]"));
  int content = s.content;
  if (content < 0) content = InferContent(s.input);
  if (content >= static_cast<int>(info.contents.size()))
    return absl::InvalidArgumentError(absl::StrCat("content: id ", content, " out of range"));
  absl::StatusOr<Features> encoded = Encode(info.spec, info.skeleton, s.input);
  if (!encoded.ok()) return absl::InvalidArgumentError(absl::StrCat("input: ", encoded.status().message()));
  Features feat = std::move(encoded).value();

  // The input's own ground path, as waypoints every 10 frames, steered like a Synthesize
  // path: the body is restyled, and walks the path at the new style's pace, or at the
  // input's when the waypoints are timed (keep_timing). Steering runs in the input's frame;
  // placement below only moves where decoding starts.
  const RootStart input_start = InitialRoot(info.spec, info.skeleton, s.input);
  std::vector<Waypoint> path;
  int frames = s.input.num_frames;
  if (s.keep_path) {
    const std::vector<Vec3> joints = JointPositions(info.skeleton, s.input);
    const int J = info.skeleton.NumJoints(), n = s.input.num_frames;
    for (int f = 10; f < n; f += 10) path.push_back({joints[static_cast<size_t>(f) * J + info.spec.root].x,
                                                   joints[static_cast<size_t>(f) * J + info.spec.root].z,
                                                   s.keep_timing ? f : -1});
    const Vec3& end = joints[static_cast<size_t>(n - 1) * J + info.spec.root];
    path.push_back({end.x, end.z, s.keep_timing ? n - 1 : -1});
    if (s.own_pace && !s.keep_timing) {
      ASSIGN_OR_RETURN(SteeringPlan probe, MakeSteeringPlan(input_start.position.x, input_start.position.z, path,
                                                            std::nullopt, n, /*reach_end=*/false));
      const double at_pace = probe.path.length() / info.WalkSpeed(content, s.style, s.style_mix);
      // An input that barely travels (standing, turning on the spot) keeps its length: its
      // path says nothing about how long the new style should take.
      if (at_pace >= 0.25 * n)
        frames = std::clamp(static_cast<int>(std::lround(at_pace)), std::max(info.min_frames, (n + 1) / 2),
                            std::max(std::min(info.max_frames, 2 * n), n));
    }
  }
  // A walk at another pace: the input retimed to the new length, so a partial noising starts
  // from the same motion, slowed or sped up (a strength of 1 keeps none of it anyway).
  if (frames != feat.num_frames) feat = Retimed(feat, frames);
  impl_->stats.Normalize(&feat);
  // Finite but absurd inputs (a 1e7 cm jump) would feed the network values it never saw and
  // can overflow inside it; clip them like the sampler clips its own predictions.
  for (float& v : feat.data) v = std::clamp(v, -6.0f, 6.0f);

  const int start = std::clamp(static_cast<int>(std::lround(s.strength * T)), 1, T) - 1;
  auto job = std::make_unique<SampleJob>();
  job->frames = frames;
  job->content = content;
  job->style = s.style;
  job->guidance = s.guidance;
  job->guidance_min_t = static_cast<int>(std::lround(s.guidance_from * T));
  job->guide_style_only = s.guide_style_only;
  job->sampler = s.sampler;
  ASSIGN_OR_RETURN(job->eta, ResolveEta(info, s.sampler, s.eta));
  // DDIM keeps its step density over the shorter path; the student's few steps are already
  // the least it needs from any start.
  const int steps = s.sampler == SamplerKind::kFast
                        ? info.DefaultFastSteps()
                        : std::max(1, static_cast<int>(std::lround(info.DefaultDdimSteps() * s.strength)));
  SamplingLimits limits = info.sampling;
  limits.ddim_last_step = info.sampling.transfer_ddim_last_step;
  job->timesteps = SamplerTimesteps(s.sampler, start, steps, limits);
  job->temperature = info.sampling.transfer_temperature;
  job->start = input_start;
  if (s.keep_path) {
    const int n = frames;
    job->steer_start = job->start;
    const bool arrive = !s.keep_timing && (s.own_pace || s.pace_bound >= 1);
    ASSIGN_OR_RETURN(SteeringPlan plan, MakeSteeringPlan(job->start.position.x, job->start.position.z, path,
                                                         std::nullopt, n, /*reach_end=*/arrive));
    if (arrive && s.pace_bound >= 1) {
      plan.speed_scale_min = 1.0 / s.pace_bound;
      plan.speed_scale_max = s.pace_bound;
    }
    job->plan = std::move(plan);
    job->steer_scratch.Reserve(n);
    job->lat.assign(n, 0.0f);
    job->fwd.assign(n, 0.0f);
    job->turn.assign(n, 0.0f);
  }
  ASSIGN_OR_RETURN(job->style_weights, StyleWeights(info, s.style_mix));
  // The features are relative to the start, so placing the result is choosing where
  // decoding begins: the whole motion moves and turns rigidly with it.
  if (s.start) {
    ASSIGN_OR_RETURN(job->start, PlacedStart(*s.start, job->start.position.y));
  }
  try {
    const int D = impl_->config.feature_dim;
    job->gen = SeededGenerator(s.seed);
    // feat.data is frames x D; the network wants (1, D, frames).
    auto x0 = torch::from_blob(feat.data.data(), {1, job->frames, D}, torch::kFloat32).permute({0, 2, 1}).contiguous();
    auto eps = torch::randn({1, D, job->frames}, job->gen);
    job->x = impl_->sqrt_ab[start] * x0 + (impl_->sqrt_1mab[start] * job->temperature) * eps;
    job->x0_hat = x0.clone();
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("creating a transfer failed: ", e.what()));
  }
  return std::unique_ptr<DenoiseJob>(std::move(job));
}

absl::Status MotionModel::Step(absl::Span<DenoiseJob* const> jobs) {
  if (jobs.empty()) return absl::OkStatus();
  try {
    c10::InferenceMode guard;
    // One forward per network: a student's step cannot share the model's forward, but a
    // few-step job's refining steps do. The scheduler sends one network at a time
    // (DenoiseJob::network); other callers may mix.
    Impl& m = *impl_;
    // A set of buffers for this call alone (Impl::StepBuffers), back to the pool on every way out.
    std::unique_ptr<Impl::StepBuffers> buffers;
    {
      std::lock_guard<std::mutex> lock(m.buffers_mu);
      if (!m.free_buffers.empty()) {
        buffers = std::move(m.free_buffers.back());
        m.free_buffers.pop_back();
      }
    }
    if (buffers == nullptr) buffers = std::make_unique<Impl::StepBuffers>();
    struct Return {
      Impl& m;
      std::unique_ptr<Impl::StepBuffers>& buffers;
      ~Return() {
        std::lock_guard<std::mutex> lock(m.buffers_mu);
        m.free_buffers.push_back(std::move(buffers));
      }
    } give_back{m, buffers};
    Impl::StepBuffers& b = *buffers;
    b.slow_jobs.clear();
    b.fast_jobs.clear();
    for (DenoiseJob* j : jobs)
      (static_cast<SampleJob*>(j)->StudentNow() ? b.fast_jobs : b.slow_jobs).push_back(j);
    if (!b.slow_jobs.empty()) RETURN_IF_ERROR(m.StepBatch(b.slow_jobs, m.net, b));
    if (!b.fast_jobs.empty()) {
      if (!m.fast_net) return absl::InternalError("a few-step job without a student network");
      RETURN_IF_ERROR(m.StepBatch(b.fast_jobs, m.fast_net, b));
    }
    return absl::OkStatus();
  } catch (const std::exception& e) {
    std::string what = e.what();
    return absl::InternalError(absl::StrCat("denoising pass failed: ", what.substr(0, what.find('\n'))));
  }
}

namespace {
// A contiguous tensor of `shape` at the front of the flat buffer `buf`, which grows (and
// only grows) to fit, so steady-state passes allocate nothing outside the network itself.
// Contiguous views matter beyond speed: strided `_out` and in-place kernels are where
// results could start to depend on the shape a batch mate left the buffers in.
torch::Tensor Scratch(torch::Tensor& buf, torch::IntArrayRef shape, torch::Dtype dtype = torch::kFloat32) {
  int64_t n = 1;
  for (int64_t d : shape) n *= d;
  if (!buf.defined() || buf.numel() < n) buf = torch::zeros({std::max<int64_t>(n, buf.defined() ? 2 * buf.numel() : n)},
                                                             torch::TensorOptions().dtype(dtype));
  return buf.narrow(0, 0, n).view(shape);
}
}  // namespace

void MotionModel::Impl::ApplyConstraints(SampleJob* job, float* x0, int L) {
  const int D = config.feature_dim;
  const int H = job->history;
  const int n = job->frames - H;
  for (int d = 0; d < D; ++d)
    std::copy_n(job->known.data() + static_cast<size_t>(d) * H, H, x0 + static_cast<size_t>(d) * L);
  // The seam: replacement alone leaves the first generated frames free to disagree with the
  // last given ones (measured: every seam above the real clips' 95th percentile of
  // acceleration). So the first frames ease from the history's own continuation (its last
  // frame moved on at its last velocity) into the prediction, every step, and the network
  // fits the rest of the walk to that. Contacts are left to the model.
  if (H >= 2) {
    const int K = std::min(kSeamFrames, n);
    for (int d = 0; d < info.spec.ContactOffset(); ++d) {
      float* row = x0 + static_cast<size_t>(d) * L;
      const float last = row[H - 1], velocity = row[H - 1] - row[H - 2];
      for (int i = 0; i < K; ++i) {
        const float w = static_cast<float>(SeamWeight(i, K));
        const float continued = last + velocity * static_cast<float>(i + 1);
        row[H + i] = continued + (row[H + i] - continued) * w;
      }
    }
  }
  if (!job->plan) return;
  float* lat = x0 + 1 * L + H;
  float* fwd = x0 + 2 * L + H;
  float* turn = x0 + 3 * L + H;
  const float* m = stats.mean.data();
  const float* sd = stats.std.data();
  for (int f = 0; f < n; ++f) {
    job->lat[f] = lat[f] * sd[1] + m[1];
    job->fwd[f] = fwd[f] * sd[2] + m[2];
    job->turn[f] = turn[f] * sd[3] + m[3];
  }
  SteerRoot(*job->plan, job->steer_start, n, job->lat.data(), job->fwd.data(), job->turn.data(), 1,
            &job->steer_scratch);
  for (int f = 0; f < n; ++f) {
    lat[f] = (job->lat[f] - m[1]) / sd[1];
    fwd[f] = (job->fwd[f] - m[2]) / sd[2];
    turn[f] = (job->turn[f] - m[3]) / sd[3];
  }
}

// x' = sqrt(ab') x0 + sqrt(1 - ab' - sigma^2) (x - sqrt(ab) x0) / sqrt(1 - ab) + sigma z,
// sigma = eta sqrt((1 - ab') / (1 - ab)) sqrt(1 - ab / ab').
MotionModel::Impl::DdimCoefficients MotionModel::Impl::Ddim(int t, int t_prev, double eta) const {
  const double ab = schedule.alpha_bar[t];
  const double ab_prev = t_prev >= 0 ? schedule.alpha_bar[t_prev] : 1.0;
  DdimCoefficients c;
  if (eta > 0 && t_prev >= 0) c.sigma = eta * std::sqrt((1 - ab_prev) / (1 - ab)) * std::sqrt(1 - ab / ab_prev);
  c.b = std::sqrt(std::max(0.0, 1 - ab_prev - c.sigma * c.sigma)) / sqrt_1mab[t];
  c.a = std::sqrt(ab_prev) - c.b * sqrt_ab[t];
  return c;
}

absl::Status MotionModel::Impl::StepBatch(absl::Span<DenoiseJob* const> jobs, UNet1D& network, StepBuffers& buffers) {
  const int D = config.feature_dim;
  const int n = static_cast<int>(jobs.size());
  int rows = n, lmax = 0;
  for (DenoiseJob* j : jobs) {
    auto* job = static_cast<SampleJob*>(j);
    if (job->done()) return absl::InternalError("Step called with a finished job");
    if (job->GuidedNow()) ++rows;
    lmax = std::max(lmax, job->frames);
  }
  const int L = PassLength(lmax);
  auto x = Scratch(buffers.in_x, {rows, D, L});
  auto mask = Scratch(buffers.in_mask, {rows, 1, L});
  auto ts = Scratch(buffers.in_t, {rows}, torch::kInt64);
  auto cs = Scratch(buffers.in_c, {rows}, torch::kInt64);
  auto ss = Scratch(buffers.in_s, {rows}, torch::kInt64);
  auto x0 = Scratch(buffers.x0_buf, {n, D, L});
  auto noise = Scratch(buffers.noise_buf, {n, D, L});
  auto coef = Scratch(buffers.coef_buf, {3, n, 1, 1});
  x.zero_();
  mask.zero_();
  noise.zero_();
  auto t_acc = ts.accessor<int64_t, 1>();
  auto c_acc = cs.accessor<int64_t, 1>();
  auto s_acc = ss.accessor<int64_t, 1>();
  auto k_acc = coef.accessor<float, 4>();
  // Rows 0..n-1 are the jobs' conditional inputs, in job order; rows n.. the unconditional
  // copies of the guided jobs. Every job's sampler update is then x' = A x0 + B x + S z with
  // its own (A, B, S), applied to the whole batch at once.
  std::vector<std::pair<int, int>>& guided = buffers.guided_rows;
  guided.clear();
  buffers.extra_row.assign(n, -1);  // no allocation once grown
  buffers.draws_noise.assign(n, 0);
  for (int i = 0; i < n; ++i) {
    auto* job = static_cast<SampleJob*>(jobs[i]);
    const int t = job->timesteps[job->done_steps];
    const bool last = job->done_steps + 1 == job->total_steps();
    const int t_prev = last ? -1 : job->timesteps[job->done_steps + 1];
    const bool guide = job->GuidedNow();
    if (guide) guided.emplace_back(i, n + static_cast<int>(guided.size()));
    buffers.extra_row[i] = guide ? guided.back().second : -1;
    for (int r : {i, buffers.extra_row[i]}) {
      if (r < 0) continue;
      t_acc[r] = t;
      // The extra row is the unconditional branch of classifier-free guidance.
      c_acc[r] = r == i || job->guide_style_only ? job->content : config.num_contents;
      s_acc[r] = r == i ? job->style : config.num_styles;
    }
    double a, b, sigma = 0;
    if (job->sampler == SamplerKind::kDdpm) {
      // Posterior q(x_{t-1} | x_t, x0) of Ho et al. with the clipped x0.
      const double ab = schedule.alpha_bar[t];
      const double ab_prev = t_prev >= 0 ? schedule.alpha_bar[t_prev] : 1.0;
      const double beta = schedule.beta[t];
      a = std::sqrt(ab_prev) * beta / (1 - ab);
      b = std::sqrt(1 - beta) * (1 - ab_prev) / (1 - ab);
      if (!last) sigma = std::sqrt(beta * (1 - ab_prev) / (1 - ab));
    } else {
      const DdimCoefficients c = Ddim(t, t_prev, job->eta);
      a = c.a;
      b = c.b;
      sigma = c.sigma;
    }
    k_acc[0][i][0][0] = static_cast<float>(a);
    k_acc[1][i][0][0] = static_cast<float>(b);
    k_acc[2][i][0][0] = static_cast<float>(sigma);
    buffers.draws_noise[i] = sigma > 0;
  }
  // The rows' inputs, and each job's noise from its own generator, drawn into a contiguous
  // tensor of its own shape so that it never depends on batch mates; the jobs shared out over
  // the compute threads (SetParallelStepPrep), each job by one thread, so the bits are the same.
  // On one thread, with the gathers, this was 1.2 ms of an 18.9 ms batch-16 step while the
  // other thread waited.
  const int threads = std::max(1, at::get_num_threads());
  if (static_cast<int>(buffers.job_noise.size()) < threads) buffers.job_noise.resize(threads);
  std::mutex error_mu;
  std::string error;
  auto prepare = [&](int i) {
    try {
      c10::InferenceMode guard;  // thread-local: the compute threads do not inherit Step's
      auto* job = static_cast<SampleJob*>(jobs[i]);
      for (int r : {i, buffers.extra_row[i]}) {
        if (r < 0) continue;
        x[r].narrow(1, 0, job->frames).copy_(job->x[0]);
        mask[r].narrow(1, 0, job->frames).fill_(1.0f);
      }
      if (buffers.draws_noise[i]) {
        auto z = Scratch(buffers.job_noise[std::clamp(at::get_thread_num(), 0, threads - 1)], {D, job->frames});
        z.normal_(0.0, job->temperature, job->gen);
        noise[i].narrow(1, 0, job->frames).copy_(z);
      }
    } catch (const std::exception& e) {
      std::lock_guard<std::mutex> lock(error_mu);
      if (error.empty()) error = e.what();
    }
  };
  if (n > 1 && g_parallel_step_prep.load(std::memory_order_relaxed)) {
    ParallelFor(n, prepare);
  } else {
    for (int i = 0; i < n; ++i) prepare(i);
  }
  if (!error.empty()) throw std::runtime_error(error);
  // Style mixtures: weight rows for the whole batch, built only when a job mixes.
  torch::Tensor weights;
  bool mixing = false;
  for (DenoiseJob* j : jobs) mixing = mixing || !static_cast<SampleJob*>(j)->style_weights.empty();
  if (mixing) {
    const int S = config.num_styles;
    weights = Scratch(buffers.in_sw, {rows, S + 1});
    weights.zero_();
    auto w_acc = weights.accessor<float, 2>();
    for (int r = 0; r < rows; ++r) {
      const SampleJob* job = r < n ? static_cast<SampleJob*>(jobs[r]) : nullptr;
      if (job != nullptr && !job->style_weights.empty()) {
        for (int k = 0; k <= S; ++k) w_acc[r][k] = job->style_weights[k];
      } else {
        w_acc[r][s_acc[r]] = 1.0f;  // the job's own style, or the null style of an unconditional row
      }
    }
  }
  auto out = ForwardRowsPerThread(*network, x, ts, cs, ss, mask, weights);

  x0.copy_(out.narrow(0, 0, n));
  // Guidance in x0 space equals guidance in eps space (the map between them is affine):
  // x0 = u + G (c - u), u being the unconditional prediction.
  for (const auto& [i, r] : guided) {
    const float g = static_cast<SampleJob*>(jobs[i])->guidance;
    x0[i].mul_(g).add_(out[r], 1.0f - g);
  }
  // Clipped: normalised features beyond +-6 std hardly occur in the data and only feed
  // instability back into the chain.
  x0.clamp_(-6.0, 6.0);
  // Continuation and path following impute their known values into the clean prediction
  // (every step, so the next step's input carries them and the body follows).
  for (int i = 0; i < n; ++i) {
    auto* job = static_cast<SampleJob*>(jobs[i]);
    if (job->history > 0 || job->plan) ApplyConstraints(job, x0[i].data_ptr<float>(), L);
  }
  // x' = A x0 + B x + S z, written into the input buffer's conditional rows.
  auto xn = x.narrow(0, 0, n);
  xn.mul_(coef[1]).addcmul_(x0, coef[0]).addcmul_(noise, coef[2]);
  for (int i = 0; i < n; ++i) {
    auto* job = static_cast<SampleJob*>(jobs[i]);
    job->x[0].copy_(xn[i].narrow(1, 0, job->frames));
    ++job->done_steps;
    // Once done, the "prediction" a preview or final decodes is the sample itself.
    job->x0_hat[0].copy_((job->done() ? xn : x0)[i].narrow(1, 0, job->frames));
  }
  return absl::OkStatus();
}

namespace {
// Smooths each joint-rotation feature over frames [keep, end) (earlier frames are given).
void SmoothRotations(const FeatureSpec& spec, double sigma, int keep, Features* f) {
  const int n = f->num_frames;
  std::vector<double> in(n), out(n);
  for (int d = spec.RotationOffset(); d < spec.ContactOffset(); ++d) {
    for (int i = 0; i < n; ++i) in[i] = f->Row(i)[d];
    GaussianSmooth(in.data(), n, sigma, out.data());
    for (int i = keep; i < n; ++i) f->Row(i)[d] = static_cast<float>(out[i]);
  }
}
}  // namespace

absl::StatusOr<GeneratedMotion> MotionModel::Decode(const DenoiseJob& j, const DecodeOptions& options) const {
  const auto& job = static_cast<const SampleJob&>(j);
  GeneratedMotion out;
  try {
    c10::InferenceMode guard;
    auto x = (job.x0_hat * impl_->std + impl_->mean)[0].t().contiguous();  // (frames, D)
    Features f;
    f.num_frames = job.frames;
    f.dim = impl_->config.feature_dim;
    f.data.assign(x.data_ptr<float>(), x.data_ptr<float>() + x.numel());
    const double sigma = options.smooth_sigma.value_or(impl_->info.sampling.SmoothSigma(job.sampler));
    if (sigma > 0) SmoothRotations(impl_->info.spec, sigma, job.history, &f);
    out.motion = walkgen::Decode(impl_->info.spec, impl_->info.skeleton, f, job.start, 1.0 / impl_->info.fps);
    out.contacts.resize(static_cast<size_t>(job.frames) * 4);
    const int off = impl_->info.spec.ContactOffset();
    for (int i = 0; i < job.frames; ++i)
      for (int c = 0; c < 4; ++c) out.contacts[i * 4 + c] = std::clamp(f.Row(i)[off + c], 0.0f, 1.0f);
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("decoding failed: ", e.what()));
  }
  // Defence in depth (issue 10): whatever went wrong upstream, no caller is ever handed a
  // non-finite pose with an OK status. This is the model's failure, not the request's.
  const Skeleton& skeleton = impl_->info.skeleton;
  for (size_t i = 0; i < out.contacts.size(); ++i)
    if (!std::isfinite(out.contacts[i]))
      return absl::InternalError(absl::StrCat("the model produced a non-finite foot contact at frame ", i / 4));
  if (absl::Status finite = CheckFinite(skeleton, out.motion); !finite.ok())
    return absl::InternalError(absl::StrCat("the model produced a non-finite pose: ", finite.message()));
  if (options.lock_feet) {
    FootLockOptions lock = options.foot_lock;
    lock.fixed_frames = std::max(lock.fixed_frames, job.history);  // the client played those as they are
    if (absl::Status locked = LockFeet(impl_->info.spec, skeleton, out.contacts, lock, &out.motion);
        !locked.ok())
      return absl::InternalError(locked.message());
    if (absl::Status finite = CheckFinite(skeleton, out.motion); !finite.ok())
      return absl::InternalError(absl::StrCat("foot locking produced a non-finite pose: ", finite.message()));
  }
  if (job.history > 0) {
    // The given frames were decoded (and their feet locked) with the rest, so the seam is
    // continuous; the caller has them already.
    const int H = job.history, J = out.motion.num_joints;
    Motion& m = out.motion;
    m.translations.erase(m.translations.begin(), m.translations.begin() + static_cast<size_t>(H) * J);
    m.rotations.erase(m.rotations.begin(), m.rotations.begin() + static_cast<size_t>(H) * J);
    m.num_frames -= H;
    out.contacts.erase(out.contacts.begin(), out.contacts.begin() + static_cast<size_t>(H) * 4);
  }
  out.content = job.content;
  out.style = job.style;
  out.step = job.done_steps;
  out.total_steps = job.total_steps();
  return out;
}

absl::Status MotionModel::AttachStudent(std::unique_ptr<MotionModel> student) {
  if (!student) return absl::InvalidArgumentError("student: none given");
  const Impl& a = *impl_;
  const Impl& b = *student->impl_;
  std::vector<std::string> differs;
  if (!SameArchitecture(a.config, b.config)) differs.push_back("architecture");
  if (a.info.contents != b.info.contents || a.info.styles != b.info.styles) differs.push_back("contents or styles");
  if (a.stats.mean != b.stats.mean || a.stats.std != b.stats.std) differs.push_back("feature normalisation");
  if (WriteBvhHierarchy(a.info.skeleton) != WriteBvhHierarchy(b.info.skeleton)) differs.push_back("skeleton");
  if (!differs.empty())
    return absl::InvalidArgumentError(absl::StrCat("student ", b.info.version, " does not fit model ", a.info.version,
                                                   ": its ", absl::StrJoin(differs, ", "), " differ"));
  impl_->fast_net = student->impl_->net;
  impl_->info.student_version = b.info.version;
  return absl::OkStatus();
}

absl::Status MotionModel::AttachStudentFile(const std::string& path) {
  absl::StatusOr<std::unique_ptr<MotionModel>> student = Load(path);
  if (!student.ok())
    return absl::Status(student.status().code(), absl::StrCat("the few-step student: ", student.status().message()));
  return AttachStudent(std::move(student).value());
}

std::string ResolveStudentPath(const std::string& flag, const std::string& model_path) {
  if (flag == "none") return "";
  if (flag != "auto") return flag;
  const size_t slash = model_path.rfind('/');
  const std::string path =
      absl::StrCat(slash == std::string::npos ? "" : model_path.substr(0, slash + 1), "walkgen-fast.pt");
  return access(path.c_str(), R_OK) == 0 ? path : "";
}

absl::StatusOr<GeneratedMotion> MotionModel::Generate(const SampleSpec& spec) {
  ASSIGN_OR_RETURN(std::unique_ptr<DenoiseJob> job, NewJob(spec));
  DenoiseJob* p = job.get();
  while (!p->done()) RETURN_IF_ERROR(Step(absl::MakeSpan(&p, 1)));
  return Decode(*p);
}

}  // namespace walkgen
