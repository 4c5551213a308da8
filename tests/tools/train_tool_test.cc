// walkgen-train's command line as a user meets it: a bad distillation setting is refused
// before any data is read, with the option named, exit status 1, and no model file written.
#include <unistd.h>

#include <filesystem>
#include <string>

#include "gtest/gtest.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

namespace fs = std::filesystem;

std::string Tool() { return std::string(WALKGEN_BINARY_DIR) + "/tools/walkgen-train"; }

TEST(TrainToolTest, BadDistillationSettingsExitOneNamingThem) {
  if (!fs::exists(Tool())) GTEST_SKIP() << "walkgen-train not built";
  const fs::path dir = fs::temp_directory_path() / ("walkgen_train_tool_test_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  const std::string out_path = (dir / "student.pt").string();
  struct Bad {
    const char* flag;
    const char* value;
  };
  for (const Bad& b : {Bad{"distill_outlier_margin", "0.1"}, Bad{"distill_outlier_margin", "-1"},
                       Bad{"distill_outlier_margin", "nan"}, Bad{"distill_outlier_margin", "1e308"},
                       Bad{"distill_outlier_margin", "abc"}, Bad{"teacher_temperature", "0"},
                       Bad{"teacher_temperature", "inf"}, Bad{"distill_start_share", "2"}}) {
    // The data and teacher need not exist: the options are checked first.
    const std::string cmd = Tool() + " --data " + (dir / "no-data").string() + " --teacher " +
                            (dir / "no-teacher.pt").string() + " --out " + out_path + " --" + b.flag +
                            " " + b.value;
    std::string out;
    EXPECT_EQ(testing::RunCommand(cmd, &out), 1) << b.flag << "=" << b.value << ": " << out;
    EXPECT_NE(out.find(b.flag), std::string::npos) << b.flag << "=" << b.value << ": " << out;
    EXPECT_FALSE(fs::exists(out_path)) << b.flag << "=" << b.value;
  }
  fs::remove_all(dir);
}

}  // namespace
}  // namespace walkgen
