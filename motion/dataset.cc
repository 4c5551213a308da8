#include "motion/dataset.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <map>
#include <tuple>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "base/status_macros.h"

namespace walkgen {
namespace fs = std::filesystem;

const std::vector<std::string>& ContentNames() {
  static const std::vector<std::string> k = {"walk", "walk-turn-left", "walk-turn-right",
                                             "walk-back", "walk-left", "walk-right"};
  return k;
}

const std::vector<std::string>& StyleNames() {
  static const std::vector<std::string> k = {
      "normal", "active", "elderly", "exhausted", "feminine", "masculine", "youthful",  // dataset-2 (and dataset-1)
      "happy", "sad", "angry", "proud", "not-confident", "childish", "musical", "giant", "chimpira",
      // dataset-1's own performances of three dataset-2 manners (issue 18): appended, so the
      // first sixteen ids keep their meaning for older model files and clients.
      "old", "tired", "masculinity"};
  return k;
}

namespace {
int IndexOf(const std::vector<std::string>& v, absl::string_view s) {
  for (size_t i = 0; i < v.size(); ++i)
    if (v[i] == s) return static_cast<int>(i);
  return -1;
}


// FNV-1a: stable across platforms and standard libraries, unlike std::hash.
uint64_t StableHash(absl::string_view s) {
  uint64_t h = 1469598103934665603ull;
  for (char c : s) {
    h ^= static_cast<unsigned char>(c);
    h *= 1099511628211ull;
  }
  return h;
}
}  // namespace

Skeleton BandaiNamcoSkeleton() {
  struct Def {
    const char* name;
    const char* parent;
    double x, y, z;
    bool end_site;
  };
  static const Def kJoints[] = {
      {"joint_Root", nullptr, 0, 0, 0, false},
      {"Hips", "joint_Root", 4.5925, 91.4895, -427.239, false},
      {"Spine", "Hips", 15.7357, 0, 0, false},
      {"Chest", "Spine", 8.98455, -0.406207, 0, false},
      {"Neck", "Chest", 16.3773, 0, 0, false},
      {"Head", "Neck", 6.45672, 0, 0, true},
      {"Shoulder_L", "Chest", 12.9942, -0.242716, 4.98039, false},
      {"UpperArm_L", "Shoulder_L", 5.34809, 0, 0, false},
      {"LowerArm_L", "UpperArm_L", 24.3286, 1.87007e-05, 0, false},
      {"Hand_L", "LowerArm_L", 22.2916, 0, 0, true},
      {"Shoulder_R", "Chest", 12.9945, -0.242716, -4.98039, false},
      {"UpperArm_R", "Shoulder_R", -5.34813, 0, 0, false},
      {"LowerArm_R", "UpperArm_R", -24.3289, 0.000322201, 0, false},
      {"Hand_R", "LowerArm_R", -22.2915, -0.000108084, 0, true},
      {"UpperLeg_L", "Hips", -2.19248, -6.46944, 0, false},
      {"LowerLeg_L", "UpperLeg_L", 39.0811, 0, -1.23785e-05, false},
      {"Foot_L", "LowerLeg_L", 40.9854, 0, -1.26872e-05, false},
      {"Toes_L", "Foot_L", 11.7543, 0, 0, true},
      {"UpperLeg_R", "Hips", -2.19251, 6.46944, 0, false},
      {"LowerLeg_R", "UpperLeg_R", -39.0811, -0.00228153, -0.0401928, false},
      {"Foot_R", "LowerLeg_R", -40.9854, 0, 0, false},
      {"Toes_R", "Foot_R", -11.7543, 0, 0, true},
  };
  Skeleton sk;
  for (const Def& d : kJoints) {
    Joint j;
    j.name = d.name;
    j.parent = d.parent ? sk.Find(d.parent) : -1;
    j.offset = {d.x, d.y, d.z};
    j.channels = {Channel::kXposition, Channel::kYposition, Channel::kZposition,
                  Channel::kZrotation, Channel::kXrotation, Channel::kYrotation};
    j.has_end_site = d.end_site;
    sk.joints.push_back(j);
  }
  return sk;
}

int ContentId(absl::string_view name) { return IndexOf(ContentNames(), name); }
int StyleId(absl::string_view name) { return IndexOf(StyleNames(), name); }

namespace {
absl::string_view Lookup(const std::map<std::string, std::string, std::less<>>& table, absl::string_view key) {
  const auto it = table.find(key);
  return it == table.end() ? absl::string_view() : absl::string_view(it->second);
}
}  // namespace

absl::string_view StyleDescription(absl::string_view style) {
  static const std::map<std::string, std::string, std::less<>> k = {
      {"normal", "both datasets (90 clips, 85 of them dataset-2)"},
      {"active", "both datasets (108 clips, 103 of them dataset-2)"},
      {"feminine", "both datasets (86 clips, 81 of them dataset-2)"},
      {"elderly", "dataset-2's performers (71 clips); dataset-1's manner is 'old'"},
      {"exhausted", "dataset-2's performers (91 clips); dataset-1's manner is 'tired'"},
      {"masculine", "dataset-2's performers (77 clips); dataset-1's manner is 'masculinity'"},
      {"youthful", "dataset-2 (79 clips)"},
      {"old", "dataset-1's performer (5 clips), stooped and slow; dataset-2's manner is 'elderly'"},
      {"tired", "dataset-1's performer (5 clips); dataset-2's manner is 'exhausted'"},
      {"masculinity", "dataset-1's performer (5 clips); dataset-2's manner is 'masculine'"},
      {"happy", "dataset-1 (5 clips)"},
      {"sad", "dataset-1 (5 clips)"},
      {"angry", "dataset-1 (5 clips)"},
      {"proud", "dataset-1 (5 clips)"},
      {"not-confident", "dataset-1 (5 clips)"},
      {"childish", "dataset-1 (5 clips)"},
      {"musical", "dataset-1 (5 clips), a dance-like walk"},
      {"giant", "dataset-1 (5 clips), heavy wide steps"},
      {"chimpira", "dataset-1 (5 clips), a swaggering thug's walk (Japanese 'chinpira')"},
  };
  return Lookup(k, style);
}

absl::string_view ContentDescription(absl::string_view content) {
  static const std::map<std::string, std::string, std::less<>> k = {
      {"walk", "straight ahead; both datasets"},
      {"walk-turn-left", "a curve to the left; dataset-2"},
      {"walk-turn-right", "a curve to the right; dataset-2"},
      {"walk-back", "walking backwards; dataset-1 (1 clip per style)"},
      {"walk-left", "side-stepping to the left; dataset-1 (1 clip per style)"},
      {"walk-right", "side-stepping to the right; dataset-1 (1 clip per style)"},
  };
  return Lookup(k, content);
}

absl::string_view FormerStyle(absl::string_view style) {
  if (style == "masculinity") return "masculine";
  if (style == "old") return "elderly";
  if (style == "tired") return "exhausted";
  return "";
}

absl::StatusOr<ClipInfo> ParseClipName(absl::string_view stem) {
  ClipInfo info;
  info.name = std::string(stem);
  absl::string_view rest;
  if (absl::StartsWith(stem, "dataset-1_")) {
    info.dataset = 1;
  } else if (absl::StartsWith(stem, "dataset-2_")) {
    info.dataset = 2;
  } else {
    return absl::InvalidArgumentError(absl::StrCat("clip name '", stem, "' does not start with dataset-1_ or dataset-2_"));
  }
  rest = stem.substr(10);
  // Longest content name first, so "walk-turn-left" is not read as "walk".
  std::vector<std::string> contents = ContentNames();
  std::sort(contents.begin(), contents.end(), [](auto& a, auto& b) { return a.size() > b.size(); });
  for (const std::string& c : contents) {
    if (absl::StartsWith(rest, c + "_")) {
      info.content = ContentId(c);
      rest = rest.substr(c.size() + 1);
      break;
    }
  }
  if (info.content < 0) return absl::InvalidArgumentError(absl::StrCat("clip '", stem, "': unknown content"));
  const size_t take = rest.rfind('_');
  if (take == absl::string_view::npos) return absl::InvalidArgumentError(absl::StrCat("clip '", stem, "': no take number"));
  info.source_style = std::string(rest.substr(0, take));
  info.style = StyleId(info.source_style);
  if (info.style < 0) return absl::InvalidArgumentError(absl::StrCat("clip '", stem, "': unknown style '", info.source_style, "'"));
  return info;
}

absl::StatusOr<std::vector<ClipInfo>> IndexDataset(const std::string& dir) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec))
    return absl::NotFoundError(absl::StrCat("data folder '", dir, "' does not exist (pass --data DIR)"));
  std::vector<ClipInfo> clips;
  for (const char* sub : {"dataset-1/data", "dataset-2/data"}) {
    const fs::path p = fs::path(dir) / sub;
    if (!fs::is_directory(p, ec)) continue;
    for (const auto& e : fs::directory_iterator(p, ec)) {
      if (e.path().extension() != ".bvh") continue;
      ASSIGN_OR_RETURN(ClipInfo info, ParseClipName(e.path().stem().string()));
      info.path = e.path().string();
      clips.push_back(std::move(info));
    }
  }
  if (clips.empty())
    return absl::NotFoundError(absl::StrCat("data folder '", dir, "' holds no dataset-{1,2}/data/*.bvh clips"));
  std::sort(clips.begin(), clips.end(), [](const ClipInfo& a, const ClipInfo& b) { return a.name < b.name; });

  std::map<std::tuple<int, int, int>, std::vector<ClipInfo*>> cells;
  for (ClipInfo& c : clips) cells[{c.dataset, c.content, c.style}].push_back(&c);
  for (auto& [key, members] : cells) {
    const size_t n_val = (members.size() + 5) / 10;  // round(n / 10)
    std::sort(members.begin(), members.end(),
              [](ClipInfo* a, ClipInfo* b) { return StableHash(a->name) < StableHash(b->name); });
    for (size_t i = 0; i < n_val; ++i) members[i]->split = Split::kValidation;
  }
  return clips;
}

