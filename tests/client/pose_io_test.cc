// pose_io and preview without a server: catalog skeletons, poses to motions, BVH/JSON/CSV
// output and PNG previews.
#include "client/pose_io.h"

#include <cairo.h>
#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "absl/strings/match.h"
#include "absl/strings/str_split.h"
#include "client/preview.h"
#include "gtest/gtest.h"
#include "tests/testing/json_check.h"
#include "tests/testing/test_catalog.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

using ::walkgen::testing::JsonParser;
using ::walkgen::testing::JsonValue;
using ::walkgen::testing::TestCatalog;
using ::walkgen::testing::TestPoses;

using ::walkgen::testing::ReadFile;
using ::walkgen::testing::TempDir;

ClientMotion TestMotion(int frames) {
  const v1::Catalog cat = TestCatalog();
  google::protobuf::RepeatedPtrField<v1::Pose> poses;
  TestPoses(cat, frames, &poses);
  absl::StatusOr<Skeleton> sk = SkeletonFromCatalog(cat);
  EXPECT_OK(sk);
  absl::StatusOr<ClientMotion> m = MotionFromPoses(*sk, poses, cat.fps());
  EXPECT_OK(m);
  return *std::move(m);
}

TEST(SkeletonFromCatalog, SixChannelsPerJointAndEndSitesOnLeaves) {
  absl::StatusOr<Skeleton> sk = SkeletonFromCatalog(TestCatalog());
  ASSERT_OK(sk);
  ASSERT_EQ(sk->NumJoints(), 12);
  EXPECT_EQ(sk->NumChannels(), 72);
  for (const Joint& j : sk->joints) {
    EXPECT_EQ(j.RotationOrder(), (EulerOrder{2, 0, 1})) << j.name;
    EXPECT_EQ(j.has_end_site, j.name == "Head" || absl::StartsWith(j.name, "Toes")) << j.name;
  }
  EXPECT_EQ(sk->joints[1].parent, 0);
  EXPECT_DOUBLE_EQ(sk->joints[1].offset.y, 90);
  EXPECT_EQ(RootJoint(*sk), 1);
}

TEST(SkeletonFromCatalog, RejectsBadSkeletons) {
  v1::Catalog empty;
  EXPECT_STATUS(SkeletonFromCatalog(empty), absl::StatusCode::kInvalidArgument, "no joints");
  v1::Catalog forward = TestCatalog();
  forward.mutable_skeleton(2)->set_parent(5);
  EXPECT_STATUS(SkeletonFromCatalog(forward), absl::StatusCode::kInvalidArgument, "'Spine' has parent 5");
  v1::Catalog dup = TestCatalog();
  dup.mutable_skeleton(3)->set_name("Spine");
  EXPECT_STATUS(SkeletonFromCatalog(dup), absl::StatusCode::kInvalidArgument, "'Spine' appears twice");
  v1::Catalog two_roots = TestCatalog();
  two_roots.mutable_skeleton(4)->set_parent(-1);
  EXPECT_STATUS(SkeletonFromCatalog(two_roots), absl::StatusCode::kInvalidArgument, "'UpperLeg_L' has parent -1");
}

TEST(MotionFromPoses, RootLandsAtTheWirePositionAndBonesKeepTheirLengths) {
  const v1::Catalog cat = TestCatalog();
  google::protobuf::RepeatedPtrField<v1::Pose> poses;
  TestPoses(cat, 30, &poses);
  ASSERT_OK(SkeletonFromCatalog(cat));
  const Skeleton sk = *SkeletonFromCatalog(cat);
  absl::StatusOr<ClientMotion> m = MotionFromPoses(sk, poses, 30);
  ASSERT_OK(m);
  EXPECT_EQ(m->clip.motion.num_frames, 30);
  EXPECT_NEAR(m->clip.motion.frame_time, 1.0 / 30, 1e-12);
  ASSERT_EQ(m->contacts.size(), 30u * 4);
  EXPECT_FLOAT_EQ(m->contacts[0], 0.9f);
  const std::vector<Vec3> pos = JointPositions(sk, m->clip.motion);
  const int n = sk.NumJoints();
  for (int f = 0; f < 30; ++f) {
    const Vec3& hips = pos[f * n + 1];
    EXPECT_NEAR(hips.x, 0, 1e-4);
    EXPECT_NEAR(hips.y, 90, 1e-4);
    EXPECT_NEAR(hips.z, 3.0 * f, 1e-4);
    // Head: 60 cm straight above the hips (the yaw leaves vertical bones vertical).
    EXPECT_NEAR((pos[f * n + 3] - hips).Norm(), 60, 1e-4);
    EXPECT_NEAR(pos[f * n + 3].y, 150, 1e-4);
    // Shin length survives the knee rotation.
    EXPECT_NEAR((pos[f * n + 6] - pos[f * n + 5]).Norm(), 40, 1e-4);
  }
}

