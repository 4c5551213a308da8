#include "diffusion/motion_model.h"

#include <cmath>
#include <limits>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <string>
#include <utility>
#include <set>
#include <thread>
#include <vector>

#include "absl/strings/match.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "base/status_macros.h"
#include "motion/dataset.h"
#include "motion/features.h"
#include "tests/testing/random_model.h"
#include "tests/testing/skeletons.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

using ::walkgen::testing::SyntheticSkeleton;
using ::walkgen::testing::TinyConfig;
using ::walkgen::testing::UnitStats;

// Steps a job alone until it is done, then decodes it.
absl::StatusOr<GeneratedMotion> RunToEnd(MotionModel& model, DenoiseJob* job) {
  while (!job->done()) RETURN_IF_ERROR(model.Step(absl::MakeSpan(&job, 1)));
  return model.Decode(*job);
}

class MotionModelTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const Skeleton sk = SyntheticSkeleton();
    absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
    ASSERT_OK(spec);
    absl::StatusOr<std::unique_ptr<MotionModel>> m =
        MotionModel::CreateRandom(TinyConfig(), sk, UnitStats(spec->Dim()), 3);
    ASSERT_OK(m);
    model_ = std::move(*m);
  }

  // fp32, and bf16 where this CPU has it.
  static std::vector<ConvPrecision> CpuPrecisions() {
    std::vector<ConvPrecision> p = {ConvPrecision::kFloat32};
    if (CpuHasNativeBf16()) p.push_back(ConvPrecision::kBfloat16);
    return p;
  }

  static SampleSpec Spec(int frames, uint64_t seed) {
    SampleSpec s;
    s.content = 1;
    s.style = 2;
    s.frames = frames;
    s.seed = seed;
    s.sampler = SamplerKind::kDdim;
    s.steps = 6;
    return s;
  }

  // Runs jobs together, one Step per pass, until all are done.
  void RunTogether(std::vector<DenoiseJob*> jobs) {
    while (true) {
      std::vector<DenoiseJob*> active;
      for (DenoiseJob* j : jobs)
        if (!j->done()) active.push_back(j);
      if (active.empty()) break;
      ASSERT_OK(model_->Step(absl::MakeSpan(active)));
    }
  }

  // Largest root-translation difference (cm) and rotation difference (1 - |q.p|).
  static double MaxTranslationDiff(const GeneratedMotion& a, const GeneratedMotion& b) {
    double d = 0;
    for (size_t i = 0; i < a.motion.translations.size(); ++i)
      d = std::max(d, (a.motion.translations[i] - b.motion.translations[i]).Norm());
    return d;
  }
  static double MaxRotationDiff(const GeneratedMotion& a, const GeneratedMotion& b) {
    double d = 0;
    for (size_t i = 0; i < a.motion.rotations.size(); ++i) {
      const Quat& p = a.motion.rotations[i];
      const Quat& q = b.motion.rotations[i];
      d = std::max(d, 1.0 - std::abs(p.w * q.w + p.x * q.x + p.y * q.y + p.z * q.z));
    }
    return d;
  }
  static double MaxRootDiff(const GeneratedMotion& a, const GeneratedMotion& b) {
    return std::max(MaxTranslationDiff(a, b), MaxRotationDiff(a, b));
  }

  // A seed's walk with `lever` off and then on (on is the default, left so) differs by
  // rounding only: 20 times less than another seed's walk, at each precision the CPU has, and
  // in fp32 (bf16 may round both to the same bits) not at all the same, so `path` ran.
  void ExpectLeverChangesRoundingOnly(void (*lever)(bool), const char* path) {
    SetComputeThreads(2);
    for (ConvPrecision precision : CpuPrecisions()) {
      SCOPED_TRACE(ConvPrecisionName(precision));
      ASSERT_OK(SetConvPrecision(precision));
      lever(false);
      absl::StatusOr<GeneratedMotion> off = model_->Generate(Spec(60, 7));
      lever(true);
      absl::StatusOr<GeneratedMotion> on = model_->Generate(Spec(60, 7));
      absl::StatusOr<GeneratedMotion> other = model_->Generate(Spec(60, 8));
      for (const auto* m : {&off, &on, &other}) ASSERT_OK(*m);
      const double rounding = MaxRootDiff(*off, *on);
      if (precision == ConvPrecision::kFloat32) {
        EXPECT_GT(MaxTranslationDiff(*off, *on), 0) << path << " did not run";
      }
      EXPECT_GT(MaxRootDiff(*off, *other), 20 * rounding);
    }
    ASSERT_OK(SetConvPrecision(ConvPrecision::kFloat32));
  }

  std::unique_ptr<MotionModel> model_;
};

TEST_F(MotionModelTest, InfoDescribesTheModel) {
  const ModelInfo& info = model_->info();
  EXPECT_EQ(info.contents.size(), 6u);
  EXPECT_EQ(info.styles.size(), 16u);
  EXPECT_EQ(info.contents[1], "walk-turn-left");
  EXPECT_EQ(info.diffusion_steps, 100);
  EXPECT_EQ(info.min_frames, 16);
  EXPECT_EQ(info.max_frames, 600);
  EXPECT_GT(info.parameters, 1000);
}

TEST_F(MotionModelTest, ValidatesEachField) {
  SampleSpec s = Spec(120, 1);
  s.content = 6;
  EXPECT_STATUS(model_->NewJob(s), absl::StatusCode::kInvalidArgument, "content");
  s = Spec(120, 1);
  s.style = -1;
  EXPECT_STATUS(model_->NewJob(s), absl::StatusCode::kInvalidArgument, "style");
  s = Spec(15, 1);
  EXPECT_STATUS(model_->NewJob(s), absl::StatusCode::kInvalidArgument, "frames");
  s = Spec(601, 1);
  EXPECT_STATUS(model_->NewJob(s), absl::StatusCode::kInvalidArgument, "frames");
  s = Spec(120, 1);
  s.guidance = std::nanf("");
  EXPECT_STATUS(model_->NewJob(s), absl::StatusCode::kInvalidArgument, "guidance");
  s = Spec(120, 1);
  s.steps = 101;
  EXPECT_STATUS(model_->NewJob(s), absl::StatusCode::kInvalidArgument, "steps");
  s = Spec(120, 1);
  s.sampler = SamplerKind::kDdpm;
  s.steps = 50;
  EXPECT_STATUS(model_->NewJob(s), absl::StatusCode::kInvalidArgument, "DDPM");
}

TEST_F(MotionModelTest, StepCountsFollowTheSampler) {
  SampleSpec s = Spec(16, 1);
  s.sampler = SamplerKind::kDdpm;
  s.steps = 0;
  absl::StatusOr<std::unique_ptr<DenoiseJob>> ddpm = model_->NewJob(s);
  ASSERT_OK(ddpm);
  EXPECT_EQ((*ddpm)->total_steps(), 100);
  s.sampler = SamplerKind::kDdim;
  s.steps = 0;
  absl::StatusOr<std::unique_ptr<DenoiseJob>> ddim = model_->NewJob(s);
  ASSERT_OK(ddim);
  EXPECT_EQ((*ddim)->total_steps(), 20);
  EXPECT_EQ((*ddim)->steps_done(), 0);
}

// DDIM with every timestep and eta = 1 is DDPM (Song et al. 2021): its sigma is the
// posterior's and its coefficients reduce to Ho et al.'s. Same seed, same draws, same walk.
TEST_F(MotionModelTest, DdimAtEveryStepWithEtaOneIsDdpm) {
  SampleSpec ddpm = Spec(32, 5);
  ddpm.sampler = SamplerKind::kDdpm;
  ddpm.steps = 0;
  SampleSpec ddim = Spec(32, 5);
  ddim.steps = 100;
  ddim.eta = 1.0f;
  absl::StatusOr<GeneratedMotion> a = model_->Generate(ddpm);
  absl::StatusOr<GeneratedMotion> b = model_->Generate(ddim);
  ASSERT_OK(a);
  ASSERT_OK(b);
  EXPECT_LT(MaxTranslationDiff(*a, *b), 1e-3);
  EXPECT_LT(MaxRotationDiff(*a, *b), 1e-6);
  ddim.eta = 0.0f;
  absl::StatusOr<GeneratedMotion> c = model_->Generate(ddim);
  ASSERT_OK(c);
  EXPECT_GT(MaxRootDiff(*a, *c), 1e-3);
}

TEST_F(MotionModelTest, EtaChangesTheWalkButNotItsDeterminism) {
  const ModelInfo& info = model_->info();
  SampleSpec s = Spec(40, 21);
  absl::StatusOr<GeneratedMotion> unset = model_->Generate(s);
  s.eta = info.sampling.default_ddim_eta;
  absl::StatusOr<GeneratedMotion> explicit_default = model_->Generate(s);
  s.eta = 0.0f;
  absl::StatusOr<GeneratedMotion> deterministic = model_->Generate(s);
  s.eta = 0.5f;
  absl::StatusOr<GeneratedMotion> half = model_->Generate(s);
  absl::StatusOr<GeneratedMotion> half_again = model_->Generate(s);
  for (const auto* m : {&unset, &explicit_default, &deterministic, &half, &half_again}) ASSERT_OK(*m);
  EXPECT_LT(MaxRootDiff(*unset, *explicit_default), 1e-9);
  EXPECT_LT(MaxRootDiff(*half, *half_again), 1e-9);
  EXPECT_GT(MaxRootDiff(*deterministic, *half), 1e-3);
  EXPECT_GT(MaxRootDiff(*half, *unset), 1e-3);

  // A stochastic job draws its noise from its own generator: batched with a deterministic
  // DDIM job and a DDPM job, it is what it was alone.
  SampleSpec ddpm = Spec(24, 22);
  ddpm.sampler = SamplerKind::kDdpm;
  ddpm.steps = 0;
  SampleSpec eta0 = Spec(64, 23);
  eta0.eta = 0.0f;
  std::vector<std::unique_ptr<DenoiseJob>> jobs;
  for (const SampleSpec& spec : {s, eta0, ddpm}) {
    absl::StatusOr<std::unique_ptr<DenoiseJob>> j = model_->NewJob(spec);
    ASSERT_OK(j);
    jobs.push_back(std::move(*j));
  }
  RunTogether({jobs[0].get(), jobs[1].get(), jobs[2].get()});
  absl::StatusOr<GeneratedMotion> batched = model_->Decode(*jobs[0]);
  ASSERT_OK(batched);
  EXPECT_LT(MaxTranslationDiff(*half, *batched), 1e-4);
  EXPECT_LT(MaxRotationDiff(*half, *batched), 1e-6);
}

