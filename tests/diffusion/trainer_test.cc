#include "diffusion/trainer.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <limits>
#include <string>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "motion/dataset.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

// A few steps of a small network on a handful of real clips: the runs below only need a
// model trained on the data's normalisation, not a good one.
TrainOptions SmallRun(const std::string& out_name, int steps) {
  TrainOptions o;
  o.data_dir = testing::DataDir();
  o.out_path = ::testing::TempDir() + "/" + out_name;
  o.steps = steps;
  o.batch = 8;
  o.window_min = 32;
  o.window_max = 48;
  o.lr = 2e-3;
  o.warmup = 1;
  o.max_clips = 10;
  o.progress = false;
  o.model.base_channels = 32;
  o.model.embed_dim = 32;
  o.model.blocks_per_level = 1;
  return o;
}

// Each of `bad` in `field` (the rest of `o` valid) is INVALID_ARGUMENT naming `name`.
template <typename T>
void ExpectEachRejected(TrainOptions o, T TrainOptions::*field, std::initializer_list<T> bad, const char* name) {
  for (T v : bad) {
    SCOPED_TRACE(v);
    o.*field = v;
    EXPECT_STATUS(Train(o), absl::StatusCode::kInvalidArgument, name);
  }
}

TEST(TrainerTest, RejectsBadOptionsAndMissingData) {
  TrainOptions o;
  o.out_path = ::testing::TempDir() + "/never.pt";
  o.data_dir = ::testing::TempDir() + "/no-such-folder";
  EXPECT_STATUS(Train(o), absl::StatusCode::kNotFound, "no-such-folder");
  o.steps = 0;
  EXPECT_STATUS(Train(o), absl::StatusCode::kInvalidArgument, "steps");
  o.steps = 10;
  o.window_min = 8;
  EXPECT_STATUS(Train(o), absl::StatusCode::kInvalidArgument, "window");
  o.window_min = 48;
  o.resume = true;
  o.init_path = ::testing::TempDir() + "/some.pt";
  EXPECT_STATUS(Train(o), absl::StatusCode::kInvalidArgument, "init");
  o.resume = false;
  o.w_vel = -1;
  EXPECT_STATUS(Train(o), absl::StatusCode::kInvalidArgument, "loss weights");
  o.w_vel = 0;
  const double nan = std::nan(""), inf = std::numeric_limits<double>::infinity();
  ExpectEachRejected(o, &TrainOptions::w_adv, {nan, inf, 1e308, -1.0}, "loss weights");
  ExpectEachRejected(o, &TrainOptions::w_spread, {nan, inf, 1e308, -1.0}, "loss weights");
  o.w_spread = 1;
  EXPECT_STATUS(Train(o), absl::StatusCode::kInvalidArgument, "w_spread: the spread term needs --teacher");
  o.init_path = "";
  o.teacher_path = ::testing::TempDir() + "/teacher.pt";
  o.teacher_steps = 0;
  EXPECT_STATUS(Train(o), absl::StatusCode::kInvalidArgument, "teacher_steps");
  o.teacher_steps = 20;
  ExpectEachRejected(o, &TrainOptions::batch, {6, 4, 34}, "w_spread: needs a batch that is a multiple of 4");
  ExpectEachRejected(o, &TrainOptions::spread_refs, {0, -5, 1 << 21}, "spread_refs");
  ExpectEachRejected(o, &TrainOptions::spread_features, {std::string(""), std::string("Summary")}, "spread_features");
  ExpectEachRejected(o, &TrainOptions::spread_through, {std::string(""), std::string("Sampler")}, "spread_through");
  o.w_spread = 0;
  ExpectEachRejected(o, &TrainOptions::distill_start_share, {-0.1, 1.5, nan, inf, 1e308}, "distill_start_share");
  ExpectEachRejected(o, &TrainOptions::teacher_last_step, {-1, 100}, "teacher_last_step");
  ExpectEachRejected(o, &TrainOptions::teacher_eta, {-0.5, 1.5, nan}, "teacher_eta");
  ExpectEachRejected(o, &TrainOptions::teacher_temperature, {0.0, -0.1, 1.5, nan, inf, 1e308}, "teacher_temperature");
  ExpectEachRejected(o, &TrainOptions::distill_outlier_margin, {-1.0, 0.1, nan, inf, 1e308}, "distill_outlier_margin");
  o.teacher_path = "";
  o.out_path = "";
  EXPECT_STATUS(Train(o), absl::StatusCode::kInvalidArgument, "out");
}

