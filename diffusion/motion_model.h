// MotionModel: the trained styled-walk diffusion model, as the rest of walkgen sees it.
// No LibTorch types in this header (the implementation keeps them behind a pimpl), so the
// server, CLI and tests compile without ATen.
//
// A model file (one LibTorch archive; format in MotionModel::Save) carries the denoiser weights (EMA),
// the hyper-parameters, the feature normalisation statistics, the content and style
// vocabularies and the skeleton; it loads without the dataset.
//
// Thread-safety: Load/Create/NewJob/Decode are safe from any thread. Step() must be called
// from one thread at a time (the scheduler thread), which enters inference mode itself.
#pragma once

#include <algorithm>
#include <cstdint>
#include <memory>
#include <optional>
#include <utility>
#include <string>
#include <vector>

#include "absl/functional/function_ref.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "batching/denoise_engine.h"
#include "diffusion/precision.h"
#include "motion/features.h"
#include "motion/foot_lock.h"
#include "motion/skeleton.h"
#include "motion/steering.h"

namespace walkgen {

// kFast: the few-step sampler (issue 12), for a model with a distilled student attached
// (MotionModel::AttachStudent): 1 to SamplingLimits::max_fast_steps passes, the first on the
// student (trained to give a DDIM path's end from any point of it, here from pure noise),
// the rest deterministic DDIM steps of the model itself from SamplingLimits::fast_refine_from.
enum class SamplerKind { kDdpm, kDdim, kFast };
// What a request asks for, as far as its default sampler goes (SamplingLimits): a fresh walk
// (on a path or not), a walk that continues a given history, a style transfer from pure
// noise (strength 1, the default along the input's path), or one from its partly noised
// input (strength below 1, the default with a free path).
enum class RequestKind { kWalk, kContinuation, kTransfer, kPartialTransfer };
const char* SamplerName(SamplerKind s);  // "DDPM", "DDIM", "FAST"
// "ddpm", "ddim" or "fast" (the tools' spelling); false for anything else.
bool ParseSamplerName(const std::string& name, SamplerKind* out);

class SampleJob;  // motion_model.cc

// Architecture and diffusion hyper-parameters, stored in the model file.
struct ModelConfig {
  int feature_dim = 0;      // set from the FeatureSpec
  int num_contents = 6;
  int num_styles = 16;
  int base_channels = 128;  // U-Net widths: base, 1.5x base, 2x base
  int blocks_per_level = 2;
  int embed_dim = 128;      // timestep / content / style embedding width
  int diffusion_steps = 100;
};

// A weighted mixture of styles: (style id, weight), weights finite and > 0. The network is
// conditioned on the weighted mean of the styles' embeddings. Empty: the spec's `style`.
using StyleMix = std::vector<std::pair<int, float>>;

// The sampling rules, in one place: the model enforces them, the server validates requests
// against them and publishes them in the catalog, and the CLI and walkgen-eval read them.
struct SamplingLimits {
  // What a request that names no sampler gets (the proto's SAMPLER_UNSPECIFIED), per kind of
  // request, decided by measurement, quality first, then cost (models/EVAL.md, "The default
  // sampler", 2026-12-25). A fresh walk: the few-step sampler at 3 passes, which over ten
  // paired draws measured FD 121.1 against DDIM 20's 129.5, the real mix 88.5 against 87.4
  // (+1.1 +- 5.7) and a within-condition spread nearer the real clips' (20.0 against 22.8,
  // real 19.2), and on paths the same distance from them, at 3 passes instead of 20. A
  // transfer from pure noise (strength 1): the few-step sampler too, at guidance 1 (the
  // service's default for it): along the input's path FD 265-312 against DDIM 20's 347-397
  // at its guidance 2 over three draws, the target style 100%. A continued walk and a
  // partly noised transfer: DDIM 20, which the few-step sampler does not match there
  // (chained continuations' jitter 16.1-16.9k against 13.8-15.1k cm/s^3 over six draws,
  // real 13.4k; at the free path's strength 0.7 the target style in 65-69% against
  // 72-74%). A model without its student falls back to DDIM (ModelInfo::DefaultSampler).
  // DDPM 100 (the paper's sampler, FD 180 on one draw) stays available.
  SamplerKind default_sampler = SamplerKind::kFast;
  SamplerKind continuation_default_sampler = SamplerKind::kDdim;
  SamplerKind transfer_default_sampler = SamplerKind::kFast;
  SamplerKind partial_transfer_default_sampler = SamplerKind::kDdim;
  SamplerKind DefaultSamplerFor(RequestKind kind) const {
    switch (kind) {
      case RequestKind::kContinuation:
        return continuation_default_sampler;
      case RequestKind::kTransfer:
        return transfer_default_sampler;
      case RequestKind::kPartialTransfer:
        return partial_transfer_default_sampler;
      case RequestKind::kWalk:
        break;
    }
    return default_sampler;
  }
  int default_ddim_steps = 20;  // DDIM steps when a request leaves them at 0 (capped at T)
  // DDIM's last pass is at this step (or the start, if lower), and its clean prediction is
  // the sample: the model's passes below it made the walks' statistics worse. Measured over
  // three draws (models/EVAL.md, "Where DDIM stops"): FD on the real clips' condition mix
  // 148/158/137 stopping at 0, 127/137/123 at 10, 122/131/122 at 20 (with the rotation
  // smoothing, smooth_sigma below, raised from 0.7 to 0.85 frames to hold jitter at 1.1x
  // real).
  int ddim_last_step = 20;
  // The same for a style transfer with DDIM. 0, down to step 0: along the input's path (the
  // served mode) a transfer's body has to settle onto the path and pace imposed on every pass,
  // and stopping at 20 measured a worse FD (364/375/358 against 332/344/360, models/EVAL.md
  // "Where DDIM stops"; with the weights of 2026-12-22 352 against 354 on one draw, no
  // better). The free mode keeps the same rule; it was not measured both ways.
  int transfer_ddim_last_step = 0;
  // DDIM's eta when a request leaves it unset. 1, stochastic DDIM, decided by measurement
  // (models/EVAL.md, "Stochastic DDIM"): against eta 0 at the same 20 passes, FD on the real
  // clips' condition mix 216-226 against 309-396 and the within-condition spread back in the
  // real range, over three seed draws.
  float default_ddim_eta = 1.0f;
  float max_guidance = 10.0f;   // classifier-free guidance scales are finite, in [0, max]
  // The few-step sampler's passes when a request leaves them at 0: the student's one, then
  // two of the model's own. Measured (models/EVAL.md, "The student refined by its teacher"
  // and "A student for its one pass"): FD 195/163/169 over three draws, 119/130/147 on the
  // real mix, against DDIM 20's 175/181/166 and 122/131/122; 2 passes add 55% jitter.
  int default_fast_steps = 3;
  int max_fast_steps = 8;
  // Where the model takes over from the student, as a fraction of the start step (99 -> 89):
  // the student's x0 is carried back to that noise level along its DDIM path, and the model
  // denoises from there with deterministic DDIM over the remaining steps. The student lays
  // out the walk well in one pass but leaves a distilled regression's errors in the detail;
  // the model's own low-noise steps restore it. With the weights of 2026-12-22 (models/EVAL.md,
  // "Where each sampler hands over and stops"), seeds 1/2/3 at 3 passes: step 89 FD
  // 167/136/144 and 83.7/93.5/103 on the real mix, against 171/139/145 and 92.5/104/114 at
  // 85 (the best of 75, 85 and 92 with the weights before); 87 and 91 were between, 94 broke
  // on one draw (FD 288).
  double fast_refine_from = 0.90;
  // The few-step sampler's last model pass is at this step (or `from`, if lower), and its clean
  // prediction is the sample; 0 runs the refinement down to step 0. Stopping at 20 measured
  // FD 183 against 171 with 25% more jitter (models/EVAL.md, "Where each sampler hands over
  // and stops"), unlike DDIM, whose many small steps leave less to the last one.
  int fast_last_step = 0;
  // The few-step sampler's DDIM eta, on the student's hand-over and the model's passes alike
  // (a request cannot set it: eta is a DDIM setting). Eta 1 measured FD 126 against 92.5 on
  // the real mix (same section): in two passes the fresh noise is not denoised away.
  float fast_eta = 0.0f;
  // The few-step sampler's starting noise has its mean over the walk's frames, per feature,
  // scaled by this (the rest of the noise as drawn). The deterministic passes carry that slow
  // part of the noise into how the whole walk is performed, and the student's walks of one
  // condition spread wider than the real clips' (multimodality 27.5 against 19.2, DDIM 20
  // 22.8): the twelfth session traced the excess to whole-body, low-frequency differences.
  // Over ten paired draws (models/EVAL.md, "The few-step sampler's slow noise") 0.5 measured
  // FD 121.1 against 135.9 at 1 (lower on 10 of 10), the real mix 88.5 against 90.1 and
  // multimodality 20.0 against 27.5; 0.3 18.0, 0 16.6. DDIM's fresh noise at every step
  // leaves its walks as they were (DDIM 20 at 0.5: FD 122.2 against 122.0 over four draws),
  // so it applies to the few-step sampler alone. In [0, 1].
  double fast_noise_mean_scale = 0.5;
  // The sampling temperature when a request leaves it unset, per sampler: a plain sample's
  // starting noise and every step's fresh noise are drawn at this standard deviation instead
  // of 1 (transfers have their own rule, transfer_temperature). Below 1 it narrows the walks of one
  // condition toward their typical manner; the model's walks spread wider within a condition
  // than the real clips (multimodality 23.3-26.7 against the real 19.2 and the training
  // clips' 22.4). Measured over five draws (models/EVAL.md, "Sampling temperature"), DDIM 20
  // at 0.85 against 1: FD with every condition alike 113-162 against 126-180 (mean 130
  // against 147), on the real mix the same (mean 85.9 against 85.3), multimodality 20.8-24.7;
  // 0.8 began to cost the mix (89.3). DDPM 100 at 0.85, one draw: FD 180 against 232. The
  // few-step sampler keeps 1: its mix FD rose at 0.9 (85.3-127 against 83.7-103, three draws).
  float default_temperature = 0.85f;
  float fast_default_temperature = 1.0f;
  // A style transfer's: the noise its input is carried to its start with, and each step's.
  float transfer_temperature = 1.0f;
  float DefaultTemperature(SamplerKind sampler) const {
    return sampler == SamplerKind::kFast ? fast_default_temperature : default_temperature;
  }
  // Decode's Gaussian smoothing of the joint rotations over time (standard deviation,
  // frames; MotionModel::DecodeOptions::smooth_sigma overrides it), per sampler, because
  // each sampler's last pass leaves its own share of a high-frequency residual above the
  // gait's frequencies (issue 13's jitter). DDIM stops at step 20 (ddim_last_step) and keeps
  // more of it: at 0.7 it measured 1.22x real jitter, at 0.85 1.11-1.12x, FD unchanged. The
  // few-step sampler's model passes run down to step 0, so 0.85 over-smoothed it (jitter
  // 0.95x real, knee range 6.5% under real); at 0.6 it measured jitter 14,772-14,958
  // (DDIM 20: 14,899-14,998) and knees 59.5-59.7 deg (DDIM 20: 59.7-59.9; real 62.1), FD
  // unchanged (models/EVAL.md, "Rotation smoothing per sampler"). DDPM keeps 0.85 (not
  // measured again).
  double smooth_sigma = 0.85;
  double fast_smooth_sigma = 0.6;
  double SmoothSigma(SamplerKind sampler) const {
    return sampler == SamplerKind::kFast ? fast_smooth_sigma : smooth_sigma;
  }
};

// InvalidArgument naming the field when a rule is out of range for a model of
// `diffusion_steps` steps (T): step counts positive and steps in [0, T), etas in [0, 1], the refinement
// start in (0, 1], temperatures in [kMinTemperature, 1], smoothing in [0, 30] frames, guidance
// finite and positive.
absl::Status ValidateSamplingLimits(const SamplingLimits& limits, int diffusion_steps);
// The lowest sampling temperature: near 0 the noise would reach float's denormal range, whose
// arithmetic runs many times slower on x86 (one request could slow every batch it joins),
// and below 0.01 a walk is already its condition's mean.
inline constexpr float kMinTemperature = 0.01f;
// A sampling temperature in [kMinTemperature, 1]; InvalidArgument naming `field` otherwise.
// A double, so that callers check what they were given before narrowing it to float.
absl::Status ValidateTemperature(double temperature, absl::string_view field);
// A rotation smoothing sigma (frames) in [0, 30]; InvalidArgument naming `field` otherwise.
absl::Status ValidateSmoothSigma(double sigma, absl::string_view field);

// Scales each of `channels` rows' mean over its `frames` values by `scale`, leaving every
// value's difference from that mean alone (SamplingLimits::fast_noise_mean_scale).
void ScaleRowMeans(float* x, int channels, int frames, double scale);

// The step indices a job visits, descending. DDPM: every step from `start` down to 0.
// DDIM: `steps` indices spread evenly over [min(limits.ddim_last_step, start), start], repeats
// dropped; asked for every step (steps > start), it visits them all down to 0, so that DDIM at
// every step with eta 1 is DDPM. Fast: the student's one step at `start`, then steps - 1 of
// the model's own indices spread over [limits.fast_last_step, round(limits.fast_refine_from * start)].
std::vector<int> SamplerTimesteps(SamplerKind sampler, int start, int steps, const SamplingLimits& limits);

struct ModelInfo {
  SamplingLimits sampling;
  // DDIM steps for a request that leaves them at 0.
  int DefaultDdimSteps() const { return std::min(sampling.default_ddim_steps, diffusion_steps); }
  // The few-step sampler's steps for a request that leaves them at 0.
  int DefaultFastSteps() const { return std::min(sampling.default_fast_steps, sampling.max_fast_steps); }
  // The attached few-step student's version ("" without one: SamplerKind::kFast is refused).
  std::string student_version;
  bool HasFastSampler() const { return !student_version.empty(); }
  // What SAMPLER_UNSPECIFIED means for this model as it stands: the rule's sampler for the
  // kind of request, except that the few-step sampler on a model without its student is DDIM
  // (the measured runner-up), so that a server started without walkgen-fast.pt still serves
  // requests that name no sampler.
  SamplerKind DefaultSampler(RequestKind kind = RequestKind::kWalk) const {
    const SamplerKind s = sampling.DefaultSamplerFor(kind);
    return s == SamplerKind::kFast && !HasFastSampler() ? SamplerKind::kDdim : s;
  }
  std::vector<std::string> contents;
  std::vector<std::string> styles;
  Skeleton skeleton;
  FeatureSpec spec;
  double fps = 30.0;
  int min_frames = 16;
  int max_frames = 600;
  int diffusion_steps = 100;  // T; DDPM runs all T, DDIM 1..T
  std::string version;        // "walkgen-v1-<FNV-1a of the file, 8 hex digits>"
  // A distilled few-step student (issue 12): its teacher's version and sampler, e.g.
  // "walkgen-v1-d30a6652 ddim-20"; empty for a model trained on the data.
  std::string distilled_from;
  int64_t parameters = 0;
  // Steering limits: the most history frames a request may carry, the most waypoints, and
  // the fastest a path may ask the walk to go (a brisk walk is ~180 cm/s, a run starts ~250).
  int max_history_frames = 90;
  int max_waypoints = 64;
  double max_path_speed = 300;  // cm/s
  // How fast each (content, style) pair walks, cm/frame, row-major by content: from the
  // model file (measured on the training clips by walkgen-speeds) or, for older files,
  // MotionModel::CalibrateWalkSpeeds; a typical 3.8 cm/frame (114 cm/s) until either ran.
  // Used to pick a walk's length from its path.
  std::vector<double> walk_speed;
  bool walk_speed_measured = false;
  double WalkSpeed(int content, int style, const StyleMix& mix) const;
};

// Where a walk starts in the caller's world: a ground position (cm) and heading (radians
// about +Y; 0 faces +Z, pi/2 faces +X).
struct Placement {
  double x = 0, z = 0, yaw = 0;
};

// Steering of a sample (all optional; see motion/steering.h for the method).
struct SteeringSpec {
  std::optional<Placement> start;
  // The character's last frames as played (model skeleton and fps, at least 2): the sample
  // continues them (position, heading, gait phase, velocity, style) and its first frame is
  // the one after their last. Excludes `start`.
  Motion history;
  // A root path in world coordinates from the start; waypoint frames count from the
  // sample's first frame.
  std::vector<Waypoint> path;
  std::optional<double> final_yaw;
};

// What a request asks the model for. Validated by NewJob.
struct SampleSpec {
  int content = 0;      // index into ModelInfo::contents
  int style = 0;        // index into ModelInfo::styles (ignored when style_mix is set)
  StyleMix style_mix;
  uint64_t seed = 0;
  // Frames to generate (history frames not counted). 0 with a path: as many as the style
  // takes to walk it (ModelInfo::WalkSpeed), and the walk ends at the last waypoint.
  int frames = 120;
  SamplerKind sampler = SamplerKind::kDdpm;
  int steps = 0;        // 0: T for DDPM, 20 for DDIM. DDPM accepts only T.
  float guidance = 1.0f;  // classifier-free guidance scale; 1 = conditional only, 0 = unconditional
  // DDIM only, in [0, 1]: eta of Song et al. 2021 (0 deterministic given x_T; 1 adds the
  // DDPM posterior's variance at every step). Unset: ModelInfo::sampling.default_ddim_eta.
  // Either way every draw comes from the request's seed.
  std::optional<float> eta;
  // The sampling temperature, in [0.01, 1]: the standard deviation of every noise the sample
  // draws (its start and, for stochastic samplers, each step's). Lower narrows the walks
  // one condition gives across seeds. Unset: ModelInfo::sampling.DefaultTemperature(sampler).
  std::optional<float> temperature;
  SteeringSpec steering;
};

// Style transfer of an input motion (on the model's skeleton).
struct TransferSpec {
  Motion input;
  std::optional<Placement> start;  // where the restyled motion starts (default: where the input does)
  StyleMix style_mix;              // as SampleSpec::style_mix
  int style = 0;
  int content = -1;     // -1: inferred from the input's root trajectory
  float strength = 0.7f;  // (0, 1]: noise the input to step round(strength * T), then denoise
  uint64_t seed = 0;
  SamplerKind sampler = SamplerKind::kDdpm;
  // 3, not 1: with guidance 1 the shipped model keeps the input's style at every strength
  // below 1 (target style recognised in 0-2.5% of transfers at 0.3-0.7); with 3 it takes the
  // target style from about 0.7 (69%, 42 cm of root-path change; models/MODEL_CARD.md).
  float guidance = 3.0f;
  // Guidance only while t >= round(guidance_from * T) (a guidance interval, Kynkaanniemi et
  // al. 2024): the low-noise steps only refine detail, and guided there they amplify it into
  // jitter. Those steps run conditional-only, and without the extra row, so they cost half.
  float guidance_from = 0.0f;
  // Guide away from (content, null style) instead of (null, null): the content is kept, and
  // only the style is pushed towards the target.
  bool guide_style_only = false;
  // Steer the result along the input's own ground path (as Synthesize's `path`, untimed),
  // so a high strength restyles the whole body without losing where the input walked.
  bool keep_path = false;
  // With keep_path: time the waypoints at the input's frames, so the result is where the
  // input was at every moment (at the input's pace, not the new style's).
  bool keep_timing = false;
  // With keep_path, untimed: the result lasts as long as the new style takes to walk the
  // input's path at its own pace (ModelInfo::WalkSpeed; half to twice the input's length,
  // within the model's frame limits) and ends where the input ends. Without it the result
  // has the input's length and ends wherever the style's pace takes it.
  bool own_pace = false;
  // With keep_path, untimed: >= 1 makes the result arrive where the input ends, at its last
  // frame, with the style's pace rescaled by at most this factor either way (a slower style
  // strides out, a faster one holds back); 0: 0.5 to 2 with own_pace, no arrival without.
  // Measured in models/EVAL.md ("Transfer realism"): every bound costs realism.
  float pace_bound = 0.0f;
  std::optional<float> eta;  // as SampleSpec::eta
};

// A decoded motion: poses on the model skeleton plus predicted foot contacts (frames x 4:
// left heel, left toe, right heel, right toe).
struct GeneratedMotion {
  Motion motion;
  std::vector<float> contacts;
  int content = 0, style = 0;
  int step = 0, total_steps = 0;
};

// The eta a job runs with: `eta` for DDIM (InvalidArgument naming "eta" outside [0, 1]), the
// model's default when unset; 0 for the other samplers, which refuse a set one.
absl::StatusOr<float> ResolveEta(const ModelInfo& info, SamplerKind sampler, std::optional<float> eta);

// The temperature a plain sample runs with: `temperature` (InvalidArgument naming
// "temperature" outside [kMinTemperature, 1]), the sampler's default when unset.
absl::StatusOr<float> ResolveTemperature(const ModelInfo& info, SamplerKind sampler, std::optional<float> temperature);

// Equal network shapes and label counts: weights of one fit the other.
bool SameArchitecture(const ModelConfig& a, const ModelConfig& b);

// Sets LibTorch's intra-op thread count (0 keeps it) for the calling thread and for every
// thread that computes for the first time after the call (a scheduler's lanes), and once per
// process one inter-op thread (it may only be set once). It also makes the BLAS library
// single-threaded: LibTorch already spreads a convolution's per-sample matrix products over
// its own OpenMP pool, and a second, spinning BLAS pool on the same cores oversubscribes them
// (measured on 2 cores: 16-job denoiser passes 92 -> 48 ms, 1-job passes 41 -> 11 ms in
// serving; bench/README.md).
void SetComputeThreads(int threads);

// Runs fn(0) ... fn(n - 1) on LibTorch's intra-op threads (those SetComputeThreads sets), a
// contiguous share each, and returns when all are done. Between denoiser passes those
// threads only spin, so work handed to them there (decoding a pass's walks) takes no core
// from a pass. fn must not throw; LibTorch ops inside it run single-threaded.
void ParallelFor(int n, absl::FunctionRef<void(int)> fn);

// The BLAS library's own thread count, where the library lets itself be asked (OpenBLAS);
// -1 elsewhere. SetBlasThreads returns false where it cannot be set. For measurements that
// want BLAS on every core (the bench's matrix-product peak); the denoiser wants 1.
int BlasThreads();
// Whether the denoiser skips masking for batches without padding (on by default; results
// equal within float rounding). Off only to measure what it saves (walkgen-bench --peak).
void SetUnpaddedFastPath(bool on);
// Whether inference convolutions run oneDNN on weights packed once (on by default; results
// equal within float rounding). Off only to measure what it saves (walkgen-bench --peak).
void SetPackedConvolutions(bool on);
// Whether inference group norms split their (sample, group) units over the compute threads
// (on by default; the same bits either way). Off only to measure what it saves.
void SetParallelGroupNorms(bool on);
// Whether inference applies each residual block's FiLM inside its group norm's pass (on by
// default; the same bits either way). Off only to measure what it saves.
void SetFusedFilm(bool on);
// Whether inference writes each group norm's SiLU, in bf16 where the convolutions take bf16,
// in the channels-last norm's own pass (on by default). A walk's bits differ from the ops one
// by one by rounding (the pass's own exp), not with its batch mates. Off only to measure it.
void SetFusedNormSilu(bool on);
// Whether a pass of several rows runs each compute thread's share of the rows through the
// whole network on its own core (on by default; the same bits either way). Off only to measure it.
void SetRowsPerThread(bool on);
// Whether a pass of several jobs gathers their rows and draws their noise on all compute
// threads, each job on one (on by default; the same bits either way). Off only to measure it.
void SetParallelStepPrep(bool on);
// Whether inference keeps the activations channels-last (each frame's channels contiguous)
// from the first convolution to the last, the layout oneDNN's convolutions run without
// reordering (on by default). A walk's bits differ from the plain layout's by rounding (its
// group norms sum in another order), but not with its batch mates. Off only to measure it.
void SetChannelsLast(bool on);
// The inference convolutions' arithmetic for the whole process (diffusion/precision.h): auto
// resolves by the CPU; bf16 on a CPU without it is FAILED_PRECONDITION naming `field`. Returns
// what is now in effect. Until called, fp32 (what training, and any tool without the flag,
// runs).
absl::StatusOr<ConvPrecision> SetConvPrecision(ConvPrecision requested, absl::string_view field = "precision");
ConvPrecision CurrentConvPrecision();
// A tool's --precision flag: parsed and set, errors naming "--precision".
absl::StatusOr<ConvPrecision> SetConvPrecisionFlag(absl::string_view value);
inline constexpr char kPrecisionFlagHelp[] =
    "the denoiser's convolutions: auto (bf16 where the CPU has AVX512-BF16, else fp32), fp32, or bf16 (refused "
    "without AVX512-BF16). A seed's walk differs slightly between fp32 and bf16";
bool SetBlasThreads(int threads);

// The few-step student a --fast_model flag names: "none" -> "", "auto" -> walkgen-fast.pt in
// the model file's folder when it exists (else ""), anything else as given.
std::string ResolveStudentPath(const std::string& flag, const std::string& model_path);

class MotionModel : public DenoiseEngine {
 public:
  // Errors: NotFound (no file), InvalidArgument naming what is wrong for a truncated,
  // corrupt or foreign file.
  static absl::StatusOr<std::unique_ptr<MotionModel>> Load(const std::string& path);
  // A randomly initialised model with the given skeleton (Bandai-Namco joint names), for
  // tests and as the trainer's starting point. Every layer is random, so samples depend on
  // seed, content and style even untrained.
  static absl::StatusOr<std::unique_ptr<MotionModel>> CreateRandom(const ModelConfig& config, const Skeleton& skeleton,
                                                                    const NormStats& stats, uint64_t seed);
  ~MotionModel() override;

