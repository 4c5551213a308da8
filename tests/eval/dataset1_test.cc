// The dataset-1 section's pieces that need no data: the clip-grouped folds, which model style
// is asked for a dataset-1 source style, and the confusion summary.
#include "eval/dataset1.h"

#include <algorithm>
#include <map>
#include <set>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "gtest/gtest.h"
#include "tests/testing/test_util.h"

namespace walkgen::eval {
namespace {

// Dataset-1's shape: 15 styles x 5 clips (walk x2, walk-back, walk-left, walk-right).
void Dataset1Like(std::vector<std::string>* names, std::vector<int>* strata) {
  const char* contents[] = {"walk-back", "walk-left", "walk-right", "walk", "walk"};
  for (int s = 0; s < 15; ++s)
    for (int c = 0; c < 5; ++c) {
      names->push_back(absl::StrCat("dataset-1_", contents[c], "_style", s, "_00", c == 4 ? 2 : 1));
      strata->push_back(s);
    }
}

TEST(ClipGroupedFoldsTest, EveryClipInExactlyOneTestFoldAndNeverOnBothSides) {
  std::vector<std::string> names;
  std::vector<int> strata;
  Dataset1Like(&names, &strata);
  for (int folds : {2, 5, 7, 75}) {
    absl::StatusOr<std::vector<int>> fold_of = ClipGroupedFolds(names, strata, folds, 1);
    ASSERT_OK(fold_of);
    ASSERT_EQ(fold_of->size(), names.size());
    std::vector<int> times_tested(names.size(), 0);
    for (int k = 0; k < folds; ++k) {
      const FoldSplit split = FoldPools(*fold_of, k);
      EXPECT_FALSE(split.test.empty()) << "fold " << k << " of " << folds;
      EXPECT_EQ(split.train.size() + split.test.size(), names.size());
      const std::set<int> train(split.train.begin(), split.train.end());
      for (int p : split.test) {
        EXPECT_EQ(train.count(p), 0u) << names[p] << " is on both sides of fold " << k;
        ++times_tested[p];
      }
      // Stratified: at most ceil(5 / folds) clips of a style in a test fold.
      std::map<int, int> per_style;
      for (int p : split.test) ++per_style[strata[p]];
      for (const auto& [s, n] : per_style) EXPECT_LE(n, (5 + folds - 1) / folds) << "style " << s;
    }
    for (size_t p = 0; p < names.size(); ++p) EXPECT_EQ(times_tested[p], 1) << names[p];
    // Sizes differ by at most one.
    std::map<int, int> sizes;
    for (int f : *fold_of) ++sizes[f];
    int lo = 1 << 30, hi = 0;
    for (const auto& [f, n] : sizes) lo = std::min(lo, n), hi = std::max(hi, n);
    EXPECT_LE(hi - lo, 1) << folds << " folds";
  }
}

TEST(ClipGroupedFoldsTest, FiveFoldsOfDataset1HoldOneClipOfEachStyle) {
  std::vector<std::string> names;
  std::vector<int> strata;
  Dataset1Like(&names, &strata);
  absl::StatusOr<std::vector<int>> fold_of = ClipGroupedFolds(names, strata, 5, 1);
  ASSERT_OK(fold_of);
  for (int k = 0; k < 5; ++k) {
    const FoldSplit split = FoldPools(*fold_of, k);
    std::set<int> styles;
    for (int p : split.test) styles.insert(strata[p]);
    EXPECT_EQ(split.test.size(), 15u);
    EXPECT_EQ(styles.size(), 15u);
  }
}

TEST(ClipGroupedFoldsTest, DeterministicOrderFreeAndSeeded) {
  std::vector<std::string> names;
  std::vector<int> strata;
  Dataset1Like(&names, &strata);
  const absl::StatusOr<std::vector<int>> a = ClipGroupedFolds(names, strata, 5, 1);
  const absl::StatusOr<std::vector<int>> b = ClipGroupedFolds(names, strata, 5, 1);
  ASSERT_OK(a);
  ASSERT_OK(b);
  EXPECT_EQ(*a, *b);
  // The same clips listed in another order get the same folds.
  std::vector<std::string> rnames(names.rbegin(), names.rend());
  std::vector<int> rstrata(strata.rbegin(), strata.rend());
  const absl::StatusOr<std::vector<int>> r = ClipGroupedFolds(rnames, rstrata, 5, 1);
  ASSERT_OK(r);
  for (size_t i = 0; i < names.size(); ++i) EXPECT_EQ((*r)[names.size() - 1 - i], (*a)[i]) << names[i];
  // Another seed deals differently (and still validly).
  const absl::StatusOr<std::vector<int>> other = ClipGroupedFolds(names, strata, 5, 2);
  ASSERT_OK(other);
  EXPECT_NE(*other, *a);
}

TEST(ClipGroupedFoldsTest, BadInput) {
  std::vector<std::string> names = {"a", "b", "c"};
  EXPECT_STATUS(ClipGroupedFolds(names, {0, 0, 1}, 1, 1), absl::StatusCode::kInvalidArgument, "2 to 3 folds");
  EXPECT_STATUS(ClipGroupedFolds(names, {0, 0, 1}, 4, 1), absl::StatusCode::kInvalidArgument, "2 to 3 folds");
  EXPECT_STATUS(ClipGroupedFolds(names, {0, 0}, 2, 1), absl::StatusCode::kInvalidArgument, "one stratum per clip");
  EXPECT_STATUS(ClipGroupedFolds({"a", "a", "b"}, {0, 0, 1}, 2, 1), absl::StatusCode::kInvalidArgument, "repeats");
}

// The shipped model's 16 names, and the 19 of a model that adds dataset-1's own three.
const std::vector<std::string> kStyles16 = {"normal", "active", "elderly", "exhausted", "feminine", "masculine",
                                            "youthful", "happy", "sad", "angry", "proud", "not-confident",
                                            "childish", "musical", "giant", "chimpira"};
std::vector<std::string> Styles19() {
  std::vector<std::string> s = kStyles16;
  for (const char* n : {"old", "tired", "masculinity"}) s.push_back(n);
  return s;
}

TEST(ResolveModelStyleTest, SourceNameWhenPresentElseMergedName) {
  for (const auto& [source, merged] : std::vector<std::pair<std::string, std::string>>{
           {"old", "elderly"}, {"tired", "exhausted"}, {"masculinity", "masculine"}}) {
    // Whatever the data index calls it (the merged name before issue 18, the source name after).
    for (const std::string& catalogue : {merged, source}) {
      const std::vector<std::string> fallbacks = Dataset1StyleFallbacks(source, catalogue);
      absl::StatusOr<ModelStyleChoice> in16 = ResolveModelStyle(source, fallbacks, kStyles16);
      ASSERT_OK(in16);
      EXPECT_EQ(in16->asked, merged);
      EXPECT_EQ(kStyles16[in16->model_style], merged);
      EXPECT_TRUE(in16->fallback);
      absl::StatusOr<ModelStyleChoice> in19 = ResolveModelStyle(source, fallbacks, Styles19());
      ASSERT_OK(in19);
      EXPECT_EQ(in19->asked, source);
      EXPECT_EQ(Styles19()[in19->model_style], source);
      EXPECT_GE(in19->model_style, 16);
      EXPECT_FALSE(in19->fallback);
    }
  }
  // A style both datasets name alike is asked by its own name in either model.
  absl::StatusOr<ModelStyleChoice> giant = ResolveModelStyle("giant", Dataset1StyleFallbacks("giant", "giant"), kStyles16);
  ASSERT_OK(giant);
  EXPECT_EQ(giant->asked, "giant");
  EXPECT_EQ(giant->model_style, 14);
  EXPECT_FALSE(giant->fallback);
}

TEST(ResolveModelStyleTest, UnknownStyleIsAClearError) {
  EXPECT_STATUS(ResolveModelStyle("zombie", Dataset1StyleFallbacks("zombie", "zombie"), kStyles16),
                absl::StatusCode::kNotFound, "dataset-1 style 'zombie': the model has no style named zombie (its styles: normal");
  // A model without the merged name either says both names it tried.
  const std::vector<std::string> no_elderly = {"normal", "happy"};
  EXPECT_STATUS(ResolveModelStyle("old", Dataset1StyleFallbacks("old", "old"), no_elderly), absl::StatusCode::kNotFound,
                "no style named old or elderly");
}

TEST(Dataset1StyleFallbacksTest, NoSourceNameNoRepeats) {
  EXPECT_EQ(Dataset1StyleFallbacks("old", "elderly"), std::vector<std::string>{"elderly"});
  EXPECT_EQ(Dataset1StyleFallbacks("old", "old"), std::vector<std::string>{"elderly"});
  EXPECT_TRUE(Dataset1StyleFallbacks("happy", "happy").empty());
  EXPECT_EQ(Dataset1StyleFallbacks("x", "y"), std::vector<std::string>{"y"});
}

TEST(MostTakenForTest, MostFrequentWrongAnswer) {
  const std::vector<std::string> names = {"a", "b", "c"};
  const std::vector<int> truth = {0, 0, 0, 0, 1, 1};
  const std::vector<int> pred = {0, 2, 2, 1, 1, 1};
  EXPECT_EQ(MostTakenFor(truth, pred, 0, names), "c (2)");
  EXPECT_EQ(MostTakenFor(truth, pred, 1, names), "-");
  EXPECT_EQ(MostTakenFor(truth, pred, 2, names), "-");
  EXPECT_EQ(MostTakenFor({0, 0}, {1, 2}, 0, names), "b (1)");  // a tie goes to the lower id
}

}  // namespace
}  // namespace walkgen::eval
