// Dataset index: clip names and labels, the split, continuity trimming, loading, windows.
#include "motion/dataset.h"

#include <unistd.h>

#include <filesystem>
#include <map>
#include <random>
#include <set>
#include <string>
#include <tuple>
#include <vector>

#include "absl/strings/match.h"
#include "gtest/gtest.h"
#include "motion/bvh.h"
#include "tests/testing/motions.h"
#include "tests/testing/skeletons.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

namespace fs = std::filesystem;
using ::walkgen::testing::BandaiLikeSkeleton;
using ::walkgen::testing::CurvedWalk;
using ::walkgen::testing::RestMotion;

TEST(Vocabulary, ContentsAndStyles) {
  EXPECT_EQ(ContentNames(), (std::vector<std::string>{"walk", "walk-turn-left", "walk-turn-right", "walk-back",
                                                      "walk-left", "walk-right"}));
  EXPECT_EQ(StyleNames().size(), 19u);
  EXPECT_EQ(ContentId("walk-back"), 3);
  EXPECT_EQ(ContentId("run"), -1);
  EXPECT_EQ(StyleId("normal"), 0);
  EXPECT_GE(StyleId("not-confident"), 0);
  // Dataset-1's own manners of three dataset-2 styles come last (issue 18), so the first
  // sixteen ids mean what they meant before.
  EXPECT_EQ(StyleId("chimpira"), 15);
  EXPECT_EQ(StyleId("old"), 16);
  EXPECT_EQ(StyleId("tired"), 17);
  EXPECT_EQ(StyleId("masculinity"), 18);
  EXPECT_EQ(StyleId("Old"), -1);
  EXPECT_EQ(FormerStyle("tired"), "exhausted");
  EXPECT_EQ(FormerStyle("old"), "elderly");
  EXPECT_EQ(FormerStyle("masculinity"), "masculine");
  EXPECT_EQ(FormerStyle("exhausted"), "");
  EXPECT_EQ(FormerStyle("sad"), "");
  EXPECT_EQ(std::set<std::string>(StyleNames().begin(), StyleNames().end()).size(), StyleNames().size());
}

TEST(Vocabulary, EveryLabelSaysWhereItsMotionComesFrom) {
  for (const std::string& s : StyleNames()) EXPECT_FALSE(StyleDescription(s).empty()) << s;
  for (const std::string& c : ContentNames()) EXPECT_FALSE(ContentDescription(c).empty()) << c;
  EXPECT_TRUE(absl::StrContains(StyleDescription("tired"), "'exhausted'"));
  EXPECT_EQ(StyleDescription("style-19"), "");
  EXPECT_EQ(ContentDescription("run"), "");
}

TEST(ParseClipName, Labels) {
  absl::StatusOr<ClipInfo> c = ParseClipName("dataset-2_walk-turn-left_elderly_012");
  ASSERT_OK(c);
  EXPECT_EQ(c->dataset, 2);
  EXPECT_EQ(c->content, ContentId("walk-turn-left"));
  EXPECT_EQ(c->style, StyleId("elderly"));
  EXPECT_EQ(c->source_style, "elderly");
  EXPECT_EQ(c->name, "dataset-2_walk-turn-left_elderly_012");

  // "walk-left" must not be read as content "walk" with style "left_normal".
  c = ParseClipName("dataset-1_walk-left_normal_001");
  ASSERT_OK(c);
  EXPECT_EQ(c->dataset, 1);
  EXPECT_EQ(c->content, ContentId("walk-left"));
  EXPECT_EQ(c->style, StyleId("normal"));

  // A style with a '-' in it.
  c = ParseClipName("dataset-1_walk-turn-right_not-confident_001");
  ASSERT_OK(c);
  EXPECT_EQ(c->content, ContentId("walk-turn-right"));
  EXPECT_EQ(c->style, StyleId("not-confident"));
  EXPECT_EQ(c->source_style, "not-confident");
}

TEST(ParseClipName, SharedNamesMergeAndDatasetOneMannersStayApart) {
  for (const char* own : {"masculinity", "old", "tired"}) {
    absl::StatusOr<ClipInfo> c = ParseClipName(std::string("dataset-1_walk-back_") + own + "_001");
    ASSERT_OK(c);
    EXPECT_EQ(c->style, StyleId(own)) << own;
    EXPECT_NE(c->style, StyleId(FormerStyle(own))) << own;
    EXPECT_EQ(c->source_style, own);
  }
  // A name both datasets use is one style.
  absl::StatusOr<ClipInfo> d1 = ParseClipName("dataset-1_walk_feminine_001");
  absl::StatusOr<ClipInfo> d2 = ParseClipName("dataset-2_walk_feminine_003");
  ASSERT_OK(d1);
  ASSERT_OK(d2);
  EXPECT_EQ(d1->style, d2->style);
  EXPECT_EQ(d1->style, StyleId("feminine"));
}

