// walkgen-train: trains the styled-walk diffusion model on the Bandai-Namco walking clips.
#include <cstdio>
#include <string>

#include "absl/flags/flag.h"
#include "base/flags.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "diffusion/trainer.h"
#include "motion/dataset.h"

ABSL_FLAG(std::string, data, walkgen::kDefaultDataDir, "dataset folder (Bandai-Namco walking clips)");
ABSL_FLAG(std::string, out, "models/walkgen.pt", "output model file (EMA weights), rewritten at checkpoints");
ABSL_FLAG(std::string, checkpoint, "", "training-state file for --resume (default: <out>.ckpt)");
ABSL_FLAG(std::string, loss_log, "", "CSV file for the loss curve");
ABSL_FLAG(bool, resume, false, "continue from --checkpoint");
ABSL_FLAG(std::string, init, "", "fine-tune: start from this model file's weights (same architecture and data)");
ABSL_FLAG(std::string, teacher, "",
          "distil a few-step student of this model file instead of training on the data (issue 12; "
          "the student starts from the teacher's weights)");
ABSL_FLAG(int, teacher_steps, 20, "with --teacher: the teacher's DDIM steps for its samples");
ABSL_FLAG(int, teacher_last_step, 0,
          "with --teacher: the step whose clean prediction is the teacher's sample (20 as served; 0: down to step 0)");
ABSL_FLAG(double, teacher_eta, 0,
          "with --teacher: the teacher's DDIM eta in [0, 1] (0: deterministic; 1 as the served DDIM)");
ABSL_FLAG(double, teacher_temperature, 1,
          "with --teacher: the standard deviation in (0, 1] of the noise the teacher's samples start from");
ABSL_FLAG(int, distill_pairs, 6144, "with --teacher: how many teacher samples to learn from");
ABSL_FLAG(double, distill_start_share, 0.3,
          "with --teacher: share of the rows at x_T, the step the few-step sampler uses the student for");
ABSL_FLAG(double, distill_outlier_margin, 0,
          "with --teacher: leave out teacher samples farther from their style's real windows, or nearer another "
          "style's, than this many times the most extreme of those windows (0: keep all; else in [0.25, 1e6])");
ABSL_FLAG(double, w_spread, 0,
          "with --teacher: weight of the energy distance between the student's one-pass walks from fresh noise and "
          "the served DDIM's of the same conditions (0: off; see models/EVAL.md)");
ABSL_FLAG(std::string, spread_features, "summary",
          "with --w_spread: \"summary\" compares each channel's mean and standard deviation over the walk, "
          "\"frames\" the walks frame by frame");
ABSL_FLAG(std::string, spread_through, "student",
          "with --w_spread: \"student\" measures the student's one pass, \"sampler\" the served few-step sampler's "
          "walks (the student's pass and the teacher's after it)");
ABSL_FLAG(int, spread_refs, 2048, "with --w_spread: how many reference walks of the served DDIM to compare with");
ABSL_FLAG(int, steps, 10000, "optimizer steps");
ABSL_FLAG(int, batch, 32, "windows per step");
ABSL_FLAG(int, window_min, 48, "shortest training window (frames)");
ABSL_FLAG(int, window_max, 160, "longest training window (frames)");
ABSL_FLAG(double, lr, 2e-4, "peak learning rate (Adam)");
ABSL_FLAG(int, warmup, 300, "linear warm-up steps");
ABSL_FLAG(double, grad_clip, 1.0, "gradient norm clip");
ABSL_FLAG(double, ema, 0.999, "EMA decay of the sampling weights");
ABSL_FLAG(double, cond_drop, 0.1, "probability of dropping content (and, independently, style)");
ABSL_FLAG(double, w_eps, 1.0, "weight of the eps MSE (0 turns it off)");
ABSL_FLAG(double, w_x0, 1.0, "weight of the x0 reconstruction MSE");
ABSL_FLAG(double, w_contact, 1.0, "weight of the foot-contact loss");
ABSL_FLAG(double, w_root, 1.0, "weight of the root-position loss");
ABSL_FLAG(double, w_adv, 0.05, "weight of the LSGAN generator loss (0 disables the discriminator)");
ABSL_FLAG(double, w_vel, 0.0, "weight of the frame-to-frame difference MSE on x0' (0: off; see models/EVAL.md)");
ABSL_FLAG(uint64_t, seed, 1, "random seed (the run is deterministic given it)");
ABSL_FLAG(int, max_clips, 0, "use only this many clips (0 = all)");
ABSL_FLAG(double, style_balance, 0.0,
          "0: training windows by clip length; 1: every style equally often (in between: a style's share "
          "is proportional to its frames^(1 - balance))");