TEST_F(MotionModelTest, EtaIsValidatedAndOnlyDdimTakesIt) {
  const ModelInfo& info = model_->info();
  EXPECT_EQ(*ResolveEta(info, SamplerKind::kDdim, std::nullopt), info.sampling.default_ddim_eta);
  EXPECT_EQ(*ResolveEta(info, SamplerKind::kDdpm, std::nullopt), 0.0f);
  EXPECT_EQ(*ResolveEta(info, SamplerKind::kDdim, 0.25f), 0.25f);
  for (float bad : {-0.1f, 1.5f, std::nanf(""), std::numeric_limits<float>::infinity()}) {
    SampleSpec s = Spec(16, 1);
    s.eta = bad;
    EXPECT_STATUS(model_->NewJob(s), absl::StatusCode::kInvalidArgument, "eta");
  }
  SampleSpec s = Spec(16, 1);
  s.sampler = SamplerKind::kDdpm;
  s.steps = 0;
  s.eta = 0.5f;
  EXPECT_STATUS(model_->NewJob(s), absl::StatusCode::kInvalidArgument, "eta");
  EXPECT_STATUS(ResolveEta(info, SamplerKind::kFast, 0.0f), absl::StatusCode::kInvalidArgument, "eta");
}

// A student for the fixture's model: same architecture, skeleton and normalisation, other
// weights (so its samples differ from the teacher's network's).
std::unique_ptr<MotionModel> MakeStudent(uint64_t seed) {
  const Skeleton sk = SyntheticSkeleton();
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
  if (!spec.ok()) return nullptr;
  absl::StatusOr<std::unique_ptr<MotionModel>> m = MotionModel::CreateRandom(TinyConfig(), sk, UnitStats(spec->Dim()), seed);
  return m.ok() ? std::move(*m) : nullptr;
}

TEST_F(MotionModelTest, FastSamplerNeedsAStudentAndValidatesSteps) {
  SampleSpec s = Spec(16, 1);
  s.sampler = SamplerKind::kFast;
  s.steps = 0;
  EXPECT_FALSE(model_->info().HasFastSampler());
  EXPECT_STATUS(model_->NewJob(s), absl::StatusCode::kInvalidArgument, "sampler");
  ASSERT_OK(model_->AttachStudent(MakeStudent(9)));
  EXPECT_TRUE(model_->info().HasFastSampler());
  absl::StatusOr<std::unique_ptr<DenoiseJob>> job = model_->NewJob(s);
  ASSERT_OK(job);
  EXPECT_EQ((*job)->total_steps(), model_->info().sampling.default_fast_steps);
  for (int steps : {1, 4, model_->info().sampling.max_fast_steps}) {
    s.steps = steps;
    job = model_->NewJob(s);
    ASSERT_OK(job);
    EXPECT_EQ((*job)->total_steps(), steps);
  }
  s.steps = model_->info().sampling.max_fast_steps + 1;
  EXPECT_STATUS(model_->NewJob(s), absl::StatusCode::kInvalidArgument, "steps");
}

// The scheduler batches by DenoiseJob::network: the few-step job's first step is the
// student's (1), its refining steps and every other sampler's are the model's (0).
TEST_F(MotionModelTest, OnlyTheFewStepJobsFirstStepRunsOnTheStudent) {
  ASSERT_OK(model_->AttachStudent(MakeStudent(9)));
  SampleSpec s = Spec(16, 1);
  s.sampler = SamplerKind::kFast;
  s.steps = 3;
  absl::StatusOr<std::unique_ptr<DenoiseJob>> fast = model_->NewJob(s);
  ASSERT_OK(fast);
  std::vector<int> networks;
  while (!(*fast)->done()) {
    networks.push_back((*fast)->network());
    DenoiseJob* j = fast->get();
    ASSERT_OK(model_->Step(absl::MakeSpan(&j, 1)));
  }
  EXPECT_EQ(networks, (std::vector<int>{1, 0, 0}));
  for (SamplerKind kind : {SamplerKind::kDdim, SamplerKind::kDdpm}) {
    SampleSpec other = Spec(16, 2);
    other.sampler = kind;
    other.steps = kind == SamplerKind::kDdim ? 4 : 0;
    absl::StatusOr<std::unique_ptr<DenoiseJob>> job = model_->NewJob(other);
    ASSERT_OK(job);
    EXPECT_EQ((*job)->network(), 0);
  }
}

// ParallelFor must really use the compute threads: without OpenMP in our own translation
// units, at::parallel_for compiles to a plain loop on the caller (it did, until 2026-12-24).
TEST(ParallelFor, RunsEachIndexOnceAcrossTheComputeThreads) {
  SetComputeThreads(2);
  absl::Mutex mu;
  std::vector<int> seen(8, 0);
  std::set<std::thread::id> threads;
  ParallelFor(8, [&](int i) {
    absl::SleepFor(absl::Milliseconds(5));  // long enough that one thread cannot take it all
    absl::MutexLock lock(&mu);
    ++seen[i];
    threads.insert(std::this_thread::get_id());
  });
  EXPECT_EQ(seen, std::vector<int>(8, 1));
  if (std::thread::hardware_concurrency() >= 2) {
    EXPECT_EQ(threads.size(), 2u);
  }
  int calls = 0;
  ParallelFor(0, [&](int) { ++calls; });
  ParallelFor(1, [&](int) { ++calls; });
  EXPECT_EQ(calls, 1);
}

TEST(SamplerTimesteps, TheFewStepSamplerHandsOverToTheModelAtItsRefinePoint) {
  const SamplingLimits limits;
  using V = std::vector<int>;
  EXPECT_EQ(SamplerTimesteps(SamplerKind::kFast, 99, 1, limits), V({99}));
  EXPECT_EQ(SamplerTimesteps(SamplerKind::kFast, 99, 2, limits), V({99, 89}));
  EXPECT_EQ(SamplerTimesteps(SamplerKind::kFast, 99, 3, limits), V({99, 89, 0}));
  EXPECT_EQ(SamplerTimesteps(SamplerKind::kFast, 99, 8, limits), V({99, 89, 74, 59, 45, 30, 15, 0}));
  // A transfer's shorter path hands over at the same fraction of its start.
  EXPECT_EQ(SamplerTimesteps(SamplerKind::kFast, 30, 3, limits), V({30, 27, 0}));
  // Near the clean end there are fewer distinct steps than asked for, never a repeat or a rise.
  EXPECT_EQ(SamplerTimesteps(SamplerKind::kFast, 2, 8, limits), V({2, 1, 0}));
  EXPECT_EQ(SamplerTimesteps(SamplerKind::kFast, 0, 3, limits), V({0}));
  EXPECT_EQ(SamplerTimesteps(SamplerKind::kFast, 1, 2, limits), V({1, 0}));
}

TEST(SamplerTimesteps, TheFewStepSamplerStopsAtItsLastStep) {
  SamplingLimits limits;
  limits.fast_last_step = 20;
  using V = std::vector<int>;
  EXPECT_EQ(SamplerTimesteps(SamplerKind::kFast, 99, 3, limits), V({99, 89, 20}));
  EXPECT_EQ(SamplerTimesteps(SamplerKind::kFast, 99, 4, limits), V({99, 89, 55, 20}));
  EXPECT_EQ(SamplerTimesteps(SamplerKind::kFast, 99, 2, limits), V({99, 89}));
  // At or above the hand-over, the model takes one pass there.
  limits.fast_last_step = 90;
  EXPECT_EQ(SamplerTimesteps(SamplerKind::kFast, 99, 3, limits), V({99, 89}));
}

TEST(SamplingLimitsTest, TheDefaultsHoldAndEachBadRuleIsNamed) {
  EXPECT_OK(ValidateSamplingLimits(SamplingLimits{}, 100));
  const double nan = std::nan(""), inf = std::numeric_limits<double>::infinity();
  const std::vector<std::pair<std::string, std::function<void(SamplingLimits*)>>> bad = {
      {"default_ddim_steps", [](SamplingLimits* l) { l->default_ddim_steps = 0; }},
      {"ddim_last_step", [](SamplingLimits* l) { l->ddim_last_step = -1; }},
      {"ddim_last_step", [](SamplingLimits* l) { l->ddim_last_step = 100; }},
      {"transfer_ddim_last_step", [](SamplingLimits* l) { l->transfer_ddim_last_step = 100; }},
      {"default_ddim_eta", [&](SamplingLimits* l) { l->default_ddim_eta = static_cast<float>(nan); }},
      {"default_ddim_eta", [](SamplingLimits* l) { l->default_ddim_eta = 1.5f; }},
      {"max_guidance", [&](SamplingLimits* l) { l->max_guidance = static_cast<float>(inf); }},
      {"max_guidance", [](SamplingLimits* l) { l->max_guidance = 0; }},
      {"max_fast_steps", [](SamplingLimits* l) { l->max_fast_steps = 101; }},
      {"default_fast_steps", [](SamplingLimits* l) { l->default_fast_steps = l->max_fast_steps + 1; }},
      {"fast_refine_from", [](SamplingLimits* l) { l->fast_refine_from = 0; }},
      {"fast_refine_from", [&](SamplingLimits* l) { l->fast_refine_from = nan; }},
      {"fast_refine_from", [](SamplingLimits* l) { l->fast_refine_from = 1.01; }},
      {"fast_last_step", [](SamplingLimits* l) { l->fast_last_step = 100; }},
      {"fast_eta", [](SamplingLimits* l) { l->fast_eta = -0.1f; }},
      {"fast_eta", [&](SamplingLimits* l) { l->fast_eta = static_cast<float>(inf); }},
      {"fast_noise_mean_scale", [](SamplingLimits* l) { l->fast_noise_mean_scale = -0.5; }},
      {"fast_noise_mean_scale", [](SamplingLimits* l) { l->fast_noise_mean_scale = 1e308; }},
      {"fast_noise_mean_scale", [&](SamplingLimits* l) { l->fast_noise_mean_scale = nan; }},
      {"default_temperature", [](SamplingLimits* l) { l->default_temperature = 0; }},
      {"default_temperature", [](SamplingLimits* l) { l->default_temperature = 0.005f; }},
      {"default_temperature", [](SamplingLimits* l) { l->default_temperature = static_cast<float>(1e308); }},
      {"default_temperature", [&](SamplingLimits* l) { l->default_temperature = static_cast<float>(nan); }},
      {"fast_default_temperature", [](SamplingLimits* l) { l->fast_default_temperature = 1.5f; }},
      {"transfer_temperature", [](SamplingLimits* l) { l->transfer_temperature = -1.0f; }},
      {"smooth_sigma", [](SamplingLimits* l) { l->smooth_sigma = 31; }},
      {"fast_smooth_sigma", [&](SamplingLimits* l) { l->fast_smooth_sigma = nan; }},
  };
  for (const auto& [field, spoil] : bad) {
    SamplingLimits l;
    spoil(&l);
    EXPECT_STATUS(ValidateSamplingLimits(l, 100), absl::StatusCode::kInvalidArgument, field + ":");
  }
}