TEST(ParseClipName, Errors) {
  EXPECT_STATUS(ParseClipName("dataset-1_run_normal_001"), absl::StatusCode::kInvalidArgument, "unknown content");
  EXPECT_STATUS(ParseClipName("dataset-1_walkies_normal_001"), absl::StatusCode::kInvalidArgument, "unknown content");
  EXPECT_STATUS(ParseClipName("dataset-3_walk_normal_001"), absl::StatusCode::kInvalidArgument,
                "does not start with dataset-1_ or dataset-2_");
  EXPECT_STATUS(ParseClipName("dataset-1_walk_bouncy_001"), absl::StatusCode::kInvalidArgument,
                "unknown style 'bouncy'");
  EXPECT_STATUS(ParseClipName("dataset-1_walk_normal"), absl::StatusCode::kInvalidArgument, "no take number");
  EXPECT_STATUS(ParseClipName(""), absl::StatusCode::kInvalidArgument, "does not start with");
}

class TempDir {
 public:
  explicit TempDir(const std::string& tag)
      : path_(::testing::TempDir() + "/walkgen_" + tag + "_" + std::to_string(::getpid())) {
    fs::remove_all(path_);
    fs::create_directories(path_);
  }
  ~TempDir() { fs::remove_all(path_); }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

void WriteClip(const std::string& path, const Motion& m, const Skeleton& sk = BandaiLikeSkeleton()) {
  fs::create_directories(fs::path(path).parent_path());
  BvhClip clip{sk, m};
  ASSERT_OK(WriteBvhFile(path, clip));
}

TEST(IndexDataset, MissingAndEmptyFolders) {
  EXPECT_STATUS(IndexDataset("/nonexistent/walkgen/data"), absl::StatusCode::kNotFound,
                "data folder '/nonexistent/walkgen/data' does not exist (pass --data DIR)");
  TempDir empty("empty_data");
  EXPECT_STATUS(IndexDataset(empty.path()), absl::StatusCode::kNotFound, "holds no dataset-{1,2}/data/*.bvh clips");
  // Non-BVH files and other folders do not count.
  fs::create_directories(empty.path() + "/dataset-2/data");
  std::FILE* f = std::fopen((empty.path() + "/dataset-2/data/dataset-2_walk_normal_001.json").c_str(), "w");
  ASSERT_NE(f, nullptr);
  std::fclose(f);
  EXPECT_STATUS(IndexDataset(empty.path()), absl::StatusCode::kNotFound, "holds no");
}

TEST(IndexDataset, BadClipNameIsAnError) {
  TempDir dir("bad_name_data");
  WriteClip(dir.path() + "/dataset-1/data/dataset-1_jump_normal_001.bvh", RestMotion(BandaiLikeSkeleton(), 3));
  EXPECT_STATUS(IndexDataset(dir.path()), absl::StatusCode::kInvalidArgument, "dataset-1_jump_normal_001");
}

TEST(IndexDataset, SyntheticFolderLabelsAndSplit) {
  TempDir dir("synthetic_data");
  const Skeleton sk = BandaiLikeSkeleton();
  const Motion m = RestMotion(sk, 3);
  // dataset-2 walk/normal: 15 clips -> round(1.5) = 2 validation; walk-back/old in
  // dataset-1: 4 clips -> 0; dataset-2 walk-left/happy: 12 -> 1.
  for (int i = 1; i <= 15; ++i)
    WriteClip(dir.path() + "/dataset-2/data/dataset-2_walk_normal_" + std::to_string(100 + i) + ".bvh", m);
  for (int i = 1; i <= 4; ++i)
    WriteClip(dir.path() + "/dataset-1/data/dataset-1_walk-back_old_00" + std::to_string(i) + ".bvh", m);
  for (int i = 1; i <= 12; ++i)
    WriteClip(dir.path() + "/dataset-2/data/dataset-2_walk-left_happy_" + std::to_string(100 + i) + ".bvh", m);
  absl::StatusOr<std::vector<ClipInfo>> clips = IndexDataset(dir.path());
  ASSERT_OK(clips);
  ASSERT_EQ(clips->size(), 31u);
  for (size_t i = 1; i < clips->size(); ++i) EXPECT_LT((*clips)[i - 1].name, (*clips)[i].name);
  std::map<std::string, int> val;
  for (const ClipInfo& c : *clips) {
    EXPECT_TRUE(fs::exists(c.path)) << c.path;
    EXPECT_EQ(fs::path(c.path).stem().string(), c.name);
    if (c.split == Split::kValidation) ++val[c.source_style];
    if (c.source_style == "old") {
      EXPECT_EQ(c.dataset, 1);
      EXPECT_EQ(c.style, StyleId("old"));
      EXPECT_EQ(c.content, ContentId("walk-back"));
    }
  }
  EXPECT_EQ(val["normal"], 2);
  EXPECT_EQ(val["old"], 0);
  EXPECT_EQ(val["happy"], 1);
}

TEST(LongestContinuousRange, SyntheticJumps) {
  const Skeleton sk = BandaiLikeSkeleton();
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
  ASSERT_OK(spec);
  const int hips = sk.Find("Hips");
  Motion m = CurvedWalk(sk, 30);  // 4 cm/frame: continuous
  EXPECT_EQ(LongestContinuousRange(*spec, sk, m), std::make_pair(0, 30));
  // joint_Root slides 100 cm away from frame 10 on (as in the two broken dataset-1 clips).
  Motion jump = m;
  for (int f = 10; f < 30; ++f) jump.T(f, 0) = Vec3{100, 0, 0};
  EXPECT_EQ(LongestContinuousRange(*spec, sk, jump), std::make_pair(10, 30));
  // A jump at frame 20 and back at 25: the longest run is the start.
  jump = m;
  for (int f = 20; f < 25; ++f) jump.T(f, hips) = jump.T(f, hips) + Vec3{0, 0, 60};
  EXPECT_EQ(LongestContinuousRange(*spec, sk, jump), std::make_pair(0, 20));
  // The threshold is a parameter: 4 cm/frame counts as a jump at 3 cm.
  EXPECT_EQ(LongestContinuousRange(*spec, sk, m, 3.0).second - LongestContinuousRange(*spec, sk, m, 3.0).first, 1);
  // Empty motion.
  EXPECT_EQ(LongestContinuousRange(*spec, sk, RestMotion(sk, 0)), std::make_pair(0, 0));
}

TEST(SliceMotion, CopiesTheRange) {
  const Skeleton sk = BandaiLikeSkeleton();
  const Motion m = CurvedWalk(sk, 30);
  const Motion s = SliceMotion(m, 5, 12);
  EXPECT_EQ(s.num_frames, 7);
  EXPECT_EQ(s.num_joints, m.num_joints);
  EXPECT_EQ(s.frame_time, m.frame_time);
  for (int f = 0; f < 7; ++f)
    for (int j = 0; j < m.num_joints; ++j) {
      EXPECT_EQ(s.T(f, j).z, m.T(f + 5, j).z);
      EXPECT_EQ(s.R(f, j).w, m.R(f + 5, j).w);
    }
}

TEST(LoadDataset, SyntheticFolder) {
  TempDir dir("load_data");
  const Skeleton sk = BandaiLikeSkeleton();
  WriteClip(dir.path() + "/dataset-2/data/dataset-2_walk_normal_001.bvh", CurvedWalk(sk, 40));
  Motion jumpy = CurvedWalk(sk, 50);
  for (int f = 0; f < 12; ++f) jumpy.T(f, 0) = Vec3{0, 0, -120};
  WriteClip(dir.path() + "/dataset-2/data/dataset-2_walk_normal_002.bvh", jumpy);
  WriteClip(dir.path() + "/dataset-1/data/dataset-1_walk-right_proud_001.bvh", CurvedWalk(sk, 20));
  absl::StatusOr<std::vector<ClipInfo>> clips = IndexDataset(dir.path());
  ASSERT_OK(clips);
  ASSERT_EQ(clips->size(), 3u);

  absl::StatusOr<LoadedDataset> ds = LoadDataset(*clips);
  ASSERT_OK(ds);
  ASSERT_EQ(ds->clips.size(), 3u);
  EXPECT_EQ(ds->skeleton.NumJoints(), sk.NumJoints());
  EXPECT_EQ(ds->spec.Dim(), 68);
  std::map<std::string, int> frames;
  for (const ClipFeatures& c : ds->clips) {
    EXPECT_EQ(c.features.dim, 68);
    EXPECT_EQ(c.features.data.size(), static_cast<size_t>(c.features.num_frames) * 68);
    frames[c.info.name] = c.features.num_frames;
  }
  EXPECT_EQ(frames["dataset-1_walk-right_proud_001"], 20);
  EXPECT_EQ(frames["dataset-2_walk_normal_001"], 40);
  EXPECT_EQ(frames["dataset-2_walk_normal_002"], 38);  // the 12 displaced frames are cut

  absl::StatusOr<LoadedDataset> two = LoadDataset(*clips, 2);
  ASSERT_OK(two);
  EXPECT_EQ(two->clips.size(), 2u);
  EXPECT_STATUS(LoadDataset({}), absl::StatusCode::kInvalidArgument, "no clips");

  // A clip from another skeleton is refused with its path.
  Skeleton other = sk;
  other.joints.pop_back();
  WriteClip(dir.path() + "/dataset-2/data/dataset-2_walk_sad_001.bvh", RestMotion(other, 5), other);
  clips = IndexDataset(dir.path());
  ASSERT_OK(clips);
  EXPECT_STATUS(LoadDataset(*clips), absl::StatusCode::kInvalidArgument, "skeleton differs");
  // A file that does not parse is refused with its path and line.
  std::FILE* f = std::fopen((dir.path() + "/dataset-1/data/dataset-1_walk_sad_001.bvh").c_str(), "w");
  ASSERT_NE(f, nullptr);
  std::fputs("HIERARCHY\nROOT Hips\n{\n", f);
  std::fclose(f);
  clips = IndexDataset(dir.path());
  ASSERT_OK(clips);
  EXPECT_STATUS(LoadDataset(*clips), absl::StatusCode::kInvalidArgument, "dataset-1_walk_sad_001.bvh: BVH line 3");
}

std::vector<ClipFeatures> ClipsOfLength(const std::vector<int>& lengths) {
  std::vector<ClipFeatures> clips(lengths.size());
  for (size_t i = 0; i < lengths.size(); ++i) clips[i].features.num_frames = lengths[i];
  return clips;
}

TEST(SampleWindow, StaysInBoundsAndFollowsClipLength) {
  const std::vector<ClipFeatures> clips = ClipsOfLength({50, 10, 200, 64, 300});
  const std::vector<int> pool = {0, 1, 2, 3};  // clip 4 is not in the pool
  std::mt19937_64 rng(5);
  std::map<int, int> picks;
  const int kDraws = 20000;
  for (int i = 0; i < kDraws; ++i) {
    const Window w = SampleWindow(clips, pool, 64, &rng);
    ASSERT_GE(w.clip, 0);
    ASSERT_LE(w.clip, 3);
    const int n = clips[w.clip].features.num_frames;
    ASSERT_GE(w.start, 0);
    ASSERT_EQ(w.valid_frames, std::min(n, 64));
    ASSERT_LE(w.start + w.valid_frames, n);
    if (n <= 64) {
      ASSERT_EQ(w.start, 0);
    }
    ++picks[w.clip];
  }
  // Probability proportional to length: 50, 10, 200, 64 of 324 frames.
  EXPECT_NEAR(picks[0] / double(kDraws), 50 / 324.0, 0.02);
  EXPECT_NEAR(picks[1] / double(kDraws), 10 / 324.0, 0.01);
  EXPECT_NEAR(picks[2] / double(kDraws), 200 / 324.0, 0.02);
  EXPECT_NEAR(picks[3] / double(kDraws), 64 / 324.0, 0.02);
  // Starts cover the whole clip: both ends of the 200-frame clip are reachable.
  std::set<int> starts;
  for (int i = 0; i < 20000; ++i) {
    const Window w = SampleWindow(clips, {2}, 64, &rng);
    EXPECT_EQ(w.clip, 2);
    starts.insert(w.start);
  }
  EXPECT_EQ(*starts.begin(), 0);
  EXPECT_EQ(*starts.rbegin(), 200 - 64);
  // Same seed, same windows.
  std::mt19937_64 a(9), b(9);
  for (int i = 0; i < 100; ++i) {
    const Window wa = SampleWindow(clips, pool, 32, &a);
    const Window wb = SampleWindow(clips, pool, 32, &b);
    EXPECT_EQ(wa.clip, wb.clip);
    EXPECT_EQ(wa.start, wb.start);
  }
}

std::vector<ClipFeatures> ClipsOfStyles(const std::vector<std::pair<int, int>>& style_and_length) {
  std::vector<ClipFeatures> clips(style_and_length.size());
  for (size_t i = 0; i < clips.size(); ++i) {
    clips[i].info.style = style_and_length[i].first;
    clips[i].features.num_frames = style_and_length[i].second;
  }
  return clips;
}

TEST(WindowSampler, StyleBalanceMovesDrawsToRareStyles) {
  // Style 0: 900 frames in two clips; style 1: 100 frames in one; clip 3 is not in the pool.
  const std::vector<ClipFeatures> clips = ClipsOfStyles({{0, 600}, {0, 300}, {1, 100}, {1, 5000}});
  const std::vector<int> pool = {0, 1, 2};
  const WindowSampler by_length(clips, pool, 0.0), half(clips, pool, 0.5), even(clips, pool, 1.0);
  EXPECT_NEAR(by_length.StyleShare(1), 0.1, 1e-9);
  EXPECT_NEAR(half.StyleShare(1), 10 / 40.0, 1e-9);  // sqrt(100) / (sqrt(900) + sqrt(100))
  EXPECT_NEAR(even.StyleShare(1), 0.5, 1e-9);
  EXPECT_NEAR(even.StyleShare(0) + even.StyleShare(1), 1.0, 1e-9);
  EXPECT_EQ(even.StyleShare(7), 0.0);

  std::mt19937_64 rng(3);
  std::map<int, int> picks;
  const int kDraws = 20000;
  for (int i = 0; i < kDraws; ++i) {
    const Window w = even.Sample(64, &rng);
    ASSERT_GE(w.clip, 0);
    ASSERT_LE(w.clip, 2);
    ASSERT_EQ(w.valid_frames, std::min(clips[w.clip].features.num_frames, 64));
    ASSERT_LE(w.start + w.valid_frames, clips[w.clip].features.num_frames);
    ++picks[w.clip];
  }
  // Half the draws for each style; within style 0, clips still by length (2:1).
  EXPECT_NEAR(picks[2] / double(kDraws), 0.5, 0.02);
  EXPECT_NEAR(picks[0] / double(kDraws), 1 / 3.0, 0.02);
  EXPECT_NEAR(picks[1] / double(kDraws), 1 / 6.0, 0.02);

  // Deterministic for a seed, and an empty pool draws nothing.
  std::mt19937_64 a(9), b(9);
  for (int i = 0; i < 50; ++i) EXPECT_EQ(half.Sample(32, &a).start, half.Sample(32, &b).start);
  const WindowSampler none(clips, {}, 1.0);
  EXPECT_EQ(none.Sample(64, &rng).clip, -1);
  EXPECT_EQ(none.StyleShare(0), 0.0);
}

TEST(SampleWindow, EmptyPoolGivesNoClip) {
  const std::vector<ClipFeatures> clips = ClipsOfLength({50});
  std::mt19937_64 rng(1);
  const Window w = SampleWindow(clips, {}, 64, &rng);
  EXPECT_EQ(w.clip, -1);
  EXPECT_EQ(w.valid_frames, 0);
}

// ---- The real dataset ----

TEST(DatasetRealData, IndexCountsAndSplit) {
  SKIP_WITHOUT_DATA();
  absl::StatusOr<std::vector<ClipInfo>> a = IndexDataset(walkgen::testing::DataDir());
  absl::StatusOr<std::vector<ClipInfo>> b = IndexDataset(walkgen::testing::DataDir());
  ASSERT_OK(a);
  ASSERT_OK(b);
  ASSERT_EQ(a->size(), 662u);
  int val = 0, d1 = 0;
  std::map<std::tuple<int, int, int>, std::pair<int, int>> cells;  // clips, validation
  std::set<std::string> styles1, styles2;
  for (size_t i = 0; i < a->size(); ++i) {
    const ClipInfo& c = (*a)[i];
    EXPECT_EQ(c.name, (*b)[i].name);
    EXPECT_EQ(c.split, (*b)[i].split) << c.name;  // deterministic
    EXPECT_GE(c.content, 0);
    EXPECT_GE(c.style, 0);
    (c.dataset == 1 ? styles1 : styles2).insert(c.source_style);
    d1 += c.dataset == 1;
    auto& cell = cells[{c.dataset, c.content, c.style}];
    ++cell.first;
    if (c.split == Split::kValidation) {
      ++val;
      ++cell.second;
    }
  }
  EXPECT_EQ(val, 62);
  EXPECT_EQ(d1, 75);
  EXPECT_EQ(styles1.size(), 15u);
  EXPECT_EQ(styles2.size(), 7u);
  for (const auto& [key, cell] : cells) {
    const auto& [dataset, content, style] = key;
    SCOPED_TRACE(std::to_string(dataset) + " " + ContentNames()[content] + " " + StyleNames()[style]);
    if (cell.first >= 5) {
      EXPECT_GE(cell.second, 1);
    }
    EXPECT_EQ(cell.second, (cell.first + 5) / 10);  // round(n / 10)
  }
}

// In the files as shipped every clip is continuous: no root step reaches the 25 cm cut, so
// LongestContinuousRange keeps each clip whole. The two short dataset-1 clips that
// motion/dataset.h singles out carry their travel on joint_Root (it slides 120 cm and
// 158 cm over 31 frames, in steady 4-5 cm steps) rather than on the Hips; the FK root track
// is still smooth, which is what the features see.
TEST(DatasetRealData, LongestContinuousRangeKeepsEveryClipWhole) {
  SKIP_WITHOUT_DATA();
  absl::StatusOr<std::vector<ClipInfo>> clips = IndexDataset(walkgen::testing::DataDir());
  ASSERT_OK(clips);
  const std::set<std::string> sliding = {"dataset-1_walk-back_normal_001", "dataset-1_walk_normal_002"};
  double biggest_step = 0;
  std::string biggest_clip;
  int seen_sliding = 0;
  for (const ClipInfo& c : *clips) {
    absl::StatusOr<BvhClip> bvh = ReadBvhFile(c.path);
    ASSERT_OK(bvh);
    absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(bvh->skeleton);
    ASSERT_OK(spec);
    const auto [begin, end] = LongestContinuousRange(*spec, bvh->skeleton, bvh->motion);
    const int n = bvh->motion.num_frames;
    EXPECT_EQ(begin, 0) << c.name;
    EXPECT_EQ(end, n) << c.name;
    const std::vector<Vec3> p = JointPositions(bvh->skeleton, bvh->motion);
    const int J = bvh->skeleton.NumJoints();
    for (int f = 1; f < n; ++f) {
      const double step = (p[f * J + spec->root] - p[(f - 1) * J + spec->root]).Norm();
      if (step > biggest_step) {
        biggest_step = step;
        biggest_clip = c.name;
      }
    }
    if (sliding.count(c.name)) {
      ++seen_sliding;
      const double travel = (bvh->motion.T(n - 1, 0) - bvh->motion.T(0, 0)).Norm();
      EXPECT_GT(travel, 100) << c.name << ": joint_Root travel";
      std::printf("%s: %d frames, joint_Root travels %.1f cm\n", c.name.c_str(), n, travel);
    }
  }
  EXPECT_EQ(seen_sliding, 2);
  EXPECT_LT(biggest_step, 25.0) << biggest_clip;
  std::printf("largest FK root step in the dataset: %.2f cm (%s)\n", biggest_step, biggest_clip.c_str());
}

TEST(DatasetRealData, LoadEveryClip) {
  SKIP_WITHOUT_DATA();
  absl::StatusOr<std::vector<ClipInfo>> clips = IndexDataset(walkgen::testing::DataDir());
  ASSERT_OK(clips);
  absl::StatusOr<LoadedDataset> ds = LoadDataset(*clips);
  ASSERT_OK(ds);
  ASSERT_EQ(ds->clips.size(), 662u);
  const int dim = ds->spec.Dim();
  int64_t frames = 0;
  for (const ClipFeatures& c : ds->clips) {
    ASSERT_EQ(c.features.dim, dim);
    ASSERT_GE(c.features.num_frames, 2);
    frames += c.features.num_frames;
    for (float v : c.features.data) ASSERT_TRUE(std::isfinite(v)) << c.info.name;
  }
  // Every frame of the files (no clip needs cutting; see the test above).
  EXPECT_EQ(frames, 122029);
  std::vector<int> pool;
  for (size_t i = 0; i < ds->clips.size(); ++i)
    if (ds->clips[i].info.split == Split::kTrain) pool.push_back(static_cast<int>(i));
  EXPECT_EQ(pool.size(), 600u);
  std::mt19937_64 rng(1);
  for (int i = 0; i < 1000; ++i) {
    const Window w = SampleWindow(ds->clips, pool, 120, &rng);
    ASSERT_EQ(ds->clips[w.clip].info.split, Split::kTrain);
    ASSERT_LE(w.start + w.valid_frames, ds->clips[w.clip].features.num_frames);
  }
}

}  // namespace
}  // namespace walkgen
