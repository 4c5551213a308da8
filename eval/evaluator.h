// walkgen-eval's pipeline: load the real clips, train (or load) the motion classifier,
// generate N samples per (content, style) condition with a model, measure them and the real
// validation clips with the same metrics, optionally evaluate style transfer, and render a
// Markdown report with the targets.
//
// Which conditions: by default the ones that have real validation clips (the comparable
// set: every metric has a real counterpart). Those are dataset-2's 21 cells (walk,
// walk-turn-left, walk-turn-right x its 7 styles); the dataset-1 cells hold 1-2 clips each
// and so, by the split rule (round(n / 10)), none in validation. `all_pairs` also generates
// every other (content, style) pair that has training clips and reports them separately.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "diffusion/motion_model.h"
#include "eval/classifier.h"
#include "eval/dataset1.h"
#include "eval/jobs.h"

namespace walkgen::eval {

struct SamplerSetting {
  SamplerKind sampler = SamplerKind::kDdpm;
  int steps = 0;  // 0: the model's default (T for DDPM)
};

struct EvalOptions {
  std::string data_dir;
  std::string model_path;
  std::string student_path;  // the few-step student for SamplerKind::kFast ("" for none)
  std::string classifier_path = "runs/classifier.pt";
  bool retrain_classifier = false;  // also retrained when the file is missing or does not fit the data
  ClassifierOptions classifier;

  int samples_per_condition = 10;
  std::vector<SamplerSetting> samplers = {SamplerSetting{}};
  float guidance = 1.0f;
  float eta = -1.0f;           // DDIM samplers' eta; < 0: the model's default
  float transfer_eta = -1.0f;  // the same for transfers
  int frames = 120;
  uint64_t seed = 1;
  int batch = 16;  // jobs per denoising pass
  MotionModel::DecodeOptions decode;  // as the server decodes by default (foot locking on)
  SamplingOverrides sampling;         // none: the model's sampling rules, as served
  bool all_pairs = false;
  int max_conditions = 0;  // > 0: only the first few conditions (smoke runs)

  int diversity_pairs = 200;       // S_d
  int multimodality_pairs = 20;    // S_l per condition

  bool transfer = false;
  int transfer_clips = 20;
  std::vector<float> strengths = {0.3f, 0.5f, 0.7f, 1.0f};
  // DDIM by default: a transfer then runs round(20 x strength) steps instead of
  // round(100 x strength), which keeps 20 clips x 6 styles x 4 strengths affordable on CPU.
  SamplerKind transfer_sampler = SamplerKind::kDdim;
  float transfer_guidance = TransferSpec{}.guidance;  // the served default
  float transfer_guidance_from = TransferSpec{}.guidance_from;  // likewise
  bool transfer_style_only = TransferSpec{}.guide_style_only;
  bool transfer_keep_path = TransferSpec{}.keep_path;
  bool transfer_keep_timing = TransferSpec{}.keep_timing;
  float transfer_pace_bound = TransferSpec{}.pace_bound;
  bool transfer_own_pace = TransferSpec{}.own_pace;
  // Seeds per (clip, target style, strength). With 2 or more the report gives the spread
  // between a transfer's seeds: what a deterministic transfer method, which has one answer
  // per (input, style), cannot offer (the paper's diversity claim, measured).
  int transfer_seeds = 2;

  // The dataset-1 section (eval/dataset1.h): with dataset1.enabled appended to the report,
  // with dataset1.only the report is that section alone. It uses `samplers`, `frames`,
  // `guidance`, `seed`, `batch` and `decode` above.
  Dataset1Options dataset1;

  // Progress lines (stderr in the tool); may be empty.
  std::function<void(const std::string&)> log;
};

// Runs the whole evaluation and returns the Markdown report. NotFound / InvalidArgument for
// a missing or empty data folder, a missing or corrupt model file, or bad options.
absl::StatusOr<std::string> RunEvaluation(const EvalOptions& options);

// "ddpm-100", "ddim-20": the label used in the report.
std::string SamplerLabel(const SamplerSetting& s, int diffusion_steps);

}  // namespace walkgen::eval