// walkgen-eval measures other rules through SetSampling: later jobs follow them, bad ones
// are refused and change nothing.
TEST_F(MotionModelTest, SetSamplingChangesLaterJobsAndRefusesBadRules) {
  ASSERT_OK(model_->AttachStudent(MakeStudent(9)));
  const SamplingLimits served = model_->info().sampling;
  SampleSpec ddim = Spec(40, 5);
  ddim.steps = 4;
  SampleSpec fast = Spec(40, 5);
  fast.sampler = SamplerKind::kFast;
  fast.steps = 3;
  absl::StatusOr<GeneratedMotion> ddim0 = model_->Generate(ddim), fast0 = model_->Generate(fast);
  ASSERT_OK(ddim0);
  ASSERT_OK(fast0);

  SamplingLimits bad = served;
  bad.ddim_last_step = 100;
  EXPECT_STATUS(model_->SetSampling(bad), absl::StatusCode::kInvalidArgument, "ddim_last_step");
  EXPECT_EQ(model_->info().sampling.ddim_last_step, served.ddim_last_step);

  SamplingLimits other = served;
  other.ddim_last_step = 0;
  other.fast_eta = 1.0f;
  ASSERT_OK(model_->SetSampling(other));
  EXPECT_EQ(*ResolveEta(model_->info(), SamplerKind::kFast, std::nullopt), 1.0f);
  absl::StatusOr<GeneratedMotion> ddim1 = model_->Generate(ddim), fast1 = model_->Generate(fast);
  ASSERT_OK(ddim1);
  ASSERT_OK(fast1);
  EXPECT_GT(MaxRotationDiff(*ddim0, *ddim1), 1e-4);
  EXPECT_GT(MaxRotationDiff(*fast0, *fast1), 1e-4);

  ASSERT_OK(model_->SetSampling(served));
  absl::StatusOr<GeneratedMotion> again = model_->Generate(fast);
  ASSERT_OK(again);
  EXPECT_LT(MaxRotationDiff(*fast0, *again), 1e-6);

  // The few-step sampler's noise mean: its walks move with it, DDIM's keep every bit.
  other = served;
  other.fast_noise_mean_scale = served.fast_noise_mean_scale == 1.0 ? 0.0 : 1.0;
  ASSERT_OK(model_->SetSampling(other));
  absl::StatusOr<GeneratedMotion> ddim2 = model_->Generate(ddim), fast2 = model_->Generate(fast);
  ASSERT_OK(ddim2);
  ASSERT_OK(fast2);
  EXPECT_EQ(MaxTranslationDiff(*ddim0, *ddim2), 0);
  EXPECT_LT(MaxRotationDiff(*ddim0, *ddim2), 1e-12);  // 1 - |q.q| is not always 0
  EXPECT_GT(MaxRotationDiff(*fast0, *fast2), 1e-4);
  ASSERT_OK(model_->SetSampling(served));
}

TEST(ScaleRowMeans, ScalesEachRowsMeanAndKeepsItsDeviations) {
  // Two rows of five: means 3 and -1.
  std::vector<float> x = {1, 2, 3, 4, 5, -3, -2, -1, 0, 1};
  const std::vector<float> before = x;
  ScaleRowMeans(x.data(), 2, 5, 0.5);
  for (int c = 0; c < 2; ++c) {
    const float mean = c == 0 ? 3.0f : -1.0f;
    double sum = 0;
    for (int i = 0; i < 5; ++i) {
      sum += x[c * 5 + i];
      EXPECT_NEAR(x[c * 5 + i] - 0.5f * mean, before[c * 5 + i] - mean, 1e-6) << c << " " << i;
    }
    EXPECT_NEAR(sum / 5, 0.5 * mean, 1e-6);
  }
  std::vector<float> y = before;
  ScaleRowMeans(y.data(), 2, 5, 1.0);
  EXPECT_EQ(y, before);
  ScaleRowMeans(y.data(), 2, 5, 0.0);
  EXPECT_NEAR(y[0] + y[1] + y[2] + y[3] + y[4], 0.0, 1e-5);
  ScaleRowMeans(y.data(), 2, 0, 0.0);  // no frames: nothing to do, nothing read
}

TEST(SamplerTimesteps, DdimStopsAtItsLastStepUnlessAskedForEveryStep) {
  SamplingLimits limits;
  limits.ddim_last_step = 20;
  using V = std::vector<int>;
  const V ddim = SamplerTimesteps(SamplerKind::kDdim, 99, 20, limits);
  ASSERT_EQ(ddim.size(), 20u);
  EXPECT_EQ(ddim.front(), 99);
  EXPECT_EQ(ddim[1], 95);  // 79 / 19 apart
  EXPECT_EQ(ddim.back(), 20);
  EXPECT_EQ(SamplerTimesteps(SamplerKind::kDdim, 99, 1, limits), V({99}));
  EXPECT_EQ(SamplerTimesteps(SamplerKind::kDdim, 30, 3, limits), V({30, 25, 20}));
  // A transfer that starts below the last step takes one pass from its start.
  EXPECT_EQ(SamplerTimesteps(SamplerKind::kDdim, 12, 2, limits), V({12}));
  // Every step: down to 0, as DDPM.
  const V all = SamplerTimesteps(SamplerKind::kDdim, 99, 100, limits);
  ASSERT_EQ(all.size(), 100u);
  EXPECT_EQ(all.back(), 0);
  EXPECT_EQ(SamplerTimesteps(SamplerKind::kDdpm, 99, 100, limits), all);
  limits.ddim_last_step = 0;
  EXPECT_EQ(SamplerTimesteps(SamplerKind::kDdim, 99, 20, limits).back(), 0);
}

// The few-step sampler's first pass is the student's and every later one the model's own:
// two models with one student agree after one pass and part after three, and two students
// of one model part from the first pass on.
TEST_F(MotionModelTest, TheStudentTakesTheFirstPassAndTheModelTheRest) {
  const Skeleton sk = SyntheticSkeleton();
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
  ASSERT_OK(spec);
  absl::StatusOr<std::unique_ptr<MotionModel>> other = MotionModel::CreateRandom(TinyConfig(), sk, UnitStats(spec->Dim()), 4);
  ASSERT_OK(other);
  absl::StatusOr<std::unique_ptr<MotionModel>> third = MotionModel::CreateRandom(TinyConfig(), sk, UnitStats(spec->Dim()), 3);
  ASSERT_OK(third);
  ASSERT_OK(model_->AttachStudent(MakeStudent(9)));
  ASSERT_OK((*other)->AttachStudent(MakeStudent(9)));
  ASSERT_OK((*third)->AttachStudent(MakeStudent(10)));  // the fixture's model, another student
  SampleSpec s = Spec(40, 5);
  s.sampler = SamplerKind::kFast;
  auto run = [&](MotionModel& m, int steps) {
    s.steps = steps;
    return m.Generate(s);
  };
  absl::StatusOr<GeneratedMotion> a1 = run(*model_, 1), b1 = run(**other, 1), c1 = run(**third, 1);
  absl::StatusOr<GeneratedMotion> a3 = run(*model_, 3), b3 = run(**other, 3), c3 = run(**third, 3);
  for (const auto* g : {&a1, &b1, &c1, &a3, &b3, &c3}) ASSERT_OK(*g);
  EXPECT_LT(MaxTranslationDiff(*a1, *b1), 1e-5);
  EXPECT_GT(MaxTranslationDiff(*a3, *b3), 1e-3);
  EXPECT_GT(MaxTranslationDiff(*a1, *c1), 1e-3);
  EXPECT_GT(MaxTranslationDiff(*a3, *c3), 1e-3);
  EXPECT_EQ(a3->total_steps, 3);
}

TEST_F(MotionModelTest, AStudentOfAnotherModelIsRefusedNamingTheDifference) {
  EXPECT_STATUS(model_->AttachStudent(nullptr), absl::StatusCode::kInvalidArgument, "student");
  const Skeleton sk = SyntheticSkeleton();
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
  ASSERT_OK(spec);
  ModelConfig wider = TinyConfig();
  wider.base_channels = 32;
  absl::StatusOr<std::unique_ptr<MotionModel>> other = MotionModel::CreateRandom(wider, sk, UnitStats(spec->Dim()), 1);
  ASSERT_OK(other);
  EXPECT_STATUS(model_->AttachStudent(std::move(*other)), absl::StatusCode::kInvalidArgument, "architecture");
  NormStats shifted = UnitStats(spec->Dim());
  shifted.mean[0] = 90.0f;
  other = MotionModel::CreateRandom(TinyConfig(), sk, shifted, 1);
  ASSERT_OK(other);
  EXPECT_STATUS(model_->AttachStudent(std::move(*other)), absl::StatusCode::kInvalidArgument, "normalisation");
  EXPECT_FALSE(model_->info().HasFastSampler());
  EXPECT_STATUS(model_->AttachStudentFile(::testing::TempDir() + "/no-student.pt"), absl::StatusCode::kNotFound,
                "few-step student");
}

