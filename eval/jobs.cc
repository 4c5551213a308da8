#include "eval/jobs.h"

#include <algorithm>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/types/span.h"
#include "base/status_macros.h"

namespace walkgen::eval {

absl::Status RunJobs(MotionModel* model, std::vector<std::unique_ptr<DenoiseJob>> jobs, int batch,
                     const MotionModel::DecodeOptions& decode,
                     const std::function<absl::Status(size_t, const GeneratedMotion&)>& on_done,
                     const std::function<void(size_t, size_t)>& progress) {
  std::vector<size_t> active;
  size_t next = 0, finished = 0;
  while (finished < jobs.size()) {
    while (static_cast<int>(active.size()) < batch && next < jobs.size()) active.push_back(next++);
    std::vector<DenoiseJob*> ptrs;
    for (size_t i : active) ptrs.push_back(jobs[i].get());
    RETURN_IF_ERROR(model->Step(absl::MakeSpan(ptrs)));
    std::vector<size_t> still;
    for (size_t i : active) {
      if (!jobs[i]->done()) {
        still.push_back(i);
        continue;
      }
      ASSIGN_OR_RETURN(GeneratedMotion g, model->Decode(*jobs[i], decode));
      RETURN_IF_ERROR(on_done(i, g));
      jobs[i].reset();
      ++finished;
      if (progress) progress(finished, jobs.size());
    }
    active = std::move(still);
  }
  return absl::OkStatus();
}

uint64_t SampleSeed(uint64_t run_seed, int content_key, int style_key, int k) {
  return (run_seed << 32) ^ (static_cast<uint64_t>(content_key) << 24) ^ (static_cast<uint64_t>(style_key) << 16) ^
         static_cast<uint64_t>(k);
}

SampleSpec EvalSample(int model_content, int model_style, uint64_t seed, int frames, SamplerKind sampler, int steps,
                      float guidance) {
  SampleSpec s;
  s.content = model_content;
  s.style = model_style;
  s.seed = seed;
  s.frames = frames;
  s.sampler = sampler;
  s.steps = steps;
  s.guidance = guidance;
  return s;
}

ProgressLog::ProgressLog(std::function<void(const std::string&)> log, std::string what)
    : log_(std::move(log)), what_(std::move(what)), start_(std::chrono::steady_clock::now()) {}

void ProgressLog::operator()(size_t done, size_t total) {
  if (!log_) return;
  const double t = std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  if (done != total && t - last_ < 5.0) return;
  last_ = t;
  const double rate = done / std::max(t, 1e-9);
  log_(absl::StrFormat("%s: %d/%d (%.2f/s, %.0f s elapsed, ETA %.0f s)", what_, done, total, rate, t,
                       (total - done) / std::max(rate, 1e-9)));
}

Features SliceFeatures(const Features& f, int start, int length) {
  Features out;
  out.dim = f.dim;
  out.num_frames = length;
  out.data.assign(f.data.begin() + static_cast<size_t>(start) * f.dim,
                  f.data.begin() + static_cast<size_t>(start + length) * f.dim);
  return out;
}

Features CenterWindow(const Features& f, int frames) {
  const int len = std::min(frames, f.num_frames);
  return SliceFeatures(f, (f.num_frames - len) / 2, len);
}

std::string SamplingOverrides::Describe() const {
  std::vector<std::string> parts;
  if (ddim_last_step) parts.push_back(absl::StrCat("DDIM's last step ", *ddim_last_step));
  if (transfer_ddim_last_step) parts.push_back(absl::StrCat("a DDIM transfer's last step ", *transfer_ddim_last_step));
  if (fast_last_step) parts.push_back(absl::StrCat("fast's last step ", *fast_last_step));
  if (fast_refine_from) parts.push_back(absl::StrFormat("fast's refinement from %g of the start", *fast_refine_from));
  if (fast_eta) parts.push_back(absl::StrFormat("fast eta %g", *fast_eta));
  if (fast_noise_mean) parts.push_back(absl::StrFormat("fast's noise mean scaled by %g", *fast_noise_mean));
  if (temperature) parts.push_back(absl::StrFormat("temperature %g", *temperature));
  if (transfer_temperature) parts.push_back(absl::StrFormat("transfer temperature %g", *transfer_temperature));
  return absl::StrJoin(parts, ", ");
}

absl::Status ApplySamplingOverrides(const SamplingOverrides& o, MotionModel* model) {
  SamplingLimits limits = model->info().sampling;
  if (o.ddim_last_step) limits.ddim_last_step = *o.ddim_last_step;
  if (o.transfer_ddim_last_step) limits.transfer_ddim_last_step = *o.transfer_ddim_last_step;
  if (o.fast_last_step) limits.fast_last_step = *o.fast_last_step;
  if (o.fast_refine_from) limits.fast_refine_from = *o.fast_refine_from;
  // Checked as given: a double beyond float's range would otherwise be reported as inf.
  if (o.fast_eta && !(*o.fast_eta >= 0 && *o.fast_eta <= 1))
    return absl::InvalidArgumentError(absl::StrCat("fast_eta: ", *o.fast_eta, " is not in [0, 1]"));
  if (o.temperature) RETURN_IF_ERROR(ValidateTemperature(*o.temperature, "temperature"));
  if (o.transfer_temperature) RETURN_IF_ERROR(ValidateTemperature(*o.transfer_temperature, "transfer_temperature"));
  if (o.fast_eta) limits.fast_eta = static_cast<float>(*o.fast_eta);
  if (o.fast_noise_mean) limits.fast_noise_mean_scale = *o.fast_noise_mean;  // SetSampling checks [0, 1]
  if (o.temperature) limits.default_temperature = limits.fast_default_temperature = static_cast<float>(*o.temperature);
  if (o.transfer_temperature) limits.transfer_temperature = static_cast<float>(*o.transfer_temperature);
  return model->SetSampling(limits);
}

}  // namespace walkgen::eval
