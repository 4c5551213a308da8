// PoseFormat.include_glb end to end: the in-process server returns Final.glb, tinygltf reads
// it, and its root path is the one the BVH of the same final describes.
#include <grpcpp/grpcpp.h>

#include "absl/time/clock.h"
#include "gtest/gtest.h"
#include "motion/bvh.h"
#include "server/server.h"
#include "tests/formats/gltf_reader.h"
#include "tests/testing/random_model.h"
#include "tests/testing/test_server.h"
#include "tests/testing/test_util.h"
#include "walkgen/v1/walkgen.grpc.pb.h"

namespace walkgen {
namespace {

TEST(GlbFinal, ServerReturnsAGlbMatchingItsBvh) {
  std::shared_ptr<MotionModel> model = testing::SharedTestModel(100, 1);
  ASSERT_NE(model, nullptr);
  absl::StatusOr<std::unique_ptr<WalkGenServer>> server = WalkGenServer::Start(testing::InProcessServerOptions(model));
  ASSERT_OK(server);
  auto stub = v1::WalkGen::NewStub(testing::LoopbackChannel((*server)->port()));
  v1::SynthesizeRequest r;
  r.set_content("walk");
  r.set_style("normal");
  r.set_seed(3);
  r.set_frames(40);
  r.set_sampler(v1::SAMPLER_DDIM);
  r.set_steps(2);
  r.mutable_format()->set_include_glb(true);
  r.mutable_format()->set_include_bvh(true);
  grpc::ClientContext ctx;
  ctx.set_deadline(absl::ToChronoTime(absl::Now() + absl::Seconds(60)));
  auto reader = stub->Synthesize(&ctx, r);
  v1::SynthesizeResponse msg;
  v1::Final final;
  while (reader->Read(&msg))
    if (msg.has_final()) final = msg.final();
  ASSERT_TRUE(reader->Finish().ok());
  ASSERT_FALSE(final.glb().empty());
  const tinygltf::Model m = testing::ParseGlb(final.glb());
  absl::StatusOr<BvhClip> bvh = ParseBvh(final.bvh());
  ASSERT_OK(bvh);
  const int n = bvh->skeleton.NumJoints();
  EXPECT_EQ(m.nodes.size(), static_cast<size_t>(n + 1));
  EXPECT_EQ(m.accessors[m.animations.at(0).samplers.at(0).input].count, 40u);
  const int hips = bvh->skeleton.Find("Hips");
  const std::vector<Vec3> want = JointPositions(bvh->skeleton, bvh->motion);
  for (int f = 0; f < 40; f += 13) {
    std::vector<Vec3> pos;
    std::vector<Quat> rot;
    testing::GlobalNodes(m, testing::PoseAtKeyframe(m, f), &pos, &rot);
    EXPECT_LT((pos[hips] - want[static_cast<size_t>(f) * n + hips] * 0.01).Norm(), 0.01) << "frame " << f;
  }
  // Without the option, no glb bytes travel.
  r.mutable_format()->set_include_glb(false);
  grpc::ClientContext ctx2;
  auto plain = stub->Synthesize(&ctx2, r);
  while (plain->Read(&msg)) {
    if (msg.has_final()) {
      EXPECT_TRUE(msg.final().glb().empty());
    }
  }
  EXPECT_TRUE(plain->Finish().ok());
  (*server)->Shutdown();
}

}  // namespace
}  // namespace walkgen