std::pair<int, int> LongestContinuousRange(const FeatureSpec& spec, const Skeleton& sk, const Motion& m,
                                           double max_step) {
  GlobalPose pose;
  Vec3 prev;
  int best_begin = 0, best_end = 0, begin = 0;
  for (int f = 0; f < m.num_frames; ++f) {
    ForwardKinematics(sk, m, f, &pose);
    const Vec3 p = pose.positions[spec.root];
    if (f > 0 && (p - prev).Norm() > max_step) begin = f;
    if (f + 1 - begin > best_end - best_begin) {
      best_begin = begin;
      best_end = f + 1;
    }
    prev = p;
  }
  return {best_begin, best_end};
}

Motion SliceMotion(const Motion& m, int begin, int end) {
  Motion out;
  out.frame_time = m.frame_time;
  out.num_frames = end - begin;
  out.num_joints = m.num_joints;
  const size_t a = static_cast<size_t>(begin) * m.num_joints, b = static_cast<size_t>(end) * m.num_joints;
  out.translations.assign(m.translations.begin() + a, m.translations.begin() + b);
  out.rotations.assign(m.rotations.begin() + a, m.rotations.begin() + b);
  return out;
}

absl::StatusOr<LoadedDataset> LoadDataset(const std::vector<ClipInfo>& clips, int max_clips) {
  LoadedDataset ds;
  const size_t n = max_clips > 0 ? std::min<size_t>(clips.size(), max_clips) : clips.size();
  if (n == 0) return absl::InvalidArgumentError("no clips to load");
  for (size_t i = 0; i < n; ++i) {
    ASSIGN_OR_RETURN(BvhClip bvh, ReadBvhFile(clips[i].path));
    if (i == 0) {
      ds.skeleton = bvh.skeleton;
      ASSIGN_OR_RETURN(ds.spec, FeatureSpec::ForSkeleton(ds.skeleton));
    } else if (bvh.skeleton.NumJoints() != ds.skeleton.NumJoints()) {
      return absl::InvalidArgumentError(absl::StrCat(clips[i].path, ": skeleton differs from the first clip's"));
    }
    ClipFeatures cf;
    cf.info = clips[i];
    const auto [begin, end] = LongestContinuousRange(ds.spec, bvh.skeleton, bvh.motion);
    ASSIGN_OR_RETURN(cf.features, Encode(ds.spec, bvh.skeleton, SliceMotion(bvh.motion, begin, end)));
    ds.clips.push_back(std::move(cf));
  }
  return ds;
}

