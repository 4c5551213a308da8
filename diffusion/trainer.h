// Training the styled-walk diffusion model (the paper's losses) on CPU.
//
// The network predicts the clean motion x0' (MDM's parameterisation); the predicted noise
// eps_theta = (x_t - sqrt(ab_t) x0') / sqrt(1 - ab_t) follows from it. Loss:
//      w_eps * min(SNR_t, 5) / SNR_t * ||eps - eps_theta(x_t, t, c, s)||^2   (min-SNR-5)
//    + w_x0 * ||x0' - x0||^2
//    + w_contact * ||contacts(x0') - contacts(x0)||^2
//    + w_root * ||root_path(x0') - root_path(x0)||^2        (cm -> m)
//    + w_adv * ab_t * 1/2 ||D(x0') - 1||^2                   (generator's LSGAN term)
//    + w_vel * ||diff_t(x0') - diff_t(x0)||^2                (frame-to-frame changes)
// and the discriminator D is trained on ab_t * (1/2 ||D(x0) - 1||^2 + 1/2 ||D(x0')||^2).
// The adversarial terms are weighted by alpha_bar_t: at high noise x0' is necessarily a
// blurred mean, and asking D to find it unrealistic there is meaningless.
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
  // A model file to start from (fine-tuning): its weights become the network and the EMA
  // copy; optimizer and discriminator start fresh. Needs the same architecture, and
  // normalisation statistics that match the data's (the weights were learned for them).
  std::string init_path;
  int steps = 10000;
  int batch = 32;
  int window_min = 48, window_max = 160;  // frames per training window (one length per batch)
  double lr = 2e-4;
  int warmup = 300;
  double grad_clip = 1.0;
  double ema_decay = 0.999;
  double cond_drop = 0.1;  // probability of dropping content, and independently style
  double w_eps = 1.0, w_x0 = 1.0, w_contact = 1.0, w_root = 1.0, w_adv = 0.05, w_vel = 0.0;
  uint64_t seed = 1;
  int max_clips = 0;  // > 0: use only that many clips (smoke tests)
  // How evenly the training windows cover the styles (WindowSampler): 0 by clip length, as
  // before issue 18; 1 every style equally often.
  double style_balance = 0.0;
  int threads = 2;
  // Distillation (issue 12): instead of learning the data, teach a few-step student to
  // reproduce this teacher model file's DDIM samples (`teacher_steps` steps). The student
  // starts from the teacher's weights, or from init_path's (an earlier student: same
  // architecture, data and normalisation); its
  // pairs (the teacher's starting noise and its sample, `distill_pairs` of them, conditions
  // drawn like the training windows', some left null for guidance) are generated first and
  // kept next to the checkpoint, so --resume does not redo them. The discriminator still
  // sees real training windows, so the adversarial term pulls the student towards the
  // data, not only towards the teacher.
  std::string teacher_path;
  int teacher_steps = 20;
  // The teacher's DDIM takes its clean prediction at this step as the sample, as the served
  // DDIM does at SamplingLimits::ddim_last_step (20); 0 runs it down to step 0, as the
  // shipped students were taught.
  int teacher_last_step = 0;
  // The teacher's DDIM eta for its samples: 0 deterministic (the shipped students), 1 the
  // DDPM posterior's variance, as the served DDIM runs. With eta > 0 a start x_T no longer
  // fixes the sample, so the student learns the mean of the walks the teacher makes from it.
  double teacher_eta = 0.0;
  // With a teacher: the standard deviation of the noise its samples start from (and the
  // student's x_T rows with them); a student for a sampler served at that temperature.
  double teacher_temperature = 1.0;
  int distill_pairs = 6144;
  // The share of a distillation batch's rows at x_T itself (the rest anywhere on the line).
  // Since the few-step sampler uses the student for its first pass only (from x_T), a
  // student can be fine-tuned for that one step.
  double distill_start_share = 0.3;
  // With a teacher: leave out (and replace by copies of the group's other rows) each teacher
  // sample whose per-channel time means lie farther from the real training windows of its
  // style, or lean further towards another style, than this many times the most extreme such
  // window does (StyleOutlierReference); 0 keeps every sample, otherwise in [0.25, 1e6] (below
  // 1 it also leaves out samples inside the real windows' range: models/EVAL.md, "A tighter
  // margin"). Applied to the pairs after they are generated or loaded, so another margin
  // reuses them.
  double distill_outlier_margin = 0;
  // With a teacher: the weight of the spread term (0: off). Each step also draws fresh x_T for
  // groups of conditions, kSpreadSamplesPerCondition a condition, and adds w_spread times the
  // energy distance (diffusion/energy_distance.h) between the student's one-pass samples
  // and reference samples of the same conditions from the teacher's served DDIM (its
  // SamplingLimits' eta, temperature and last step, `teacher_steps` steps; `spread_refs` of
  // them, made once and kept next to the checkpoint). The pairs' losses still anchor the
  // student to the teacher's paths; this term matches the distribution of its walks of one
  // condition to the served sampler's, whose spread is in the real range (models/EVAL.md).
  double w_spread = 0;
  int spread_refs = 2048;
  // What the term compares: "summary", each channel's mean and standard deviation over the
  // walk (the same at any phase of the gait), or "frames", the whole walk frame by frame.
  std::string spread_features = "summary";
  // Which walks the term measures: "student", the student's one pass from x_T, or "sampler",
  // the served few-step sampler's (that pass, then the teacher's deterministic passes of
  // SamplingLimits' default fast steps; the gradient flows back through the frozen teacher).
  // The teacher's passes from step 89 set much of the walks' spread themselves: a student
  // narrowed alone left the sampler's as wide as before (models/EVAL.md, "The spread term").
  std::string spread_through = "student";
  static constexpr int kSpreadSamplesPerCondition = 4;
  int log_every = 25;
  int checkpoint_every = 500;
  bool progress = true;  // a progress bar on stderr when it is a terminal
  ModelConfig model;
};

struct TrainReport {
  int steps_done = 0;
  double seconds = 0;
  // x0 reconstruction error on a fixed batch (fixed windows, noise and steps) before and
  // after training: the honest "did it learn" signal, free of minibatch noise.
  double fixed_batch_loss_before = 0, fixed_batch_loss_after = 0;
  double last_eps = 0, last_contact = 0, last_root = 0, last_adv = 0, last_disc = 0, last_vel = 0, last_spread = 0;
};

absl::StatusOr<TrainReport> Train(const TrainOptions& options);

}  // namespace walkgen
