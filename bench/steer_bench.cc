// walkgen-steer-bench: what steering costs per denoiser job-step. Runs full batches of
// plain, path-following and continued (history) jobs through MotionModel::Step, the
// variants interleaved round by round on one machine so their ratio is fair, and prints
// milliseconds per job-step and each variant's ratio to the plain one (goal: <= 1.10).
//   walkgen-steer-bench [--model models/walkgen.pt] [--batch 16] [--frames 120] [--rounds 3]
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/time/clock.h"
#include "base/flags.h"
#include "diffusion/motion_model.h"

ABSL_FLAG(std::string, model, "models/walkgen.pt", "model file");
ABSL_FLAG(int, batch, 16, "jobs per pass");
ABSL_FLAG(int, frames, 120, "frames per job");
ABSL_FLAG(int, steps, 20, "DDIM steps per job");
ABSL_FLAG(int, rounds, 3, "rounds; each runs every variant once");
ABSL_FLAG(int, threads, 2, "LibTorch intra-op threads");

namespace {

enum class Variant { kPlain, kPath, kHistory };
const char* Name(Variant v) { return v == Variant::kPlain ? "plain" : v == Variant::kPath ? "path" : "history 30"; }

absl::StatusOr<double> MsPerJobStep(walkgen::MotionModel& model, Variant v, int batch, int frames, int steps,
                                    const walkgen::Motion& history) {
  std::vector<std::unique_ptr<walkgen::DenoiseJob>> jobs;
  std::vector<walkgen::DenoiseJob*> ptrs;
  for (int i = 0; i < batch; ++i) {
    walkgen::SampleSpec s;
    s.seed = 100 + i;
    s.frames = frames;
    s.sampler = walkgen::SamplerKind::kDdim;
    s.steps = steps;
    if (v == Variant::kPath) s.steering.path = {{0, 200}, {200, 300}, {250, 500}};
    // The history's frames are denoised too (they give the network its context), so a
    // continued job of `frames` frames is a longer job; the ratio shows what that costs.
    if (v == Variant::kHistory) s.steering.history = history;
    absl::StatusOr<std::unique_ptr<walkgen::DenoiseJob>> job = model.NewJob(s);
    if (!job.ok()) return job.status();
    ptrs.push_back(job->get());
    jobs.push_back(std::move(job).value());
  }
  const absl::Time t0 = absl::Now();
  while (!ptrs.front()->done())
    if (absl::Status st = model.Step(absl::MakeSpan(ptrs)); !st.ok()) return st;
  return absl::ToDoubleMilliseconds(absl::Now() - t0) / (batch * steps);
}

}  // namespace

int main(int argc, char** argv) {
  walkgen::InitFlagsUsage("walkgen-steer-bench [--model FILE] [--batch 16] [--frames 120] [--rounds 3]");
  absl::ParseCommandLine(argc, argv);
  walkgen::SetComputeThreads(absl::GetFlag(FLAGS_threads));
  absl::StatusOr<std::unique_ptr<walkgen::MotionModel>> model = walkgen::MotionModel::Load(absl::GetFlag(FLAGS_model));
  if (!model.ok()) {
    std::fprintf(stderr, "walkgen-steer-bench: %s\n", std::string(model.status().message()).c_str());
    return 1;
  }
  const int batch = absl::GetFlag(FLAGS_batch), frames = absl::GetFlag(FLAGS_frames), steps = absl::GetFlag(FLAGS_steps);
  // A 30-frame history taken from a plain sample.
  walkgen::SampleSpec h;
  h.frames = 60;
  h.sampler = walkgen::SamplerKind::kDdim;
  h.steps = 10;
  absl::StatusOr<walkgen::GeneratedMotion> src = (*model)->Generate(h);
  if (!src.ok()) {
    std::fprintf(stderr, "walkgen-steer-bench: %s\n", std::string(src.status().message()).c_str());
    return 1;
  }
  walkgen::Motion history = src->motion;
  history.num_frames = 30;
  history.translations.resize(static_cast<size_t>(30) * history.num_joints);
  history.rotations.resize(static_cast<size_t>(30) * history.num_joints);

  const std::vector<Variant> variants = {Variant::kPlain, Variant::kPath, Variant::kHistory};
  std::vector<double> best(variants.size(), 1e30);
  // A warm-up round first (oneDNN picks its kernels on the first shapes it sees).
  for (int round = -1; round < absl::GetFlag(FLAGS_rounds); ++round)
    for (size_t i = 0; i < variants.size(); ++i) {
      absl::StatusOr<double> ms = MsPerJobStep(**model, variants[i], batch, frames, steps, history);
      if (!ms.ok()) {
        std::fprintf(stderr, "walkgen-steer-bench: %s\n", std::string(ms.status().message()).c_str());
        return 1;
      }
      if (round >= 0) best[i] = std::min(best[i], *ms);
    }
  std::printf("batch %d x %d frames, DDIM %d, best of %d rounds\n", batch, frames, steps, absl::GetFlag(FLAGS_rounds));
  std::printf("%-12s %14s %10s\n", "variant", "ms/job-step", "ratio");
  for (size_t i = 0; i < variants.size(); ++i)
    std::printf("%-12s %14.3f %10.3f\n", Name(variants[i]), best[i], best[i] / best[0]);
  return 0;
}
