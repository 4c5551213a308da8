// pose_io's glTF and JSON paths: WriteMotionFile(.glb/.gltf) read back with tinygltf, and
// ReadMotionFile, which the viewer uses, on BVH and the CLI's JSON.
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "client/pose_io.h"
#include "gtest/gtest.h"
#include "tests/formats/gltf_reader.h"
#include "tests/testing/test_catalog.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

using ::walkgen::testing::ReadFile;
using ::walkgen::testing::TempDir;

ClientMotion TestMotion(int frames) {
  const v1::Catalog cat = testing::TestCatalog();
  google::protobuf::RepeatedPtrField<v1::Pose> poses;
  testing::TestPoses(cat, frames, &poses);
  absl::StatusOr<Skeleton> sk = SkeletonFromCatalog(cat);
  EXPECT_OK(sk);
  absl::StatusOr<ClientMotion> m = MotionFromPoses(*sk, poses, cat.fps());
  EXPECT_OK(m);
  return *std::move(m);
}

TEST(GltfOutput, FormatsByExtension) {
  EXPECT_EQ(*FormatFromPath("out/walk.glb"), OutputFormat::kGlb);
  EXPECT_EQ(*FormatFromPath("walk.GLTF"), OutputFormat::kGltf);
  EXPECT_EQ(*ParseOutputFormat("glb"), OutputFormat::kGlb);
  EXPECT_STATUS(FormatFromPath("walk.fbx"), absl::StatusCode::kInvalidArgument, ".glb or .gltf");
}

TEST(GltfOutput, GlbReadsBackWithTheHeaderAsAnimationName) {
  TempDir dir;
  const ClientMotion m = TestMotion(12);
  v1::Header h;
  h.set_content("walk-turn-left");
  h.set_style("elderly");
  h.set_model_version("test-1");
  ASSERT_OK(WriteMotionFile(dir / "walk.glb", OutputFormat::kGlb, m, MotionMetadata{&h}));
  const tinygltf::Model model = testing::ParseGlb(ReadFile(dir / "walk.glb"));
  EXPECT_EQ(model.animations.at(0).name, "walk-turn-left elderly");
  EXPECT_EQ(model.asset.generator, "walkgen (model test-1)");
  EXPECT_EQ(model.skins.at(0).joints.size(), static_cast<size_t>(m.clip.skeleton.NumJoints()));
  EXPECT_EQ(model.accessors[model.animations[0].samplers[0].input].count, 12u);
  // The root lands where the wire put it, in metres.
  const std::vector<Vec3> want = JointPositions(m.clip.skeleton, m.clip.motion);
  const int root = RootJoint(m.clip.skeleton);
  std::vector<Vec3> pos;
  std::vector<Quat> rot;
  testing::GlobalNodes(model, testing::PoseAtKeyframe(model, 11), &pos, &rot);
  const Vec3 w = want[static_cast<size_t>(11) * m.clip.skeleton.NumJoints() + root] * 0.01;
  EXPECT_LT((pos[root] - w).Norm(), 1e-4);
}

TEST(GltfOutput, GltfWritesItsBinBeside) {
  TempDir dir;
  ASSERT_OK(WriteMotionFile(dir / "walk.gltf", OutputFormat::kGltf, TestMotion(8)));
  ASSERT_TRUE(std::filesystem::exists(dir / "walk.bin"));
  tinygltf::TinyGLTF loader;
  tinygltf::Model model;
  std::string err, warn;
  ASSERT_TRUE(loader.LoadASCIIFromFile(&model, &err, &warn, dir / "walk.gltf")) << err;
  EXPECT_EQ(model.buffers.at(0).uri, "walk.bin");
}

