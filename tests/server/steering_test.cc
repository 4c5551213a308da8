// Issue 11 end to end in process: placement, paths, continuation and style mixes through
// the service, batched with other jobs, with a small random model (the root channels are
// imputed, so a random body still follows its path exactly where the test looks).
#include <algorithm>
#include <cmath>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include <grpcpp/grpcpp.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "gtest/gtest.h"
#include "motion/steering.h"
#include "server/server.h"
#include "motion/dataset.h"
#include "tests/testing/random_model.h"
#include "tests/testing/test_server.h"
#include "tests/testing/test_util.h"
#include "walkgen/v1/walkgen.grpc.pb.h"

namespace walkgen {
namespace {

// A tiny random model whose decoded walks move forward at about 3.8 cm/frame (the mean of
// the forward-velocity feature), like a real walk, and stand at hip height.
absl::StatusOr<std::unique_ptr<MotionModel>> RandomModel(uint64_t seed) {
  const Skeleton sk = BandaiNamcoSkeleton();
  const int D = FeatureSpec::ForSkeleton(sk)->Dim();
  NormStats stats;
  stats.mean.assign(D, 0.0f);
  stats.std.assign(D, 1.0f);
  stats.mean[0] = 90.0f;
  stats.mean[2] = 3.8f;
  stats.std[1] = stats.std[2] = 0.5f;
  stats.std[3] = 0.02f;
  ModelConfig config;
  config.base_channels = 16;
  config.blocks_per_level = 1;
  config.embed_dim = 32;
  config.diffusion_steps = 100;
  return MotionModel::CreateRandom(config, sk, stats, seed);
}

std::shared_ptr<MotionModel> Model() {
  static std::shared_ptr<MotionModel> model = []() -> std::shared_ptr<MotionModel> {
    absl::StatusOr<std::unique_ptr<MotionModel>> m = RandomModel(3);
    if (!m.ok()) {
      ADD_FAILURE() << m.status();
      return nullptr;
    }
    return std::shared_ptr<MotionModel>(std::move(m).value());
  }();
  return model;
}

struct Outcome {
  grpc::Status status;
  v1::Header header;
  v1::Final final;
};

v1::SynthesizeRequest Walk(uint64_t seed, int frames = 60) {
  v1::SynthesizeRequest r;
  r.set_content("walk");
  r.set_style("normal");
  r.set_seed(seed);
  if (frames > 0) r.set_frames(frames);
  r.set_sampler(v1::SAMPLER_DDIM);
  r.set_steps(8);
  return r;
}

v1::Waypoint Point(float x, float z, int frame = -1) {
  v1::Waypoint w;
  w.set_x(x);
  w.set_z(z);
  if (frame >= 0) w.set_frame(frame);
  return w;
}

double Dist2(const v1::Vec3& a, double x, double z) { return std::hypot(a.x() - x, a.z() - z); }

class SteeringTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_NE(Model(), nullptr);
    ServerOptions o = testing::InProcessServerOptions(Model());
    o.batching.max_wait = absl::Milliseconds(20);  // lets concurrent requests share passes
    absl::StatusOr<std::unique_ptr<WalkGenServer>> s = WalkGenServer::Start(o);
    ASSERT_OK(s);
    server_ = std::move(s).value();
    channel_ = testing::LoopbackChannel(server_->port());
    stub_ = v1::WalkGen::NewStub(channel_);
  }

  Outcome Run(const v1::SynthesizeRequest& r) { return Call(r, &v1::WalkGen::Stub::Synthesize); }
  Outcome RunTransfer(const v1::TransferRequest& r) { return Call(r, &v1::WalkGen::Stub::Transfer); }

  template <typename Request, typename Method>
  Outcome Call(const Request& r, Method method) {
    grpc::ClientContext ctx;
    ctx.set_deadline(absl::ToChronoTime(absl::Now() + absl::Seconds(60)));
    auto reader = (stub_.get()->*method)(&ctx, r);
    Outcome out;
    v1::SynthesizeResponse m;
    while (reader->Read(&m)) {
      if (m.has_header()) out.header = m.header();
      if (m.has_final()) out.final = m.final();
    }
    out.status = reader->Finish();
    return out;
  }