TEST(MotionFromPoses, RejectsMalformedPoses) {
  const v1::Catalog cat = TestCatalog();
  const Skeleton sk = *SkeletonFromCatalog(cat);
  google::protobuf::RepeatedPtrField<v1::Pose> poses;
  EXPECT_STATUS(MotionFromPoses(sk, poses, 30), absl::StatusCode::kInvalidArgument, "no frames");
  TestPoses(cat, 5, &poses);
  EXPECT_STATUS(MotionFromPoses(sk, poses, 0), absl::StatusCode::kInvalidArgument, "fps");

  auto short_rot = poses;
  short_rot.Mutable(2)->mutable_local_rotations()->RemoveLast();
  EXPECT_STATUS(MotionFromPoses(sk, short_rot, 30), absl::StatusCode::kInvalidArgument,
                "frame 2: 11 local rotations for a skeleton of 12 joints");
  auto zero = poses;
  zero.Mutable(3)->mutable_local_rotations(4)->set_w(0);
  EXPECT_STATUS(MotionFromPoses(sk, zero, 30), absl::StatusCode::kInvalidArgument,
                "frame 3: joint 'UpperLeg_L' has a degenerate rotation");
  auto nan = poses;
  nan.Mutable(1)->mutable_root_position()->set_y(std::nanf(""));
  EXPECT_STATUS(MotionFromPoses(sk, nan, 30), absl::StatusCode::kInvalidArgument, "frame 1: non-finite root");
  auto contacts = poses;
  contacts.Mutable(4)->mutable_foot_contacts()->RemoveLast();
  EXPECT_STATUS(MotionFromPoses(sk, contacts, 30), absl::StatusCode::kInvalidArgument, "frame 4: 3 foot contacts");
}

TEST(MotionFromPoses, UnnormalisedQuaternionsAreNormalised) {
  const v1::Catalog cat = TestCatalog();
  const Skeleton sk = *SkeletonFromCatalog(cat);
  google::protobuf::RepeatedPtrField<v1::Pose> poses;
  TestPoses(cat, 2, &poses);
  v1::Quaternion* q = poses.Mutable(0)->mutable_local_rotations(1);
  q->set_w(q->w() * 3);
  q->set_y(q->y() * 3);
  absl::StatusOr<ClientMotion> m = MotionFromPoses(sk, poses, 30);
  ASSERT_OK(m);
  const Quat& r = m->clip.motion.R(0, 1);
  EXPECT_NEAR(r.w * r.w + r.x * r.x + r.y * r.y + r.z * r.z, 1.0, 1e-9);
}

TEST(WriteMotionFile, BvhReadsBackWithTheSameFramesAndPositions) {
  TempDir dir;
  const ClientMotion m = TestMotion(40);
  const std::string path = dir / "walk.bvh";
  ASSERT_OK(WriteMotionFile(path, OutputFormat::kBvh, m));
  absl::StatusOr<BvhClip> back = ReadBvhFile(path);
  ASSERT_OK(back);
  EXPECT_EQ(back->motion.num_frames, 40);
  EXPECT_EQ(back->skeleton.NumJoints(), 12);
  EXPECT_NEAR(back->motion.frame_time, 1.0 / 30, 1e-6);
  const std::vector<Vec3> a = JointPositions(m.clip.skeleton, m.clip.motion);
  const std::vector<Vec3> b = JointPositions(back->skeleton, back->motion);
  ASSERT_EQ(a.size(), b.size());
  double worst = 0;
  for (size_t i = 0; i < a.size(); ++i) worst = std::max(worst, (a[i] - b[i]).Norm());
  EXPECT_LT(worst, 1e-3);  // BVH stores 6 decimals
  // The dataset's channel layout.
  EXPECT_TRUE(absl::StrContains(ReadFile(path), "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"));
}