// The student's jobs run through the student's network, the others through the model's,
// even in one pass: each job's result is what it would be alone.
TEST_F(MotionModelTest, FastAndDdimJobsShareAPassWithoutMixingNetworks) {
  ASSERT_OK(model_->AttachStudent(MakeStudent(9)));
  SampleSpec fast = Spec(40, 5);
  fast.sampler = SamplerKind::kFast;
  fast.steps = 2;
  SampleSpec ddim = Spec(40, 5);
  ddim.steps = 2;
  absl::StatusOr<GeneratedMotion> fast_alone = model_->Generate(fast);
  absl::StatusOr<GeneratedMotion> ddim_alone = model_->Generate(ddim);
  ASSERT_OK(fast_alone);
  ASSERT_OK(ddim_alone);
  // Same seed, same step count: only the first pass's network (and the fast sampler's steps,
  // 99 and 89 against DDIM's 99 and 20) differ.
  EXPECT_GT(MaxTranslationDiff(*fast_alone, *ddim_alone), 1e-2);
  std::vector<std::unique_ptr<DenoiseJob>> jobs;
  for (const SampleSpec& s : {fast, ddim}) {
    absl::StatusOr<std::unique_ptr<DenoiseJob>> j = model_->NewJob(s);
    ASSERT_OK(j);
    jobs.push_back(std::move(*j));
  }
  RunTogether({jobs[0].get(), jobs[1].get()});
  absl::StatusOr<GeneratedMotion> fast_batched = model_->Decode(*jobs[0]);
  absl::StatusOr<GeneratedMotion> ddim_batched = model_->Decode(*jobs[1]);
  ASSERT_OK(fast_batched);
  ASSERT_OK(ddim_batched);
  EXPECT_LT(MaxTranslationDiff(*fast_alone, *fast_batched), 1e-4);
  EXPECT_LT(MaxTranslationDiff(*ddim_alone, *ddim_batched), 1e-4);
  EXPECT_EQ(fast_batched->total_steps, 2);
}

TEST(StudentPath, AutoFindsTheFileNextToTheModel) {
  const std::string dir = ::testing::TempDir() + "/student-path";
  std::filesystem::create_directories(dir);
  std::filesystem::remove(dir + "/walkgen-fast.pt");
  EXPECT_EQ(ResolveStudentPath("auto", dir + "/walkgen.pt"), "");
  std::ofstream(dir + "/walkgen-fast.pt") << "x";
  EXPECT_EQ(ResolveStudentPath("auto", dir + "/walkgen.pt"), dir + "/walkgen-fast.pt");
  EXPECT_EQ(ResolveStudentPath("none", dir + "/walkgen.pt"), "");
  EXPECT_EQ(ResolveStudentPath("/x/s.pt", dir + "/walkgen.pt"), "/x/s.pt");
  SamplerKind k;
  EXPECT_TRUE(ParseSamplerName("fast", &k));
  EXPECT_EQ(k, SamplerKind::kFast);
  EXPECT_FALSE(ParseSamplerName("FAST", &k));
  EXPECT_STREQ(SamplerName(SamplerKind::kFast), "FAST");
}

TEST_F(MotionModelTest, SameSeedSameMotionDifferentSeedDifferent) {
  absl::StatusOr<GeneratedMotion> a = model_->Generate(Spec(40, 7));
  absl::StatusOr<GeneratedMotion> b = model_->Generate(Spec(40, 7));
  absl::StatusOr<GeneratedMotion> c = model_->Generate(Spec(40, 8));
  ASSERT_OK(a);
  ASSERT_OK(b);
  ASSERT_OK(c);
  EXPECT_EQ(a->motion.num_frames, 40);
  EXPECT_EQ(a->contacts.size(), 40u * 4);
  EXPECT_LT(MaxRootDiff(*a, *b), 1e-9);
  EXPECT_GT(MaxRootDiff(*a, *c), 1e-3);
}

// The packed oneDNN convolutions are a faster route to the same numbers, alone and batched.
TEST_F(MotionModelTest, PackedConvolutionsGiveLibTorchsResult) {
  absl::StatusOr<GeneratedMotion> packed = model_->Generate(Spec(40, 7));
  SetPackedConvolutions(false);
  absl::StatusOr<GeneratedMotion> plain = model_->Generate(Spec(40, 7));
  SetPackedConvolutions(true);
  absl::StatusOr<GeneratedMotion> again = model_->Generate(Spec(40, 7));
  absl::StatusOr<GeneratedMotion> other = model_->Generate(Spec(40, 8));
  ASSERT_OK(packed);
  ASSERT_OK(plain);
  ASSERT_OK(again);
  ASSERT_OK(other);
  EXPECT_LT(MaxTranslationDiff(*packed, *plain), 1e-3);
  EXPECT_LT(MaxRotationDiff(*packed, *plain), 1e-5);
  EXPECT_LT(MaxRootDiff(*packed, *again), 1e-9);  // the packed weights are reused, not rebuilt differently
  EXPECT_GT(MaxTranslationDiff(*packed, *other), 100 * MaxTranslationDiff(*packed, *plain));
}

// bf16 convolutions change the numbers by rounding only; a seed is still one walk, alone or
// among batch mates of its length (bit for bit); and fp32 comes back exactly when switched
// back.
TEST_F(MotionModelTest, Bf16ConvolutionsRoundButKeepASeedsWalk) {
  if (!CpuHasNativeBf16()) GTEST_SKIP() << "this CPU has no AVX512-BF16; bf16 convolutions are refused here";
  ASSERT_EQ(CurrentConvPrecision(), ConvPrecision::kFloat32);
  absl::StatusOr<GeneratedMotion> fp32 = model_->Generate(Spec(40, 7));
  absl::StatusOr<ConvPrecision> set = SetConvPrecision(ConvPrecision::kAuto);
  ASSERT_OK(set);
  EXPECT_EQ(*set, ConvPrecision::kBfloat16);
  EXPECT_EQ(CurrentConvPrecision(), ConvPrecision::kBfloat16);
  absl::StatusOr<GeneratedMotion> bf16 = model_->Generate(Spec(40, 7));
  absl::StatusOr<GeneratedMotion> bf16_again = model_->Generate(Spec(40, 7));
  absl::StatusOr<GeneratedMotion> other = model_->Generate(Spec(40, 8));
  std::vector<std::unique_ptr<DenoiseJob>> jobs;
  SampleSpec guided = Spec(40, 12);  // two network rows
  guided.guidance = 2.5f;
  for (const SampleSpec& s : {Spec(40, 7), guided, Spec(40, 13)}) {
    absl::StatusOr<std::unique_ptr<DenoiseJob>> j = model_->NewJob(s);
    ASSERT_OK(j);
    jobs.push_back(std::move(*j));
  }
  RunTogether({jobs[0].get(), jobs[1].get(), jobs[2].get()});
  absl::StatusOr<GeneratedMotion> bf16_batched = model_->Decode(*jobs[0]);
  ASSERT_OK(SetConvPrecision(ConvPrecision::kFloat32));
  absl::StatusOr<GeneratedMotion> fp32_again = model_->Generate(Spec(40, 7));
  for (const auto* m : {&fp32, &bf16, &bf16_again, &other, &bf16_batched, &fp32_again}) ASSERT_OK(*m);

  const double rounding = MaxTranslationDiff(*bf16, *fp32);
  EXPECT_GT(rounding, 0) << "the bf16 path did not run";
  EXPECT_GT(MaxTranslationDiff(*bf16, *other), 20 * rounding) << "bf16 moved the walk as far as another seed does";
  EXPECT_LT(MaxRootDiff(*bf16, *bf16_again), 1e-9);
  EXPECT_EQ(MaxTranslationDiff(*bf16, *bf16_batched), 0);
  EXPECT_LT(MaxRotationDiff(*bf16, *bf16_batched), 1e-12);  // 1 - |q.q| of one quaternion is not always 0
  EXPECT_LT(MaxRootDiff(*fp32, *fp32_again), 1e-9) << "fp32 weights were not restored";
}