  std::unique_ptr<WalkGenServer> server_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::WalkGen::Stub> stub_;
};

// The same walk, placed: every root position moved and turned rigidly, heights and local
// rotations (below the root) unchanged.
void ExpectRigidlyPlaced(const v1::Final& origin, const v1::Final& placed, double x, double z, double yaw) {
  ASSERT_EQ(origin.poses_size(), placed.poses_size());
  const double c = std::cos(yaw), s = std::sin(yaw);
  for (int f = 0; f < origin.poses_size(); ++f) {
    const v1::Vec3& a = origin.poses(f).root_position();
    const v1::Vec3& b = placed.poses(f).root_position();
    EXPECT_NEAR(b.x(), x + a.x() * c + a.z() * s, 0.05) << f;
    EXPECT_NEAR(b.z(), z - a.x() * s + a.z() * c, 0.05) << f;
    EXPECT_NEAR(b.y(), a.y(), 1e-3) << f;
    const v1::Quaternion& q = origin.poses(f).local_rotations(5);
    const v1::Quaternion& p = placed.poses(f).local_rotations(5);
    EXPECT_NEAR(std::abs(q.w() * p.w() + q.x() * p.x() + q.y() * p.y() + q.z() * p.z()), 1.0, 1e-4) << f;
  }
}

TEST_F(SteeringTest, PlacementPutsSynthesisAndTransferInTheWorld) {
  const Outcome origin = Run(Walk(7));
  ASSERT_TRUE(origin.status.ok()) << origin.status.error_message();
  v1::SynthesizeRequest r = Walk(7);
  r.mutable_start()->set_x(500);
  r.mutable_start()->set_z(-200);
  r.mutable_start()->set_yaw(M_PI / 2);
  const Outcome placed = Run(r);
  ASSERT_TRUE(placed.status.ok()) << placed.status.error_message();
  EXPECT_FLOAT_EQ(placed.header.start().x(), 500);
  ExpectRigidlyPlaced(origin.final, placed.final, 500, -200, M_PI / 2);

  // Transfer: the restyled motion starts at the given place; without one, where the input does.
  v1::SynthesizeRequest src = Walk(8, 48);
  src.mutable_format()->set_include_bvh(true);
  const Outcome walk = Run(src);
  ASSERT_TRUE(walk.status.ok());
  v1::TransferRequest t;
  t.set_bvh(walk.final.bvh());
  t.set_style("elderly");
  t.set_seed(3);
  t.set_sampler(v1::SAMPLER_DDIM);
  const Outcome same = RunTransfer(t);
  t.mutable_start()->set_x(-100);
  t.mutable_start()->set_z(40);
  t.mutable_start()->set_yaw(-1.0f);
  const Outcome moved = RunTransfer(t);
  ASSERT_TRUE(same.status.ok() && moved.status.ok()) << same.status.error_message() << moved.status.error_message();
  EXPECT_LT(Dist2(moved.final.poses(0).root_position(), -100, 40), 0.05);
  EXPECT_LT(Dist2(same.final.poses(0).root_position(), walk.final.poses(0).root_position().x(),
                  walk.final.poses(0).root_position().z()), 0.05);
}

