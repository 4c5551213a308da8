// walkgen-eval: measures a model against the real validation clips (see eval/README.md).
//   walkgen-eval --model models/walkgen.pt --sampler ddpm,ddim --steps 100,20 --n 10 --transfer --out eval.md
#include <cstdio>
#include <fstream>
#include <optional>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "base/flags.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "eval/control.h"
#include "eval/evaluator.h"
#include "motion/dataset.h"

ABSL_FLAG(std::string, data, walkgen::kDefaultDataDir, "dataset folder (Bandai-Namco walking clips)");
ABSL_FLAG(std::string, model, "models/walkgen.pt", "model file to evaluate");
ABSL_FLAG(std::string, classifier, "runs/classifier.pt", "classifier cache (trained when missing)");
ABSL_FLAG(bool, retrain, false, "retrain the classifier even if --classifier exists");
ABSL_FLAG(int, classifier_steps, 1500, "classifier training steps");
ABSL_FLAG(int, classifier_batch, 32, "classifier training batch");
ABSL_FLAG(int, n, 10, "samples per (content, style) condition");
ABSL_FLAG(std::string, sampler, "ddim", "ddim, ddpm or fast, or a comma list (one report column each)");
ABSL_FLAG(std::string, fast_model, "auto",
          "few-step student for --sampler fast: a file, \"auto\" (walkgen-fast.pt next to --model) or \"none\"");
ABSL_FLAG(std::string, steps, "0", "denoising steps per sampler, comma list matching --sampler (0: default)");
ABSL_FLAG(double, guidance, 1.0, "classifier-free guidance scale");
ABSL_FLAG(double, eta, -1, "DDIM's eta in [0, 1] (0 deterministic; 1 the DDPM posterior's variance); < 0: the model's default");
ABSL_FLAG(double, transfer_eta, -1, "style transfer with DDIM: eta as --eta");
ABSL_FLAG(int, frames, 120, "frames per generated sample (and per real validation window)");
ABSL_FLAG(uint64_t, seed, 1, "seed for samples, pair picks and the classifier");
ABSL_FLAG(int, batch, 16, "samples per denoising pass");
ABSL_FLAG(bool, lock_feet, true, "decode with foot locking, as the server does unless a request asks for raw_feet");
ABSL_FLAG(double, lock_threshold, walkgen::FootLockOptions{}.threshold, "foot locking: contact value that plants a joint");
ABSL_FLAG(int, lock_blend, walkgen::FootLockOptions{}.blend_frames, "foot locking: blend frames around a contact");
ABSL_FLAG(std::optional<double>, smooth_sigma, std::nullopt,
          "decoding: Gaussian smoothing of the joint rotations over time, standard deviation in frames (0: none; "
          "unset: each sampler's as served)");
ABSL_FLAG(std::optional<int>, ddim_last_step, std::nullopt,
          "measure another last step for DDIM (its clean prediction there is the sample; unset: the model's)");
ABSL_FLAG(std::optional<int>, transfer_ddim_last_step, std::nullopt,
          "measure another last step for DDIM style transfers (unset: the model's, 0)");
ABSL_FLAG(std::optional<int>, fast_last_step, std::nullopt,
          "measure another last step for the few-step sampler's model passes (unset: the model's, 0)");
ABSL_FLAG(std::optional<double>, fast_refine_from, std::nullopt,
          "measure another hand-over from the student, as a fraction of the start step in (0, 1] (unset: the model's)");
ABSL_FLAG(std::optional<double>, fast_eta, std::nullopt,
          "measure the few-step sampler with this DDIM eta in [0, 1] (unset: the model's, 0)");
ABSL_FLAG(std::optional<double>, fast_noise_mean, std::nullopt,
          "measure the few-step sampler with its starting noise's mean over frames scaled by this, in [0, 1] (unset: "
          "the model's, 0.5)");
ABSL_FLAG(std::optional<double>, temperature, std::nullopt,
          "measure the samplers at this temperature in [0.01, 1]: the standard deviation of a sample's noise (unset: "
          "the model's, 0.85 for DDIM and DDPM and 1 for fast)");
ABSL_FLAG(std::optional<double>, transfer_temperature, std::nullopt,
          "measure style transfers at this temperature in [0.01, 1] (unset: the model's, 1)");