namespace {
// `length` frames at a random start of clip `clip`, or the whole clip when it is shorter.
Window PlaceWindow(const std::vector<ClipFeatures>& clips, int clip, int length, std::mt19937_64* rng) {
  Window w;
  w.clip = clip;
  const int frames = clips[clip].features.num_frames;
  if (frames <= length) {
    w.start = 0;
    w.valid_frames = frames;
  } else {
    std::uniform_int_distribution<int> s(0, frames - length);
    w.start = s(*rng);
    w.valid_frames = length;
  }
  return w;
}
}  // namespace

Window SampleWindow(const std::vector<ClipFeatures>& clips, const std::vector<int>& pool, int length,
                    std::mt19937_64* rng) {
  if (pool.empty()) return Window{};  // nothing to draw from: clip stays -1
  int64_t total = 0;
  for (int i : pool) total += clips[i].features.num_frames;
  std::uniform_int_distribution<int64_t> pick(0, std::max<int64_t>(0, total - 1));
  int64_t r = pick(*rng);
  Window w;
  for (int i : pool) {
    const int64_t n = clips[i].features.num_frames;
    if (r < n) {
      w.clip = i;
      break;
    }
    r -= n;
  }
  if (w.clip < 0) w.clip = pool.back();
  return PlaceWindow(clips, w.clip, length, rng);
}

WindowSampler::WindowSampler(const std::vector<ClipFeatures>& clips, std::vector<int> pool, double style_balance)
    : clips_(&clips), pool_(std::move(pool)) {
  std::map<int, double> style_frames;
  for (int i : pool_) style_frames[clips[i].info.style] += clips[i].features.num_frames;
  double sum = 0;
  for (int i : pool_) {
    const double frames = clips[i].features.num_frames;
    sum += frames * std::pow(style_frames[clips[i].info.style], -style_balance);
    cumulative_.push_back(sum);
  }
}

Window WindowSampler::Sample(int length, std::mt19937_64* rng) const {
  if (pool_.empty()) return Window{};
  const double r = std::uniform_real_distribution<double>(0, cumulative_.back())(*rng);
  const size_t k = std::min<size_t>(std::upper_bound(cumulative_.begin(), cumulative_.end(), r) - cumulative_.begin(),
                                    pool_.size() - 1);
  return PlaceWindow(*clips_, pool_[k], length, rng);
}

double WindowSampler::StyleShare(int style) const {
  double prev = 0, share = 0;
  for (size_t k = 0; k < pool_.size(); ++k) {
    if ((*clips_)[pool_[k]].info.style == style) share += cumulative_[k] - prev;
    prev = cumulative_[k];
  }
  return pool_.empty() ? 0 : share / cumulative_.back();
}

}  // namespace walkgen
