// walkgen-sample: generates one walk (or restyles a BVH clip) with a model file and writes BVH.
//   walkgen-sample --content walk-turn-left --style elderly --frames 180 --seed 7 -o out.bvh
//   walkgen-sample --input clip.bvh --style exhausted --strength 0.6 -o out.bvh
#include <cstdio>
#include <optional>
#include <string>

#include "absl/flags/flag.h"
#include "base/flags.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/numbers.h"
#include "diffusion/motion_model.h"
#include "motion/bvh.h"

ABSL_FLAG(std::string, model, "models/walkgen.pt", "model file");
ABSL_FLAG(std::string, content, "walk", "content name or id (omit with --input to infer it)");
ABSL_FLAG(std::string, style, "normal", "style name or id");
ABSL_FLAG(int, frames, 120, "length in frames (30 fps)");
ABSL_FLAG(uint64_t, seed, 0, "random seed");
ABSL_FLAG(std::string, sampler, "ddim",
          "ddim, ddpm or fast (the few-step student; the server's default for a fresh walk and a transfer at "
          "strength 1, see models/EVAL.md \"The default sampler\")");
ABSL_FLAG(std::string, fast_model, "auto",
          "few-step student for --sampler fast: a file, \"auto\" (walkgen-fast.pt next to --model) or \"none\"");
ABSL_FLAG(int, steps, 0, "denoising steps (0: the sampler's default)");
ABSL_FLAG(double, guidance, 1.0, "classifier-free guidance scale (with --input, 3 unless given)");
ABSL_FLAG(std::optional<double>, temperature, std::nullopt,
          "sampling temperature in [0.01, 1] (unset: the model's default for the sampler; not with --input)");
ABSL_FLAG(std::string, input, "", "BVH to restyle (style transfer) instead of sampling");
ABSL_FLAG(double, strength, walkgen::TransferSpec{}.strength, "style-transfer strength in (0, 1]");
ABSL_FLAG(int, threads, 2, "LibTorch intra-op threads");
ABSL_FLAG(std::string, precision, "auto", walkgen::kPrecisionFlagHelp);
ABSL_FLAG(std::string, o, "out.bvh", "output BVH file");

namespace {
int Fail(const std::string& msg) {
  std::fprintf(stderr, "walkgen-sample: %s\n", msg.c_str());
  return 1;
}

// A name from the list, or a decimal id; -1 if neither.
int Resolve(const std::vector<std::string>& names, const std::string& s) {
  for (size_t i = 0; i < names.size(); ++i)
    if (names[i] == s) return static_cast<int>(i);
  int id;
  if (absl::SimpleAtoi(s, &id) && id >= 0 && id < static_cast<int>(names.size())) return id;
  return -1;
}
}  // namespace