  absl::Status Save(const std::string& path) const;
  const ModelInfo& info() const;
  const ModelConfig& config() const;
  // Replaces the sampling rules for the jobs made from now on (walkgen-eval measures other
  // settings with it). ValidateSamplingLimits' errors. Not while the model serves.
  absl::Status SetSampling(const SamplingLimits& limits);

  // InvalidArgument naming the field (content, style, frames, steps, guidance, strength,
  // input) when the spec is out of range.
  absl::StatusOr<std::unique_ptr<DenoiseJob>> NewJob(const SampleSpec& spec) const;
  absl::StatusOr<std::unique_ptr<DenoiseJob>> NewTransferJob(const TransferSpec& spec) const;

  // DenoiseEngine: one forward for all jobs (any mix of lengths, steps, samplers), then each
  // job's own sampler update with its own generator.
  absl::Status Step(absl::Span<DenoiseJob* const> jobs) override;

  // The job's current prediction of the clean motion (x̂0), or the final sample once done,
  // decoded to poses; by default with the feet locked where the model predicts contacts
  // (motion/foot_lock.h).
  struct DecodeOptions {
    bool lock_feet = true;  // false: the network's poses as sampled, sliding feet included
    FootLockOptions foot_lock;
    // Gaussian smoothing (standard deviation, frames) of the joint-rotation features over
    // time before decoding; 0 for none; unset: the job's sampler's
    // (SamplingLimits::SmoothSigma, which says why). The samples' excess jitter is a residual
    // above the gait's own frequencies (issue 13). Measured on the shipped model (DDIM 20,
    // 210 samples, foot locking on; real jitter 13,410 cm/s^3, knee range 62.1 deg): sigma 0:
    // jitter 20,452, FD 323, knee 62.6; 0.7: 16,220, 327, 60.3; 1.0: 14,976, 331, 58.3. Given
    // frames of a continued walk are not changed; the root path is untouched.
    std::optional<double> smooth_sigma;
  };
  absl::StatusOr<GeneratedMotion> Decode(const DenoiseJob& job, const DecodeOptions& options) const;
  absl::StatusOr<GeneratedMotion> Decode(const DenoiseJob& job) const { return Decode(job, DecodeOptions{}); }

