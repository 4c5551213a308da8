// walkgen-sample end to end: a walk written at a chosen temperature, bad values refused with
// the flag named and exit status 1.
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>

#include "diffusion/motion_model.h"
#include "gtest/gtest.h"
#include "tests/testing/random_model.h"
#include "tests/testing/skeletons.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

namespace fs = std::filesystem;

class SampleToolTest : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!fs::exists(Tool())) GTEST_SKIP() << "walkgen-sample not built";
    dir_ = fs::temp_directory_path() / ("walkgen_sample_tool_test_" + std::to_string(::getpid()));
    fs::create_directories(dir_);
    const Skeleton sk = testing::SyntheticSkeleton();
    absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
    ASSERT_OK(spec);
    auto model = MotionModel::CreateRandom(testing::TinyConfig(), sk, testing::UnitStats(spec->Dim()), 1);
    ASSERT_OK(model);
    model_ = (dir_ / "model.pt").string();
    ASSERT_OK((*model)->Save(model_));
  }
  void TearDown() override { fs::remove_all(dir_); }

  static std::string Tool() { return std::string(WALKGEN_BINARY_DIR) + "/tools/walkgen-sample"; }
  // Exit status of walkgen-sample with `args` (after a model and a short DDIM walk), its
  // stdout + stderr in *out.
  int Run(const std::string& args, const std::string& bvh, std::string* out) {
    const std::string cmd = Tool() + " --model " + model_ + " --content 0 --style 1 --frames 24 --seed 3 " +
                            "--sampler ddim --steps 3 --threads 1 -o " + (dir_ / bvh).string() + " " + args;
    return testing::RunCommand(cmd, out);
  }
  std::string Read(const std::string& bvh) const {
    std::ifstream in(dir_ / bvh);
    std::stringstream s;
    s << in.rdbuf();
    return s.str();
  }

  fs::path dir_;
  std::string model_;
};

TEST_F(SampleToolTest, TheTemperatureReachesTheWalk) {
  std::string out;
  ASSERT_EQ(Run("--temperature 1", "hot.bvh", &out), 0) << out;
  ASSERT_EQ(Run("--temperature 0.3", "cool.bvh", &out), 0) << out;
  ASSERT_EQ(Run("--temperature 0.3", "cool_again.bvh", &out), 0) << out;
  EXPECT_NE(out.find("24 frames"), std::string::npos) << out;
  EXPECT_FALSE(Read("cool.bvh").empty());
  EXPECT_NE(Read("hot.bvh"), Read("cool.bvh"));
  EXPECT_EQ(Read("cool.bvh"), Read("cool_again.bvh")) << "one seed, one walk";
}

TEST_F(SampleToolTest, BadTemperaturesAreRefusedWithTheFlagNamed) {
  for (const char* bad : {"0", "0.001", "1.5", "1e308", "nan", "-inf"}) {
    std::string out;
    EXPECT_EQ(Run(std::string("--temperature ") + bad, "bad.bvh", &out), 1) << bad << ": " << out;
    EXPECT_NE(out.find("--temperature"), std::string::npos) << bad << ": " << out;
    EXPECT_FALSE(fs::exists(dir_ / "bad.bvh")) << bad;
  }
}

// Either precision gives the walk its seed asks for; only rounding separates them.
TEST_F(SampleToolTest, PrecisionIsAFlagAndBadValuesAreRefused) {
  std::string out;
  ASSERT_EQ(Run("--precision fp32", "fp32.bvh", &out), 0) << out;
  ASSERT_EQ(Run("", "default.bvh", &out), 0) << out;  // auto
  if (CpuHasNativeBf16()) {
    ASSERT_EQ(Run("--precision bf16", "bf16.bvh", &out), 0) << out;
    EXPECT_FALSE(Read("bf16.bvh").empty());
    EXPECT_NE(Read("fp32.bvh"), Read("bf16.bvh"));
    EXPECT_EQ(Read("default.bvh"), Read("bf16.bvh"));
  } else {
    EXPECT_EQ(Read("default.bvh"), Read("fp32.bvh"));
    EXPECT_EQ(Run("--precision bf16", "bf16.bvh", &out), 1) << out;
    EXPECT_NE(out.find("--precision: bf16 needs a CPU with AVX512-BF16"), std::string::npos) << out;
  }
  EXPECT_EQ(Run("--precision fp16", "bad.bvh", &out), 1) << out;
  EXPECT_NE(out.find("--precision: must be auto, fp32 or bf16"), std::string::npos) << out;
  EXPECT_FALSE(fs::exists(dir_ / "bad.bvh"));
}

}  // namespace
}  // namespace walkgen