int main(int argc, char** argv) {
  walkgen::InitFlagsUsage("walkgen-sample --content C --style S --frames N --seed K -o out.bvh");
  absl::ParseCommandLine(argc, argv);
  walkgen::SetComputeThreads(absl::GetFlag(FLAGS_threads));
  if (absl::StatusOr<walkgen::ConvPrecision> p = walkgen::SetConvPrecisionFlag(absl::GetFlag(FLAGS_precision)); !p.ok())
    return Fail(std::string(p.status().message()));
  absl::StatusOr<std::unique_ptr<walkgen::MotionModel>> model = walkgen::MotionModel::Load(absl::GetFlag(FLAGS_model));
  if (!model.ok()) return Fail(std::string(model.status().message()));
  if (const std::string student = walkgen::ResolveStudentPath(absl::GetFlag(FLAGS_fast_model), absl::GetFlag(FLAGS_model));
      !student.empty())
    if (absl::Status st = (*model)->AttachStudentFile(student); !st.ok()) return Fail(std::string(st.message()));
  const walkgen::ModelInfo& info = (*model)->info();
  const int style = Resolve(info.styles, absl::GetFlag(FLAGS_style));
  if (style < 0) return Fail("--style: unknown style '" + absl::GetFlag(FLAGS_style) + "'");
  walkgen::SamplerKind sampler;
  if (!walkgen::ParseSamplerName(absl::GetFlag(FLAGS_sampler), &sampler))
    return Fail("--sampler: must be ddpm, ddim or fast");

  // Whether a flag was on the command line, where its default alone cannot tell.
  auto given = [&](const std::string& flag) {
    for (int i = 1; i < argc; ++i)
      if (std::string(argv[i]) == flag || std::string(argv[i]).rfind(flag + "=", 0) == 0) return true;
    return false;
  };
  std::unique_ptr<walkgen::DenoiseJob> job;
  if (!absl::GetFlag(FLAGS_input).empty()) {
    absl::StatusOr<walkgen::BvhClip> in = walkgen::ReadBvhFile(absl::GetFlag(FLAGS_input));
    if (!in.ok()) return Fail(std::string(in.status().message()));
    walkgen::TransferSpec t;
    t.input = in->motion;
    t.style = style;
    t.strength = static_cast<float>(absl::GetFlag(FLAGS_strength));
    t.seed = absl::GetFlag(FLAGS_seed);
    t.sampler = sampler;
    if (given("--guidance")) t.guidance = static_cast<float>(absl::GetFlag(FLAGS_guidance));
    if (absl::GetFlag(FLAGS_temperature))
      return Fail("--temperature: a transfer takes the model's own (see models/EVAL.md, \"Sampling temperature\")");
    if (in->skeleton.NumJoints() != info.skeleton.NumJoints())
      return Fail("--input: the BVH skeleton is not the model's (" + std::to_string(info.skeleton.NumJoints()) + " joints)");
    const bool content_given = given("--content");
    t.content = content_given ? Resolve(info.contents, absl::GetFlag(FLAGS_content)) : -1;
    if (content_given && t.content < 0) return Fail("--content: unknown content '" + absl::GetFlag(FLAGS_content) + "'");
    absl::StatusOr<std::unique_ptr<walkgen::DenoiseJob>> j = (*model)->NewTransferJob(t);
    if (!j.ok()) return Fail(std::string(j.status().message()));
    job = std::move(*j);
  } else {
    walkgen::SampleSpec s;
    s.content = Resolve(info.contents, absl::GetFlag(FLAGS_content));
    if (s.content < 0) return Fail("--content: unknown content '" + absl::GetFlag(FLAGS_content) + "'");
    s.style = style;
    s.frames = absl::GetFlag(FLAGS_frames);
    s.seed = absl::GetFlag(FLAGS_seed);
    s.sampler = sampler;
    s.steps = absl::GetFlag(FLAGS_steps);
    s.guidance = static_cast<float>(absl::GetFlag(FLAGS_guidance));
    if (const std::optional<double> temp = absl::GetFlag(FLAGS_temperature); temp) {
      if (absl::Status st = walkgen::ValidateTemperature(*temp, "--temperature"); !st.ok())
        return Fail(std::string(st.message()));
      s.temperature = static_cast<float>(*temp);
    }
    absl::StatusOr<std::unique_ptr<walkgen::DenoiseJob>> j = (*model)->NewJob(s);
    if (!j.ok()) return Fail(std::string(j.status().message()));
    job = std::move(*j);
  }
  walkgen::DenoiseJob* p = job.get();
  while (!p->done()) {
    absl::Status st = (*model)->Step(absl::MakeSpan(&p, 1));
    if (!st.ok()) return Fail(std::string(st.message()));
  }
  absl::StatusOr<walkgen::GeneratedMotion> out = (*model)->Decode(*p);
  if (!out.ok()) return Fail(std::string(out.status().message()));
  walkgen::BvhClip clip{info.skeleton, out->motion};
  absl::Status st = walkgen::WriteBvhFile(absl::GetFlag(FLAGS_o), clip);
  if (!st.ok()) return Fail(std::string(st.message()));
  std::printf("wrote %s: %d frames, content %s, style %s, %d steps\n", absl::GetFlag(FLAGS_o).c_str(),
              out->motion.num_frames, info.contents[out->content].c_str(), info.styles[out->style].c_str(),
              out->total_steps);
  return 0;
}
