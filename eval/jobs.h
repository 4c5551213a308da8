// Helpers the evaluation sections share (the validation-set report in evaluator.cc and the
// dataset-1 section in dataset1.cc): running denoising jobs in batches as the server does,
// progress lines, and the centre window of a clip.
#pragma once

#include <chrono>
#include <cstddef>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "diffusion/motion_model.h"
#include "motion/features.h"

namespace walkgen::eval {

// Runs jobs to completion, at most `batch` per denoising pass; a finished job is decoded
// (as the server decodes it unless the options say otherwise), handed to `on_done` with its
// index and freed, and its slot refilled.
absl::Status RunJobs(MotionModel* model, std::vector<std::unique_ptr<DenoiseJob>> jobs, int batch,
                     const MotionModel::DecodeOptions& decode,
                     const std::function<absl::Status(size_t, const GeneratedMotion&)>& on_done,
                     const std::function<void(size_t, size_t)>& progress);

// Sample k of a condition, under the run's --seed: (seed << 32) ^ (content_key << 24) ^
// (style_key << 16) ^ k, so a sample depends only on those and not on what else is
// evaluated or how it is batched.
uint64_t SampleSeed(uint64_t run_seed, int content_key, int style_key, int k);
// A synthesis request as the evaluation sections make them (ids are the model's).
SampleSpec EvalSample(int model_content, int model_style, uint64_t seed, int frames, SamplerKind sampler, int steps,
                      float guidance);

// A progress callback for RunJobs: logs "what: done/total (rate, elapsed, ETA)" at most
// every few seconds, and always the last line. `log` may be empty.
class ProgressLog {
 public:
  ProgressLog(std::function<void(const std::string&)> log, std::string what);
  void operator()(size_t done, size_t total);

 private:
  std::function<void(const std::string&)> log_;
  std::string what_;
  std::chrono::steady_clock::time_point start_;
  double last_ = -1e9;
};

// Sampling rules a run measures in place of the model's (walkgen-eval's --ddim_last_step,
// --transfer_ddim_last_step, --fast_last_step, --fast_refine_from, --fast_eta,
// --fast_noise_mean, --temperature, --transfer_temperature); unset ones keep the model's.
struct SamplingOverrides {
  std::optional<int> ddim_last_step;
  std::optional<int> transfer_ddim_last_step;
  std::optional<int> fast_last_step;
  std::optional<double> fast_refine_from;
  std::optional<double> fast_eta;
  std::optional<double> fast_noise_mean;  // SamplingLimits::fast_noise_mean_scale
  std::optional<double> temperature;
  std::optional<double> transfer_temperature;
  // "DDIM's last step 10, fast eta 1" for the report; "" when nothing is overridden.
  std::string Describe() const;
};
// Sets the overridden rules on `model`; InvalidArgument naming the flag when one is out of range.
absl::Status ApplySamplingOverrides(const SamplingOverrides& overrides, MotionModel* model);

// Frames [start, start + length) of f.
Features SliceFeatures(const Features& f, int start, int length);
// The middle `frames` frames of a clip (all of it when shorter).
Features CenterWindow(const Features& f, int frames);

}  // namespace walkgen::eval