  // Convenience for tools: runs one job to completion on the calling thread.
  absl::StatusOr<GeneratedMotion> Generate(const SampleSpec& spec);

  // What a job generates: its frame count (history excluded; resolved when the spec left it
  // to the path) and where its first generated frame's root starts.
  struct JobShape {
    int frames = 0;
    RootStart start;
  };
  JobShape Shape(const DenoiseJob& job) const;

  // Content inferred from a motion's root trajectory (see motion_model.cc for the rule).
  int InferContent(const Motion& motion) const;

  // Fills ModelInfo::walk_speed where the model file did not carry it (files written before
  // walkgen-speeds measured the training clips): one short sample per (content, style),
  // DDIM with 3 steps, batched. Runs once per model (later calls return at once); call it
  // before the model serves, from the thread that will not race Step (it runs Step itself).
  absl::Status CalibrateWalkSpeeds();
  // Sets ModelInfo::walk_speed (contents x styles, cm/frame, all finite and positive), e.g.
  // measured on the training clips; Save() stores it. Not while the model serves.
  absl::Status SetWalkSpeeds(std::vector<double> speeds);

  // Attaches a distilled few-step student (a model file written by walkgen-train --teacher)
  // for SamplerKind::kFast. InvalidArgument unless it has this model's architecture,
  // normalisation, labels and skeleton. Not while the model serves.
  absl::Status AttachStudent(std::unique_ptr<MotionModel> student);
  // Loads the student file and attaches it; errors say it was the student that failed.
  absl::Status AttachStudentFile(const std::string& path);

  // The per-feature normalisation the weights were learned for (a new model for the same
  // data, e.g. an older one grown by a style, needs the same).
  const NormStats& normalisation() const;

  struct Impl;  // public so the trainer (same library) can reach the network

  Impl* impl() { return impl_.get(); }

 private:
  explicit MotionModel(std::unique_ptr<Impl> impl);
  // Validates the spec's steering and sets the job up for it (history, placement, plan).
  absl::Status SetUpSteering(const SampleSpec& spec, SampleJob* job) const;
  // Normalised per-style weights (num_styles + 1, the last the null style's 0), empty for none.
  static absl::StatusOr<std::vector<float>> StyleWeights(const ModelInfo& info, const StyleMix& mix);

  std::unique_ptr<Impl> impl_;
};

}  // namespace walkgen