TEST_F(SteeringTest, APathWithoutALengthIsWalkedToItsEnd) {
  v1::SynthesizeRequest r = Walk(11, 0);
  r.mutable_start()->set_yaw(M_PI / 2);  // facing +X, along the first leg
  *r.mutable_path()->add_waypoints() = Point(300, 0);
  *r.mutable_path()->add_waypoints() = Point(300, 300);
  const Outcome o = Run(r);
  ASSERT_TRUE(o.status.ok()) << o.status.error_message();
  // As many frames as the style takes for 600 cm at the calibrated pace.
  const double speed = server_->model().info().WalkSpeed(0, 0, {});
  EXPECT_NEAR(o.header.frames(), 600 / speed, 0.06 * 600 / speed);  // the rounded corner is shorter
  ASSERT_EQ(o.final.poses_size(), static_cast<int>(o.header.frames()));
  const Polyline path({{0, 0}, {300, 0}, {300, 300}});
  double sum = 0;
  for (const v1::Pose& p : o.final.poses()) sum += path.Distance(p.root_position().x(), p.root_position().z());
  EXPECT_LT(sum / o.final.poses_size(), 15.0) << "mean cm from the path";
  EXPECT_LT(Dist2(o.final.poses(o.final.poses_size() - 1).root_position(), 300, 300), 20.0);
}

TEST_F(SteeringTest, TimedWaypointsAreReachedOnTime) {
  v1::SynthesizeRequest r = Walk(12, 90);
  *r.mutable_path()->add_waypoints() = Point(0, 120, 40);
  *r.mutable_path()->add_waypoints() = Point(80, 200, 80);
  const Outcome o = Run(r);
  ASSERT_TRUE(o.status.ok()) << o.status.error_message();
  EXPECT_LT(Dist2(o.final.poses(40).root_position(), 0, 120), 15.0);
  EXPECT_LT(Dist2(o.final.poses(80).root_position(), 80, 200), 15.0);
}

// The second segment starts where the first ends: its first frame is one step on from the
// last history frame, not a jump back to the origin.
TEST_F(SteeringTest, AContinuedWalkContinuesItsHistory) {
  v1::SynthesizeRequest first = Walk(21, 60);
  first.mutable_start()->set_x(1000);
  first.mutable_start()->set_z(50);
  const Outcome a = Run(first);
  ASSERT_TRUE(a.status.ok());
  v1::SynthesizeRequest next = Walk(22, 45);
  for (int f = 40; f < 60; ++f) {
    v1::Pose* p = next.add_history();
    *p->mutable_root_position() = a.final.poses(f).root_position();
    *p->mutable_local_rotations() = a.final.poses(f).local_rotations();
  }
  const Outcome b = Run(next);
  ASSERT_TRUE(b.status.ok()) << b.status.error_message();
  EXPECT_EQ(b.header.history_frames(), 20u);
  ASSERT_EQ(b.final.poses_size(), 45);
  const v1::Vec3& last = a.final.poses(59).root_position();
  const v1::Vec3& prev = a.final.poses(58).root_position();
  const v1::Vec3& seam = b.final.poses(0).root_position();
  const double step = std::hypot(last.x() - prev.x(), last.z() - prev.z());
  const double jump = std::hypot(seam.x() - last.x(), seam.z() - last.z());
  EXPECT_LT(jump, step + 3.0) << "cm from the last history frame to the first new one (a step is " << step << ")";
  EXPECT_NEAR(seam.y(), last.y(), 5.0);
  // The header says where the generated frames begin: one step on from the history's end.
  EXPECT_LT(std::hypot(b.header.start().x() - seam.x(), b.header.start().z() - seam.z()), 0.5);
}

