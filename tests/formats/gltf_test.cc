#include "formats/gltf.h"

#include <cmath>
#include <filesystem>
#include <fstream>

#include <nlohmann/json.hpp>

#include "gtest/gtest.h"
#include "motion/bvh.h"
#include "motion/dataset.h"
#include "tests/formats/gltf_reader.h"
#include "tests/testing/motions.h"
#include "tests/testing/skeletons.h"
#include "tests/testing/test_util.h"

namespace walkgen::formats {
namespace {

using testing::GlobalNodes;
using testing::ParseGlb;
using testing::PoseAtKeyframe;

BvhClip WalkClip(int frames = 45) {
  BvhClip clip;
  clip.skeleton = testing::SyntheticSkeleton();
  clip.motion = testing::CurvedWalk(clip.skeleton, frames);
  return clip;
}

// The root (Hips) path of the glTF at every keyframe against the same clip written as BVH
// and read back (what a BVH importer sees), in metres.
double WorstRootError(const tinygltf::Model& model, const BvhClip& clip) {
  absl::StatusOr<BvhClip> bvh = ParseBvh(WriteBvh(clip));
  EXPECT_TRUE(bvh.ok()) << bvh.status();
  const std::vector<Vec3> want = JointPositions(bvh->skeleton, bvh->motion);
  const int n = bvh->skeleton.NumJoints();
  const int root = GltfRootJoint(bvh->skeleton);
  const int node = testing::NodeNamed(model, bvh->skeleton.joints[root].name);
  EXPECT_GE(node, 0);
  double worst = 0;
  for (int f = 0; f < bvh->motion.num_frames; ++f) {
    std::vector<Vec3> pos;
    std::vector<Quat> rot;
    GlobalNodes(model, PoseAtKeyframe(model, f), &pos, &rot);
    worst = std::max(worst, (pos[node] - want[static_cast<size_t>(f) * n + root] * kCmToMetres).Norm());
  }
  return worst;
}

TEST(GltfTest, StructureSkinAndAnimation) {
  const BvhClip clip = WalkClip(45);
  absl::StatusOr<std::string> glb = ClipToGlb(clip);
  ASSERT_OK(glb);
  ASSERT_GE(glb->size(), 12u);
  EXPECT_EQ(glb->substr(0, 4), "glTF");
  const tinygltf::Model m = ParseGlb(*glb);
  const int n = clip.skeleton.NumJoints();
  EXPECT_EQ(m.asset.version, "2.0");
  ASSERT_EQ(m.nodes.size(), static_cast<size_t>(n + 1));  // the joints and the figure
  for (int j = 0; j < n; ++j) EXPECT_EQ(m.nodes[j].name, clip.skeleton.joints[j].name);
  // Joints carry their rest offsets (metres) as translations.
  const int spine = clip.skeleton.Find("Spine");
  EXPECT_NEAR(m.nodes[spine].translation[1], 0.15, 1e-6);
  ASSERT_EQ(m.skins.size(), 1u);
  EXPECT_EQ(m.skins[0].joints.size(), static_cast<size_t>(n));
  EXPECT_EQ(m.accessors[m.skins[0].inverseBindMatrices].count, static_cast<size_t>(n));
  EXPECT_EQ(m.accessors[m.skins[0].inverseBindMatrices].type, TINYGLTF_TYPE_MAT4);
  ASSERT_EQ(m.meshes.size(), 1u);
  EXPECT_EQ(m.meshes[0].primitives.size(), 3u);  // centre, left, right
  EXPECT_EQ(m.nodes[n].skin, 0);
  EXPECT_EQ(m.nodes[n].mesh, 0);
  ASSERT_EQ(m.scenes.size(), 1u);

  ASSERT_EQ(m.animations.size(), 1u);
  const tinygltf::Animation& a = m.animations[0];
  EXPECT_EQ(a.name, "walk");
  int rotations = 0, translations = 0;
  for (const tinygltf::AnimationChannel& c : a.channels) {
    const tinygltf::AnimationSampler& s = a.samplers[c.sampler];
    EXPECT_EQ(s.interpolation, "LINEAR");
    const tinygltf::Accessor& in = m.accessors[s.input];
    EXPECT_EQ(in.count, 45u);
    ASSERT_EQ(in.minValues.size(), 1u);
    EXPECT_DOUBLE_EQ(in.minValues[0], 0.0);
    EXPECT_NEAR(in.maxValues[0], 44.0 / 30.0, 1e-6);
    EXPECT_EQ(m.accessors[s.output].count, 45u);
    if (c.target_path == "rotation") ++rotations;
    if (c.target_path == "translation") {
      ++translations;
      EXPECT_EQ(m.nodes[c.target_node].name, "Hips");  // the other joints keep their offsets
    }
  }
  EXPECT_EQ(rotations, n);
  EXPECT_EQ(translations, 1);
}

TEST(GltfTest, RootPathMatchesTheBvhExport) {
  const BvhClip clip = WalkClip(90);
  absl::StatusOr<std::string> glb = ClipToGlb(clip);
  ASSERT_OK(glb);
  EXPECT_LT(WorstRootError(ParseGlb(*glb), clip), 0.01);  // 1 cm
}

TEST(GltfTest, EveryJointMatchesForwardKinematics) {
  const BvhClip clip = WalkClip(30);
  const tinygltf::Model m = ParseGlb(*ClipToGlb(clip));
  const std::vector<Vec3> want = JointPositions(clip.skeleton, clip.motion);
  const int n = clip.skeleton.NumJoints();
  for (int f = 0; f < 30; f += 7) {
    std::vector<Vec3> pos;
    std::vector<Quat> rot;
    GlobalNodes(m, PoseAtKeyframe(m, f), &pos, &rot);
    for (int j = 0; j < n; ++j)
      EXPECT_LT((pos[j] - want[static_cast<size_t>(f) * n + j] * kCmToMetres).Norm(), 1e-4) << "frame " << f << " joint " << j;
  }
}

// Linear-blend skinning with our inverse bind matrices: at the bind pose (frame 0) every
// vertex stays put, and later each vertex keeps its distance to the joint it is bound to.
TEST(GltfTest, InverseBindMatricesSkinTheFigure) {
  const BvhClip clip = WalkClip(40);
  const tinygltf::Model m = ParseGlb(*ClipToGlb(clip));
  const std::vector<float> ibm = testing::AccessorFloats(m, m.skins[0].inverseBindMatrices);
  auto apply = [](const float* mat, const Quat& r, const Vec3& t, const Vec3& v) {
    const Vec3 b{mat[0] * v.x + mat[4] * v.y + mat[8] * v.z + mat[12], mat[1] * v.x + mat[5] * v.y + mat[9] * v.z + mat[13],
                 mat[2] * v.x + mat[6] * v.y + mat[10] * v.z + mat[14]};
    return t + r.Rotate(b);
  };
  for (int f : {0, 25}) {
    std::vector<Vec3> pos;
    std::vector<Quat> rot;
    GlobalNodes(m, PoseAtKeyframe(m, f), &pos, &rot);
    std::vector<Vec3> bind_pos;
    std::vector<Quat> bind_rot;
    GlobalNodes(m, PoseAtKeyframe(m, 0), &bind_pos, &bind_rot);
    for (const tinygltf::Primitive& p : m.meshes[0].primitives) {
      const std::vector<float> v = testing::AccessorFloats(m, p.attributes.at("POSITION"));
      const tinygltf::Accessor& ja = m.accessors[p.attributes.at("JOINTS_0")];
      ASSERT_EQ(ja.componentType, TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT);
      const tinygltf::BufferView& jv = m.bufferViews[ja.bufferView];
      const uint16_t* joints = reinterpret_cast<const uint16_t*>(m.buffers[0].data.data() + jv.byteOffset);
      ASSERT_EQ(ja.count * 3, v.size());
      for (size_t i = 0; i < ja.count; i += 5) {
        const int joint = m.skins[0].joints[joints[i * 4]];
        const Vec3 rest{v[i * 3], v[i * 3 + 1], v[i * 3 + 2]};
        const Vec3 skinned = apply(&ibm[joint * 16], rot[joint], pos[joint], rest);
        if (f == 0) {
          EXPECT_LT((skinned - rest).Norm(), 1e-5);
        } else {
          EXPECT_NEAR((skinned - pos[joint]).Norm(), (rest - bind_pos[joint]).Norm(), 1e-5);
        }
      }
    }
  }
}

TEST(GltfTest, FigureStandsOnTheFloorInMetres) {
  const tinygltf::Model m = ParseGlb(*ClipToGlb(WalkClip(10)));
  const tinygltf::Accessor& pos = m.accessors[m.meshes[0].primitives[0].attributes.at("POSITION")];
  ASSERT_EQ(pos.maxValues.size(), 3u);
  // The synthetic walk's hips are at 0.9 m and the head above 1.45 m: +Y up, metres.
  EXPECT_GT(pos.maxValues[1], 1.45);
  EXPECT_LT(pos.maxValues[1], 2.0);
}

TEST(GltfTest, TextGltfReferencesItsBin) {
  const BvhClip clip = WalkClip(20);
  absl::StatusOr<GltfFiles> files = ClipToGltf(clip, "walk.bin");
  ASSERT_OK(files);
  const nlohmann::json doc = nlohmann::json::parse(files->json);
  EXPECT_EQ(doc["buffers"][0]["uri"], "walk.bin");
  EXPECT_EQ(doc["buffers"][0]["byteLength"], files->bin.size());
  const std::filesystem::path dir = std::filesystem::path(::testing::TempDir()) / "gltf_text_test";
  std::filesystem::create_directories(dir);
  std::ofstream(dir / "walk.bin", std::ios::binary) << files->bin;
  tinygltf::TinyGLTF loader;
  tinygltf::Model m;
  std::string err, warn;
  ASSERT_TRUE(loader.LoadASCIIFromString(&m, &err, &warn, files->json.data(), files->json.size(), dir.string())) << err;
  EXPECT_EQ(m.nodes.size(), static_cast<size_t>(clip.skeleton.NumJoints() + 1));
  EXPECT_LT(WorstRootError(m, clip), 0.01);
}

TEST(GltfTest, NoMeshGivesABareSkeleton) {
  GltfOptions options;
  options.mesh = false;
  options.animation_name = "elderly";
  const tinygltf::Model m = ParseGlb(*ClipToGlb(WalkClip(5), options));
  EXPECT_TRUE(m.meshes.empty());
  EXPECT_EQ(m.animations[0].name, "elderly");
}

TEST(GltfTest, OneFrameAndOtherSkeletons) {
  BvhClip clip;
  clip.skeleton = testing::BandaiLikeSkeleton();  // rotation-only joints, end sites
  clip.motion = testing::RestMotion(clip.skeleton, 1);
  const tinygltf::Model m = ParseGlb(*ClipToGlb(clip));
  EXPECT_EQ(m.accessors[m.animations[0].samplers[0].input].count, 1u);
  EXPECT_LT(WorstRootError(m, clip), 0.01);
}

TEST(GltfTest, NonUtf8NamesBecomeUtf8) {
  BvhClip clip = WalkClip(3);
  clip.skeleton.joints[2].name = "Sp\xE9ine";  // Latin-1
  const tinygltf::Model m = ParseGlb(*ClipToGlb(clip));
  EXPECT_EQ(m.nodes[2].name, "Sp\xC3\xA9ine");
}

TEST(GltfTest, RefusesWhatItCannotRepresent) {
  BvhClip empty = WalkClip(3);
  empty.motion.Resize(0, empty.skeleton.NumJoints());
  EXPECT_STATUS(ClipToGlb(empty), absl::StatusCode::kInvalidArgument, "no frames");
  BvhClip nan = WalkClip(3);
  nan.motion.T(2, 1).y = std::nan("");
  EXPECT_STATUS(ClipToGlb(nan), absl::StatusCode::kInvalidArgument, "frame 2, joint 1: non-finite translation");
  BvhClip inf = WalkClip(3);
  inf.motion.R(1, 4).x = INFINITY;
  EXPECT_STATUS(ClipToGlb(inf), absl::StatusCode::kInvalidArgument, "frame 1, joint 4");
  BvhClip zero = WalkClip(3);
  zero.motion.R(0, 3) = {0, 0, 0, 0};
  EXPECT_STATUS(ClipToGltf(zero, "x.bin"), absl::StatusCode::kInvalidArgument, "degenerate");
  BvhClip time = WalkClip(3);
  time.motion.frame_time = 0;
  EXPECT_STATUS(ClipToGlb(time), absl::StatusCode::kInvalidArgument, "frame time");
  BvhClip none;
  EXPECT_STATUS(ClipToGlb(none), absl::StatusCode::kInvalidArgument, "no joints");
}

TEST(GltfTest, RealClipRootPathWithinOneCentimetre) {
  SKIP_WITHOUT_DATA();
  absl::StatusOr<std::vector<ClipInfo>> clips = IndexDataset(testing::DataDir());
  ASSERT_OK(clips);
  ASSERT_FALSE(clips->empty());
  for (size_t i : {size_t{0}, clips->size() / 2, clips->size() - 1}) {
    absl::StatusOr<BvhClip> clip = ReadBvhFile((*clips)[i].path);
    ASSERT_OK(clip);
    const tinygltf::Model m = ParseGlb(*ClipToGlb(*clip));
    EXPECT_EQ(m.accessors[m.animations[0].samplers[0].input].count, static_cast<size_t>(clip->motion.num_frames));
    EXPECT_LT(WorstRootError(m, *clip), 0.01) << (*clips)[i].path;
  }
}

}  // namespace
}  // namespace walkgen::formats