TEST(ConvPrecision, ParsesNamesAndResolvesByTheCpu) {
  EXPECT_EQ(*ParseConvPrecision("auto", "p"), ConvPrecision::kAuto);
  EXPECT_EQ(*ParseConvPrecision("fp32", "p"), ConvPrecision::kFloat32);
  EXPECT_EQ(*ParseConvPrecision("bf16", "p"), ConvPrecision::kBfloat16);
  for (const char* bad : {"", "BF16", "fp16", "float", "bf16 ", "Auto"}) {
    absl::StatusOr<ConvPrecision> p = ParseConvPrecision(bad, "--precision");
    ASSERT_FALSE(p.ok()) << bad;
    EXPECT_EQ(p.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_TRUE(absl::StrContains(p.status().message(), "--precision: must be auto, fp32 or bf16")) << p.status();
  }
  for (ConvPrecision p : {ConvPrecision::kAuto, ConvPrecision::kFloat32, ConvPrecision::kBfloat16})
    EXPECT_EQ(*ParseConvPrecision(ConvPrecisionName(p), "p"), p);

  EXPECT_EQ(*ResolveConvPrecision(ConvPrecision::kAuto, true, "p"), ConvPrecision::kBfloat16);
  EXPECT_EQ(*ResolveConvPrecision(ConvPrecision::kAuto, false, "p"), ConvPrecision::kFloat32);
  EXPECT_EQ(*ResolveConvPrecision(ConvPrecision::kFloat32, true, "p"), ConvPrecision::kFloat32);
  EXPECT_EQ(*ResolveConvPrecision(ConvPrecision::kFloat32, false, "p"), ConvPrecision::kFloat32);
  EXPECT_EQ(*ResolveConvPrecision(ConvPrecision::kBfloat16, true, "p"), ConvPrecision::kBfloat16);
  absl::StatusOr<ConvPrecision> refused = ResolveConvPrecision(ConvPrecision::kBfloat16, false, "precision");
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_TRUE(absl::StrContains(refused.status().message(), "precision: bf16 needs a CPU with AVX512-BF16"))
      << refused.status();
  // The process-wide setter obeys the same rule on this CPU.
  absl::StatusOr<ConvPrecision> here = SetConvPrecision(ConvPrecision::kBfloat16);
  EXPECT_EQ(here.ok(), CpuHasNativeBf16()) << here.status();
  ASSERT_OK(SetConvPrecision(ConvPrecision::kFloat32));
  EXPECT_EQ(CurrentConvPrecision(), ConvPrecision::kFloat32);
}

// Among batch mates of its own length a job's walk is the same to the bit, at 16 mates too,
// where OpenBLAS's sgemm took another kernel for the condition layers (PackedLinear).
TEST_F(MotionModelTest, EqualLengthBatchMatesLeaveEveryBitAlone) {
  SampleSpec spec = Spec(40, 7);
  spec.steps = 4;
  absl::StatusOr<GeneratedMotion> alone = model_->Generate(spec);
  ASSERT_OK(alone);
  std::vector<std::unique_ptr<DenoiseJob>> jobs;
  std::vector<DenoiseJob*> ptrs;
  for (int i = 0; i < 17; ++i) {
    SampleSpec s = spec;
    if (i > 0) {
      s.seed = 100 + i;
      s.style = i % 16;
      s.content = i % 6;
    }
    absl::StatusOr<std::unique_ptr<DenoiseJob>> j = model_->NewJob(s);
    ASSERT_OK(j);
    jobs.push_back(std::move(*j));
    ptrs.push_back(jobs.back().get());
  }
  RunTogether(ptrs);
  absl::StatusOr<GeneratedMotion> batched = model_->Decode(*jobs[0]);
  ASSERT_OK(batched);
  EXPECT_EQ(MaxTranslationDiff(*alone, *batched), 0);
  EXPECT_LT(MaxRotationDiff(*alone, *batched), 1e-12);  // 1 - |q.q| of one quaternion is not always 0
  absl::StatusOr<GeneratedMotion> mate = model_->Decode(*jobs[16]);
  ASSERT_OK(mate);
  EXPECT_GT(MaxRootDiff(*alone, *mate), 1e-3);
}

// The group norms split their (sample, group) units over the threads only for batches big
// enough (40 x 128 frames here, for the tiny model); each unit is computed alone, so the
// split leaves every bit as on one thread.
// A lever that promises the same bits either way (the norms' thread split, the FiLM inside the
// norm's pass, the rows shared out between the threads, the jobs' gathers and noise draws
// shared out) keeps every walk's bits: forty two-step jobs (the first step draws noise), 97
// and 128 frames, so padded passes too.
class SameBitsLeverTest : public MotionModelTest, public ::testing::WithParamInterface<void (*)(bool)> {
 protected:
  std::vector<GeneratedMotion> FortyJobs(bool on) {
    GetParam()(on);
    std::vector<std::unique_ptr<DenoiseJob>> jobs;
    std::vector<DenoiseJob*> ptrs;
    for (int i = 0; i < 40; ++i) {
      SampleSpec s = Spec(i % 3 ? 128 : 97, 300 + i);
      s.steps = 2;
      absl::StatusOr<std::unique_ptr<DenoiseJob>> j = model_->NewJob(s);
      EXPECT_OK(j);
      if (!j.ok()) break;
      jobs.push_back(std::move(*j));
      ptrs.push_back(jobs.back().get());
    }
    RunTogether(ptrs);
    std::vector<GeneratedMotion> out;
    for (auto& j : jobs) {
      absl::StatusOr<GeneratedMotion> m = model_->Decode(*j);
      EXPECT_OK(m);
      if (m.ok()) out.push_back(*std::move(m));
    }
    GetParam()(true);
    return out;
  }
};

TEST_P(SameBitsLeverTest, KeepsEveryBit) {
  SetComputeThreads(2);
  const std::vector<GeneratedMotion> on = FortyJobs(true), off = FortyJobs(false);
  ASSERT_EQ(on.size(), 40u);
  ASSERT_EQ(off.size(), 40u);
  for (size_t i = 0; i < on.size(); ++i) {
    EXPECT_EQ(MaxTranslationDiff(on[i], off[i]), 0) << i;
    EXPECT_LT(MaxRotationDiff(on[i], off[i]), 1e-12) << i;  // 1 - |q.q| is not always 0
  }
}

INSTANTIATE_TEST_SUITE_P(Levers, SameBitsLeverTest,
                         ::testing::Values(&SetParallelGroupNorms, &SetFusedFilm, &SetRowsPerThread, &SetParallelStepPrep),
                         [](const ::testing::TestParamInfo<void (*)(bool)>& info) {
                           if (info.param == &SetRowsPerThread) return std::string("RowsPerThread");
                           if (info.param == &SetParallelStepPrep) return std::string("ParallelStepPrep");
                           return std::string(info.param == &SetFusedFilm ? "FilmInTheNorm" : "ParallelGroupNorms");
                         });

// A scheduler with several lanes calls Step from each lane's thread at once (each call with
// jobs of its own): the calls must not share buffers. Two threads stepping groups of mixed
// lengths, steps and guidance at once give each walk the bits it has when the same groups
// run one after the other.
TEST_F(MotionModelTest, ConcurrentStepsOfTwoGroupsKeepEveryBit) {
  SetComputeThreads(1);  // one thread per lane, as served with two lanes on two threads
  auto group = [](uint64_t seed) {
    std::vector<SampleSpec> specs = {Spec(40, seed), Spec(97, seed + 1), Spec(16, seed + 2)};
    specs[1].guidance = 2.0f;
    specs[2].sampler = SamplerKind::kDdpm;
    specs[2].steps = 0;
    return specs;
  };
  auto make = [&](const std::vector<SampleSpec>& specs, std::vector<std::unique_ptr<DenoiseJob>>* jobs) {
    std::vector<DenoiseJob*> ptrs;
    for (const SampleSpec& spec : specs) {
      absl::StatusOr<std::unique_ptr<DenoiseJob>> j = model_->NewJob(spec);
      EXPECT_OK(j);
      if (!j.ok()) break;
      jobs->push_back(std::move(*j));
      ptrs.push_back(jobs->back().get());
    }
    return ptrs;
  };
  std::vector<std::unique_ptr<DenoiseJob>> one_after[2], at_once[2];
  for (int g = 0; g < 2; ++g) RunTogether(make(group(500 + 10 * g), &one_after[g]));
  std::vector<DenoiseJob*> ptrs[2] = {make(group(500), &at_once[0]), make(group(510), &at_once[1])};
  std::thread other([&] { RunTogether(ptrs[1]); });
  RunTogether(ptrs[0]);
  other.join();
  SetComputeThreads(2);
  for (int g = 0; g < 2; ++g) {
    ASSERT_EQ(at_once[g].size(), 3u);
    for (size_t i = 0; i < at_once[g].size(); ++i) {
      ASSERT_TRUE(at_once[g][i]->done());
      absl::StatusOr<GeneratedMotion> a = model_->Decode(*one_after[g][i]), b = model_->Decode(*at_once[g][i]);
      ASSERT_OK(a);
      ASSERT_OK(b);
      EXPECT_EQ(MaxTranslationDiff(*a, *b), 0) << g << " " << i;
      EXPECT_LT(MaxRotationDiff(*a, *b), 1e-12) << g << " " << i;
    }
  }
}

TEST_F(MotionModelTest, ResultDoesNotDependOnBatchMates) {
  // Two threads, as served: a pass of several rows then shares them out (ForwardRowsPerThread).
  // Without it LibTorch may take one (its default is the physical cores).
  SetComputeThreads(2);
  for (ConvPrecision precision : CpuPrecisions()) {
    SCOPED_TRACE(ConvPrecisionName(precision));
    ASSERT_OK(SetConvPrecision(precision));
    // Alone: a 37-frame DDIM sample.
    absl::StatusOr<std::unique_ptr<DenoiseJob>> alone = model_->NewJob(Spec(37, 11));
    ASSERT_OK(alone);
    RunTogether({alone->get()});
    absl::StatusOr<GeneratedMotion> ref = model_->Decode(**alone);
    ASSERT_OK(ref);

    // The same request among longer and shorter ones, guided ones, and a DDPM job that
    // is at a different step in every pass.
    std::vector<std::unique_ptr<DenoiseJob>> jobs;
    SampleSpec other = Spec(120, 12);
    other.guidance = 2.5f;
    SampleSpec ddpm = Spec(16, 13);
    ddpm.sampler = SamplerKind::kDdpm;
    ddpm.steps = 0;
    for (const SampleSpec& s : {Spec(37, 11), other, ddpm, Spec(64, 14)}) {
      absl::StatusOr<std::unique_ptr<DenoiseJob>> j = model_->NewJob(s);
      ASSERT_OK(j);
      jobs.push_back(std::move(*j));
    }
    // Start the DDPM job a few steps early so the batch mixes timesteps.
    for (int i = 0; i < 3; ++i) {
      DenoiseJob* p = jobs[2].get();
      ASSERT_OK(model_->Step(absl::MakeSpan(&p, 1)));
    }
    RunTogether({jobs[0].get(), jobs[1].get(), jobs[2].get(), jobs[3].get()});
    absl::StatusOr<GeneratedMotion> batched = model_->Decode(*jobs[0]);
    ASSERT_OK(batched);
    // The same bits: every layer gives a sample the same arithmetic whatever shares its pass
    // (PackedLinear, GroupNormPrefix). Before, LibTorch's layers left ~1e-6 cm, which bf16
    // rounding magnified to centimetres; a padding leak, such as a norm bias reaching padded
    // frames, measured 1e-4 cm and 3 degrees here before it was fixed.
    EXPECT_EQ(MaxTranslationDiff(*ref, *batched), 0);
    EXPECT_LT(MaxRotationDiff(*ref, *batched), 1e-12);  // 1 - |q.q| of one quaternion is not always 0
    absl::StatusOr<GeneratedMotion> other_seed = model_->Generate(Spec(37, 99));
    ASSERT_OK(other_seed);
    EXPECT_GT(MaxTranslationDiff(*ref, *other_seed), 1e-3);

    // The guided job (two network rows, the batch-wide guidance mix) and the DDPM job (its
    // own ancestral noise) are also what they would be alone.
    for (const auto& [index, spec] : {std::pair<int, SampleSpec>{1, other}, std::pair<int, SampleSpec>{2, ddpm}}) {
      absl::StatusOr<GeneratedMotion> solo = model_->Generate(spec);
      ASSERT_OK(solo);
      absl::StatusOr<GeneratedMotion> mate = model_->Decode(*jobs[index]);
      ASSERT_OK(mate);
      EXPECT_EQ(MaxTranslationDiff(*solo, *mate), 0) << "job " << index;
      EXPECT_LT(MaxRotationDiff(*solo, *mate), 1e-12) << "job " << index;
    }
  }
  ASSERT_OK(SetConvPrecision(ConvPrecision::kFloat32));
}

// The batch buffers persist and only grow, so a request that follows a longer one runs in
// wider (strided) buffers; its result must not change.
TEST_F(MotionModelTest, ResultDoesNotDependOnEarlierRequests) {
  for (SamplerKind sampler : {SamplerKind::kDdim, SamplerKind::kDdpm}) {
    SampleSpec spec = Spec(40, 3);
    spec.sampler = sampler;
    spec.steps = sampler == SamplerKind::kDdim ? 6 : 0;
    MotionModel::DecodeOptions raw;
    raw.lock_feet = false;
    absl::StatusOr<std::unique_ptr<DenoiseJob>> first = model_->NewJob(spec);
    ASSERT_OK(first);
    RunTogether({first->get()});
    SampleSpec longer = Spec(90, 4);
    longer.guidance = 2.0f;
    ASSERT_OK(model_->Generate(longer));
    absl::StatusOr<std::unique_ptr<DenoiseJob>> again = model_->NewJob(spec);
    ASSERT_OK(again);
    RunTogether({again->get()});
    absl::StatusOr<GeneratedMotion> a = model_->Decode(**first, raw);
    absl::StatusOr<GeneratedMotion> b = model_->Decode(**again, raw);
    ASSERT_OK(a);
    ASSERT_OK(b);
    EXPECT_LT(MaxTranslationDiff(*a, *b), 1e-4) << (sampler == SamplerKind::kDdim ? "DDIM" : "DDPM");
    EXPECT_LT(MaxRotationDiff(*a, *b), 1e-6) << (sampler == SamplerKind::kDdim ? "DDIM" : "DDPM");
    // Foot locking bends the legs and leaves the root alone.
    absl::StatusOr<GeneratedMotion> locked = model_->Decode(**again);
    ASSERT_OK(locked);
    const int hips = model_->info().spec.root;
    for (int f = 0; f < locked->motion.num_frames; ++f)
      ASSERT_LT((locked->motion.T(f, hips) - b->motion.T(f, hips)).Norm(), 1e-9) << "frame " << f;
  }
}

TEST_F(MotionModelTest, PreviewsAreDecodableMidway) {
  absl::StatusOr<std::unique_ptr<DenoiseJob>> j = model_->NewJob(Spec(30, 5));
  ASSERT_OK(j);
  DenoiseJob* p = j->get();
  ASSERT_OK(model_->Step(absl::MakeSpan(&p, 1)));
  absl::StatusOr<GeneratedMotion> mid = model_->Decode(*p);
  ASSERT_OK(mid);
  EXPECT_EQ(mid->step, 1);
  EXPECT_EQ(mid->total_steps, 6);
  EXPECT_EQ(mid->motion.num_frames, 30);
  for (float c : mid->contacts) {
    EXPECT_GE(c, 0.f);
    EXPECT_LE(c, 1.f);
  }
}

// Rotation smoothing on decode lowers the frame-to-frame wobble of the joint rotations and
// leaves the root path alone (issue 13).
TEST_F(MotionModelTest, SmoothingOnDecodeCalmsRotationsOnly) {
  absl::StatusOr<std::unique_ptr<DenoiseJob>> j = model_->NewJob(Spec(60, 8));
  ASSERT_OK(j);
  RunTogether({j->get()});
  MotionModel::DecodeOptions raw, smooth;
  raw.lock_feet = smooth.lock_feet = false;
  raw.smooth_sigma = 0;
  smooth.smooth_sigma = 1.0;
  absl::StatusOr<GeneratedMotion> a = model_->Decode(**j, raw), b = model_->Decode(**j, smooth);
  ASSERT_OK(a);
  ASSERT_OK(b);
  auto wobble = [](const GeneratedMotion& g) {
    double sum = 0;
    const Motion& m = g.motion;
    for (int f = 1; f + 1 < m.num_frames; ++f)
      for (int jnt = 2; jnt < m.num_joints; ++jnt) {
        const Quat& p = m.R(f - 1, jnt);
        const Quat& q = m.R(f, jnt);
        const Quat& r = m.R(f + 1, jnt);
        sum += std::abs(p.x - 2 * q.x + r.x) + std::abs(p.y - 2 * q.y + r.y) + std::abs(p.z - 2 * q.z + r.z);
      }
    return sum;
  };
  EXPECT_LT(wobble(*b), 0.7 * wobble(*a));
  const int root = model_->info().spec.root;
  for (int f = 0; f < 60; ++f) {
    EXPECT_NEAR(a->motion.T(f, root).x, b->motion.T(f, root).x, 1e-6);
    EXPECT_NEAR(a->motion.T(f, root).z, b->motion.T(f, root).z, 1e-6);
  }
}

// Unless a decode names its own, each sampler's walks are smoothed as SamplingLimits says:
// the few-step sampler's less than DDIM's (issue 12: 0.85 bent its knees 6.5% under real).
TEST_F(MotionModelTest, EachSamplerDecodesWithItsOwnSmoothing) {
  ASSERT_OK(model_->AttachStudent(MakeStudent(9)));
  const SamplingLimits& limits = model_->info().sampling;
  ASSERT_LT(limits.fast_smooth_sigma, limits.smooth_sigma);
  EXPECT_EQ(limits.SmoothSigma(SamplerKind::kDdim), limits.smooth_sigma);
  EXPECT_EQ(limits.SmoothSigma(SamplerKind::kDdpm), limits.smooth_sigma);
  EXPECT_EQ(limits.SmoothSigma(SamplerKind::kFast), limits.fast_smooth_sigma);
  for (SamplerKind sampler : {SamplerKind::kDdim, SamplerKind::kFast}) {
    SampleSpec spec = Spec(60, 8);
    spec.sampler = sampler;
    spec.steps = 3;
    absl::StatusOr<std::unique_ptr<DenoiseJob>> j = model_->NewJob(spec);
    ASSERT_OK(j);
    RunTogether({j->get()});
    MotionModel::DecodeOptions served, own, other;
    served.lock_feet = own.lock_feet = other.lock_feet = false;
    own.smooth_sigma = limits.SmoothSigma(sampler);
    other.smooth_sigma = sampler == SamplerKind::kFast ? limits.smooth_sigma : limits.fast_smooth_sigma;
    absl::StatusOr<GeneratedMotion> a = model_->Decode(**j, served), b = model_->Decode(**j, own),
                                    c = model_->Decode(**j, other);
    ASSERT_OK(a);
    ASSERT_OK(b);
    ASSERT_OK(c);
    const char* name = sampler == SamplerKind::kFast ? "fast" : "DDIM";
    EXPECT_LT(MaxRotationDiff(*a, *b), 1e-9) << name;
    EXPECT_GT(MaxRotationDiff(*a, *c), 1e-4) << name;
  }
}

// The per-(content, style) walking speeds: set, validated, saved and loaded; a file without
// them is measured by CalibrateWalkSpeeds instead.
TEST_F(MotionModelTest, WalkSpeedsAreValidatedSavedAndLoaded) {
  const ModelInfo& info = model_->info();
  const size_t n = info.contents.size() * info.styles.size();
  EXPECT_FALSE(info.walk_speed_measured);
  EXPECT_STATUS(model_->SetWalkSpeeds(std::vector<double>(n - 1, 3.0)), absl::StatusCode::kInvalidArgument, "values for");
  std::vector<double> bad(n, 3.0);
  bad[5] = NAN;
  EXPECT_STATUS(model_->SetWalkSpeeds(bad), absl::StatusCode::kInvalidArgument, "finite and positive");
  bad[5] = 0;
  EXPECT_STATUS(model_->SetWalkSpeeds(bad), absl::StatusCode::kInvalidArgument, "finite and positive");

  const std::string unmeasured = std::filesystem::temp_directory_path() / "walkgen_speeds_none.pt";
  ASSERT_OK(model_->Save(unmeasured));
  std::vector<double> speeds(n);
  for (size_t i = 0; i < n; ++i) speeds[i] = 1.0 + 0.1 * i;
  ASSERT_OK(model_->SetWalkSpeeds(speeds));
  EXPECT_NEAR(model_->info().WalkSpeed(1, 2, {}), speeds[1 * info.styles.size() + 2], 1e-12);
  EXPECT_NEAR(model_->info().WalkSpeed(0, 0, {{0, 1.0f}, {1, 3.0f}}), (speeds[0] + 3 * speeds[1]) / 4, 1e-9);
  const std::string measured = std::filesystem::temp_directory_path() / "walkgen_speeds.pt";
  ASSERT_OK(model_->Save(measured));
  absl::StatusOr<std::unique_ptr<MotionModel>> loaded = MotionModel::Load(measured);
  ASSERT_OK(loaded);
  EXPECT_TRUE((*loaded)->info().walk_speed_measured);
  EXPECT_EQ((*loaded)->info().walk_speed, speeds);
  ASSERT_OK((*loaded)->CalibrateWalkSpeeds());  // already measured: unchanged
  EXPECT_EQ((*loaded)->info().walk_speed, speeds);

  absl::StatusOr<std::unique_ptr<MotionModel>> plain = MotionModel::Load(unmeasured);
  ASSERT_OK(plain);
  EXPECT_FALSE((*plain)->info().walk_speed_measured);
  ASSERT_OK((*plain)->CalibrateWalkSpeeds());
  EXPECT_TRUE((*plain)->info().walk_speed_measured);
  for (double v : (*plain)->info().walk_speed) EXPECT_TRUE(std::isfinite(v) && v > 0);
  std::filesystem::remove(measured);
  std::filesystem::remove(unmeasured);
}

// walkgen-speeds measures the training clips' paces into a model file (real data: CI only).
TEST(WalkgenSpeeds, WritesTheTrainingClipsPacesIntoTheModelFile) {
  SKIP_WITHOUT_DATA();
  const Skeleton sk = BandaiNamcoSkeleton();
  const int dim = FeatureSpec::ForSkeleton(sk)->Dim();
  ModelConfig config = TinyConfig();
  absl::StatusOr<std::unique_ptr<MotionModel>> m = MotionModel::CreateRandom(config, sk, UnitStats(dim), 1);
  ASSERT_OK(m);
  const std::string in = std::filesystem::temp_directory_path() / "walkgen_speeds_in.pt";
  const std::string out = std::filesystem::temp_directory_path() / "walkgen_speeds_out.pt";
  ASSERT_OK((*m)->Save(in));
  const std::string cmd = std::string(WALKGEN_BINARY_DIR) + "/tools/walkgen-speeds --model " + in + " --out " + out +
                          " --data " + testing::DataDir() + " > /dev/null 2>&1";
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
  absl::StatusOr<std::unique_ptr<MotionModel>> speeds = MotionModel::Load(out);
  ASSERT_OK(speeds);
  const ModelInfo& info = (*speeds)->info();
  EXPECT_TRUE(info.walk_speed_measured);
  // A normal walk goes at about 114 cm/s in these clips, an elderly one slower.
  const double normal = info.WalkSpeed(ContentId("walk"), StyleId("normal"), {}) * info.fps;
  const double elderly = info.WalkSpeed(ContentId("walk"), StyleId("elderly"), {}) * info.fps;
  EXPECT_GT(normal, 90);
  EXPECT_LT(normal, 140);
  EXPECT_LT(elderly, normal);
  // A missing model file is an error exit.
  EXPECT_NE(std::system((std::string(WALKGEN_BINARY_DIR) + "/tools/walkgen-speeds --model /nonexistent.pt > /dev/null 2>&1").c_str()), 0);
  std::filesystem::remove(in);
  std::filesystem::remove(out);
}

TEST_F(MotionModelTest, SaveLoadRoundTripAndBadFiles) {
  const std::string dir = ::testing::TempDir();
  const std::string path = dir + "/tiny.pt";
  ASSERT_OK(model_->Save(path));
  absl::StatusOr<std::unique_ptr<MotionModel>> loaded = MotionModel::Load(path);
  ASSERT_OK(loaded);
  EXPECT_EQ((*loaded)->info().skeleton.NumJoints(), 22);
  EXPECT_NE((*loaded)->info().version.find("walkgen-v1-"), std::string::npos);
  absl::StatusOr<GeneratedMotion> a = model_->Generate(Spec(24, 3));
  absl::StatusOr<GeneratedMotion> b = (*loaded)->Generate(Spec(24, 3));
  ASSERT_OK(a);
  ASSERT_OK(b);
  EXPECT_LT(MaxRootDiff(*a, *b), 1e-6);

  EXPECT_STATUS(MotionModel::Load(dir + "/missing.pt"), absl::StatusCode::kNotFound, "missing.pt");

  std::ifstream in(path, std::ios::binary);
  std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const std::string truncated = dir + "/truncated.pt";
  std::ofstream(truncated, std::ios::binary).write(bytes.data(), bytes.size() / 2);
  EXPECT_STATUS(MotionModel::Load(truncated), absl::StatusCode::kInvalidArgument, "truncated");

  const std::string foreign = dir + "/foreign.pt";
  std::ofstream(foreign, std::ios::binary) << "HIERARCHY\nROOT x\n";
  EXPECT_STATUS(MotionModel::Load(foreign), absl::StatusCode::kInvalidArgument, "not a walkgen model");

  std::string corrupt = bytes;
  for (size_t i = corrupt.size() / 3; i < corrupt.size() / 3 + 4096 && i < corrupt.size(); ++i) corrupt[i] ^= 0x5a;
  const std::string corrupt_path = dir + "/corrupt.pt";
  std::ofstream(corrupt_path, std::ios::binary).write(corrupt.data(), corrupt.size());
  EXPECT_STATUS(MotionModel::Load(corrupt_path), absl::StatusCode::kInvalidArgument, "corrupt");
}

// A motion whose root moves along `dir` (cm/frame in the character frame of the synthetic
// skeleton, which faces +Z) while turning `yaw_rate` rad/frame.
Motion Travel(const Skeleton& sk, Vec3 dir, double yaw_rate, int frames) {
  Motion m;
  m.Resize(frames, sk.NumJoints());
  Vec3 p{0, 90, 0};
  double yaw = 0;
  for (int f = 0; f < frames; ++f) {
    for (int j = 0; j < sk.NumJoints(); ++j) m.T(f, j) = sk.joints[j].offset;
    m.T(f, 1) = p;
    m.R(f, 1) = YawQuat(yaw);
    p = p + YawQuat(yaw).Rotate(dir);
    yaw += yaw_rate;
  }
  return m;
}

TEST_F(MotionModelTest, InfersContentFromTheRootPath) {
  const Skeleton sk = SyntheticSkeleton();
  const auto& names = model_->info().contents;
  EXPECT_EQ(names[model_->InferContent(Travel(sk, {0, 0, 2}, 0, 90))], "walk");
  EXPECT_EQ(names[model_->InferContent(Travel(sk, {0, 0, -2}, 0, 90))], "walk-back");
  EXPECT_EQ(names[model_->InferContent(Travel(sk, {2, 0, 0}, 0, 90))], "walk-left");
  EXPECT_EQ(names[model_->InferContent(Travel(sk, {-2, 0, 0}, 0, 90))], "walk-right");
  EXPECT_EQ(names[model_->InferContent(Travel(sk, {0, 0, 2}, 0.02, 90))], "walk-turn-left");
  EXPECT_EQ(names[model_->InferContent(Travel(sk, {0, 0, 2}, -0.02, 90))], "walk-turn-right");
}

// The sampling temperature reaches DDIM and DDPM samples (a random network renormalises
// its input, so how much it narrows them is measured on the trained model, models/EVAL.md);
// a transfer, which starts from its input, follows its own rule.
TEST_F(MotionModelTest, TheTemperatureReachesSamplesAndTransfersByTheirOwnRules) {
  const SamplingLimits served = model_->info().sampling;
  TransferSpec t;
  t.input = Travel(SyntheticSkeleton(), {0, 0, 2}, 0, 48);
  t.style = 3;
  t.strength = 0.3f;
  t.seed = 4;
  auto transfer = [&]() -> absl::StatusOr<GeneratedMotion> {
    ASSIGN_OR_RETURN(std::unique_ptr<DenoiseJob> j, model_->NewTransferJob(t));
    return RunToEnd(*model_, j.get());
  };
  SampleSpec ddim = Spec(40, 1), ddpm = Spec(40, 1);
  ddpm.sampler = SamplerKind::kDdpm;
  ddpm.steps = 0;
  absl::StatusOr<GeneratedMotion> ddim1 = model_->Generate(ddim), ddpm1 = model_->Generate(ddpm), transfer1 = transfer();
  ASSERT_OK(ddim1);
  ASSERT_OK(ddpm1);
  ASSERT_OK(transfer1);

  SamplingLimits cool = served;
  cool.default_temperature = 0.5f;
  ASSERT_OK(model_->SetSampling(cool));
  absl::StatusOr<GeneratedMotion> ddim_cool = model_->Generate(ddim), ddpm_cool = model_->Generate(ddpm),
                                  transfer_cool = transfer();
  ASSERT_OK(ddim_cool);
  ASSERT_OK(ddpm_cool);
  ASSERT_OK(transfer_cool);
  EXPECT_GT(MaxRotationDiff(*ddim1, *ddim_cool), 1e-3);
  EXPECT_GT(MaxRotationDiff(*ddpm1, *ddpm_cool), 1e-3);
  EXPECT_LT(MaxRotationDiff(*transfer1, *transfer_cool), 1e-6);
  cool.transfer_temperature = 0.5f;
  ASSERT_OK(model_->SetSampling(cool));
  absl::StatusOr<GeneratedMotion> transfer_cooled = transfer();
  ASSERT_OK(transfer_cooled);
  EXPECT_GT(MaxRotationDiff(*transfer1, *transfer_cooled), 1e-3);

  ASSERT_OK(model_->SetSampling(served));
  absl::StatusOr<GeneratedMotion> again = model_->Generate(ddim);
  ASSERT_OK(again);
  EXPECT_LT(MaxRotationDiff(*ddim1, *again), 1e-6);
}

TEST_F(MotionModelTest, TransferKeepsLengthAndValidates) {
  const Skeleton sk = SyntheticSkeleton();
  TransferSpec t;
  t.input = Travel(sk, {0, 0, 2}, 0, 48);
  t.style = 3;
  t.strength = 0.3f;
  t.seed = 4;
  absl::StatusOr<std::unique_ptr<DenoiseJob>> j = model_->NewTransferJob(t);
  ASSERT_OK(j);
  EXPECT_EQ((*j)->total_steps(), 30);  // round(0.3 * 100) DDPM steps
  absl::StatusOr<GeneratedMotion> out = RunToEnd(*model_, j->get());
  ASSERT_OK(out);
  EXPECT_EQ(out->motion.num_frames, 48);
  {
    // With DDIM a transfer runs down to its own last step, 0, past SamplingLimits::ddim_last_step:
    // at strength 0.1, its start and 0, where a plain sample from there would stop at once.
    TransferSpec d = t;
    d.sampler = SamplerKind::kDdim;
    d.strength = 0.1f;
    absl::StatusOr<std::unique_ptr<DenoiseJob>> dj = model_->NewTransferJob(d);
    ASSERT_OK(dj);
    ASSERT_GT(model_->info().sampling.ddim_last_step, 10);
    ASSERT_EQ(model_->info().sampling.transfer_ddim_last_step, 0);
    EXPECT_EQ((*dj)->total_steps(), 2);
    ASSERT_OK(RunToEnd(*model_, dj->get()));
    // A transfer's last step is its own rule: at 20 the same transfer takes one pass, at 10.
    const SamplingLimits served = model_->info().sampling;
    SamplingLimits stop20 = served;
    stop20.transfer_ddim_last_step = 20;
    ASSERT_OK(model_->SetSampling(stop20));
    absl::StatusOr<std::unique_ptr<DenoiseJob>> dj20 = model_->NewTransferJob(d);
    ASSERT_OK(dj20);
    EXPECT_EQ((*dj20)->total_steps(), 1);
    ASSERT_OK(model_->SetSampling(served));
  }
  EXPECT_EQ(out->style, 3);
  EXPECT_EQ(model_->info().contents[out->content], "walk");  // inferred

  t.strength = 0.f;
  EXPECT_STATUS(model_->NewTransferJob(t), absl::StatusCode::kInvalidArgument, "strength");
  t.strength = 1.5f;
  EXPECT_STATUS(model_->NewTransferJob(t), absl::StatusCode::kInvalidArgument, "strength");
  t.strength = 0.5f;
  t.eta = 0.5f;  // DDPM refuses it; DDIM takes it in [0, 1]
  EXPECT_STATUS(model_->NewTransferJob(t), absl::StatusCode::kInvalidArgument, "eta");
  t.sampler = SamplerKind::kDdim;
  EXPECT_OK(model_->NewTransferJob(t));
  t.eta = 2.0f;
  EXPECT_STATUS(model_->NewTransferJob(t), absl::StatusCode::kInvalidArgument, "eta");
  t.eta.reset();
  t.sampler = SamplerKind::kDdpm;
  // A pace bound is 0 (none) or a factor from 1 to 4; anything else names the field.
  for (float bad : {0.5f, 4.5f, -1.0f, std::nanf(""), std::numeric_limits<float>::infinity()}) {
    TransferSpec p = t;
    p.input = Travel(sk, {0, 0, 2}, 0, 48);
    p.keep_path = true;
    p.pace_bound = bad;
    EXPECT_STATUS(model_->NewTransferJob(p), absl::StatusCode::kInvalidArgument, "pace_bound");
  }
  t.input = Travel(sk, {0, 0, 2}, 0, 8);
  EXPECT_STATUS(model_->NewTransferJob(t), absl::StatusCode::kInvalidArgument, "input");
  t.input.Resize(40, 5);
  EXPECT_STATUS(model_->NewTransferJob(t), absl::StatusCode::kInvalidArgument, "joints");
}

// An input that stands still, or walks in place, has no path to follow: keep_path must still
// give a motion of the input's length, not an error about a path the caller never sent.
TEST_F(MotionModelTest, TransferKeepingThePathOfAStandingInput) {
  const Skeleton sk = SyntheticSkeleton();
  for (const auto& [timed, own_pace] : {std::pair{false, false}, {true, false}, {false, true}}) {
    TransferSpec t;
    t.input = Travel(sk, {0, 0, 0}, 0, 48);
    t.style = 2;
    t.strength = 1.0f;
    t.keep_path = true;
    t.keep_timing = timed;
    t.own_pace = own_pace;
    t.guide_style_only = true;
    t.guidance = 2.0f;
    t.sampler = SamplerKind::kDdim;
    absl::StatusOr<std::unique_ptr<DenoiseJob>> j = model_->NewTransferJob(t);
    ASSERT_OK(j);
    absl::StatusOr<GeneratedMotion> out = RunToEnd(*model_, j->get());
    ASSERT_OK(out);
    EXPECT_EQ(out->motion.num_frames, 48);
    for (const Vec3& v : out->motion.translations) ASSERT_TRUE(std::isfinite(v.x) && std::isfinite(v.z));
  }
}

// LibTorch's generator keeps 32 bits of a seed; walkgen must not drop the rest. Seeds that
// differ only above bit 31 give different walks, and each is still reproducible.
TEST_F(MotionModelTest, EverySeedBitCounts) {
  for (uint64_t high : {uint64_t{1} << 32, uint64_t{1} << 63, uint64_t{0xdeadbeef} << 32}) {
    SCOPED_TRACE(high);
    absl::StatusOr<GeneratedMotion> low = model_->Generate(Spec(40, 7));
    absl::StatusOr<GeneratedMotion> a = model_->Generate(Spec(40, 7 + high));
    absl::StatusOr<GeneratedMotion> b = model_->Generate(Spec(40, 7 + high));
    ASSERT_OK(low);
    ASSERT_OK(a);
    ASSERT_OK(b);
    EXPECT_GT(MaxRootDiff(*low, *a), 1e-3);
    EXPECT_LT(MaxRootDiff(*a, *b), 1e-9);
  }
  TransferSpec t;
  t.input = Travel(SyntheticSkeleton(), {0, 0, 2}, 0, 48);
  t.style = 2;
  auto transfer = [&](uint64_t seed) -> absl::StatusOr<GeneratedMotion> {
    t.seed = seed;
    ASSIGN_OR_RETURN(std::unique_ptr<DenoiseJob> j, model_->NewTransferJob(t));
    return RunToEnd(*model_, j.get());
  };
  absl::StatusOr<GeneratedMotion> x = transfer(5), y = transfer(5 + (uint64_t{1} << 40));
  ASSERT_OK(x);
  ASSERT_OK(y);
  EXPECT_GT(MaxRootDiff(*x, *y), 1e-3);
}

TEST_F(MotionModelTest, TransferWithTheFastSampler) {
  const Skeleton sk = SyntheticSkeleton();
  TransferSpec t;
  t.input = Travel(sk, {0, 0, 2}, 0, 48);
  t.style = 3;
  t.strength = 0.7f;
  t.sampler = SamplerKind::kFast;
  EXPECT_STATUS(model_->NewTransferJob(t), absl::StatusCode::kInvalidArgument, "sampler");
  ASSERT_OK(model_->AttachStudent(MakeStudent(9)));
  absl::StatusOr<std::unique_ptr<DenoiseJob>> j = model_->NewTransferJob(t);
  ASSERT_OK(j);
  EXPECT_EQ((*j)->total_steps(), model_->info().sampling.default_fast_steps);
  absl::StatusOr<GeneratedMotion> out = RunToEnd(*model_, j->get());
  ASSERT_OK(out);
  EXPECT_EQ(out->motion.num_frames, 48);
}

TEST(MotionModelCreate, RejectsMismatchedStats) {
  EXPECT_STATUS(MotionModel::CreateRandom(testing::TinyConfig(), testing::SyntheticSkeleton(), testing::UnitStats(5), 1),
                absl::StatusCode::kInvalidArgument, "statistics");
  Skeleton other;
  other.joints.push_back(Joint{"root", -1, {}, {}, false, {}});
  EXPECT_STATUS(MotionModel::CreateRandom(testing::TinyConfig(), other, testing::UnitStats(5), 1),
                absl::StatusCode::kInvalidArgument, "Hips");
}

// SetComputeThreads must leave BLAS single-threaded where the BLAS can be told (OpenBLAS,
// as installed by scripts/install-deps.sh): a second thread pool oversubscribes the cores.
TEST(ComputeThreads, BlasIsSingleThreadedAfterSetup) {
  SetComputeThreads(2);
  const int blas = BlasThreads();
  if (blas < 0) GTEST_SKIP() << "the BLAS library does not report its thread count (not OpenBLAS)";
  EXPECT_EQ(blas, 1);
  EXPECT_FALSE(SetBlasThreads(0));
  ASSERT_TRUE(SetBlasThreads(2));
  EXPECT_EQ(BlasThreads(), 2);
  ASSERT_TRUE(SetBlasThreads(1));
  EXPECT_EQ(BlasThreads(), 1);
}

// Issue 16: TransferSpec::keep_path steers a transfer along its input's ground path, so even
// at strength 1 (nothing of the input's motion kept) the restyled walk goes where the input
// went. Needs a trained model: a random one does not walk.
TEST(TransferKeepPath, FollowsTheInputsGroundPath) {
  const std::string path = WALKGEN_SOURCE_DIR "/models/walkgen.pt";
  if (!std::filesystem::exists(path)) GTEST_SKIP() << path << " not found";
  absl::StatusOr<std::unique_ptr<MotionModel>> model = MotionModel::Load(path);
  ASSERT_OK(model);
  const ModelInfo& info = (*model)->info();
  SampleSpec s;
  s.content = ContentId("walk-turn-left");
  s.style = StyleId("normal");
  s.seed = 3;
  s.frames = 120;
  s.sampler = SamplerKind::kDdim;
  s.steps = 10;
  absl::StatusOr<GeneratedMotion> input = (*model)->Generate(s);
  ASSERT_OK(input);
  const int J = info.skeleton.NumJoints(), root = info.spec.root;
  const auto ground = [&](const Motion& m) {
    const std::vector<Vec3> p = JointPositions(info.skeleton, m);
    std::vector<std::pair<double, double>> xz;
    for (int f = 0; f < m.num_frames; ++f) xz.emplace_back(p[f * J + root].x, p[f * J + root].z);
    return xz;
  };
  const Polyline input_path(ground(input->motion));
  ASSERT_GT(input_path.length(), 150.0);  // cm: it walks

  // The input restyled elderly from pure noise.
  const auto elderly = [&](bool keep_path) {
    TransferSpec t;
    t.input = input->motion;
    t.style = StyleId("elderly");
    t.content = s.content;
    t.strength = 1.0f;
    t.seed = 11;
    t.sampler = SamplerKind::kDdim;
    t.keep_path = keep_path;
    return t;
  };
  const auto mean_distance = [&](bool keep) {
    absl::StatusOr<std::unique_ptr<DenoiseJob>> job = (*model)->NewTransferJob(elderly(keep));
    EXPECT_OK(job);
    if (!job.ok()) return 1e9;
    absl::StatusOr<GeneratedMotion> out = RunToEnd(**model, job->get());
    EXPECT_OK(out);
    if (!out.ok()) return 1e9;
    double sum = 0;
    const auto xz = ground(out->motion);
    for (const auto& [x, z] : xz) sum += input_path.Distance(x, z);
    return sum / xz.size();
  };
  const double kept = mean_distance(true), free = mean_distance(false);
  EXPECT_LT(kept, 10.0) << "cm from the input's path";
  EXPECT_LT(kept, 0.5 * free) << kept << " cm with keep_path, " << free << " without";

  // At the new style's own pace the walk lasts as long as that style takes to walk the path
  // (the elderly walk slower than this normal walk), and it still ends where the input does.
  TransferSpec t = elderly(true);
  t.own_pace = true;
  absl::StatusOr<std::unique_ptr<DenoiseJob>> job = (*model)->NewTransferJob(t);
  ASSERT_OK(job);
  absl::StatusOr<GeneratedMotion> out = RunToEnd(**model, job->get());
  ASSERT_OK(out);
  const double pace = info.WalkSpeed(s.content, t.style, {});
  ASSERT_LT(pace, info.WalkSpeed(s.content, s.style, {}));
  const int want = static_cast<int>(std::lround(input_path.length() / pace));
  // (The walk's own path is measured through waypoints every 10 frames, corners rounded, so a
  // little shorter than every frame's.)
  EXPECT_NEAR(out->motion.num_frames, std::clamp(want, 60, 240), 0.03 * want);
  EXPECT_GT(out->motion.num_frames, 120);
  const auto xz = ground(out->motion);
  const auto in_end = ground(input->motion).back();
  EXPECT_LT(std::hypot(xz.back().first - in_end.first, xz.back().second - in_end.second), 25.0)
      << "cm from where the input ends";
}

// Channels-last activations (the default) are the plain layout's walk up to rounding, in both
// precisions: the same seed lands far nearer itself than another seed does.
TEST_F(MotionModelTest, ChannelsLastIsThePlainLayoutsWalkUpToRounding) {
  ExpectLeverChangesRoundingOnly(&SetChannelsLast, "the channels-last path");
}

// The norm's own pass writing SiLU (in bf16 where the convolutions take bf16) is the walk of
// the ops one by one up to rounding: its exp is not LibTorch's.
TEST_F(MotionModelTest, FusedNormSiluIsTheSeparateOpsWalkUpToRounding) {
  ExpectLeverChangesRoundingOnly(&SetFusedNormSilu, "the fused norm");
}

}  // namespace
}  // namespace walkgen