// The smoke run CI keeps: a few dozen steps on a handful of real clips must lower the eps
// loss on a fixed batch, with every loss term switched on, and the written model loads.
TEST(TrainerTest, SmokeRunLowersTheLoss) {
  SKIP_WITHOUT_DATA();
  TrainOptions o = SmallRun("smoke.pt", 30);
  o.loss_log = ::testing::TempDir() + "/smoke.csv";
  o.log_every = 10;
  o.checkpoint_every = 20;
  o.w_vel = 1;
  absl::StatusOr<TrainReport> r = Train(o);
  ASSERT_OK(r);
  EXPECT_EQ(r->steps_done, 30);
  EXPECT_LT(r->fixed_batch_loss_after, 0.97 * r->fixed_batch_loss_before)
      << r->fixed_batch_loss_before << " -> " << r->fixed_batch_loss_after;
  EXPECT_GT(r->last_contact, 0.0);
  EXPECT_GT(r->last_root, 0.0);
  EXPECT_GT(r->last_disc, 0.0);
  EXPECT_GT(r->last_vel, 0.0);
  absl::StatusOr<std::unique_ptr<MotionModel>> m = MotionModel::Load(o.out_path);
  ASSERT_OK(m);

  // Resuming from the final checkpoint continues to the new target.
  o.resume = true;
  o.steps = 35;
  absl::StatusOr<TrainReport> more = Train(o);
  ASSERT_OK(more);
  EXPECT_EQ(more->steps_done, 35);

  // Fine-tuning starts where the given model is, not from scratch.
  TrainOptions tune = o;
  tune.resume = false;
  tune.init_path = o.out_path;
  tune.out_path = ::testing::TempDir() + "/tuned.pt";
  tune.loss_log = "";
  tune.steps = 5;
  absl::StatusOr<TrainReport> tuned = Train(tune);
  ASSERT_OK(tuned);
  EXPECT_LT(tuned->fixed_batch_loss_before, r->fixed_batch_loss_before)
      << r->fixed_batch_loss_before << " (random) vs " << tuned->fixed_batch_loss_before << " (initialised)";
  // Another architecture cannot take these weights.
  tune.model.base_channels = 48;
  EXPECT_STATUS(Train(tune), absl::StatusCode::kInvalidArgument, "architecture");
  tune.model.base_channels = 32;
  tune.init_path = ::testing::TempDir() + "/missing.pt";
  EXPECT_STATUS(Train(tune), absl::StatusCode::kNotFound, "missing.pt");
}

