#include "diffusion/outliers.h"

#include <cmath>
#include <limits>
#include <vector>

#include "gtest/gtest.h"

namespace walkgen {
namespace {

// Two styles of 3-channel rows: style 0 around 0, style 1 around 5, ten rows each, with a
// third channel that never varies (a flag the data holds constant).
struct Rows {
  std::vector<float> values;
  std::vector<int> styles;
  void Add(int style, float a, float b) {
    values.insert(values.end(), {a, b, 1.0f});
    styles.push_back(style);
  }
};

Rows TwoStyles() {
  Rows r;
  for (int i = 0; i < 10; ++i) {
    const float d = static_cast<float>(i - 4.5) / 4.5f;  // -1 .. 1
    r.Add(0, d, -d);
    r.Add(1, 5 + d, 5 + d * 0.5f);
  }
  return r;
}

TEST(StyleOutlierReference, EveryRealRowLiesWithinItsStylesFarthest) {
  const Rows r = TwoStyles();
  const StyleOutlierReference ref(3, 2, r.values, r.styles);
  for (int s = 0; s <= 2; ++s) ASSERT_GT(ref.Limit(s), 0) << s;
  for (size_t i = 0; i < r.styles.size(); ++i) {
    const absl::Span<const float> row(r.values.data() + 3 * i, 3);
    EXPECT_LE(ref.Ratio(row, r.styles[i]), 1.0 + 1e-9) << i;
    EXPECT_LE(ref.Ratio(row, 2), 1.0 + 1e-9) << i;  // the null style pools both
  }
  // Some row is the farthest: the limit is reached, not just bounded.
  double farthest = 0;
  for (size_t i = 0; i < 10; ++i) farthest = std::max(farthest, ref.Ratio({r.values.data() + 6 * i, 3}, 0));
  EXPECT_NEAR(farthest, 1.0, 1e-9);
}

TEST(StyleOutlierReference, ARowOfAnotherStylesMannerIsFarBeyond) {
  const Rows r = TwoStyles();
  const StyleOutlierReference ref(3, 2, r.values, r.styles);
  const std::vector<float> like1 = {5.0f, 5.0f, 1.0f};
  EXPECT_LT(ref.Ratio(like1, 1), 0.5);
  EXPECT_GT(ref.Ratio(like1, 0), 3.0);
  const std::vector<float> mean0 = {0.0f, 0.0f, 1.0f};
  EXPECT_NEAR(ref.Distance(mean0, 0), 0.0, 1e-6);
}

// A sample in another style's manner, measured by how much nearer that style's mean is.
TEST(StyleOutlierReference, LeaningToAnotherStyleIsMeasuredAgainstTheRealWindows) {
  const Rows r = TwoStyles();
  const StyleOutlierReference ref(3, 2, r.values, r.styles);
  for (size_t i = 0; i < r.styles.size(); ++i) {
    const absl::Span<const float> row(r.values.data() + 3 * i, 3);
    EXPECT_LE(ref.StyleRatio(row, r.styles[i]), 1.0 + 1e-9) << i;
    EXPECT_LT(ref.Confusion(row, r.styles[i]), 1.0) << i;  // the two styles lie apart
  }
  // Halfway to style 1, then at its mean, labelled style 0: the lean grows past every real
  // style-0 window's.
  const std::vector<float> halfway = {2.5f, 2.5f, 1.0f}, like1 = {5.0f, 5.0f, 1.0f};
  EXPECT_GT(ref.Confusion(like1, 0), ref.Confusion(halfway, 0));
  EXPECT_GT(ref.StyleRatio(like1, 0), 1.0);
  EXPECT_LT(ref.StyleRatio(like1, 1), 1e-6);
  // The null style has no other style to lean to.
  EXPECT_EQ(ref.Confusion(like1, 2), 0);
  EXPECT_EQ(ref.StyleRatio(like1, 2), 0);
  const std::vector<float> bad = {std::numeric_limits<float>::quiet_NaN(), 0, 1};
  EXPECT_FALSE(ref.StyleRatio(bad, 0) <= 1e6);
}

TEST(StyleOutlierReference, OneStyleHasNothingToLeanTo) {
  Rows r;
  for (int i = 0; i < 10; ++i) r.Add(0, static_cast<float>(i), 0);
  const StyleOutlierReference ref(3, 1, r.values, r.styles);
  EXPECT_GT(ref.Limit(0), 0);
  EXPECT_EQ(ref.Confusion(std::vector<float>{100, 100, 1}, 0), 0);
  EXPECT_EQ(ref.StyleRatio(std::vector<float>{100, 100, 1}, 0), 0);
}

TEST(StyleOutlierReference, AConstantChannelCannotDominate) {
  const Rows r = TwoStyles();
  const StyleOutlierReference ref(3, 2, r.values, r.styles);
  // 0.1 off in the channel that never varied: a z of 2 under the floored deviation (0.05),
  // RMS sqrt(4 / 3), not the infinity an unfloored deviation would give.
  const std::vector<float> off = {0.0f, 0.0f, 1.1f};
  EXPECT_NEAR(ref.Distance(off, 0), std::sqrt(4.0 / 3.0), 1e-4);
}

TEST(StyleOutlierReference, NoReferenceRejectsNothingAndBadRowsAreNotWithin) {
  Rows r = TwoStyles();
  r.Add(2, 100, 100);  // a third style with one row: below kMinWindows
  r.Add(7, 0, 0);      // outside [0, num_styles): ignored
  const StyleOutlierReference ref(3, 3, r.values, r.styles);
  EXPECT_EQ(ref.Limit(2), 0);
  EXPECT_EQ(ref.Ratio(std::vector<float>{-50, 50, 0}, 2), 0);
  EXPECT_EQ(ref.Limit(-1), 0);
  EXPECT_EQ(ref.Limit(9), 0);
  EXPECT_EQ(ref.Ratio(std::vector<float>{0, 0}, 0), 0);  // wrong width
  // The pooled reference (style 3) holds the 20 rows of styles 0 and 1 only.
  EXPECT_GT(ref.Limit(3), 0);
  // A non-finite row is not within any margin (the trainer keeps rows with ratio <= margin).
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const std::vector<float> bad = {static_cast<float>(nan), 0, 1};
  EXPECT_FALSE(ref.Ratio(bad, 0) <= 1e6);
  const std::vector<float> huge = {std::numeric_limits<float>::infinity(), 0, 1};
  EXPECT_FALSE(ref.Ratio(huge, 0) <= 1e6);
}

TEST(ReplacementRows, KeptRowsStandInForTheRestInTurn) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  // Rows 1 (far), 3 (leaning to another style) and 4 (NaN) are beyond 1.5.
  const std::vector<int> from = ReplacementRows({0.5, 3.0, 1.0, 0.2, nan}, {0.4, 0.1, 1.5, 2.0, 0.1}, 1.5);
  EXPECT_EQ(from, (std::vector<int>{0, 0, 2, 2, 0}));
  // Nothing beyond: every row keeps its own.
  EXPECT_EQ(ReplacementRows({0.1, 0.2}, {0.3, 0.4}, 1.0), (std::vector<int>{0, 1}));
  // Every row beyond, or none given: nothing to stand in.
  EXPECT_TRUE(ReplacementRows({2.0, 3.0}, {0.1, 0.1}, 1.0).empty());
  EXPECT_TRUE(ReplacementRows({}, {}, 1.0).empty());
}

TEST(StyleOutlierReference, EmptyInputHasNoReference) {
  const StyleOutlierReference ref(0, 0, {}, {});
  EXPECT_EQ(ref.Limit(0), 0);
  EXPECT_EQ(ref.Ratio({}, 0), 0);
}

}  // namespace
}  // namespace walkgen
