// Training the styled-walk diffusion model (the paper's losses) on CPU.
//
// Loss = w_eps * ||eps - eps_theta(x_t, t, c, s)||^2
//      + w_contact * ||contacts(x0') - contacts(x0)||^2
//      + w_root * ||root_path(x0') - root_path(x0)||^2        (cm -> m)
//      + w_adv * 1/2 ||D(x0') - 1||^2                          (generator's LSGAN term)
// with x0' the clean motion implied by the predicted eps, and the discriminator D trained on
// 1/2 ||D(x0) - 1||^2 + 1/2 ||D(x0')||^2. The x0'-based terms are weighted per sample by
// alpha_bar_t: at high noise x0' is mostly noise amplified by 1/sqrt(alpha_bar), and an
// unweighted loss there would swamp the eps term.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "diffusion/motion_model.h"

namespace walkgen {

struct TrainOptions {
  std::string data_dir;
  std::string out_path;        // the model file (EMA weights) written at checkpoints and at the end
  std::string checkpoint_path; // full training state for --resume ("" = out_path + ".ckpt")
  std::string loss_log;        // CSV of losses per log interval ("" = none)
  bool resume = false;
  int steps = 10000;
  int batch = 32;
  int window_min = 48, window_max = 160;  // frames per training window (one length per batch)
  double lr = 2e-4;
  int warmup = 300;
  double grad_clip = 1.0;
  double ema_decay = 0.999;
  double cond_drop = 0.1;  // probability of dropping content, and independently style
  double w_eps = 1.0, w_contact = 1.0, w_root = 1.0, w_adv = 0.05;
  uint64_t seed = 1;
  int max_clips = 0;  // > 0: use only that many clips (smoke tests)
  int threads = 2;
  int log_every = 25;
  int checkpoint_every = 500;
  bool progress = true;  // a progress bar on stderr when it is a terminal
  ModelConfig model;
};

struct TrainReport {
  int steps_done = 0;
  double seconds = 0;
  // Loss of the eps term on a fixed batch (fixed windows, noise and steps) before and
  // after training: the honest "did it learn" signal, free of minibatch noise.
  double fixed_batch_loss_before = 0, fixed_batch_loss_after = 0;
  double last_eps = 0, last_contact = 0, last_root = 0, last_adv = 0, last_disc = 0;
};

absl::StatusOr<TrainReport> Train(const TrainOptions& options);

}  // namespace walkgen
