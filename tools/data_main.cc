// walkgen-data: dataset catalog and BVH inspection.
//   walkgen-data catalog [--data DIR]
//   walkgen-data inspect FILE.bvh
#include <cmath>
#include <cstdio>
#include <map>
#include <string>
#include <vector>

#include "absl/strings/str_format.h"
#include "base/text.h"
#include "motion/bvh.h"
#include "motion/dataset.h"
#include "motion/features.h"

namespace walkgen {
namespace {

int Usage() {
  std::fprintf(stderr,
               "usage:\n  walkgen-data catalog [--data DIR]   (default DIR: %s)\n"
               "  walkgen-data inspect FILE.bvh\n",
               kDefaultDataDir);
  return 2;
}

// Worst FK joint error (cm) of decode(encode(clip)) against the clip.
double RoundTripError(const FeatureSpec& spec, const BvhClip& clip, std::string* error) {
  absl::StatusOr<Features> f = Encode(spec, clip.skeleton, clip.motion);
  if (!f.ok()) {
    *error = std::string(f.status().message());
    return -1;
  }
  const Motion back = Decode(spec, clip.skeleton, *f, InitialRoot(spec, clip.skeleton, clip.motion),
                             clip.motion.frame_time);
  return MaxBodyJointError(spec, clip.skeleton, clip.motion, back);
}

int Catalog(const std::string& dir) {
  absl::StatusOr<std::vector<ClipInfo>> clips = IndexDataset(dir);
  if (!clips.ok()) {
    std::fprintf(stderr, "walkgen-data: %s\n", std::string(clips.status().message()).c_str());
    return 1;
  }
  struct Cell {
    int clips = 0, frames = 0, val = 0;
  };
  std::map<std::pair<int, int>, Cell> cells;
  int failures = 0, total_frames = 0, n_val = 0;
  double worst = 0;
  for (const ClipInfo& c : *clips) {
    absl::StatusOr<BvhClip> bvh = ReadBvhFile(c.path);
    std::string err;
    double e = -1;
    if (bvh.ok()) {
      absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(bvh->skeleton);
      if (spec.ok()) e = RoundTripError(*spec, *bvh, &err);
      else err = std::string(spec.status().message());
    } else {
      err = std::string(bvh.status().message());
    }
    if (e < 0 || e > 0.5) {
      if (err.empty()) err = absl::StrFormat("feature round trip error %.3f cm exceeds 0.5 cm", e);
      std::fprintf(stderr, "FAIL %s: %s\n", c.name.c_str(), err.c_str());
      ++failures;
      continue;
    }
    worst = std::max(worst, e);
    Cell& cell = cells[{c.content, c.style}];
    ++cell.clips;
    cell.frames += bvh->motion.num_frames;
    total_frames += bvh->motion.num_frames;
    if (c.split == Split::kValidation) {
      ++cell.val;
      ++n_val;
    }
  }
  std::printf("%-16s %-14s %6s %6s %8s %8s\n", "content", "style", "clips", "val", "frames", "minutes");
  for (const auto& [key, cell] : cells)
    std::printf("%-16s %-14s %6d %6d %8d %8.2f\n", ContentNames()[key.first].c_str(),
                StyleNames()[key.second].c_str(), cell.clips, cell.val, cell.frames, cell.frames / 30.0 / 60.0);
  std::printf("\n%zu clips (%d validation), %d frames, %.1f minutes at 30 fps; %d failures; "
              "worst feature round-trip joint error %.6f cm\n",
              clips->size(), n_val, total_frames, total_frames / 30.0 / 60.0, failures, worst);
  return failures == 0 ? 0 : 1;
}

const char* ChannelLabel(Channel c) {
  static const char* k[] = {"Xpos", "Ypos", "Zpos", "Xrot", "Yrot", "Zrot"};
  return k[static_cast<int>(c)];
}

int Inspect(const std::string& path) {
  absl::StatusOr<BvhClip> clip = ReadBvhFile(path);
  if (!clip.ok()) {
    std::fprintf(stderr, "walkgen-data: %s\n", std::string(clip.status().message()).c_str());
    return 1;
  }
  const Skeleton& sk = clip->skeleton;
  const Motion& m = clip->motion;
  std::printf("%s\n  joints: %d, channels: %d\n  frames: %d, frame time: %.7f s (%.2f fps), duration: %.2f s\n",
              path.c_str(), sk.NumJoints(), sk.NumChannels(), m.num_frames, m.frame_time, 1.0 / m.frame_time,
              m.num_frames * m.frame_time);
  for (const Joint& j : sk.joints) {
    int depth = 0;
    for (int p = j.parent; p >= 0; p = sk.joints[p].parent) ++depth;
    std::string ch;
    for (Channel c : j.channels) ch += std::string(ch.empty() ? "" : " ") + ChannelLabel(c);
    // Names are the file's bytes: escaped, so a file of terminal escapes cannot drive the terminal.
    std::printf("  %*s%s [%s]%s\n", 2 * depth, "", EscapeBytes(j.name).c_str(), ch.c_str(),
                j.has_end_site ? " +end site" : "");
  }
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
  std::printf("  walkgen skeleton: %s\n", spec.ok() ? "yes (usable for style transfer)"
                                                    : std::string(spec.status().message()).c_str());
  return 0;
}

}  // namespace
}  // namespace walkgen

int main(int argc, char** argv) {
  if (argc < 2) return walkgen::Usage();
  const std::string cmd = argv[1];
  if (cmd == "catalog") {
    std::string dir = walkgen::kDefaultDataDir;
    for (int i = 2; i < argc; ++i) {
      const std::string a = argv[i];
      if (a == "--data" && i + 1 < argc) dir = argv[++i];
      else if (a.rfind("--data=", 0) == 0) dir = a.substr(7);
      else {
        std::fprintf(stderr, "walkgen-data catalog: unknown argument '%s'\n", a.c_str());
        return walkgen::Usage();
      }
    }
    return walkgen::Catalog(dir);
  }
  if (cmd == "inspect") {
    if (argc != 3) return walkgen::Usage();
    return walkgen::Inspect(argv[2]);
  }
  std::fprintf(stderr, "walkgen-data: unknown command '%s'\n", cmd.c_str());
  return walkgen::Usage();
}
