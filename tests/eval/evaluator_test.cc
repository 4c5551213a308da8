// The evaluation pipeline's and walkgen-eval's error paths; none needs the dataset.
#include "eval/evaluator.h"

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <string>
#include <utility>
#include <vector>

#include "absl/strings/match.h"
#include "gtest/gtest.h"
#include "tests/testing/random_model.h"
#include "tests/testing/skeletons.h"
#include "tests/testing/test_util.h"

namespace walkgen::eval {
namespace {

namespace fs = std::filesystem;

class EvaluatorErrorsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("walkgen_eval_test_" + std::to_string(::getpid()));
    fs::create_directories(dir_ / "empty");
    const Skeleton sk = walkgen::testing::SyntheticSkeleton();
    absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
    ASSERT_OK(spec);
    auto model = MotionModel::CreateRandom(walkgen::testing::TinyConfig(), sk, walkgen::testing::UnitStats(spec->Dim()), 1);
    ASSERT_OK(model);
    model_path_ = (dir_ / "model.pt").string();
    ASSERT_OK((*model)->Save(model_path_));
    options_.model_path = model_path_;
    options_.data_dir = (dir_ / "empty").string();
    options_.classifier_path = (dir_ / "classifier.pt").string();
  }
  void TearDown() override { fs::remove_all(dir_); }

  fs::path dir_;
  std::string model_path_;
  EvalOptions options_;
};

TEST_F(EvaluatorErrorsTest, MissingModel) {
  options_.model_path = (dir_ / "nope.pt").string();
  EXPECT_STATUS(RunEvaluation(options_), absl::StatusCode::kNotFound, "cannot be opened");
}

TEST_F(EvaluatorErrorsTest, CorruptModel) {
  const std::string bad = (dir_ / "bad.pt").string();
  {
    std::ifstream in(model_path_, std::ios::binary);
    std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    std::ofstream out(bad, std::ios::binary);
    out << bytes.substr(0, bytes.size() / 2);  // truncated
  }
  options_.model_path = bad;
  EXPECT_STATUS(RunEvaluation(options_), absl::StatusCode::kInvalidArgument, "truncated, corrupt");
}

TEST_F(EvaluatorErrorsTest, MissingAndEmptyDataFolder) {
  EXPECT_STATUS(RunEvaluation(options_), absl::StatusCode::kNotFound, "holds no");
  options_.data_dir = (dir_ / "missing").string();
  EXPECT_STATUS(RunEvaluation(options_), absl::StatusCode::kNotFound, "does not exist");
}