TEST(GltfOutput, BadMotionLeavesNoFileAndKeepsTheOldOne) {
  TempDir dir;
  ClientMotion bad = TestMotion(4);
  bad.clip.motion.T(2, 1).x = NAN;
  EXPECT_STATUS(WriteMotionFile(dir / "new.glb", OutputFormat::kGlb, bad), absl::StatusCode::kInvalidArgument,
                "cannot write " + (dir / "new.glb") + ": frame 2, joint 1: non-finite translation");
  EXPECT_FALSE(std::filesystem::exists(dir / "new.glb"));
  std::ofstream(dir / "old.gltf") << "previous";
  EXPECT_FALSE(WriteMotionFile(dir / "old.gltf", OutputFormat::kGltf, bad).ok());
  EXPECT_EQ(ReadFile(dir / "old.gltf"), "previous");
  EXPECT_FALSE(std::filesystem::exists(dir / "old.bin"));
  ClientMotion empty = TestMotion(4);
  empty.clip.motion.Resize(0, empty.clip.skeleton.NumJoints());
  EXPECT_STATUS(WriteMotionFile(dir / "e.glb", OutputFormat::kGlb, empty), absl::StatusCode::kInvalidArgument,
                "no frames");
  EXPECT_STATUS(WriteMotionFile(dir / "missing/x.glb", OutputFormat::kGlb, TestMotion(3)), absl::StatusCode::kNotFound,
                "missing/x.glb");
}

TEST(ReadMotionFile, JsonRoundTripKeepsPosesAndContacts) {
  TempDir dir;
  const ClientMotion m = TestMotion(10);
  ASSERT_FALSE(m.contacts.empty());
  ASSERT_OK(WriteMotionFile(dir / "walk.json", OutputFormat::kJson, m));
  absl::StatusOr<ClientMotion> back = ReadMotionFile(dir / "walk.json");
  ASSERT_OK(back);
  ASSERT_EQ(back->clip.motion.num_frames, 10);
  ASSERT_EQ(back->contacts.size(), m.contacts.size());
  for (size_t i = 0; i < m.contacts.size(); ++i) EXPECT_NEAR(back->contacts[i], m.contacts[i], 1e-5);
  const std::vector<Vec3> a = JointPositions(m.clip.skeleton, m.clip.motion);
  const std::vector<Vec3> b = JointPositions(back->clip.skeleton, back->clip.motion);
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) EXPECT_LT((a[i] - b[i]).Norm(), 0.01);  // 0.1 mm (6 digits)
  EXPECT_NEAR(back->clip.motion.frame_time, m.clip.motion.frame_time, 1e-9);
}

TEST(ReadMotionFile, BvhAndErrorsNameThePath) {
  TempDir dir;
  ASSERT_OK(WriteMotionFile(dir / "walk.bvh", OutputFormat::kBvh, TestMotion(5)));
  absl::StatusOr<ClientMotion> bvh = ReadMotionFile(dir / "walk.bvh");
  ASSERT_OK(bvh);
  EXPECT_EQ(bvh->clip.motion.num_frames, 5);
  EXPECT_STATUS(ReadMotionFile(dir / "none.json"), absl::StatusCode::kNotFound, "none.json");
  EXPECT_STATUS(ReadMotionFile(dir / "walk.txt"), absl::StatusCode::kInvalidArgument, "walk.txt: cannot tell");
  std::ofstream(dir / "bad.json") << "{\"format\": \"walkgen.motion.v1\", \"fps\": 30, \"skeleton\": [";
  EXPECT_STATUS(ReadMotionFile(dir / "bad.json"), absl::StatusCode::kInvalidArgument, "bad.json: json: not valid JSON");
  std::ofstream(dir / "other.json") << "{\"format\": \"something\"}";
  EXPECT_STATUS(ReadMotionFile(dir / "other.json"), absl::StatusCode::kInvalidArgument, "other.json: format:");
  std::ofstream(dir / "empty.json")
      << R"({"format": "walkgen.motion.v1", "fps": 30, "skeleton": [{"name": "Hips", "parent": -1, "offset": [0,90,0]}], "frames_data": []})";
  EXPECT_STATUS(ReadMotionFile(dir / "empty.json"), absl::StatusCode::kInvalidArgument, "no frames");
  std::ofstream(dir / "null.json")
      << R"({"format": "walkgen.motion.v1", "fps": 30, "skeleton": [{"name": "Hips", "parent": -1, "offset": [0,90,0]}],
            "frames_data": [{"root_position": [0, null, 0], "rotations": [[1,0,0,0]]}]})";
  EXPECT_STATUS(ReadMotionFile(dir / "null.json"), absl::StatusCode::kInvalidArgument,
                "frames_data[0].root_position: not a number");
}

}  // namespace
}  // namespace walkgen
