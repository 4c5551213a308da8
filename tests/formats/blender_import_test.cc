// Blender's own glTF importer reads our .glb: one armature with every joint as a bone, the
// animation's frames, and the root's path within 1 cm of the BVH export of the same walk.
// Skipped when Blender is not installed (it is optional and heavy; CI does not install it).
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"
#include "formats/gltf.h"
#include "gtest/gtest.h"
#include "motion/bvh.h"
#include "motion/dataset.h"
#include "tests/testing/motions.h"
#include "tests/testing/skeletons.h"
#include "tests/testing/test_util.h"

namespace walkgen::formats {
namespace {

std::string FindBlender() {
  if (const char* env = std::getenv("WALKGEN_BLENDER"); env != nullptr && *env) return env;
  for (const char* p : {"/usr/bin/blender", "/usr/local/bin/blender", "/snap/bin/blender"})
    if (std::filesystem::exists(p)) return p;
  return "";
}

void CheckInBlender(const BvhClip& clip, const std::string& label) {
  const std::string blender = FindBlender();
  const std::filesystem::path dir = std::filesystem::path(::testing::TempDir()) / ("blender_" + label);
  std::filesystem::create_directories(dir);
  absl::StatusOr<std::string> glb = ClipToGlb(clip);
  ASSERT_OK(glb);
  std::ofstream((dir / "walk.glb").string(), std::ios::binary) << *glb;
  const int fps = static_cast<int>(std::lround(1.0 / clip.motion.frame_time));
  const std::string root = clip.skeleton.joints[GltfRootJoint(clip.skeleton)].name;
  const std::string cmd = absl::StrCat("timeout 300 '", blender, "' -b --factory-startup --python-exit-code 1 --python '",
                                       WALKGEN_SOURCE_DIR, "/tests/formats/blender_import.py' -- '",
                                       (dir / "walk.glb").string(), "' '", (dir / "seen.json").string(), "' ", fps, " '",
                                       root, "' > '", (dir / "blender.log").string(), "' 2>&1");
  ASSERT_EQ(std::system(cmd.c_str()), 0) << "Blender failed; see " << (dir / "blender.log");
  std::ifstream in((dir / "seen.json").string());
  const nlohmann::json seen = nlohmann::json::parse(in);
  EXPECT_EQ(seen["armatures"], 1);
  EXPECT_EQ(seen["meshes"], 1);  // the box figure
  EXPECT_EQ(seen["bones"].size(), static_cast<size_t>(clip.skeleton.NumJoints()));
  ASSERT_TRUE(seen.contains("frame_range")) << seen.dump();
  const int frames = seen["frame_range"][1].get<int>() - seen["frame_range"][0].get<int>() + 1;
  EXPECT_EQ(frames, clip.motion.num_frames);

  absl::StatusOr<BvhClip> bvh = ParseBvh(WriteBvh(clip));  // what a BVH importer reads
  ASSERT_OK(bvh);
  const std::vector<Vec3> want = JointPositions(bvh->skeleton, bvh->motion);
  const int n = bvh->skeleton.NumJoints(), r = GltfRootJoint(bvh->skeleton);
  double worst = 0;
  for (int f = 0; f < std::min<int>(frames, seen["root_path"].size()); ++f) {
    const auto& p = seen["root_path"][f];
    const Vec3 got{p[0].get<double>(), p[1].get<double>(), p[2].get<double>()};
    worst = std::max(worst, (got - want[static_cast<size_t>(f) * n + r] * kCmToMetres).Norm());
  }
  EXPECT_LT(worst, 0.01) << "root path differs from the BVH export by " << worst * 100 << " cm";
}

TEST(BlenderImport, SyntheticWalk) {
  if (FindBlender().empty()) GTEST_SKIP() << "Blender not installed (set WALKGEN_BLENDER); import test skipped";
  BvhClip clip;
  clip.skeleton = testing::SyntheticSkeleton();
  clip.motion = testing::CurvedWalk(clip.skeleton, 60);
  CheckInBlender(clip, "synthetic");
}

TEST(BlenderImport, DatasetClip) {
  if (FindBlender().empty()) GTEST_SKIP() << "Blender not installed (set WALKGEN_BLENDER); import test skipped";
  SKIP_WITHOUT_DATA();
  absl::StatusOr<std::vector<ClipInfo>> clips = IndexDataset(testing::DataDir());
  ASSERT_OK(clips);
  absl::StatusOr<BvhClip> clip = ReadBvhFile(clips->at(clips->size() / 3).path);
  ASSERT_OK(clip);
  CheckInBlender(*clip, "dataset");
}

}  // namespace
}  // namespace walkgen::formats