TEST(MotionToJson, IsValidAndComplete) {
  const ClientMotion m = TestMotion(25);
  v1::Header h;
  h.set_content("walk");
  h.set_style("elderly");
  h.set_seed(18446744073709551615ull);
  h.set_sampler(v1::SAMPLER_DDIM);
  h.set_steps(20);
  h.set_model_version("v \"quoted\" \\ back\nslash");
  const std::string text = MotionToJson(m, MotionMetadata{&h});
  JsonValue doc;
  JsonParser parser;
  ASSERT_TRUE(parser.Parse(text, &doc)) << parser.error();
  EXPECT_EQ(doc["format"].string, "walkgen.motion.v1");
  EXPECT_EQ(doc["frames"].number, 25);
  EXPECT_EQ(doc["fps"].number, 30);
  EXPECT_EQ(doc["header"]["style"].string, "elderly");
  EXPECT_EQ(doc["header"]["seed"].string, "18446744073709551615");
  EXPECT_EQ(doc["header"]["sampler"].string, "SAMPLER_DDIM");
  EXPECT_EQ(doc["header"]["model_version"].string, "v \"quoted\" \\ back\nslash");
  ASSERT_EQ(doc["skeleton"].array.size(), 12u);
  EXPECT_EQ(doc["skeleton"][4]["name"].string, "UpperLeg_L");
  EXPECT_EQ(doc["skeleton"][4]["parent"].number, 1);
  ASSERT_EQ(doc["frames_data"].array.size(), 25u);
  const std::vector<Vec3> pos = JointPositions(m.clip.skeleton, m.clip.motion);
  for (int f = 0; f < 25; ++f) {
    const JsonValue& fr = doc["frames_data"][f];
    EXPECT_EQ(fr["frame"].number, f);
    ASSERT_EQ(fr["rotations"].array.size(), 12u);
    ASSERT_EQ(fr["rotations"][0].array.size(), 4u);
    ASSERT_EQ(fr["positions"].array.size(), 12u);
    ASSERT_EQ(fr["foot_contacts"].array.size(), 4u);
    EXPECT_NEAR(fr["positions"][3][1].number, pos[f * 12 + 3].y, 1e-3);
    EXPECT_NEAR(fr["root_position"][2].number, 3.0 * f, 1e-3);
  }
}

TEST(MotionToJson, EscapesJointNames) {
  ClientMotion m = TestMotion(2);
  m.clip.skeleton.joints[2].name = "Sp\"ine\\\t\x01";
  m.contacts.clear();
  JsonValue doc;
  JsonParser parser;
  ASSERT_TRUE(parser.Parse(MotionToJson(m), &doc)) << parser.error();
  EXPECT_EQ(doc["skeleton"][2]["name"].string, "Sp\"ine\\\t\x01");
  EXPECT_FALSE(doc.Has("header"));
  EXPECT_FALSE(doc["frames_data"][0].Has("foot_contacts"));
}

TEST(MotionToCsv, OneRowPerFrameAndJoint) {
  ClientMotion m = TestMotion(10);
  m.clip.skeleton.joints[3].name = "He,ad";
  const std::string csv = MotionToCsv(m);
  std::vector<std::string> lines = absl::StrSplit(csv, '\n', absl::SkipEmpty());
  ASSERT_EQ(lines.size(), 1u + 10 * 12);
  EXPECT_EQ(lines[0], "frame,time,joint,x,y,z");
  EXPECT_TRUE(absl::StartsWith(lines[1], "0,0,joint_Root,10,0,5")) << lines[1];
  EXPECT_TRUE(absl::StartsWith(lines[4], "0,0,\"He,ad\",0,150,")) << lines[4];
  EXPECT_TRUE(absl::StartsWith(lines[1 + 12 * 9 + 1], "9,0.3,Hips,0,90,27")) << lines[1 + 12 * 9 + 1];
}

TEST(OutputFormat, FromNamesAndExtensions) {
  EXPECT_EQ(*FormatFromPath("a/b/walk.BVH"), OutputFormat::kBvh);
  EXPECT_EQ(*FormatFromPath("walk.json"), OutputFormat::kJson);
  EXPECT_EQ(*FormatFromPath("walk.csv"), OutputFormat::kCsv);
  EXPECT_STATUS(FormatFromPath("walk.txt"), absl::StatusCode::kInvalidArgument, "'walk.txt'");
  EXPECT_STATUS(FormatFromPath("walk"), absl::StatusCode::kInvalidArgument, "--format");
  EXPECT_EQ(*ParseOutputFormat("Json"), OutputFormat::kJson);
  EXPECT_STATUS(ParseOutputFormat("fbx"), absl::StatusCode::kInvalidArgument, "unknown format 'fbx'");
}

TEST(WriteMotionFile, UnwritablePathsFailWithThePath) {
  TempDir dir;
  const ClientMotion m = TestMotion(3);
  EXPECT_STATUS(WriteMotionFile(dir / "missing/walk.bvh", OutputFormat::kBvh, m), absl::StatusCode::kNotFound,
                "missing/walk.bvh");
  EXPECT_STATUS(CheckWritable(dir / "missing/walk.bvh"), absl::StatusCode::kNotFound, "missing/walk.bvh");
  EXPECT_STATUS(CheckWritable(dir.path()), absl::StatusCode::kInvalidArgument, "is a folder");
  EXPECT_OK(CheckWritable(dir / "new.bvh"));
  EXPECT_FALSE(std::filesystem::exists(dir / "new.bvh"));  // the check creates nothing
  if (geteuid() != 0) {  // root ignores permissions
    const std::string ro = dir / "ro";
    std::filesystem::create_directory(ro);
    chmod(ro.c_str(), 0555);
    EXPECT_STATUS(CheckWritable(ro + "/walk.bvh"), absl::StatusCode::kPermissionDenied, "ro/walk.bvh");
    EXPECT_STATUS(WriteMotionFile(ro + "/walk.bvh", OutputFormat::kJson, m), absl::StatusCode::kPermissionDenied,
                  "ro/walk.bvh");
    chmod(ro.c_str(), 0755);
  }
  // A failed write leaves no temp file behind.
  for (const auto& e : std::filesystem::recursive_directory_iterator(dir.path()))
    EXPECT_FALSE(absl::StrContains(e.path().string(), ".tmp.")) << e.path();
}