// Issue 18: a model from before the three dataset-1 styles were added still fine-tunes. The
// shared styles keep their embedding, each new style starts as the style it was merged into,
// and the null style moves to the end; a (near-)zero learning rate leaves the weights as
// they were, so the grown model's "old" walks as the older model's "elderly", guidance (which
// uses the null row) included.
TEST(TrainerTest, FineTuningGrowsAnOlderModelsStyles) {
  SKIP_WITHOUT_DATA();
  TrainOptions o = SmallRun("grow-base.pt", 1);
  o.batch = 4;
  o.lr = 1e-12;
  o.w_adv = 0;
  ASSERT_OK(Train(o));  // only for the data's normalisation and skeleton
  absl::StatusOr<std::unique_ptr<MotionModel>> base = MotionModel::Load(o.out_path);
  ASSERT_OK(base);
  ModelConfig cfg16 = (*base)->config();
  cfg16.num_styles = 16;
  absl::StatusOr<std::unique_ptr<MotionModel>> old_model =
      MotionModel::CreateRandom(cfg16, (*base)->info().skeleton, (*base)->normalisation(), 11);
  ASSERT_OK(old_model);
  const std::string old_path = ::testing::TempDir() + "/grow-16.pt";
  ASSERT_OK((*old_model)->Save(old_path));

  TrainOptions tune = o;
  tune.init_path = old_path;
  tune.out_path = ::testing::TempDir() + "/grow-19.pt";
  ASSERT_OK(Train(tune));
  absl::StatusOr<std::unique_ptr<MotionModel>> grown = MotionModel::Load(tune.out_path);
  ASSERT_OK(grown);
  ASSERT_EQ((*grown)->info().styles, StyleNames());
  ASSERT_EQ((*old_model)->info().styles.size(), 16u);

  const auto walk = [](MotionModel& m, int style) {
    SampleSpec s;
    s.frames = 32;
    s.seed = 5;
    s.sampler = SamplerKind::kDdim;
    s.steps = 4;
    s.guidance = 2.0f;
    s.content = 0;
    s.style = style;
    return m.Generate(s);
  };
  for (const char* added : {"old", "tired", "masculinity"}) {
    absl::StatusOr<GeneratedMotion> a = walk(**grown, StyleId(added));
    absl::StatusOr<GeneratedMotion> b = walk(**old_model, StyleId(FormerStyle(added)));
    ASSERT_OK(a);
    ASSERT_OK(b);
    double worst = 0;
    for (size_t i = 0; i < a->motion.translations.size(); ++i)
      worst = std::max(worst, (a->motion.translations[i] - b->motion.translations[i]).Norm());
    EXPECT_LT(worst, 0.01) << added;  // cm
  }
  // A kept style is the same style.
  absl::StatusOr<GeneratedMotion> a = walk(**grown, StyleId("sad"));
  absl::StatusOr<GeneratedMotion> b = walk(**old_model, StyleId("sad"));
  ASSERT_OK(a);
  ASSERT_OK(b);
  EXPECT_LT((a->motion.translations.back() - b->motion.translations.back()).Norm(), 0.01);

  // Labels that are not a prefix of ours are another architecture.
  ModelConfig cfg20 = cfg16;
  cfg20.num_styles = 20;
  absl::StatusOr<std::unique_ptr<MotionModel>> bigger =
      MotionModel::CreateRandom(cfg20, (*base)->info().skeleton, (*base)->normalisation(), 11);
  ASSERT_OK(bigger);
  ASSERT_OK((*bigger)->Save(old_path));
  EXPECT_STATUS(Train(tune), absl::StatusCode::kInvalidArgument, "architecture");
}