ABSL_FLAG(double, lock_smooth, walkgen::FootLockOptions{}.correction_sigma,
          "foot locking: sigma (frames) of the smoothing of each leg joint's correction over time (0: off)");
ABSL_FLAG(double, lock_max_knee, walkgen::FootLockOptions{}.max_knee_change,
          "foot locking: the most the leg IK may change a knee's bend, degrees (180: no bound)");
ABSL_FLAG(bool, all_pairs, false, "also generate the conditions that have no validation clips");
ABSL_FLAG(int, max_conditions, 0, "evaluate only the first N conditions (0: all; for smoke runs)");
ABSL_FLAG(int, diversity_pairs, 200, "S_d: random pairs for diversity");
ABSL_FLAG(int, multimodality_pairs, 20, "S_l: random pairs per condition for multimodality");
ABSL_FLAG(bool, transfer, false, "also evaluate style transfer on validation clips");
ABSL_FLAG(int, transfer_clips, 20, "validation clips used for style transfer");
ABSL_FLAG(std::string, strengths, "0.3,0.5,0.7,1.0", "style-transfer strengths");
ABSL_FLAG(std::string, transfer_sampler, "ddim",
          "sampler for style transfer: ddim (round(20 x strength) steps), ddpm (round(100 x strength)) or fast");
ABSL_FLAG(int, transfer_seeds, 2, "seeds per style transfer (2+: the report gives the spread between them)");
ABSL_FLAG(double, transfer_guidance, walkgen::TransferSpec{}.guidance,
          "guidance for style transfer (default: the service's default for a free path)");
ABSL_FLAG(double, transfer_guidance_from, walkgen::TransferSpec{}.guidance_from,
          "style transfer: guidance only while t >= this fraction of T (default: TransferSpec's, none)");
ABSL_FLAG(bool, transfer_style_only, walkgen::TransferSpec{}.guide_style_only,
          "style transfer: the unconditional branch keeps the content (default off; the service "
          "turns it on when it follows the path)");
ABSL_FLAG(bool, transfer_keep_path, walkgen::TransferSpec{}.keep_path,
          "style transfer: steer the result along the input's ground path, as the service does by "
          "default (the evaluator's default is the free path)");
ABSL_FLAG(bool, transfer_keep_timing, walkgen::TransferSpec{}.keep_timing,
          "style transfer with --transfer_keep_path: at the input's timing too");
ABSL_FLAG(bool, transfer_own_pace, walkgen::TransferSpec{}.own_pace,
          "style transfer with --transfer_keep_path, untimed: the result lasts as long as the new style takes to "
          "walk the input's path");
ABSL_FLAG(double, transfer_pace_bound, walkgen::TransferSpec{}.pace_bound,
          "style transfer with --transfer_keep_path, untimed: > 1 arrives at the input's end, the style's pace "
          "rescaled by at most this factor");
ABSL_FLAG(bool, dataset1, false,
          "also measure the 15 dataset-1 styles x 4 contents with a dataset-1 classifier (clip-grouped CV for real)");
ABSL_FLAG(bool, dataset1_only, false, "the dataset-1 section alone (no validation-set report)");
ABSL_FLAG(int, dataset1_n, walkgen::eval::Dataset1Options{}.samples, "dataset-1: samples per (content, style)");
ABSL_FLAG(int, dataset1_folds, walkgen::eval::Dataset1Options{}.folds, "dataset-1: cross-validation folds");
ABSL_FLAG(std::string, dataset1_classifier, walkgen::eval::Dataset1Options{}.classifier_path,
          "dataset-1 classifier cache (fold classifiers beside it, e.g. classifier-d1.fold1of5.pt)");
ABSL_FLAG(int, dataset1_classifier_steps, walkgen::eval::Dataset1Options{}.classifier.steps,
          "dataset-1 classifier training steps (batch: --classifier_batch)");
ABSL_FLAG(int, dataset1_max_clips, 0, "dataset-1: only this many clips, spread over the styles and contents (0: all; smoke runs)");
ABSL_FLAG(int, threads, 2, "LibTorch intra-op threads");
ABSL_FLAG(std::string, precision, "auto", walkgen::kPrecisionFlagHelp);
ABSL_FLAG(std::string, out, "", "also write the Markdown report to this file");
ABSL_FLAG(bool, control, false,
          "evaluate steering instead (paths, chains, continuation; eval/control.h), with --sampler/--steps' first entry");