TEST(ClientMotionFromBvh, EstimatesContactsOnTheDatasetSkeleton) {
  const ClientMotion m = TestMotion(20);
  absl::StatusOr<ClientMotion> back = ClientMotionFromBvh(m.clip);
  ASSERT_OK(back);
  EXPECT_EQ(back->contacts.size(), 20u * 4);
  BvhClip other = m.clip;
  other.skeleton.joints[6].name = "LeftFoot";  // not the dataset's naming
  back = ClientMotionFromBvh(other);
  ASSERT_OK(back);
  EXPECT_TRUE(back->contacts.empty());
}

struct Png {
  int width = 0, height = 0;
  int non_white = 0, orange = 0, blue = 0, red = 0;
};

Png ReadPng(const std::string& path) {
  Png out;
  cairo_surface_t* s = cairo_image_surface_create_from_png(path.c_str());
  if (cairo_surface_status(s) != CAIRO_STATUS_SUCCESS) {
    cairo_surface_destroy(s);
    return out;
  }
  out.width = cairo_image_surface_get_width(s);
  out.height = cairo_image_surface_get_height(s);
  const unsigned char* data = cairo_image_surface_get_data(s);
  const int stride = cairo_image_surface_get_stride(s);
  for (int y = 0; y < out.height; ++y)
    for (int x = 0; x < out.width; ++x) {
      const uint32_t px = *reinterpret_cast<const uint32_t*>(data + y * stride + 4 * x);
      const int r = (px >> 16) & 255, g = (px >> 8) & 255, b = px & 255;
      if (r < 240 || g < 240 || b < 240) ++out.non_white;
      if (r > 230 && g > 110 && g < 170 && b < 40) ++out.orange;
      if (b > 180 && r < 80) ++out.blue;
      if (r > 180 && b < 80 && g < 80) ++out.red;
    }
  cairo_surface_destroy(s);
  return out;
}

TEST(RenderPreviewPng, WritesAFilmstripOfTheDocumentedSize) {
  TempDir dir;
  const ClientMotion m = TestMotion(60);
  const std::string path = dir / "walk.png";
  ASSERT_OK(RenderPreviewPng(m, path));
  const Png png = ReadPng(path);
  EXPECT_EQ(png.width, 1200);
  EXPECT_EQ(png.height, 400);
  EXPECT_GT(png.non_white, 5000);  // figures, grid and path were drawn
  EXPECT_GT(png.orange, 50);       // contact markers
  EXPECT_GT(png.blue, 200);        // left limbs
  EXPECT_GT(png.red, 200);         // right limbs and end marker

  ClientMotion no_contacts = m;
  no_contacts.contacts.clear();
  ASSERT_OK(RenderPreviewPng(no_contacts, path, PreviewOptions{800, 300, 3}));
  const Png small = ReadPng(path);
  EXPECT_EQ(small.width, 800);
  EXPECT_EQ(small.height, 300);
  EXPECT_EQ(small.orange, 0);

  ClientMotion one = TestMotion(1);  // a single frame still renders
  EXPECT_OK(RenderPreviewPng(one, path));
}

TEST(RenderPreviewPng, RejectsBadOptionsAndPaths) {
  TempDir dir;
  const ClientMotion m = TestMotion(5);
  EXPECT_STATUS(RenderPreviewPng(m, dir / "a.png", PreviewOptions{1200, 400, 0}), absl::StatusCode::kInvalidArgument,
                "figures");
  EXPECT_STATUS(RenderPreviewPng(m, dir / "a.png", PreviewOptions{400, 400, 4}), absl::StatusCode::kInvalidArgument,
                "width");
  EXPECT_STATUS(RenderPreviewPng(m, dir / "no/a.png"), absl::StatusCode::kNotFound, "no/a.png");
  ClientMotion empty;
  EXPECT_STATUS(RenderPreviewPng(empty, dir / "a.png"), absl::StatusCode::kInvalidArgument, "empty");
}

}  // namespace
}  // namespace walkgen