// Distillation (issue 12): a student of a smoke-trained teacher learns to land on the
// teacher's DDIM samples in one step from x_T (the fixed-batch error is exactly that), its
// file names its teacher, and it attaches to the teacher as the fast sampler.
TEST(TrainerTest, DistillationLearnsTheTeachersSamples) {
  SKIP_WITHOUT_DATA();
  TrainOptions t = SmallRun("distill-teacher.pt", 5);
  ASSERT_OK(Train(t));

  TrainOptions d = t;
  d.teacher_path = t.out_path;
  d.teacher_steps = 4;
  d.distill_pairs = 16;
  d.out_path = ::testing::TempDir() + "/distill-student.pt";
  d.checkpoint_path = "";
  d.steps = 20;
  d.log_every = 10;
  d.checkpoint_every = 10;
  absl::StatusOr<TrainReport> r = Train(d);
  ASSERT_OK(r);
  EXPECT_LT(r->fixed_batch_loss_after, 0.9 * r->fixed_batch_loss_before)
      << r->fixed_batch_loss_before << " -> " << r->fixed_batch_loss_after;
  absl::StatusOr<std::unique_ptr<MotionModel>> teacher = MotionModel::Load(t.out_path);
  absl::StatusOr<std::unique_ptr<MotionModel>> student = MotionModel::Load(d.out_path);
  ASSERT_OK(teacher);
  ASSERT_OK(student);
  EXPECT_EQ((*student)->info().distilled_from, (*teacher)->info().version + " ddim-4");
  EXPECT_TRUE((*teacher)->info().distilled_from.empty());
  ASSERT_OK((*teacher)->AttachStudentFile(d.out_path));
  SampleSpec s;
  s.frames = 32;
  s.sampler = SamplerKind::kFast;
  absl::StatusOr<GeneratedMotion> walk = (*teacher)->Generate(s);
  ASSERT_OK(walk);
  EXPECT_EQ(walk->total_steps, (*teacher)->info().sampling.default_fast_steps);

  // A teacher stopping at a later step (the served DDIM's clean prediction there), a
  // stochastic one (its own draws) or a colder one (its noise scaled) gives other pairs, so
  // the same untrained student starts
  // from another error, and the file says which teacher it learned from.
  struct Variant {
    int last_step;
    double eta, temperature;
    const char* suffix;
  };
  for (const Variant& v : {Variant{50, 0.0, 1.0, " to step 50"}, Variant{0, 1.0, 1.0, " eta 1"},
                           Variant{0, 0.0, 0.85, " temperature 0.85"}}) {
    TrainOptions other = d;
    other.teacher_last_step = v.last_step;
    other.teacher_eta = v.eta;
    other.teacher_temperature = v.temperature;
    other.steps = 2;
    other.out_path = absl::StrCat(::testing::TempDir(), "/distill-student", v.last_step, "-", v.eta, "-",
                                  v.temperature, ".pt");
    absl::StatusOr<TrainReport> o = Train(other);
    ASSERT_OK(o);
    EXPECT_GT(std::abs(o->fixed_batch_loss_before - r->fixed_batch_loss_before), 1e-6 * r->fixed_batch_loss_before)
        << v.suffix << ": " << o->fixed_batch_loss_before << " vs " << r->fixed_batch_loss_before;
    absl::StatusOr<std::unique_ptr<MotionModel>> student = MotionModel::Load(other.out_path);
    ASSERT_OK(student);
    EXPECT_EQ((*student)->info().distilled_from, (*teacher)->info().version + " ddim-4" + v.suffix);
  }

  // The outlier filter: a margin nothing reaches keeps the same pairs (the same start error)
  // and is named in the file; the tightest margin, 1, against a teacher of five steps, whose
  // samples lie far from the real windows, replaces some (another start error).
  {
    TrainOptions wide = d;
    wide.distill_outlier_margin = 1e6;
    wide.steps = 2;
    wide.out_path = ::testing::TempDir() + "/distill-student-wide.pt";
    absl::StatusOr<TrainReport> o = Train(wide);
    ASSERT_OK(o);
    EXPECT_DOUBLE_EQ(o->fixed_batch_loss_before, r->fixed_batch_loss_before);
    absl::StatusOr<std::unique_ptr<MotionModel>> student = MotionModel::Load(wide.out_path);
    ASSERT_OK(student);
    EXPECT_EQ((*student)->info().distilled_from, (*teacher)->info().version + " ddim-4 outliers 1e+06");
    TrainOptions tight = wide;
    tight.distill_outlier_margin = 1;
    tight.out_path = ::testing::TempDir() + "/distill-student-tight.pt";
    absl::StatusOr<TrainReport> t = Train(tight);
    ASSERT_OK(t);
    EXPECT_GT(std::abs(t->fixed_batch_loss_before - r->fixed_batch_loss_before), 1e-6 * r->fixed_batch_loss_before);
  }

  // The spread term (w_spread): its reference walks are made once and kept next to the
  // checkpoint, the loss log measures it, the file names its weight, and it moves the student:
  // the same run without it ends on other weights.
  {
    TrainOptions spread = d;
    spread.w_spread = 1;
    spread.spread_refs = 16;
    spread.steps = 3;
    spread.log_every = 1;
    spread.checkpoint_path = ::testing::TempDir() + "/distill-spread.ckpt";
    spread.out_path = ::testing::TempDir() + "/distill-student-spread.pt";
    spread.loss_log = ::testing::TempDir() + "/distill-spread-loss.csv";
    absl::StatusOr<TrainReport> with = Train(spread);
    ASSERT_OK(with);
    EXPECT_TRUE(std::isfinite(with->last_spread));
    EXPECT_NE(with->last_spread, 0);
    EXPECT_TRUE(std::ifstream(spread.checkpoint_path + ".spread").good());
    std::ifstream log(spread.loss_log);
    std::string header;
    std::getline(log, header);
    EXPECT_TRUE(absl::EndsWith(header, ",vel,spread")) << header;
    absl::StatusOr<std::unique_ptr<MotionModel>> student = MotionModel::Load(spread.out_path);
    ASSERT_OK(student);
    EXPECT_EQ((*student)->info().distilled_from, (*teacher)->info().version + " ddim-4 spread 1 summary");

    TrainOptions without = spread;
    without.w_spread = 0;
    without.loss_log = "";
    without.out_path = ::testing::TempDir() + "/distill-student-no-spread.pt";
    ASSERT_OK(Train(without));
    absl::StatusOr<std::unique_ptr<MotionModel>> plain = MotionModel::Load(without.out_path);
    ASSERT_OK(plain);
    SampleSpec s;
    s.frames = 32;
    s.sampler = SamplerKind::kDdim;
    s.steps = 2;
    s.seed = 3;
    absl::StatusOr<GeneratedMotion> a = (*student)->Generate(s), b = (*plain)->Generate(s);
    ASSERT_OK(a);
    ASSERT_OK(b);
    ASSERT_EQ(a->motion.rotations.size(), b->motion.rotations.size());
    double moved = 0;
    for (size_t i = 0; i < a->motion.rotations.size(); ++i)
      moved = std::max(moved, std::abs(a->motion.rotations[i].w - b->motion.rotations[i].w));
    EXPECT_GT(moved, 1e-6);

    // Measured through the served few-step sampler (the teacher's passes after the student's),
    // the same term trains the student to other weights, and the file says so.
    TrainOptions through = spread;
    through.spread_through = "sampler";
    through.loss_log = "";
    through.out_path = ::testing::TempDir() + "/distill-student-spread-sampler.pt";
    absl::StatusOr<TrainReport> r = Train(through);
    ASSERT_OK(r);
    EXPECT_TRUE(std::isfinite(r->last_spread));
    EXPECT_NE(r->last_spread, with->last_spread);
    absl::StatusOr<std::unique_ptr<MotionModel>> sampled = MotionModel::Load(through.out_path);
    ASSERT_OK(sampled);
    EXPECT_EQ((*sampled)->info().distilled_from, (*teacher)->info().version + " ddim-4 spread 1 summary sampler");
    absl::StatusOr<GeneratedMotion> c = (*sampled)->Generate(s);
    ASSERT_OK(c);
    moved = 0;
    for (size_t i = 0; i < a->motion.rotations.size(); ++i)
      moved = std::max(moved, std::abs(a->motion.rotations[i].w - c->motion.rotations[i].w));
    EXPECT_GT(moved, 1e-6);
  }

  // Resuming reuses the saved pairs (same teacher, same options) and continues.
  d.resume = true;
  d.steps = 22;
  absl::StatusOr<TrainReport> more = Train(d);
  ASSERT_OK(more);
  EXPECT_EQ(more->steps_done, 22);
}

}  // namespace
}  // namespace walkgen