ABSL_FLAG(std::string, control_bvh_dir, "", "with --control: write a path walk and a chained walk as BVH here");

namespace {
int Fail(const std::string& msg) {
  std::fprintf(stderr, "walkgen-eval: %s\n", msg.c_str());
  return 1;
}

}  // namespace

int main(int argc, char** argv) {
  walkgen::InitFlagsUsage(
      "walkgen-eval --model FILE [--sampler ddpm,ddim --steps 100,20] [--n 10] [--transfer] [--out report.md]");
  absl::ParseCommandLine(argc, argv);
  walkgen::SetComputeThreads(absl::GetFlag(FLAGS_threads));
  if (absl::StatusOr<walkgen::ConvPrecision> p = walkgen::SetConvPrecisionFlag(absl::GetFlag(FLAGS_precision)); !p.ok()) {
    std::fprintf(stderr, "walkgen-eval: %s\n", std::string(p.status().message()).c_str());
    return 1;
  }

  walkgen::eval::EvalOptions o;
  o.data_dir = absl::GetFlag(FLAGS_data);
  o.model_path = absl::GetFlag(FLAGS_model);
  o.student_path = walkgen::ResolveStudentPath(absl::GetFlag(FLAGS_fast_model), o.model_path);
  o.classifier_path = absl::GetFlag(FLAGS_classifier);
  o.retrain_classifier = absl::GetFlag(FLAGS_retrain);
  o.classifier.steps = absl::GetFlag(FLAGS_classifier_steps);
  o.classifier.batch = absl::GetFlag(FLAGS_classifier_batch);
  o.classifier.seed = absl::GetFlag(FLAGS_seed);
  o.samples_per_condition = absl::GetFlag(FLAGS_n);
  o.guidance = static_cast<float>(absl::GetFlag(FLAGS_guidance));
  o.eta = static_cast<float>(absl::GetFlag(FLAGS_eta));
  o.transfer_eta = static_cast<float>(absl::GetFlag(FLAGS_transfer_eta));
  o.frames = absl::GetFlag(FLAGS_frames);
  o.decode.lock_feet = absl::GetFlag(FLAGS_lock_feet);
  o.decode.foot_lock.threshold = absl::GetFlag(FLAGS_lock_threshold);
  o.decode.foot_lock.blend_frames = absl::GetFlag(FLAGS_lock_blend);
  o.decode.foot_lock.max_knee_change = absl::GetFlag(FLAGS_lock_max_knee);
  o.decode.foot_lock.correction_sigma = absl::GetFlag(FLAGS_lock_smooth);
  o.decode.smooth_sigma = absl::GetFlag(FLAGS_smooth_sigma);
  o.sampling.ddim_last_step = absl::GetFlag(FLAGS_ddim_last_step);
  o.sampling.transfer_ddim_last_step = absl::GetFlag(FLAGS_transfer_ddim_last_step);
  o.sampling.fast_last_step = absl::GetFlag(FLAGS_fast_last_step);
  o.sampling.fast_refine_from = absl::GetFlag(FLAGS_fast_refine_from);
  o.sampling.fast_eta = absl::GetFlag(FLAGS_fast_eta);
  o.sampling.fast_noise_mean = absl::GetFlag(FLAGS_fast_noise_mean);
  o.sampling.temperature = absl::GetFlag(FLAGS_temperature);
  o.sampling.transfer_temperature = absl::GetFlag(FLAGS_transfer_temperature);
  o.seed = absl::GetFlag(FLAGS_seed);
  o.batch = absl::GetFlag(FLAGS_batch);
  o.all_pairs = absl::GetFlag(FLAGS_all_pairs);
  o.max_conditions = absl::GetFlag(FLAGS_max_conditions);
  o.diversity_pairs = absl::GetFlag(FLAGS_diversity_pairs);
  o.multimodality_pairs = absl::GetFlag(FLAGS_multimodality_pairs);
  o.transfer = absl::GetFlag(FLAGS_transfer);
  o.transfer_seeds = absl::GetFlag(FLAGS_transfer_seeds);
  o.transfer_clips = absl::GetFlag(FLAGS_transfer_clips);
  o.transfer_guidance = static_cast<float>(absl::GetFlag(FLAGS_transfer_guidance));
  o.transfer_guidance_from = static_cast<float>(absl::GetFlag(FLAGS_transfer_guidance_from));
  o.transfer_style_only = absl::GetFlag(FLAGS_transfer_style_only);
  o.transfer_keep_path = absl::GetFlag(FLAGS_transfer_keep_path);
  o.transfer_keep_timing = absl::GetFlag(FLAGS_transfer_keep_timing);
  o.transfer_pace_bound = static_cast<float>(absl::GetFlag(FLAGS_transfer_pace_bound));
  o.transfer_own_pace = absl::GetFlag(FLAGS_transfer_own_pace);
  o.dataset1.enabled = absl::GetFlag(FLAGS_dataset1);
  o.dataset1.only = absl::GetFlag(FLAGS_dataset1_only);
  o.dataset1.samples = absl::GetFlag(FLAGS_dataset1_n);
  o.dataset1.folds = absl::GetFlag(FLAGS_dataset1_folds);
  o.dataset1.classifier_path = absl::GetFlag(FLAGS_dataset1_classifier);
  o.dataset1.retrain = absl::GetFlag(FLAGS_retrain);
  o.dataset1.classifier.steps = absl::GetFlag(FLAGS_dataset1_classifier_steps);
  o.dataset1.classifier.batch = absl::GetFlag(FLAGS_classifier_batch);
  o.dataset1.classifier.seed = absl::GetFlag(FLAGS_seed);
  o.dataset1.max_clips = absl::GetFlag(FLAGS_dataset1_max_clips);

  const std::vector<std::string> samplers = absl::StrSplit(absl::GetFlag(FLAGS_sampler), ',');
  const std::vector<std::string> steps = absl::StrSplit(absl::GetFlag(FLAGS_steps), ',');
  if (steps.size() != 1 && steps.size() != samplers.size())
    return Fail("--steps: give one value, or one per --sampler entry");
  o.samplers.clear();
  for (size_t i = 0; i < samplers.size(); ++i) {
    walkgen::eval::SamplerSetting s;
    if (!walkgen::ParseSamplerName(samplers[i], &s.sampler)) return Fail("--sampler: '" + samplers[i] + "' is not ddpm, ddim or fast");
    const std::string& st = steps.size() == 1 ? steps[0] : steps[i];
    if (!absl::SimpleAtoi(st, &s.steps) || s.steps < 0) return Fail("--steps: '" + st + "' is not a step count");
    o.samplers.push_back(s);
  }
  if (!walkgen::ParseSamplerName(absl::GetFlag(FLAGS_transfer_sampler), &o.transfer_sampler))
    return Fail("--transfer_sampler: must be ddpm, ddim or fast");
  o.strengths.clear();
  for (absl::string_view s : absl::StrSplit(absl::GetFlag(FLAGS_strengths), ',')) {
    float v;
    if (!absl::SimpleAtof(s, &v)) return Fail("--strengths: '" + std::string(s) + "' is not a number");
    o.strengths.push_back(v);
  }
  o.log = [](const std::string& line) {
    std::fprintf(stderr, "%s\n", line.c_str());
    std::fflush(stderr);
  };

  absl::StatusOr<std::string> report;
  if (absl::GetFlag(FLAGS_control)) {
    walkgen::eval::ControlEvalOptions c;
    c.data_dir = o.data_dir;
    c.model_path = o.model_path;
    c.student_path = o.student_path;
    c.classifier_path = o.classifier_path;
    c.classifier = o.classifier;
    c.sampler = o.samplers[0].sampler;
    c.steps = o.samplers[0].steps;
    c.seed = o.seed;
    c.batch = o.batch;
    c.decode = o.decode;
    c.sampling = o.sampling;
    c.bvh_dir = absl::GetFlag(FLAGS_control_bvh_dir);
    c.log = o.log;
    report = walkgen::eval::RunControlEvaluation(c);
  } else {
    report = walkgen::eval::RunEvaluation(o);
  }
  if (!report.ok()) return Fail(std::string(report.status().message()));
  std::fputs(report->c_str(), stdout);
  const std::string out = absl::GetFlag(FLAGS_out);
  if (!out.empty()) {
    std::ofstream f(out);
    f << *report;
    if (!f) return Fail("--out: cannot write '" + out + "'");
  }
  return 0;
}
