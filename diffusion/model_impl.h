// MotionModel's private state, shared by motion_model.cc and the trainer. Includes LibTorch.
#pragma once

#include <memory>
#include <mutex>
#include <string>
#include <utility>
#include <vector>

#include "diffusion/motion_model.h"
#include "diffusion/network.h"
#include "motion/dataset.h"

namespace walkgen {

struct MotionModel::Impl {
  ModelConfig config;
  ModelInfo info;
  NormStats stats;
  UNet1D net{nullptr};  // sampling weights (the EMA weights when trained)
  UNet1D fast_net{nullptr};  // the attached few-step student's, or none
  NoiseSchedule schedule{2};
  std::vector<double> sqrt_ab, sqrt_1mab;
  torch::Tensor mean, std;  // (1, D, 1)
  // One Step call's buffers, reused across passes so that steady-state passes allocate
  // nothing outside the network: the network inputs, the clean predictions, the ancestral
  // noise (and one job's draw of it), the per-job sampler coefficients (A, B, S), and
  // (job, unconditional row) of guided jobs. A scheduler with several lanes calls Step from
  // each lane's thread at once, so every call takes a set of its own from a pool, which
  // grows to the number of concurrent calls and no further.
  struct StepBuffers {
    std::vector<DenoiseJob*> slow_jobs, fast_jobs;  // Step's split of a batch by network
    torch::Tensor in_x, in_mask, in_t, in_c, in_s, in_sw;
    torch::Tensor x0_buf, noise_buf, coef_buf;
    std::vector<torch::Tensor> job_noise;  // one job's draw, per compute thread
    std::vector<std::pair<int, int>> guided_rows;
    std::vector<int> extra_row;      // per job of a pass: its unconditional row, or -1
    std::vector<char> draws_noise;   // per job of a pass: whether its update adds noise
  };
  std::mutex buffers_mu;
  std::vector<std::unique_ptr<StepBuffers>> free_buffers;  // guarded by buffers_mu
  std::once_flag calibrated;  // CalibrateWalkSpeeds

  // DDIM's update from step t to t_prev (-1: the last, to the sample),
  // x' = a x0 + b x + sigma z, with eps re-derived from the clipped x0 so both stay
  // consistent (Song et al. 2021, eq. 16); eta 0 is deterministic. The sampler and the
  // distillation teacher take it from here, so a student learns the served update.
  struct DdimCoefficients {
    double a = 1, b = 0, sigma = 0;
  };
  DdimCoefficients Ddim(int t, int t_prev, double eta) const;
  // Derives the schedule, tensors and info fields after config/stats/net are set.
  void Finish(const std::string& version);
  absl::Status StepBatch(absl::Span<DenoiseJob* const> jobs, UNet1D& network, StepBuffers& buffers);
  // Imputes a job's known frames and steers its root channels in its clean prediction
  // `x0` (D rows of `L` floats, normalised).
  void ApplyConstraints(SampleJob* job, float* x0, int L);
};

std::vector<std::string> ContentNamesForModel(int n);
std::vector<std::string> StyleNamesForModel(int n);

}  // namespace walkgen
