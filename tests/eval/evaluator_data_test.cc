// The whole pipeline on the real clips with a random tiny model and a barely trained
// classifier: checks the report's structure and determinism, not model quality.
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_split.h"
#include "eval/evaluator.h"
#include "tests/eval/data_model.h"
#include "gtest/gtest.h"
#include "motion/dataset.h"
#include "tests/testing/test_util.h"

namespace walkgen::eval {
namespace {

namespace fs = std::filesystem;

TEST(EvaluatorDataTest, SmallRunProducesTheReport) {
  SKIP_WITHOUT_DATA();
  const std::string data = walkgen::testing::DataDir();
  const fs::path dir = fs::temp_directory_path() / ("walkgen_eval_data_test_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  const std::string model_path = (dir / "model.pt").string();
  ASSERT_OK(SaveRandomModelOnDataSkeleton(data, 3, model_path));

  EvalOptions o;
  o.data_dir = data;
  o.model_path = model_path;
  o.classifier_path = (dir / "classifier.pt").string();
  o.classifier.steps = 5;
  o.classifier.batch = 8;
  o.samples_per_condition = 2;
  o.samplers = {SamplerSetting{SamplerKind::kDdim, 2}, SamplerSetting{SamplerKind::kDdim, 1}};
  o.frames = 32;
  o.max_conditions = 2;
  o.sampling.ddim_last_step = 0;  // named in the header
  o.transfer = true;
  o.transfer_clips = 1;
  o.strengths = {0.3f};
  // The dataset-1 section after the validation-set report (its own test is dataset1_data_test.cc).
  o.dataset1.enabled = true;
  o.dataset1.classifier_path = (dir / "classifier-d1.pt").string();
  o.dataset1.classifier.steps = 3;
  o.dataset1.classifier.batch = 4;
  o.dataset1.samples = 1;
  o.dataset1.max_clips = 15;
  absl::StatusOr<std::string> report = RunEvaluation(o);
  ASSERT_OK(report);
  for (const char* needle :
       {"| Style accuracy | ", "| Content accuracy | ", "| Fréchet distance", "| Diversity | ", "| Multimodality | ",
        "| Foot skating: contact frames > 10 cm/s | ", "| Jitter (cm/s^3) | ", "Generated ddim-2", "Generated ddim-1",
        "conditions evaluated (2): walk/normal, walk/active", "## Style transfer (1 validation clips",
        "x 2 seeds, DDIM", "| Seed spread |", "| input (none) | ",
        "## Dataset-1 styles (15 source styles x 4 contents", "| Source style | Asked for | Real (CV) |",
        "## Within-condition spread, three views", "| real validation clips | ",
        "| generated ddim-2, as many per condition as real | ",
        "| Pose statistics, 16 frames | Gait |", "| Set | Turn rate (deg/s) | Ground speed (cm/s) | Cadence (steps/s) |",
        "- DDIM eta: 1 (the model's default); temperature 0.85 (fast: 1, transfers: 1)",
        "- sampling rules measured instead of the model's: DDIM's last step 0"})
    EXPECT_NE(report->find(needle), std::string::npos) << needle << "\n" << *report;
  {
    // FD on the real clips' condition mix: a number for each sampler column, not "n/a".
    const size_t row = report->find("| Fréchet distance, the real clips' condition mix | ");
    ASSERT_NE(row, std::string::npos) << *report;
    const std::string line = report->substr(row, report->find('\n', row) - row);
    const std::vector<std::string> cells = absl::StrSplit(line.substr(2, line.size() - 4), " | ");
    ASSERT_EQ(cells.size(), 5u) << line;  // metric, real, two samplers, target
    EXPECT_GT(std::atof(cells[2].c_str()), 0.0) << line;
    EXPECT_GT(std::atof(cells[3].c_str()), 0.0) << line;
  }
  {
    // Feet, jitter and knees per style and per content: measured numbers for real and for
    // each sampler, one row per validation style and content.
    for (const char* name : {"| normal | ", "| active | ", "| walk | "}) {
      const size_t table = report->find("### Feet, jitter and knees by style and by content");
      ASSERT_NE(table, std::string::npos) << *report;
      const size_t row = report->find(name, table);
      ASSERT_NE(row, std::string::npos) << name << *report;
      const std::string line = report->substr(row, report->find('\n', row) - row);
      const std::vector<std::string> cells = absl::StrSplit(line.substr(2, line.size() - 4), " | ");
      ASSERT_EQ(cells.size(), 4u) << line;  // group, real, two samplers
      for (size_t c = 1; c < cells.size(); ++c) {
        const std::vector<std::string> parts = absl::StrSplit(cells[c], " / ");
        ASSERT_EQ(parts.size(), 3u) << line;
        EXPECT_GT(std::atof(parts[1].c_str()), 0.0) << "jitter: " << line;
        EXPECT_GT(std::atof(parts[2].c_str()), 0.0) << "knee range: " << line;
      }
    }
  }
  {
    // The farthest samples of each set, farthest first, each with the seed that makes it
    // again: the evaluator's own per-sample seed.
    const size_t table = report->find("### The samples farthest from the real clips");
    ASSERT_NE(table, std::string::npos) << *report;
    for (const char* set : {"| ddim-2 | ", "| ddim-1 | "}) {
      double last = 1e300;
      int rows = 0;
      for (size_t row = report->find(set, table); row != std::string::npos && row < report->find("\n## ", table);
           row = report->find(set, row + 1)) {
        const std::string line = report->substr(row, report->find('\n', row) - row);
        const std::vector<std::string> cells = absl::StrSplit(line.substr(2, line.size() - 4), " | ");
        ASSERT_EQ(cells.size(), 6u) << line;
        const std::vector<std::string> cond = absl::StrSplit(cells[1], '/');
        ASSERT_EQ(cond.size(), 2u) << line;
        const int k = std::atoi(cells[2].c_str());
        EXPECT_EQ(cells[3], std::to_string(SampleSeed(o.seed, ContentId(cond[0]), StyleId(cond[1]), k))) << line;
        const double d = std::atof(cells[4].c_str());
        EXPECT_GT(d, 0.0) << line;
        EXPECT_LE(d, last) << line;
        last = d;
        ++rows;
      }
      EXPECT_EQ(rows, 3) << set << *report;
    }
  }
  {
    // The like-for-like floor of the first Fréchet row: a measured, positive number.
    const std::string needle = "the real training windows themselves measure ";
    const size_t at = report->find(needle);
    ASSERT_NE(at, std::string::npos) << *report;
    EXPECT_GT(std::atof(report->c_str() + at + needle.size()), 0.0) << report->substr(at, 120);
  }
  {
    // Two seeds of the same transfer differ: the seed-spread cell is positive. The realism
    // cells follow: an FD, its ratios to the plain samples', to plain samples of the
    // transfers' own conditions, and to those as long as the transfers, and the jitter, all
    // measured.
    const size_t row = report->find("| 0.30 | ");
    ASSERT_NE(row, std::string::npos) << *report;
    const std::string line = report->substr(row, report->find('\n', row) - row);
    const std::vector<std::string> cells = absl::StrSplit(line.substr(2, line.size() - 4), " | ");
    ASSERT_EQ(cells.size(), 16u) << line;
    EXPECT_GT(std::atof(cells[3].c_str()), 0.0) << "deviation along the path: " << line;
    EXPECT_EQ(cells[4], "1.00x") << "length (the input's, without own pace): " << line;
    EXPECT_GT(std::atof(cells[8].c_str()), 0.0) << "seed spread: " << line;
    EXPECT_GT(std::atof(cells[9].c_str()), 0.0) << "FD: " << line;
    EXPECT_TRUE(absl::EndsWith(cells[10], "x")) << "FD / plain: " << line;
    EXPECT_TRUE(absl::EndsWith(cells[11], "x")) << "FD / plain, same conditions: " << line;
    EXPECT_GT(std::atof(cells[11].c_str()), 0.0) << "FD / plain, same conditions: " << line;
    EXPECT_TRUE(absl::EndsWith(cells[12], "x")) << "FD / plain, same conditions and length: " << line;
    EXPECT_GT(std::atof(cells[12].c_str()), 0.0) << "FD / plain, same conditions and length: " << line;
    EXPECT_GT(std::atof(cells[13].c_str()), 0.0) << "jitter: " << line;
    EXPECT_NE(report->find("| FD | FD / plain | FD / plain, same conditions | FD / plain, same conditions and length | "
                           "Jitter (cm/s^3) |"),
              std::string::npos)
        << *report;
    EXPECT_NE(report->find("exactly the transfers' (content, target style) conditions, one per transfer (FD "),
              std::string::npos)
        << *report;
  }
  EXPECT_TRUE(fs::exists(o.classifier_path));

  // Same options, cached classifier: the same report apart from the timing lines.
  absl::StatusOr<std::string> again = RunEvaluation(o);
  ASSERT_OK(again);
  auto strip = [](const std::string& s) {
    std::string out;
    size_t pos = 0;
    while (pos < s.size()) {
      size_t end = s.find('\n', pos);
      if (end == std::string::npos) end = s.size();
      const std::string line = s.substr(pos, end - pos);
      if (line.find(" samples in ") == std::string::npos && line.find("evaluation time") == std::string::npos &&
          line.find(" loaded from cache, ") == std::string::npos)
        out += line + "\n";
      pos = end + 1;
    }
    return out;
  };
  EXPECT_EQ(strip(*report), strip(*again));
  fs::remove_all(dir);
}


TEST(EvaluatorDataTest, AllPairsLeavesOutStylesTheModelHasNoNameFor) {
  // The 16-style random model against a data index that may name more styles (old, tired,
  // masculinity of their own): --all_pairs generates what the model has and names the rest.
  SKIP_WITHOUT_DATA();
  const std::string data = walkgen::testing::DataDir();
  walkgen::testing::TempDir dir;
  ASSERT_OK(SaveRandomModelOnDataSkeleton(data, 5, dir / "model.pt", 16));
  EvalOptions o;
  o.data_dir = data;
  o.model_path = dir / "model.pt";
  o.classifier_path = dir / "classifier.pt";
  o.classifier.steps = 3;
  o.classifier.batch = 4;
  o.samples_per_condition = 1;
  o.samplers = {SamplerSetting{SamplerKind::kDdim, 1}};
  o.frames = 32;
  o.all_pairs = true;
  absl::StatusOr<std::string> report = RunEvaluation(o);
  ASSERT_OK(report);
  EXPECT_NE(report->find("## Conditions without validation clips"), std::string::npos) << *report;
  const bool more_styles = StyleNames().size() > 16;
  EXPECT_EQ(report->find("Not in the model's catalogue, so not generated: ") != std::string::npos, more_styles)
      << *report;
  if (more_styles) {
    EXPECT_NE(report->find("walk/old"), std::string::npos) << *report;
  }
}

}  // namespace
}  // namespace walkgen::eval
