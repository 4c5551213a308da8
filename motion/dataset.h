// The Bandai-Namco walking dataset: label vocabulary, clip index, train/validation split,
// loading into feature arrays and random training windows.
//
// Styles: the two datasets' style lists are merged where they use the same name (normal,
// feminine, active), 19 styles in all. Dataset-1's masculinity, old and tired were once merged
// into dataset-2's masculine, elderly and exhausted; they are their own styles (ids 16-18)
// since issue 18, because the two datasets' performers walk those manners differently (a
// merged style served dataset-2's manner only) and the first sixteen ids keep their meaning.
#pragma once

#include <cstdint>
#include <random>
#include <string>
#include "absl/strings/string_view.h"
#include <vector>

#include "absl/status/statusor.h"
#include "motion/bvh.h"
#include "motion/features.h"

namespace walkgen {

// The default data folder, relative to the working directory (the repository root).
inline constexpr char kDefaultDataDir[] = "../shared/data/bandai-namco";

const std::vector<std::string>& ContentNames();
const std::vector<std::string>& StyleNames();
// Index in ContentNames()/StyleNames(), or -1.
int ContentId(absl::string_view name);
int StyleId(absl::string_view name);
// The style a dataset-1 manner was merged into before it became a style of its own
// ("tired" -> "exhausted"), or "" for every other name.
absl::string_view FormerStyle(absl::string_view style);
// One line on where a label's training motion comes from (which dataset, how many clips,
// what it is easily confused with), for the catalog; "" for names not in the lists above.
absl::string_view StyleDescription(absl::string_view style);
absl::string_view ContentDescription(absl::string_view content);

// The skeleton of the dataset's files: 22 joints (joint_Root, Hips, a spine to the head, two
// arms, two legs to the toes), every one with the files' six channels (Xposition Yposition
// Zposition Zrotation Xrotation Yrotation), End Sites (at zero offset) on Head, the hands
// and the toes, and the rest offsets of dataset-2 in cm (dataset-1's files have the same
// joints and channels; only the Hips offset differs). For code that needs the dataset's
// skeleton without reading a clip: random models in the bench, and the tests.
Skeleton BandaiNamcoSkeleton();

enum class Split { kTrain, kValidation };

struct ClipInfo {
  std::string path;
  std::string name;  // file stem, e.g. dataset-2_walk-turn-left_elderly_012
  int dataset = 0;   // 1 or 2
  int content = -1;
  int style = -1;
  std::string source_style;  // the style as the file names it, before merging
  Split split = Split::kTrain;
};

// Parses "dataset-N_{content}_{style}_{take}" against the known label lists.
absl::StatusOr<ClipInfo> ParseClipName(absl::string_view stem);

// Lists every .bvh under <dir>/dataset-{1,2}/data, labelled and split. Sorted by name.
// The split is deterministic: in each (dataset, content, style) cell of n clips, the
// round(n / 10) clips whose names hash lowest go to validation.
absl::StatusOr<std::vector<ClipInfo>> IndexDataset(const std::string& dir);

struct ClipFeatures {
  ClipInfo info;
  Features features;  // not normalised
};

struct LoadedDataset {
  Skeleton skeleton;  // of the first clip; every clip must have the same joint names
  FeatureSpec spec;
  std::vector<ClipFeatures> clips;
};

// The longest run of frames [begin, end) whose root moves less than `max_step` cm per
// frame: a guard against capture glitches (a root teleport would teach the model to jump).
// On the current dataset it trims nothing (the largest root step is under 25 cm); note two
// short dataset-1 clips carry their travel on joint_Root rather than Hips, which the
// features handle because they use the Hips' global position.
std::pair<int, int> LongestContinuousRange(const FeatureSpec& spec, const Skeleton& skeleton,
                                           const Motion& motion, double max_step = 25.0);
Motion SliceMotion(const Motion& motion, int begin, int end);

// Loads and encodes the given clips, each cut to its LongestContinuousRange. `max_clips` > 0 caps the count (for smoke tests).
absl::StatusOr<LoadedDataset> LoadDataset(const std::vector<ClipInfo>& clips, int max_clips = 0);

// A random training window: `length` frames from one clip, chosen with probability
// proportional to clip length. Clips shorter than `length` are used whole and the rest
// is zero with valid = false.
struct Window {
  int clip = -1;
  int start = 0;
  int valid_frames = 0;
};
Window SampleWindow(const std::vector<ClipFeatures>& clips, const std::vector<int>& pool, int length,
                    std::mt19937_64* rng);

// Windows for training, drawn from `pool` with each style's share of the draws proportional
// to (its frames)^(1 - style_balance): 0 is SampleWindow's by-length draw (a style's share is
// its share of the frames), 1 gives every style the same share. Within a style, clips still
// count by length. Dataset-1's styles have about a tenth of the frames of dataset-2's
// (five clips each), so by length the model sees each of them in 1% of its windows.
class WindowSampler {
 public:
  // `clips` must outlive the sampler.
  WindowSampler(const std::vector<ClipFeatures>& clips, std::vector<int> pool, double style_balance);
  Window Sample(int length, std::mt19937_64* rng) const;  // clip -1 for an empty pool
  // The expected fraction of draws from `style` (for logs and tests).
  double StyleShare(int style) const;
  const std::vector<int>& pool() const { return pool_; }

 private:
  const std::vector<ClipFeatures>* clips_;
  std::vector<int> pool_;
  std::vector<double> cumulative_;  // running sum of the pool's weights
};

}  // namespace walkgen
