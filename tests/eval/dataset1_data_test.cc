// The dataset-1 section end to end on the real dataset-1 clips (skips without them), with a
// random tiny model and barely trained classifiers: the report's structure, the cache, the
// style asked for each source style. Not model quality.
#include <filesystem>
#include <algorithm>
#include <string>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "eval/evaluator.h"
#include "tests/eval/data_model.h"
#include "gtest/gtest.h"
#include "motion/dataset.h"
#include "tests/testing/test_util.h"

namespace walkgen::eval {
namespace {

namespace fs = std::filesystem;

TEST(Dataset1DataTest, SmallRunMeasuresTheSourceStylesAndCachesItsClassifiers) {
  SKIP_WITHOUT_DATA();
  const std::string data = walkgen::testing::DataDir();
  if (!fs::is_directory(fs::path(data) / "dataset-1" / "data"))
    GTEST_SKIP() << "no dataset-1 folder under " << data << "; dataset-1 section test skipped";
  walkgen::testing::TempDir dir;
  const std::string model_path = dir / "model.pt";
  ASSERT_OK(SaveRandomModelOnDataSkeleton(data, 3, model_path));
  absl::StatusOr<std::unique_ptr<MotionModel>> model = MotionModel::Load(model_path);
  ASSERT_OK(model);

  EvalOptions o;
  o.data_dir = data;
  o.model_path = model_path;
  o.samplers = {SamplerSetting{SamplerKind::kDdim, 2}};
  o.frames = 32;
  o.dataset1.only = true;
  o.dataset1.classifier_path = dir / "d1.pt";
  o.dataset1.classifier.steps = 4;
  o.dataset1.classifier.batch = 4;
  o.dataset1.samples = 1;
  o.dataset1.max_clips = 15;  // one clip of each style
  std::string log;
  o.log = [&](const std::string& line) { log += line + "\n"; };
  absl::StatusOr<std::string> report = RunEvaluation(o);
  ASSERT_OK(report);
  for (const char* needle :
       {"## Dataset-1 styles (", "5-fold clip-grouped cross-validation over 15 dataset-1 clips", "6 trained, 0 loaded",
        "(15 source styles x 4 contents,",
        "### Accuracy", "| Motions | 15 clips |", "| Style accuracy | ", "| Content accuracy | ", "### By style",
        "| Source style | Asked for | Real (CV) | Real: most taken for | ddim-2 | ddim-2: most taken for |",
        "### By content", "### Style recognised by style and content, ddim-2"})
    EXPECT_NE(report->find(needle), std::string::npos) << needle << "\n" << *report;
  // 5 fold classifiers and the all-clip one, each next to the given path.
  EXPECT_TRUE(fs::exists(dir / "d1.pt"));
  for (int k = 1; k <= 5; ++k) EXPECT_TRUE(fs::exists(dir / absl::StrCat("d1.fold", k, "of5.pt"))) << k;
  // The section is what --dataset1_only reports: no validation-set tables.
  EXPECT_EQ(report->find("Generated vs real validation"), std::string::npos);

  // The style asked for each source style follows the model file's catalogue: old is asked
  // as old when the model has it, else as elderly.
  const std::vector<std::string>& styles = (*model)->info().styles;
  const bool has_old = std::find(styles.begin(), styles.end(), "old") != styles.end();
  ASSERT_NE(log.find("dataset-1: model styles asked: "), std::string::npos) << log;
  EXPECT_EQ(log.find("old -> elderly") != std::string::npos, !has_old) << log;
  EXPECT_NE(report->find(has_old ? "| old | old |" : "| old | elderly |"), std::string::npos) << *report;
  EXPECT_NE(report->find("| giant | giant |"), std::string::npos) << *report;

  // Second run: every classifier from the cache, the same numbers.
  std::string log2;
  o.log = [&](const std::string& line) { log2 += line + "\n"; };
  absl::StatusOr<std::string> again = RunEvaluation(o);
  ASSERT_OK(again);
  EXPECT_NE(again->find("0 trained, 6 loaded"), std::string::npos) << *again;
  auto tables = [](const std::string& s) { return s.substr(s.find("### Accuracy"), s.find("Total evaluation") - s.find("### Accuracy")); };
  EXPECT_EQ(tables(*report), tables(*again));

  // A model with every name of the data index's catalogue (19 once old, tired and
  // masculinity are styles of their own; 16 before): each source style is asked by its own
  // name when that model has it, else by the merged one; the cached classifiers serve it too.
  const std::string wide_path = dir / "wide.pt";
  ASSERT_OK(SaveRandomModelOnDataSkeleton(data, 4, wide_path, static_cast<int>(StyleNames().size())));
  absl::StatusOr<std::unique_ptr<MotionModel>> wide = MotionModel::Load(wide_path);
  ASSERT_OK(wide);
  EvalOptions w = o;
  w.model_path = wide_path;
  absl::StatusOr<std::string> wide_report = RunEvaluation(w);
  ASSERT_OK(wide_report);
  EXPECT_NE(wide_report->find("0 trained, 6 loaded"), std::string::npos) << *wide_report;
  const std::vector<std::string>& wide_styles = (*wide)->info().styles;
  for (const auto& [source, merged] : std::vector<std::pair<std::string, std::string>>{
           {"old", "elderly"}, {"tired", "exhausted"}, {"masculinity", "masculine"}}) {
    const bool own = std::find(wide_styles.begin(), wide_styles.end(), source) != wide_styles.end();
    EXPECT_NE(wide_report->find(absl::StrCat("| ", source, " | ", own ? source : merged, " |")), std::string::npos)
        << *wide_report;
  }

  // Other training settings: the cached files are stale and retrained.
  o.dataset1.classifier.steps = 5;
  absl::StatusOr<std::string> retrained = RunEvaluation(o);
  ASSERT_OK(retrained);
  EXPECT_NE(retrained->find("6 trained, 0 loaded"), std::string::npos) << *retrained;
}

TEST(Dataset1DataTest, NoDataset1ClipsIsAClearError) {
  // A data folder with a few dataset-2 clips and no dataset-1 ones fails naming dataset-1.
  SKIP_WITHOUT_DATA();
  const std::string data = walkgen::testing::DataDir();
  absl::StatusOr<std::vector<ClipInfo>> index = IndexDataset(data);
  ASSERT_OK(index);
  walkgen::testing::TempDir dir;
  const fs::path d2 = fs::path(dir.path()) / "dataset-2" / "data";
  fs::create_directories(d2);
  int linked = 0;
  for (const ClipInfo& c : *index)
    if (c.dataset == 2 && linked < 3) {
      fs::create_symlink(fs::absolute(c.path), d2 / fs::path(c.path).filename());
      ++linked;
    }
  ASSERT_EQ(linked, 3);
  ASSERT_OK(SaveRandomModelOnDataSkeleton(data, 1, dir / "model.pt"));
  EvalOptions o;
  o.data_dir = dir.path();
  o.model_path = dir / "model.pt";
  o.dataset1.only = true;
  EXPECT_STATUS(RunEvaluation(o), absl::StatusCode::kNotFound, "has no dataset-1 clips");
}

}  // namespace
}  // namespace walkgen::eval