// The few-step sampler steers too: its refining passes are the model's own, with the path
// and the history imposed on each of them as on DDIM's.
TEST_F(SteeringTest, TheFewStepSamplerFollowsAPathAndContinuesAHistory) {
  if (!Model()->info().HasFastSampler()) {
    absl::StatusOr<std::unique_ptr<MotionModel>> student = RandomModel(4);
    ASSERT_OK(student);
    ASSERT_OK(Model()->AttachStudent(std::move(student).value()));
  }
  v1::SynthesizeRequest r = Walk(13, 0);
  r.set_sampler(v1::SAMPLER_FAST);
  r.set_steps(0);  // the default, 3 passes
  r.mutable_start()->set_yaw(M_PI / 2);
  *r.mutable_path()->add_waypoints() = Point(300, 0);
  *r.mutable_path()->add_waypoints() = Point(300, 300);
  const Outcome o = Run(r);
  ASSERT_TRUE(o.status.ok()) << o.status.error_message();
  EXPECT_EQ(o.header.sampler(), v1::SAMPLER_FAST);
  EXPECT_EQ(o.header.steps(), 3u);
  ASSERT_GT(o.final.poses_size(), 0);
  const Polyline path({{0, 0}, {300, 0}, {300, 300}});
  double sum = 0;
  for (const v1::Pose& p : o.final.poses()) sum += path.Distance(p.root_position().x(), p.root_position().z());
  EXPECT_LT(sum / o.final.poses_size(), 15.0) << "mean cm from the path";
  EXPECT_LT(Dist2(o.final.poses(o.final.poses_size() - 1).root_position(), 300, 300), 20.0);

  v1::SynthesizeRequest next = Walk(14, 45);
  next.set_sampler(v1::SAMPLER_FAST);
  next.set_steps(0);
  const int n = o.final.poses_size();
  for (int f = n - 20; f < n; ++f) {
    v1::Pose* p = next.add_history();
    *p->mutable_root_position() = o.final.poses(f).root_position();
    *p->mutable_local_rotations() = o.final.poses(f).local_rotations();
  }
  const Outcome b = Run(next);
  ASSERT_TRUE(b.status.ok()) << b.status.error_message();
  ASSERT_EQ(b.final.poses_size(), 45);
  const v1::Vec3& last = o.final.poses(n - 1).root_position();
  const v1::Vec3& prev = o.final.poses(n - 2).root_position();
  const v1::Vec3& seam = b.final.poses(0).root_position();
  const double step = std::hypot(last.x() - prev.x(), last.z() - prev.z());
  EXPECT_LT(std::hypot(seam.x() - last.x(), seam.z() - last.z()), step + 3.0) << "cm across the seam";
}

TEST_F(SteeringTest, ConstrainedJobsGiveTheSamePosesAloneOrBatched) {
  v1::SynthesizeRequest path = Walk(31, 0);
  *path.mutable_path()->add_waypoints() = Point(100, 200);
  *path.mutable_path()->add_waypoints() = Point(-50, 400);
  path.mutable_path()->set_final_yaw(1.0f);
  v1::SynthesizeRequest placed = Walk(32, 70);
  placed.mutable_start()->set_x(30);
  placed.mutable_start()->set_yaw(2.0f);
  const Outcome path_alone = Run(path);
  const Outcome placed_alone = Run(placed);
  ASSERT_TRUE(path_alone.status.ok() && placed_alone.status.ok());

  std::vector<Outcome> outs(10);
  std::vector<std::thread> threads;
  for (int i = 0; i < 10; ++i)
    threads.emplace_back([&, i] {
      outs[i] = i == 0 ? Run(path) : i == 1 ? Run(placed) : Run(Walk(100 + i, 30 + 10 * i));
    });
  for (std::thread& t : threads) t.join();
  ASSERT_TRUE(outs[0].status.ok() && outs[1].status.ok());
  for (const auto& [alone, batched] : {std::pair{&path_alone, &outs[0]}, std::pair{&placed_alone, &outs[1]}}) {
    ASSERT_EQ(alone->final.poses_size(), batched->final.poses_size());
    for (int f = 0; f < alone->final.poses_size(); ++f) {
      EXPECT_NEAR(alone->final.poses(f).root_position().x(), batched->final.poses(f).root_position().x(), 1e-2);
      EXPECT_NEAR(alone->final.poses(f).root_position().z(), batched->final.poses(f).root_position().z(), 1e-2);
      EXPECT_NEAR(alone->final.poses(f).local_rotations(3).x(), batched->final.poses(f).local_rotations(3).x(), 1e-4);
    }
  }
}