ABSL_FLAG(int, threads, 2, "LibTorch intra-op threads");
ABSL_FLAG(int, log_every, 25, "steps per log line / loss-curve row");
ABSL_FLAG(int, checkpoint_every, 500, "steps per checkpoint");
ABSL_FLAG(int, channels, 128, "U-Net base width");
ABSL_FLAG(int, blocks, 2, "residual blocks per U-Net level");
ABSL_FLAG(int, embed, 128, "embedding width");

int main(int argc, char** argv) {
  walkgen::InitFlagsUsage("walkgen-train [--data DIR] [--out models/walkgen.pt] [--steps N] ...");
  absl::ParseCommandLine(argc, argv);
  walkgen::TrainOptions o;
  o.data_dir = absl::GetFlag(FLAGS_data);
  o.out_path = absl::GetFlag(FLAGS_out);
  o.checkpoint_path = absl::GetFlag(FLAGS_checkpoint);
  o.loss_log = absl::GetFlag(FLAGS_loss_log);
  o.resume = absl::GetFlag(FLAGS_resume);
  o.init_path = absl::GetFlag(FLAGS_init);
  o.teacher_path = absl::GetFlag(FLAGS_teacher);
  o.teacher_steps = absl::GetFlag(FLAGS_teacher_steps);
  o.teacher_last_step = absl::GetFlag(FLAGS_teacher_last_step);
  o.teacher_eta = absl::GetFlag(FLAGS_teacher_eta);
  o.teacher_temperature = absl::GetFlag(FLAGS_teacher_temperature);
  o.distill_pairs = absl::GetFlag(FLAGS_distill_pairs);
  o.distill_start_share = absl::GetFlag(FLAGS_distill_start_share);
  o.distill_outlier_margin = absl::GetFlag(FLAGS_distill_outlier_margin);
  o.w_spread = absl::GetFlag(FLAGS_w_spread);
  o.spread_refs = absl::GetFlag(FLAGS_spread_refs);
  o.spread_features = absl::GetFlag(FLAGS_spread_features);
  o.spread_through = absl::GetFlag(FLAGS_spread_through);
  o.steps = absl::GetFlag(FLAGS_steps);
  o.batch = absl::GetFlag(FLAGS_batch);
  o.window_min = absl::GetFlag(FLAGS_window_min);
  o.window_max = absl::GetFlag(FLAGS_window_max);
  o.lr = absl::GetFlag(FLAGS_lr);
  o.warmup = absl::GetFlag(FLAGS_warmup);
  o.grad_clip = absl::GetFlag(FLAGS_grad_clip);
  o.ema_decay = absl::GetFlag(FLAGS_ema);
  o.cond_drop = absl::GetFlag(FLAGS_cond_drop);
  o.w_eps = absl::GetFlag(FLAGS_w_eps);
  o.w_x0 = absl::GetFlag(FLAGS_w_x0);
  o.w_contact = absl::GetFlag(FLAGS_w_contact);
  o.w_root = absl::GetFlag(FLAGS_w_root);
  o.w_adv = absl::GetFlag(FLAGS_w_adv);
  o.w_vel = absl::GetFlag(FLAGS_w_vel);
  o.seed = absl::GetFlag(FLAGS_seed);
  o.max_clips = absl::GetFlag(FLAGS_max_clips);
  o.style_balance = absl::GetFlag(FLAGS_style_balance);
  o.threads = absl::GetFlag(FLAGS_threads);
  o.log_every = absl::GetFlag(FLAGS_log_every);
  o.checkpoint_every = absl::GetFlag(FLAGS_checkpoint_every);
  o.model.base_channels = absl::GetFlag(FLAGS_channels);
  o.model.blocks_per_level = absl::GetFlag(FLAGS_blocks);
  o.model.embed_dim = absl::GetFlag(FLAGS_embed);
  absl::StatusOr<walkgen::TrainReport> r = walkgen::Train(o);
  if (!r.ok()) {
    std::fprintf(stderr, "walkgen-train: %s\n", std::string(r.status().message()).c_str());
    return 1;
  }
  std::printf("trained %d steps in %.0f s; fixed-batch x0 error %.4f -> %.4f; model written to %s\n", r->steps_done,
              r->seconds, r->fixed_batch_loss_before, r->fixed_batch_loss_after, o.out_path.c_str());
  return 0;
}