TEST_F(EvaluatorErrorsTest, BadOptions) {
  EvalOptions o = options_;
  o.samples_per_condition = 0;
  EXPECT_STATUS(RunEvaluation(o), absl::StatusCode::kInvalidArgument, "n:");
  o = options_;
  o.frames = 5;
  EXPECT_STATUS(RunEvaluation(o), absl::StatusCode::kInvalidArgument, "frames: 5");
  o = options_;
  o.samplers = {SamplerSetting{SamplerKind::kDdpm, 7}};
  EXPECT_STATUS(RunEvaluation(o), absl::StatusCode::kInvalidArgument, "DDPM runs all");
  o = options_;
  o.strengths = {0.0f};
  EXPECT_STATUS(RunEvaluation(o), absl::StatusCode::kInvalidArgument, "strengths");
  o = options_;
  o.transfer = true;
  o.transfer_seeds = 0;
  EXPECT_STATUS(RunEvaluation(o), absl::StatusCode::kInvalidArgument, "transfer_seeds");
  for (double sigma : {-0.5, 31.0, std::nan("")}) {
    o = options_;
    o.decode.smooth_sigma = sigma;
    EXPECT_STATUS(RunEvaluation(o), absl::StatusCode::kInvalidArgument, "smooth_sigma");
  }
  // Sampling rules to measure: refused when the model is loaded, before the data.
  const std::vector<std::pair<std::string, std::function<void(SamplingOverrides*)>>> rules = {
      {"ddim_last_step", [](SamplingOverrides* s) { s->ddim_last_step = -1; }},
      {"fast_last_step", [](SamplingOverrides* s) { s->fast_last_step = 1000; }},
      {"transfer_ddim_last_step", [](SamplingOverrides* s) { s->transfer_ddim_last_step = -3; }},
      {"fast_refine_from", [](SamplingOverrides* s) { s->fast_refine_from = 0.0; }},
      {"fast_eta", [](SamplingOverrides* s) { s->fast_eta = 1e308; }},
      {"fast_eta", [](SamplingOverrides* s) { s->fast_eta = std::nan(""); }},
      {"fast_noise_mean_scale", [](SamplingOverrides* s) { s->fast_noise_mean = 1.5; }},
      {"fast_noise_mean_scale", [](SamplingOverrides* s) { s->fast_noise_mean = std::nan(""); }},
      {"temperature", [](SamplingOverrides* s) { s->temperature = 1.5; }},
      {"temperature", [](SamplingOverrides* s) { s->temperature = -std::numeric_limits<double>::infinity(); }},
      {"transfer_temperature", [](SamplingOverrides* s) { s->transfer_temperature = 0; }},
      {"transfer_temperature", [](SamplingOverrides* s) { s->transfer_temperature = 1e308; }},
  };
  for (const auto& [field, set] : rules) {
    o = options_;
    set(&o.sampling);
    EXPECT_STATUS(RunEvaluation(o), absl::StatusCode::kInvalidArgument, field + ":");
  }
  o = options_;
  o.decode.foot_lock.threshold = 1.5;
  EXPECT_STATUS(RunEvaluation(o), absl::StatusCode::kInvalidArgument, "foot lock threshold");
  o.decode.lock_feet = false;  // not decoding with it: the options do not matter (the run
                               // then fails later, on the empty data folder)
  EXPECT_FALSE(absl::StrContains(RunEvaluation(o).status().message(), "foot lock"));
}

TEST(SamplerLabelTest, Labels) {
  EXPECT_EQ(SamplerLabel({SamplerKind::kDdpm, 0}, 100), "ddpm-100");
  EXPECT_EQ(SamplerLabel({SamplerKind::kDdim, 0}, 100), "ddim-20");
  EXPECT_EQ(SamplerLabel({SamplerKind::kDdim, 5}, 100), "ddim-5");
}

// Runs the tool and returns its exit status, with stdout + stderr in *output.
int RunTool(const std::string& args, std::string* output) {
  return walkgen::testing::RunCommand(std::string(WALKGEN_BINARY_DIR) + "/eval/walkgen-eval " + args, output);
}

TEST(EvalToolTest, ClearMessagesAndExitCodeOne) {
  if (!fs::exists(std::string(WALKGEN_BINARY_DIR) + "/eval/walkgen-eval")) GTEST_SKIP() << "walkgen-eval not built";
  std::string out;
  EXPECT_EQ(RunTool("--model /nonexistent/model.pt", &out), 1);
  EXPECT_NE(out.find("walkgen-eval: model file '/nonexistent/model.pt' cannot be opened"), std::string::npos) << out;
  out.clear();
  EXPECT_EQ(RunTool("--sampler euler", &out), 1);
  EXPECT_NE(out.find("--sampler: 'euler' is not ddpm, ddim or fast"), std::string::npos) << out;
  out.clear();
  EXPECT_EQ(RunTool("--sampler ddpm,ddim --steps 100,20,5", &out), 1);
  EXPECT_NE(out.find("--steps"), std::string::npos) << out;
  out.clear();
  EXPECT_EQ(RunTool("--fast_eta much", &out), 1);
  EXPECT_NE(out.find("fast_eta"), std::string::npos) << out;
  out.clear();
  EXPECT_EQ(RunTool("--precision fp16", &out), 1);
  EXPECT_NE(out.find("walkgen-eval: --precision: must be auto, fp32 or bf16, got \"fp16\""), std::string::npos) << out;
}

}  // namespace
}  // namespace walkgen::eval