TEST_F(SteeringTest, BadSteeringInputsNameTheField) {
  struct Case {
    const char* name;
    std::function<void(v1::SynthesizeRequest*)> edit;
    const char* message;
  };
  auto history = [](int frames, int joints) {
    return [frames, joints](v1::SynthesizeRequest* r) {
      for (int f = 0; f < frames; ++f) {
        v1::Pose* p = r->add_history();
        p->mutable_root_position()->set_y(90);
        for (int j = 0; j < joints; ++j) p->add_local_rotations()->set_w(1);
      }
    };
  };
  const std::vector<Case> cases = {
      {"one history frame", history(1, 22), "history: 1 poses; give 2 to 90"},
      {"too much history", history(91, 22), "history: 91 poses; give 2 to 90"},
      {"history skeleton", history(5, 21), "history[0].local_rotations: 21 rotations; the catalog skeleton has 22"},
      {"zero rotation",
       [&](v1::SynthesizeRequest* r) {
         history(3, 22)(r);
         r->mutable_history(1)->mutable_local_rotations(4)->set_w(0);
       },
       "history[1].local_rotations[4]: not a rotation"},
      {"nan waypoint", [](v1::SynthesizeRequest* r) { *r->mutable_path()->add_waypoints() = Point(NAN, 0); },
       "path.waypoints[0]: x and z must be finite"},
      {"too many waypoints",
       [](v1::SynthesizeRequest* r) {
         for (int i = 0; i < 65; ++i) *r->mutable_path()->add_waypoints() = Point(i, i);
       },
       "path.waypoints: 65 waypoints; at most 64"},
      {"empty path", [](v1::SynthesizeRequest* r) { r->mutable_path()->set_final_yaw(1); },
       "path.waypoints: a path needs at least one waypoint"},
      {"too fast", [](v1::SynthesizeRequest* r) { *r->mutable_path()->add_waypoints() = Point(0, 900, 10); },
       "path: reaching the waypoint timed at frame 10 needs 2700 cm/s"},
      {"timed out of order",
       [](v1::SynthesizeRequest* r) {
         *r->mutable_path()->add_waypoints() = Point(0, 100, 40);
         *r->mutable_path()->add_waypoints() = Point(0, 150, 30);
       },
       "path.waypoints[1].frame: 30 must be after"},
      {"path too long for one walk",
       [](v1::SynthesizeRequest* r) {
         r->clear_frames();
         *r->mutable_path()->add_waypoints() = Point(0, 50000);
       },
       "send it as several continued segments"},
      {"start and history",
       [&](v1::SynthesizeRequest* r) {
         history(3, 22)(r);
         r->mutable_start()->set_x(1);
       },
       "start: a continued walk starts where its history ends"},
      {"nan start", [](v1::SynthesizeRequest* r) { r->mutable_start()->set_yaw(NAN); }, "start: x, z and yaw must be finite"},
      {"style and mix",
       [](v1::SynthesizeRequest* r) {
         v1::StyleWeight* w = r->add_style_mix();
         w->set_style("elderly");
         w->set_weight(1);
       },
       "style: leave it empty when style_mix is given"},
      {"negative weight",
       [](v1::SynthesizeRequest* r) {
         r->clear_style();
         v1::StyleWeight* w = r->add_style_mix();
         w->set_style("elderly");
         w->set_weight(-1);
       },
       "style_mix[0].weight: must be finite and >= 0, got -1"},
      {"zero weights",
       [](v1::SynthesizeRequest* r) {
         r->clear_style();
         v1::StyleWeight* w = r->add_style_mix();
         w->set_style("elderly");
         w->set_weight(0);
       },
       "style_mix: the weights must sum to more than 0"},
      {"huge start", [](v1::SynthesizeRequest* r) { r->mutable_start()->set_x(1e9f); }, "start: x, z and yaw must be finite"},
      {"inf start", [](v1::SynthesizeRequest* r) { r->mutable_start()->set_z(INFINITY); }, "start: x, z and yaw must be finite"},
      {"nan history root",
       [&](v1::SynthesizeRequest* r) {
         history(3, 22)(r);
         r->mutable_history(2)->mutable_root_position()->set_x(NAN);
       },
       "history[2].root_position: must be finite"},
      {"huge history root",
       [&](v1::SynthesizeRequest* r) {
         history(3, 22)(r);
         r->mutable_history(0)->mutable_root_position()->set_y(3e38f);
       },
       "history[0].root_position: must be finite, each coordinate at most 1e8 cm"},
      {"inf history rotation",
       [&](v1::SynthesizeRequest* r) {
         history(3, 22)(r);
         r->mutable_history(1)->mutable_local_rotations(7)->set_x(INFINITY);
       },
       "history[1].local_rotations[7]: not a rotation"},
      {"inf waypoint", [](v1::SynthesizeRequest* r) { *r->mutable_path()->add_waypoints() = Point(0, INFINITY); },
       "path.waypoints[0]: x and z must be finite"},
      {"huge waypoint", [](v1::SynthesizeRequest* r) { *r->mutable_path()->add_waypoints() = Point(3e38f, 0); },
       "path.waypoints[0]: x and z must be finite and at most 1e8 cm"},
      {"huge waypoint frame", [](v1::SynthesizeRequest* r) { *r->mutable_path()->add_waypoints() = Point(0, 10, 4000000); },
       "path.waypoints[0].frame: 4000000 is too large"},
      {"nan final yaw",
       [](v1::SynthesizeRequest* r) {
         *r->mutable_path()->add_waypoints() = Point(0, 100);
         r->mutable_path()->set_final_yaw(NAN);
       },
       "path.final_yaw: not finite"},
      {"nan weight",
       [](v1::SynthesizeRequest* r) {
         r->clear_style();
         v1::StyleWeight* w = r->add_style_mix();
         w->set_style("elderly");
         w->set_weight(NAN);
       },
       "style_mix[0].weight: must be finite and >= 0, got nan"},
      {"too many mixed styles",
       [](v1::SynthesizeRequest* r) {
         r->clear_style();
         for (int i = 0; i < 17; ++i) {
           v1::StyleWeight* w = r->add_style_mix();
           w->set_style("elderly");
           w->set_weight(1);
         }
       },
       "style_mix: 17 entries; at most 16"},
      {"unknown mixed style",
       [](v1::SynthesizeRequest* r) {
         r->clear_style();
         v1::StyleWeight* w = r->add_style_mix();
         w->set_style("jolly");
         w->set_weight(1);
       },
       "style_mix[0].style: unknown style"},
  };
  for (const Case& c : cases) {
    v1::SynthesizeRequest r = Walk(1, 60);
    c.edit(&r);
    const Outcome o = Run(r);
    EXPECT_EQ(o.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << c.name << ": " << o.status.error_message();
    EXPECT_TRUE(absl::StrContains(o.status.error_message(), c.message)) << c.name << ": " << o.status.error_message();
  }
  // Transfer's new fields too.
  v1::SynthesizeRequest src = Walk(2, 40);
  src.mutable_format()->set_include_bvh(true);
  const Outcome walk = Run(src);
  ASSERT_TRUE(walk.status.ok());
  v1::TransferRequest t;
  t.set_bvh(walk.final.bvh());
  t.set_style("elderly");
  t.mutable_start()->set_yaw(NAN);
  Outcome o = RunTransfer(t);
  EXPECT_EQ(o.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_TRUE(absl::StrContains(o.status.error_message(), "start: x, z and yaw must be finite")) << o.status.error_message();
  t.clear_start();
  t.add_style_mix()->set_style("proud");  // weight 0 and a style given as well
  o = RunTransfer(t);
  EXPECT_TRUE(absl::StrContains(o.status.error_message(), "style: leave it empty when style_mix is given"))
      << o.status.error_message();
  // After all of that the server still serves.
  const Outcome fine = Run(Walk(3, 30));
  EXPECT_TRUE(fine.status.ok()) << fine.status.error_message();
  EXPECT_OK(server_->Health());
}

double MaxRootDifference(const v1::Final& a, const v1::Final& b) {
  if (a.poses_size() != b.poses_size()) return INFINITY;
  double worst = 0;
  for (int f = 0; f < a.poses_size(); ++f) {
    worst = std::max(worst, std::abs(static_cast<double>(a.poses(f).root_position().x() - b.poses(f).root_position().x())));
    for (int j = 0; j < a.poses(f).local_rotations_size(); ++j)
      worst = std::max(worst, std::abs(static_cast<double>(a.poses(f).local_rotations(j).x() -
                                                           b.poses(f).local_rotations(j).x())));
  }
  return worst;
}

TEST_F(SteeringTest, StyleMixesInterpolateAndLeaveBatchMatesAlone) {
  auto mix = [](std::vector<std::pair<const char*, float>> weights) {
    v1::SynthesizeRequest r = Walk(41);
    r.clear_style();
    for (const auto& [style, w] : weights) {
      v1::StyleWeight* sw = r.add_style_mix();
      sw->set_style(style);
      sw->set_weight(w);
    }
    return r;
  };
  v1::SynthesizeRequest elderly = Walk(41);
  elderly.set_style("elderly");
  v1::SynthesizeRequest proud = Walk(41);
  proud.set_style("proud");
  const Outcome e = Run(elderly), p = Run(proud);
  const Outcome all_elderly = Run(mix({{"elderly", 2.0f}}));
  const Outcome half = Run(mix({{"elderly", 0.5f}, {"proud", 0.5f}}));
  ASSERT_TRUE(e.status.ok() && p.status.ok() && all_elderly.status.ok() && half.status.ok()) << half.status.error_message();
  EXPECT_LT(MaxRootDifference(e.final, all_elderly.final), 1e-5) << "a one-style mix is that style";
  EXPECT_GT(MaxRootDifference(half.final, e.final), 1e-3);
  EXPECT_GT(MaxRootDifference(half.final, p.final), 1e-3);
  ASSERT_EQ(half.header.style_mix_size(), 2);
  EXPECT_EQ(half.header.style_mix(1).style(), "proud");

  // Mixing and plain jobs in one pass: each as alone.
  std::vector<Outcome> outs(6);
  std::vector<std::thread> threads;
  for (int i = 0; i < 6; ++i)
    threads.emplace_back([&, i] { outs[i] = i % 2 ? Run(mix({{"elderly", 0.5f}, {"proud", 0.5f}})) : Run(elderly); });
  for (std::thread& t : threads) t.join();
  for (int i = 0; i < 6; ++i) {
    ASSERT_TRUE(outs[i].status.ok());
    EXPECT_LT(MaxRootDifference(outs[i].final, i % 2 ? half.final : e.final), 1e-4) << i;
  }

  // Transfer takes a mixture too.
  v1::SynthesizeRequest src = Walk(42, 48);
  src.mutable_format()->set_include_bvh(true);
  const Outcome walk = Run(src);
  v1::TransferRequest t;
  t.set_bvh(walk.final.bvh());
  t.set_sampler(v1::SAMPLER_DDIM);
  v1::StyleWeight* sw = t.add_style_mix();
  sw->set_style("sad");
  sw->set_weight(1);
  sw = t.add_style_mix();
  sw->set_style("happy");
  sw->set_weight(3);
  const Outcome restyled = RunTransfer(t);
  ASSERT_TRUE(restyled.status.ok()) << restyled.status.error_message();
  EXPECT_EQ(restyled.header.style(), "happy");  // the heaviest names it
}

TEST_F(SteeringTest, CatalogPublishesTheSteeringLimits) {
  grpc::ClientContext ctx;
  v1::Catalog catalog;
  ASSERT_TRUE(stub_->GetCatalog(&ctx, v1::GetCatalogRequest(), &catalog).ok());
  EXPECT_EQ(catalog.limits().max_history_frames(), 90u);
  EXPECT_EQ(catalog.limits().max_waypoints(), 64u);
  EXPECT_FLOAT_EQ(catalog.limits().max_path_speed(), 300.0f);
  EXPECT_EQ(catalog.limits().max_style_mix(), 16u);
}

}  // namespace
}  // namespace walkgen
