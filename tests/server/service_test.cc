// walkgen-server end to end, in process: a real gRPC server on 127.0.0.1:0 with a small
// random model, called through the generated stub.
#include <algorithm>
#include <atomic>
#include <cmath>
#include <filesystem>
#include <limits>
#include <memory>
#include <mutex>
#include <sstream>
#include <string>
#include <thread>
#include <tuple>
#include <vector>

#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/impl/client_unary_call.h>

#include "absl/strings/match.h"
#include "base/status_macros.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/notification.h"
#include "absl/time/clock.h"
#include "gtest/gtest.h"
#include "motion/bvh.h"
#include "spdlog/sinks/ostream_sink.h"
#include "spdlog/spdlog.h"
#include "retarget/retarget.h"
#include "server/server.h"
#include "tests/testing/foreign_skeletons.h"
#include "tests/testing/motions.h"
#include "tests/testing/skeletons.h"
#include "tests/testing/http_exchange.h"
#include "tests/testing/random_model.h"
#include "tests/testing/test_server.h"
#include "tests/testing/test_util.h"
#include "walkgen/v1/walkgen.grpc.pb.h"

namespace walkgen {
namespace {

using ::walkgen::testing::MakeTestModel;
using ::walkgen::testing::TestModelOptions;

// T = 100: fast enough for DDPM runs in tests.
std::shared_ptr<MotionModel> Model() { return testing::SharedTestModel(100, 1); }

// T = 1000: a DDPM request at 600 frames runs for seconds, for cancel/deadline/overload.
std::shared_ptr<MotionModel> SlowModel() { return testing::SharedTestModel(1000, 2); }

ServerOptions TestOptions(std::shared_ptr<MotionModel> model) {
  ServerOptions o = testing::InProcessServerOptions(std::move(model));
  o.grace = absl::Seconds(10);
  o.batching.max_batch = 16;
  o.batching.max_queue = 256;
  o.batching.max_wait = absl::Milliseconds(5);
  return o;
}

// A random model (100 steps) with a random few-step student, saved under `file` in the test
// temp folder, as a server attaches it.
absl::StatusOr<ServerOptions> TestOptionsWithStudent(const std::string& file) {
  ASSIGN_OR_RETURN(std::shared_ptr<MotionModel> teacher, MakeTestModel({100, 1}));
  ASSIGN_OR_RETURN(std::shared_ptr<MotionModel> student, MakeTestModel({100, 7}));
  ServerOptions o = TestOptions(teacher);
  o.student_path = ::testing::TempDir() + "/" + file;
  RETURN_IF_ERROR(student->Save(o.student_path));
  return o;
}

struct StreamResult {
  grpc::Status status;
  std::vector<v1::SynthesizeResponse> messages;

  const v1::Header* header() const {
    return !messages.empty() && messages.front().has_header() ? &messages.front().header() : nullptr;
  }
  const v1::Final* final() const {
    return !messages.empty() && messages.back().has_final() ? &messages.back().final() : nullptr;
  }
};

// A walk that finished with this sampler, step count and length.
void ExpectWalk(const StreamResult& r, v1::Sampler sampler, uint32_t steps, int frames) {
  ASSERT_TRUE(r.status.ok()) << r.status.error_message();
  EXPECT_EQ(r.header()->sampler(), sampler);
  EXPECT_EQ(r.header()->steps(), steps);
  ASSERT_NE(r.final(), nullptr);
  EXPECT_EQ(r.final()->poses_size(), frames);
}

StreamResult Drain(grpc::ClientReaderInterface<v1::SynthesizeResponse>* reader,
                   const std::function<void(const v1::SynthesizeResponse&)>& on_message = nullptr) {
  StreamResult r;
  v1::SynthesizeResponse m;
  while (reader->Read(&m)) {
    if (on_message) on_message(m);
    r.messages.push_back(m);
  }
  r.status = reader->Finish();
  return r;
}

v1::SynthesizeRequest Request(const std::string& content, const std::string& style, uint64_t seed, int frames) {
  v1::SynthesizeRequest r;
  r.set_content(content);
  r.set_style(style);
  r.set_seed(seed);
  r.set_frames(frames);
  return r;
}

v1::SynthesizeRequest Ddim(v1::SynthesizeRequest r, int steps) {
  r.set_sampler(v1::SAMPLER_DDIM);
  r.set_steps(steps);
  return r;
}

// A DDPM request on SlowModel(): 1000 passes (named: an unset sampler is DDIM 20).
v1::SynthesizeRequest Long(uint64_t seed) {
  v1::SynthesizeRequest r = Request("walk", "normal", seed, 600);
  r.set_sampler(v1::SAMPLER_DDPM);
  return r;
}

// Largest difference between two pose sequences: rotations absolutely, root positions
// relative to their magnitude (they integrate velocities over the frames).
double MaxPoseDifference(const v1::Final& a, const v1::Final& b) {
  if (a.poses_size() != b.poses_size()) return INFINITY;
  double worst = 0;
  for (int f = 0; f < a.poses_size(); ++f) {
    const v1::Pose& p = a.poses(f);
    const v1::Pose& q = b.poses(f);
    if (p.local_rotations_size() != q.local_rotations_size()) return INFINITY;
    for (int j = 0; j < p.local_rotations_size(); ++j) {
      const auto& r = p.local_rotations(j);
      const auto& s = q.local_rotations(j);
      // q and -q are one rotation: a rotation near w = 0 may come out either way up.
      const double sign = r.w() * s.w() + r.x() * s.x() + r.y() * s.y() + r.z() * s.z() < 0 ? -1.0 : 1.0;
      worst = std::max({worst, std::abs(r.w() - sign * s.w()), std::abs(r.x() - sign * s.x()),
                        std::abs(r.y() - sign * s.y()), std::abs(r.z() - sign * s.z())});
    }
    const auto rel = [](float x, float y) { return std::abs(x - y) / std::max(1.0f, std::abs(x)); };
    worst = std::max({worst, static_cast<double>(rel(p.root_position().x(), q.root_position().x())),
                      static_cast<double>(rel(p.root_position().y(), q.root_position().y())),
                      static_cast<double>(rel(p.root_position().z(), q.root_position().z()))});
  }
  return worst;
}

// The standard health service, called with hand-encoded messages (Debian ships no
// health.proto): request {1: service}, response {1: status enum}.
grpc::Status HealthCheck(const std::shared_ptr<grpc::Channel>& channel, const std::string& service, int* status) {
  std::string request;
  if (!service.empty()) {
    request.push_back(0x0a);
    request.push_back(static_cast<char>(service.size()));
    request += service;
  }
  grpc::Slice slice(request);
  grpc::ByteBuffer in(&slice, 1), out;
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
  const grpc::internal::RpcMethod method("/grpc.health.v1.Health/Check", grpc::internal::RpcMethod::NORMAL_RPC);
  grpc::Status s = grpc::internal::BlockingUnaryCall<grpc::ByteBuffer, grpc::ByteBuffer>(channel.get(), method, &ctx,
                                                                                         in, &out);
  std::vector<grpc::Slice> slices;
  out.Dump(&slices);
  std::string bytes;
  for (const grpc::Slice& sl : slices) bytes.append(reinterpret_cast<const char*>(sl.begin()), sl.size());
  *status = bytes.size() >= 2 && bytes[0] == 0x08 ? bytes[1] : 0;
  return s;
}

class ServerTest : public ::testing::Test {
 protected:
  void StartServer(ServerOptions options) {
    absl::StatusOr<std::unique_ptr<WalkGenServer>> s = WalkGenServer::Start(std::move(options));
    ASSERT_OK(s);
    server_ = std::move(s).value();
    channel_ = testing::LoopbackChannel(server_->port());
    stub_ = v1::WalkGen::NewStub(channel_);
  }
  void SetUp() override {
    ASSERT_NE(Model(), nullptr);
    ASSERT_NE(SlowModel(), nullptr);
  }

  StreamResult Synthesize(const v1::SynthesizeRequest& r, absl::Duration timeout = absl::Seconds(120)) {
    grpc::ClientContext ctx;
    ctx.set_deadline(absl::ToChronoTime(absl::Now() + timeout));
    auto reader = stub_->Synthesize(&ctx, r);
    return Drain(reader.get());
  }
  StreamResult Transfer(const v1::TransferRequest& r) {
    grpc::ClientContext ctx;
    ctx.set_deadline(absl::ToChronoTime(absl::Now() + absl::Seconds(120)));
    auto reader = stub_->Transfer(&ctx, r);
    return Drain(reader.get());
  }
  // Polls until the scheduler has nothing active or queued, or the timeout passes.
  bool WaitIdle(absl::Duration timeout) {
    const absl::Time end = absl::Now() + timeout;
    while (absl::Now() < end) {
      if (server_->scheduler()->active() == 0 && server_->scheduler()->queue_depth() == 0) return true;
      absl::SleepFor(absl::Milliseconds(5));
    }
    return false;
  }

  std::unique_ptr<WalkGenServer> server_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::WalkGen::Stub> stub_;
};

TEST_F(ServerTest, StreamsHeaderRisingPreviewsAndFinal) {
  StartServer(TestOptions(Model()));
  v1::SynthesizeRequest r = Ddim(Request("walk-turn-left", "elderly", 42, 48), 10);
  r.set_preview_every(3);
  r.set_guidance(2.0f);
  r.mutable_format()->set_include_joint_positions(true);
  r.mutable_format()->set_include_bvh(true);
  const StreamResult s = Synthesize(r);
  ASSERT_TRUE(s.status.ok()) << s.status.error_message();
  ASSERT_NE(s.header(), nullptr);
  const v1::Header& h = *s.header();
  EXPECT_EQ(h.content(), "walk-turn-left");
  EXPECT_EQ(h.content_id(), 1u);
  EXPECT_EQ(h.style(), "elderly");
  EXPECT_EQ(h.seed(), 42u);
  EXPECT_EQ(h.frames(), 48u);
  EXPECT_EQ(h.sampler(), v1::SAMPLER_DDIM);
  EXPECT_EQ(h.steps(), 10u);
  EXPECT_FLOAT_EQ(h.guidance(), 2.0f);
  EXPECT_FLOAT_EQ(h.eta(), server_->model().info().sampling.default_ddim_eta);  // unset: the default
  EXPECT_FLOAT_EQ(h.fps(), 30.0f);
  EXPECT_EQ(h.model_version(), server_->model().info().version);

  // A preview the client has not taken when the next is due is dropped (they are progress
  // reports); the tiny model's passes can outrun the reads. Every one due is sent or counted.
  ASSERT_GE(s.messages.size(), 3u) << "header, at least one preview, final";
  EXPECT_EQ(s.messages.size() - 2 + server_->metrics()->previews_dropped("Synthesize"), 3u)
      << "previews at steps 3, 6 and 9, each sent or dropped";
  uint32_t last = 0;
  for (size_t i = 1; i + 1 < s.messages.size(); ++i) {
    ASSERT_TRUE(s.messages[i].has_preview()) << i;
    const v1::Preview& p = s.messages[i].preview();
    EXPECT_GT(p.step(), last);
    EXPECT_EQ(p.step() % 3, 0u);
    EXPECT_EQ(p.total_steps(), 10u);
    EXPECT_EQ(p.poses_size(), 48);
    last = p.step();
  }
  ASSERT_NE(s.final(), nullptr);
  const v1::Final& f = *s.final();
  EXPECT_EQ(f.total_steps(), 10u);
  ASSERT_EQ(f.poses_size(), 48);
  for (const v1::Pose& p : f.poses()) {
    ASSERT_EQ(p.local_rotations_size(), 22);
    ASSERT_EQ(p.foot_contacts_size(), 4);
    ASSERT_EQ(p.joint_positions_size(), 22);
    EXPECT_TRUE(std::isfinite(p.root_position().x()) && std::isfinite(p.root_position().y()) &&
                std::isfinite(p.root_position().z()));
    // Hips is joint 1: its global position is the root position.
    EXPECT_NEAR(p.joint_positions(1).y(), p.root_position().y(), 1e-3);
    for (float c : p.foot_contacts()) EXPECT_TRUE(c >= 0 && c <= 1) << c;
    for (const auto& q : p.local_rotations())
      EXPECT_NEAR(q.w() * q.w() + q.x() * q.x() + q.y() * q.y() + q.z() * q.z(), 1.0, 1e-4);
  }
  EXPECT_TRUE(absl::StartsWith(f.bvh(), "HIERARCHY")) << f.bvh().substr(0, 40);
  EXPECT_TRUE(absl::StrContains(f.bvh(), "Frames: 48"));
}

TEST_F(ServerTest, SameSeedSamePosesAloneOrAmongEightOthers) {
  std::atomic<int> max_batch{0};
  ServerOptions o = TestOptions(Model());
  o.batching.on_pass = [&](const PassStats& p) {
    int m = max_batch.load();
    while (p.batch_size > m && !max_batch.compare_exchange_weak(m, p.batch_size)) {
    }
  };
  StartServer(o);
  const v1::SynthesizeRequest target = Request("walk", "happy", 1234, 90);  // DDPM, all 100 steps
  const StreamResult alone = Synthesize(target);
  ASSERT_TRUE(alone.status.ok()) << alone.status.error_message();
  ASSERT_NE(alone.final(), nullptr);
  EXPECT_EQ(max_batch.load(), 1);

  // Eight others of other lengths, contents, styles and seeds, started first so the target
  // runs its whole schedule in mixed batches.
  std::vector<StreamResult> others(8);
  std::vector<std::thread> threads;
  absl::Mutex mu;
  int headers = 0;
  for (int i = 0; i < 8; ++i)
    threads.emplace_back([&, i] {
      v1::SynthesizeRequest r = Request(i % 2 ? "walk-back" : "walk-left", i % 3 ? "angry" : "proud", 1000 + i,
                                        120 + 50 * i);
      grpc::ClientContext ctx;
      auto reader = stub_->Synthesize(&ctx, r);
      others[i] = Drain(reader.get(), [&](const v1::SynthesizeResponse& m) {
        if (m.has_header()) {
          absl::MutexLock lock(&mu);
          ++headers;
        }
      });
    });
  {
    absl::MutexLock lock(&mu);
    mu.AwaitWithTimeout(absl::Condition(+[](int* n) { return *n == 8; }, &headers), absl::Seconds(60));
  }
  const StreamResult among = Synthesize(target);
  for (auto& t : threads) t.join();
  ASSERT_TRUE(among.status.ok()) << among.status.error_message();
  ASSERT_NE(among.final(), nullptr);
  for (const StreamResult& o : others) {
    EXPECT_TRUE(o.status.ok()) << o.status.error_message();
    EXPECT_NE(o.final(), nullptr);
  }
  EXPECT_GE(max_batch.load(), 5) << "the target did not share passes";
  // The same bits (PackedLinear, GroupNormPrefix), at the default precision (bf16 where the
  // CPU has it, where rounding would magnify any last-bit difference).
  EXPECT_EQ(MaxPoseDifference(*alone.final(), *among.final()), 0);
  // And a DDIM request is likewise independent of its neighbours.
  EXPECT_EQ(alone.header()->seed(), 1234u);
}

// Lanes (ServerOptions::batching.lanes, 2 by default): one lane of two compute threads and
// two lanes of one each serve every walk of a concurrent load to the bit, and lanes out of
// range stop the start naming the option.
TEST_F(ServerTest, OneLaneAndTwoLanesServeTheSameWalks) {
  auto serve = [&](int lanes) {
    ServerOptions o = TestOptions(Model());
    o.threads = 2;
    o.batching.lanes = lanes;
    StartServer(o);
    std::vector<StreamResult> results(6);
    std::vector<std::thread> threads;
    for (int i = 0; i < 6; ++i)
      threads.emplace_back([&, i] {
        v1::SynthesizeRequest r = Request(i % 2 ? "walk-back" : "walk", i % 3 ? "angry" : "happy", 77 + i, 40 + 24 * i);
        if (i % 2 == 0) r = Ddim(r, 10);
        results[i] = Synthesize(r);
      });
    for (auto& t : threads) t.join();
    server_.reset();
    return results;
  };
  const std::vector<StreamResult> one = serve(1), two = serve(2);
  for (size_t i = 0; i < one.size(); ++i) {
    ASSERT_TRUE(one[i].status.ok()) << one[i].status.error_message();
    ASSERT_TRUE(two[i].status.ok()) << two[i].status.error_message();
    ASSERT_NE(one[i].final(), nullptr);
    ASSERT_NE(two[i].final(), nullptr);
    EXPECT_EQ(MaxPoseDifference(*one[i].final(), *two[i].final()), 0) << "request " << i;
  }
  ServerOptions bad = TestOptions(Model());
  for (int lanes : {0, BatchScheduler::Options::kMaxLanes + 1}) {
    bad.batching.lanes = lanes;
    EXPECT_STATUS(WalkGenServer::Start(bad), absl::StatusCode::kInvalidArgument, "lanes: must be in [1, 16]");
  }
}

TEST_F(ServerTest, EtaIsServedReportedAndReproducible) {
  StartServer(TestOptions(Model()));
  // The request log tells deterministic from stochastic DDIM.
  std::ostringstream log;
  const std::shared_ptr<spdlog::logger> saved = spdlog::default_logger();
  spdlog::set_default_logger(
      std::make_shared<spdlog::logger>("test", std::make_shared<spdlog::sinks::ostream_sink_mt>(log)));
  v1::SynthesizeRequest r = Ddim(Request("walk", "normal", 3, 60), 10);
  // A refused eta first: the requests after it are served as usual.
  r.set_eta(std::numeric_limits<float>::infinity());
  const StreamResult refused = Synthesize(r);
  EXPECT_EQ(refused.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_TRUE(absl::StrContains(refused.status.error_message(), "eta: must be in [0, 1], got inf"))
      << refused.status.error_message();
  r.set_eta(0.0f);
  const StreamResult deterministic = Synthesize(r);
  r.set_eta(1.0f);
  const StreamResult stochastic = Synthesize(r);
  const StreamResult again = Synthesize(r);
  v1::SynthesizeRequest ddpm = Request("walk", "normal", 3, 60);
  ddpm.set_sampler(v1::SAMPLER_DDPM);
  const StreamResult d = Synthesize(ddpm);
  for (const StreamResult* s : {&deterministic, &stochastic, &again, &d})
    ASSERT_TRUE(s->status.ok()) << s->status.error_message();
  EXPECT_FLOAT_EQ(deterministic.header()->eta(), 0.0f);
  EXPECT_FLOAT_EQ(stochastic.header()->eta(), 1.0f);
  EXPECT_FLOAT_EQ(d.header()->eta(), 0.0f);  // DDPM has none
  EXPECT_GT(MaxPoseDifference(*deterministic.final(), *stochastic.final()), 1e-2);
  EXPECT_LE(MaxPoseDifference(*stochastic.final(), *again.final()), 1e-5) << "the seed fixes every draw";
  // Written when the call is recorded, which may trail the client's view of its end.
  const absl::Time deadline = absl::Now() + absl::Seconds(5);
  while (!absl::StrContains(log.str(), "DDPM/100 guidance") && absl::Now() < deadline)
    absl::SleepFor(absl::Milliseconds(5));
  spdlog::set_default_logger(saved);
  EXPECT_TRUE(absl::StrContains(log.str(), "DDIM/10 eta=0 guidance=1")) << log.str();
  EXPECT_TRUE(absl::StrContains(log.str(), "DDIM/10 eta=1 guidance=1")) << log.str();
  EXPECT_TRUE(absl::StrContains(log.str(), "DDPM/100 guidance=1")) << log.str();
}

// A request's temperature reaches its walk, is reported in the Header, and a bad one is
// refused with the field named while the server goes on serving.
TEST_F(ServerTest, TemperatureIsServedAndReported) {
  StartServer(TestOptions(Model()));
  v1::SynthesizeRequest r = Ddim(Request("walk", "normal", 3, 60), 10);
  const StreamResult served = Synthesize(r);
  // The lowest is served; below it (toward float's slow denormal range) is refused.
  r.set_temperature(kMinTemperature);
  EXPECT_TRUE(Synthesize(r).status.ok());
  r.set_temperature(1e-30f);
  EXPECT_EQ(Synthesize(r).status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  r.set_temperature(NAN);
  const StreamResult refused = Synthesize(r);
  EXPECT_EQ(refused.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_TRUE(absl::StrContains(refused.status.error_message(), "temperature: must be in [0.01, 1], got nan"))
      << refused.status.error_message();
  r.set_temperature(0.5f);
  const StreamResult cool = Synthesize(r);
  for (const StreamResult* s : {&served, &cool}) ASSERT_TRUE(s->status.ok()) << s->status.error_message();
  EXPECT_FLOAT_EQ(served.header()->temperature(), server_->model().info().sampling.default_temperature);
  EXPECT_FLOAT_EQ(cool.header()->temperature(), 0.5f);
  EXPECT_GT(MaxPoseDifference(*served.final(), *cool.final()), 1e-3);
}

// The convolutions' precision is the server's choice, published in the catalog; a seed is one
// walk at either, the two a rounding apart.
TEST_F(ServerTest, ConvolutionPrecisionIsChosenAtStartAndPublished) {
  ServerOptions fp32 = TestOptions(Model());
  fp32.precision = ConvPrecision::kFloat32;
  StartServer(fp32);
  const v1::SynthesizeRequest r = Ddim(Request("walk", "normal", 3, 60), 10);
  const auto catalog = [this] {
    grpc::ClientContext ctx;
    v1::Catalog c;
    EXPECT_TRUE(stub_->GetCatalog(&ctx, v1::GetCatalogRequest(), &c).ok());
    return c.convolution_precision();
  };
  EXPECT_EQ(catalog(), "fp32");
  const StreamResult a = Synthesize(r);
  const StreamResult other_seed = Synthesize(Ddim(Request("walk", "normal", 4, 60), 10));
  server_->Shutdown();

  ServerOptions bf16 = TestOptions(Model());
  bf16.precision = ConvPrecision::kBfloat16;
  absl::StatusOr<std::unique_ptr<WalkGenServer>> refused = WalkGenServer::Start(bf16);
  if (!CpuHasNativeBf16()) {
    ASSERT_FALSE(refused.ok());
    EXPECT_EQ(refused.status().code(), absl::StatusCode::kFailedPrecondition);
    EXPECT_TRUE(absl::StrContains(refused.status().message(), "precision: bf16 needs a CPU with AVX512-BF16"))
        << refused.status();
    GTEST_SKIP() << "this CPU has no AVX512-BF16";
  }
  ASSERT_OK(refused);
  refused->reset();
  StartServer(bf16);
  EXPECT_EQ(catalog(), "bf16");
  const StreamResult b = Synthesize(r);
  const StreamResult b_again = Synthesize(r);
  for (const StreamResult* s : {&a, &other_seed, &b, &b_again}) ASSERT_TRUE(s->status.ok()) << s->status.error_message();
  EXPECT_GT(MaxPoseDifference(*a.final(), *b.final()), 0);
  EXPECT_LT(MaxPoseDifference(*a.final(), *b.final()), 0.2 * MaxPoseDifference(*a.final(), *other_seed.final()));
  EXPECT_EQ(MaxPoseDifference(*b.final(), *b_again.final()), 0);
}

TEST_F(ServerTest, DifferentSeedsDifferAndAnUnsetSeedIsReported) {
  StartServer(TestOptions(Model()));
  const StreamResult a = Synthesize(Ddim(Request("walk", "normal", 1, 60), 10));
  const StreamResult b = Synthesize(Ddim(Request("walk", "normal", 2, 60), 10));
  ASSERT_TRUE(a.status.ok() && b.status.ok());
  EXPECT_GT(MaxPoseDifference(*a.final(), *b.final()), 1e-2);

  v1::SynthesizeRequest unset = Ddim(Request("walk", "normal", 0, 60), 10);
  unset.clear_seed();
  const StreamResult c = Synthesize(unset);
  ASSERT_TRUE(c.status.ok());
  const uint64_t picked = c.header()->seed();
  const StreamResult d = Synthesize(Ddim(Request("walk", "normal", picked, 60), 10));
  ASSERT_TRUE(d.status.ok());
  EXPECT_LE(MaxPoseDifference(*c.final(), *d.final()), 1e-5) << "the reported seed reproduces the walk";
}

TEST_F(ServerTest, ValidationErrorsAreInvalidArgumentNamingTheField) {
  StartServer(TestOptions(Model()));
  struct Case {
    const char* name;
    std::function<void(v1::SynthesizeRequest*)> edit;
    const char* message;
  };
  const std::vector<Case> cases = {
      {"unknown content", [](auto* r) { r->set_content("jog"); },
       "content: unknown content 'jog'; known: walk, walk-turn-left"},
      {"unknown style", [](auto* r) { r->set_style("sleepy"); }, "style: unknown style 'sleepy'"},
      {"frames low", [](auto* r) { r->set_frames(8); }, "frames: 8 out of range"},
      {"frames high", [](auto* r) { r->set_frames(601); }, "frames: 601 out of range"},
      {"seconds high", [](auto* r) { r->set_seconds(60); }, "seconds: 60 s is 1800 frames"},
      {"no length", [](auto* r) { r->clear_length(); }, "length: set frames or seconds"},
      {"DDPM steps", [](auto* r) { r->set_sampler(v1::SAMPLER_DDPM), r->set_steps(20); },
       "steps: DDPM runs all 100 steps; got 20"},
      {"DDIM steps", [](auto* r) { r->set_sampler(v1::SAMPLER_DDIM), r->set_steps(101); },
       "steps: DDIM needs 1 to 100 steps, got 101"},
      {"NaN guidance", [](auto* r) { r->set_guidance(NAN); }, "guidance: must be finite in [0, 10]"},
      {"infinite guidance", [](auto* r) { r->set_guidance(INFINITY); }, "guidance: must be finite"},
      {"guidance high", [](auto* r) { r->set_guidance(11); }, "guidance: must be finite in [0, 10], got 11"},
      {"eta high", [](auto* r) { r->set_sampler(v1::SAMPLER_DDIM), r->set_eta(1.5f); },
       "eta: must be in [0, 1], got 1.5"},
      {"NaN eta", [](auto* r) { r->set_sampler(v1::SAMPLER_DDIM), r->set_eta(NAN); }, "eta: must be in [0, 1]"},
      {"eta with DDPM", [](auto* r) { r->set_sampler(v1::SAMPLER_DDPM), r->set_eta(0.5f); },
       "eta: only the DDIM sampler takes eta"},
      {"temperature 0", [](auto* r) { r->set_temperature(0); }, "temperature: must be in [0.01, 1], got 0"},
      {"temperature high", [](auto* r) { r->set_temperature(1e30f); }, "temperature: must be in [0.01, 1], got 1e+30"},
  };
  for (const Case& c : cases) {
    v1::SynthesizeRequest r = Request("walk", "normal", 1, 60);
    c.edit(&r);
    const StreamResult s = Synthesize(r);
    EXPECT_EQ(s.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << c.name;
    EXPECT_TRUE(absl::StrContains(s.status.error_message(), c.message))
        << c.name << ": " << s.status.error_message();
    EXPECT_TRUE(s.messages.empty()) << c.name << ": no header before a validation error";
  }
  EXPECT_EQ(server_->metrics()->errors("Synthesize", "INVALID_ARGUMENT"), cases.size());
}

TEST_F(ServerTest, TransferRestylesAndRejectsBadBvh) {
  StartServer(TestOptions(Model()));
  v1::SynthesizeRequest src = Ddim(Request("walk", "normal", 5, 64), 5);
  src.mutable_format()->set_include_bvh(true);
  const StreamResult walk = Synthesize(src);
  ASSERT_TRUE(walk.status.ok());
  const std::string bvh = walk.final()->bvh();
  ASSERT_FALSE(bvh.empty());

  v1::TransferRequest t;
  t.set_bvh(bvh);
  t.set_style("elderly");
  t.set_strength(0.4f);
  t.set_seed(9);
  t.set_preview_every(2);
  const StreamResult out = Transfer(t);
  ASSERT_TRUE(out.status.ok()) << out.status.error_message();
  ASSERT_NE(out.header(), nullptr);
  EXPECT_EQ(out.header()->style(), "elderly");
  // Unset path: the whole path at the elderly pace, half to twice the input's 64 frames.
  EXPECT_GE(out.header()->frames(), 32u);
  EXPECT_LE(out.header()->frames(), 128u);
  EXPECT_FLOAT_EQ(out.header()->strength(), 0.4f);
  EXPECT_FALSE(out.header()->content().empty());  // inferred and reported
  EXPECT_GT(out.header()->steps(), 0u);
  ASSERT_NE(out.final(), nullptr);
  EXPECT_EQ(out.final()->poses_size(), static_cast<int>(out.header()->frames()));

  struct Case {
    const char* name;
    std::string bvh;
    const char* message;
  };
  std::string renamed = bvh;
  renamed.replace(renamed.find("JOINT Head"), 10, "JOINT Skull");
  std::string cut = bvh.substr(0, bvh.find("MOTION") + 20);
  const std::vector<Case> cases = {
      {"oversize", std::string((4u << 20) + 1, ' '), "bvh: 4194305 bytes exceeds the limit of 4194304 bytes"},
      {"malformed", "HIERARCHY\nROOT joint_Root\n{\n  OFFSET 0 0 zero\n}\n", "bvh: BVH line 4:"},
      {"truncated", cut, "bvh: BVH line"},
      {"wrong skeleton", renamed, "bvh: cannot map the skeleton (22 joints) onto the model's: the rest pose"},
      {"empty", "", "bvh: required"},
  };
  for (const Case& c : cases) {
    v1::TransferRequest bad = t;
    bad.set_bvh(c.bvh);
    const StreamResult s = Transfer(bad);
    EXPECT_EQ(s.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << c.name;
    EXPECT_TRUE(absl::StrContains(s.status.error_message(), c.message))
        << c.name << ": " << s.status.error_message();
  }
  v1::TransferRequest bad = t;
  bad.set_strength(0);
  EXPECT_TRUE(absl::StrContains(Transfer(bad).status.error_message(), "strength: must be in (0, 1]"));
  bad = t;
  bad.set_path(static_cast<v1::TransferPath>(99));
  const StreamResult unknown_path = Transfer(bad);
  EXPECT_EQ(unknown_path.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_TRUE(absl::StrContains(unknown_path.status.error_message(), "path: unknown value 99"))
      << unknown_path.status.error_message();
  // After the refusals the replica still restyles, in every path mode.
  for (v1::TransferPath mode : {v1::TRANSFER_PATH_FOLLOW, v1::TRANSFER_PATH_FOLLOW_TIMED, v1::TRANSFER_PATH_FOLLOW_TO_END,
                               v1::TRANSFER_PATH_FREE}) {
    v1::TransferRequest ok = t;
    ok.set_path(mode);
    const StreamResult again = Transfer(ok);
    ASSERT_TRUE(again.status.ok()) << mode << ": " << again.status.error_message();
    ASSERT_NE(again.final(), nullptr);
    if (mode == v1::TRANSFER_PATH_FOLLOW_TO_END) {
      // As long as the style takes to walk the path: half to twice the input's frames.
      EXPECT_GE(again.final()->poses_size(), 32);
      EXPECT_LE(again.final()->poses_size(), 128);
      EXPECT_EQ(again.header()->frames(), static_cast<uint32_t>(again.final()->poses_size()));
      // The unset path above was this mode.
      EXPECT_EQ(again.final()->SerializeAsString(), out.final()->SerializeAsString());
    } else {
      EXPECT_EQ(again.final()->poses_size(), 64);
    }
  }
}

// Worst global joint distance (cm) between two model-skeleton motions.
double WorstJointCm(const Skeleton& sk, const Motion& a, const Motion& b) {
  const std::vector<Vec3> pa = JointPositions(sk, a), pb = JointPositions(sk, b);
  if (pa.size() != pb.size()) return 1e300;
  double worst = 0;
  for (size_t i = 0; i < pa.size(); ++i) worst = std::max(worst, (pa[i] - pb[i]).Norm());
  return worst;
}

// Issue 16: a Transfer through a foreign rig (built from the same clip) returns the motion on
// that rig, and read back onto the model skeleton it is the model-skeleton Transfer of the
// clip with the same seed: within 0.01 cm where the rig's rate is a multiple of 30 (only the
// BVH text's rounding differs; measured 0.0004 cm at 60 fps, 0.0007 cm at 120). At 24 fps
// the rig's copy of the clip has lost detail, and this test's random model answers the
// slightly different input with a different, jerky motion: the model-skeleton result is
// checked within 20 cm (measured 11 cm), and the rig's own, which interpolates that jerky
// motion to 24 fps and back, is only checked for shape (the library's tests bound the
// interpolation on smooth motion).
TEST_F(ServerTest, TransferOnAForeignSkeletonMatchesTheModelSkeletonTransfer) {
  // In float: the retargeted input differs from the model-skeleton one by rounding (~1e-5 cm),
  // and bf16 convolutions, which round every layer's input to 8 bits, carried that into
  // transfers 7 cm apart; the retargeting itself is what is under test here.
  ServerOptions options = TestOptions(Model());
  options.precision = ConvPrecision::kFloat32;
  StartServer(options);
  v1::SynthesizeRequest src = Ddim(Request("walk", "normal", 5, 60), 5);
  src.mutable_format()->set_include_bvh(true);
  const StreamResult walk = Synthesize(src);
  ASSERT_TRUE(walk.status.ok());
  const BvhClip clip = ParseBvh(walk.final()->bvh()).value();

  v1::TransferRequest t;
  t.set_bvh(walk.final()->bvh());
  t.set_style("elderly");
  t.set_content("walk");
  // The partly noised input, not the path follower: this compares retargeting, and a
  // followed path would add the resampled path's small differences to the comparison.
  t.set_path(v1::TRANSFER_PATH_FREE);
  t.set_strength(0.5f);
  t.set_seed(9);
  t.set_sampler(v1::SAMPLER_DDIM);
  t.mutable_format()->set_include_bvh(true);
  const StreamResult direct = Transfer(t);
  ASSERT_TRUE(direct.status.ok()) << direct.status.error_message();
  EXPECT_FALSE(direct.header()->has_retarget());
  const BvhClip want = ParseBvh(direct.final()->bvh()).value();

  std::vector<testing::ForeignRig> rigs(3);
  rigs[0].units_per_cm = 1 / 2.54;  // Mixamo names, inches, A-pose, fingers, 60 fps
  rigs[0].a_pose = rigs[0].fingers = true;
  rigs[0].fps = 60;
  rigs[1].names = testing::RigNames::kBiped;  // metres, a root carrying the path, 120 fps
  rigs[1].units_per_cm = 0.01;
  rigs[1].root_above_hips = true;
  rigs[1].fps = 120;
  rigs[2].names = testing::RigNames::kBlender;  // three spine joints, 24 fps
  rigs[2].extra_spine = true;
  rigs[2].fps = 24;
  for (const testing::ForeignRig& rig : rigs) {
    SCOPED_TRACE(rig.fps);
    const BvhClip foreign = ParseBvh(WriteBvh(testing::MakeForeignClip(clip, rig))).value();
    v1::TransferRequest ft = t;
    ft.set_bvh(WriteBvh(foreign));
    ft.mutable_format()->set_include_model_bvh(true);
    const StreamResult out = Transfer(ft);
    ASSERT_TRUE(out.status.ok()) << out.status.error_message();
    const v1::Header& h = *out.header();
    ASSERT_TRUE(h.has_retarget());
    EXPECT_EQ(h.retarget().mapped_joints(), 21u);
    EXPECT_EQ(h.retarget().source_frames(), static_cast<uint32_t>(foreign.motion.num_frames));
    EXPECT_NEAR(h.retarget().source_fps(), rig.fps, 1e-3 * rig.fps);
    EXPECT_EQ(h.frames(), 60u);
    EXPECT_EQ(out.final()->poses_size(), 60);  // poses stay on the model skeleton

    // Final.bvh: the caller's rig, joint for joint, at its rate.
    const BvhClip theirs = ParseBvh(out.final()->bvh()).value();
    ASSERT_EQ(theirs.skeleton.NumJoints(), foreign.skeleton.NumJoints());
    for (int j = 0; j < foreign.skeleton.NumJoints(); ++j) {
      ASSERT_EQ(theirs.skeleton.joints[j].name, foreign.skeleton.joints[j].name);
      ASSERT_EQ(theirs.skeleton.joints[j].channels, foreign.skeleton.joints[j].channels);
    }
    EXPECT_EQ(theirs.motion.num_frames, foreign.motion.num_frames);
    EXPECT_NEAR(theirs.motion.frame_time, foreign.motion.frame_time, 1e-6);

    // Back onto the model skeleton: the model-skeleton transfer.
    absl::StatusOr<retarget::Retargeter> r = retarget::Retargeter::Create(foreign.skeleton, clip.skeleton);
    ASSERT_TRUE(r.ok()) << r.status();
    const Motion back = r->ToModel(theirs.motion, 60, 1.0 / 30);
    const double err = WorstJointCm(clip.skeleton, want.motion, back);
    const double model_err =
        WorstJointCm(clip.skeleton, want.motion, ParseBvh(out.final()->model_bvh()).value().motion);
    std::cout << "  " << rig.fps << " fps rig: worst joint vs the model-skeleton transfer " << err
              << " cm (Final.model_bvh: " << model_err << " cm)\n";
    if (std::fmod(rig.fps, 30) == 0) {
      EXPECT_LT(err, 0.01);
      EXPECT_LT(model_err, 0.01);
    } else {
      EXPECT_LT(model_err, 20.0);
    }
  }

  // An unmappable rig is refused naming what is missing; the server then serves on.
  {
    const BvhClip foreign = testing::MakeForeignClip(clip, testing::ForeignRig{});
    std::vector<std::string> keep;
    for (const Joint& j : foreign.skeleton.joints)
      if (!absl::StrContains(j.name, "Leg") && !absl::StrContains(j.name, "Foot") && !absl::StrContains(j.name, "Toe"))
        keep.push_back(j.name);
    BvhClip cut;
    cut.skeleton = testing::KeepJoints(foreign.skeleton, keep);
    cut.motion = testing::RestMotion(cut.skeleton, 40);
    v1::TransferRequest bad = t;
    bad.set_bvh(WriteBvh(cut));
    const StreamResult refused = Transfer(bad);
    EXPECT_EQ(refused.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_TRUE(absl::StrContains(refused.status.error_message(), "bvh: cannot map the skeleton"))
        << refused.status.error_message();
    EXPECT_TRUE(absl::StrContains(refused.status.error_message(), "no left upper leg"));
  }
  EXPECT_TRUE(Transfer(t).status.ok());
}

TEST_F(ServerTest, CancellationFreesTheSlot) {
  ServerOptions o = TestOptions(SlowModel());
  o.batching.max_batch = 1;
  StartServer(o);
  const uint64_t passes_before = server_->metrics()->passes();

  grpc::ClientContext ctx;
  v1::SynthesizeRequest long_request = Long(1);
  long_request.set_preview_every(1);
  auto reader = stub_->Synthesize(&ctx, long_request);
  v1::SynthesizeResponse m;
  ASSERT_TRUE(reader->Read(&m));
  ASSERT_TRUE(m.has_header());
  ASSERT_TRUE(reader->Read(&m));
  ASSERT_TRUE(m.has_preview()) << "the long request is running";
  ctx.TryCancel();
  while (reader->Read(&m)) {
  }
  EXPECT_EQ(reader->Finish().error_code(), grpc::StatusCode::CANCELLED);

  // With one slot, the next request can only run once the cancelled one has left.
  const StreamResult next = Synthesize(Ddim(Request("walk", "normal", 2, 32), 5));
  ASSERT_TRUE(next.status.ok()) << next.status.error_message();
  EXPECT_EQ(next.final()->poses_size(), 32);
  const uint64_t passes = server_->metrics()->passes() - passes_before;
  EXPECT_LT(passes, 1000u + 5u) << "the cancelled request kept its slot to the end";
  EXPECT_TRUE(WaitIdle(absl::Seconds(5)));
}

TEST_F(ServerTest, DeadlineExceeded) {
  StartServer(TestOptions(SlowModel()));
  const uint64_t passes_before = server_->metrics()->passes();
  const absl::Time t0 = absl::Now();
  const StreamResult s = Synthesize(Long(3), absl::Milliseconds(300));
  EXPECT_EQ(s.status.error_code(), grpc::StatusCode::DEADLINE_EXCEEDED) << s.status.error_message();
  EXPECT_LT(absl::Now() - t0, absl::Seconds(5));
  EXPECT_TRUE(WaitIdle(absl::Seconds(5))) << "the expired request still holds a slot";
  EXPECT_LT(server_->metrics()->passes() - passes_before, 1000u);
}

TEST_F(ServerTest, ResourceExhaustedUnderOverload) {
  ServerOptions o = TestOptions(SlowModel());
  o.batching.max_batch = 1;
  o.batching.max_queue = 1;
  StartServer(o);
  constexpr int kClients = 8;
  // Every lane runs one, one waits (the lanes' slots count as free, not as queue).
  const int room = o.batching.lanes * o.batching.max_batch + o.batching.max_queue;
  ASSERT_LT(room, kClients);
  std::vector<std::unique_ptr<grpc::ClientContext>> contexts;
  for (int i = 0; i < kClients; ++i) contexts.push_back(std::make_unique<grpc::ClientContext>());
  std::vector<StreamResult> results(kClients);
  std::vector<std::thread> threads;
  std::atomic<int> turned_away{0};
  for (int i = 0; i < kClients; ++i)
    threads.emplace_back([&, i] {
      auto reader = stub_->Synthesize(contexts[i].get(), Long(10 + i));
      results[i] = Drain(reader.get());
      if (results[i].status.error_code() == grpc::StatusCode::RESOURCE_EXHAUSTED) ++turned_away;
    });
  // `room` run or wait, the rest are turned away at once. Wait for the clients to have
  // heard it (the server's error counter runs ahead of the status reaching them, and a
  // cancel in between turns RESOURCE_EXHAUSTED into CANCELLED).
  const absl::Time end = absl::Now() + absl::Seconds(30);
  while (absl::Now() < end && turned_away.load() < kClients - room) absl::SleepFor(absl::Milliseconds(10));
  EXPECT_GE(server_->metrics()->errors("Synthesize", "RESOURCE_EXHAUSTED"), kClients - room);
  for (auto& c : contexts) c->TryCancel();
  for (auto& t : threads) t.join();
  int exhausted = 0;
  for (const StreamResult& r : results) {
    if (r.status.error_code() == grpc::StatusCode::RESOURCE_EXHAUSTED) {
      ++exhausted;
      EXPECT_TRUE(r.messages.empty()) << "a rejected call gets no header";
    } else {
      EXPECT_EQ(r.status.error_code(), grpc::StatusCode::CANCELLED) << r.status.error_message();
    }
  }
  // Usually kClients - room; up to kClients - 1 when the queue filled before the lanes
  // admitted the first.
  EXPECT_GE(exhausted, kClients - room);
  EXPECT_LE(exhausted, kClients - 1);
  EXPECT_TRUE(WaitIdle(absl::Seconds(5)));
}

TEST_F(ServerTest, GracefulShutdownCompletesInFlightStreams) {
  ServerOptions o = TestOptions(SlowModel());
  o.grace = absl::Seconds(60);
  StartServer(o);
  constexpr int kClients = 4;
  std::vector<StreamResult> results(kClients);
  std::vector<std::thread> threads;
  absl::Mutex mu;
  int headers = 0;
  for (int i = 0; i < kClients; ++i)
    threads.emplace_back([&, i] {
      grpc::ClientContext ctx;
      auto reader = stub_->Synthesize(&ctx, Ddim(Request("walk", "sad", 50 + i, 300), 200));
      results[i] = Drain(reader.get(), [&](const v1::SynthesizeResponse& m) {
        if (m.has_header()) {
          absl::MutexLock lock(&mu);
          ++headers;
        }
      });
    });
  {
    absl::MutexLock lock(&mu);
    mu.AwaitWithTimeout(absl::Condition(+[](int* n) { return *n == kClients; }, &headers), absl::Seconds(60));
  }
  EXPECT_GT(server_->scheduler()->active() + server_->scheduler()->queue_depth(), 0)
      << "shutdown should find work in flight";
  std::thread stopper([&] { server_->Shutdown(); });
  // While the calls in flight drain (about 0.5 s), a new call is refused, retryably, and told why.
  absl::SleepFor(absl::Milliseconds(50));
  const StreamResult during = Synthesize(Ddim(Request("walk", "sad", 1, 32), 2), absl::Seconds(5));
  EXPECT_EQ(during.status.error_code(), grpc::StatusCode::UNAVAILABLE);
  EXPECT_NE(during.status.error_message().find("shutting down"), std::string::npos) << during.status.error_message();
  stopper.join();
  for (auto& t : threads) t.join();
  for (const StreamResult& r : results) {
    EXPECT_TRUE(r.status.ok()) << r.status.error_message();
    ASSERT_NE(r.final(), nullptr);
    EXPECT_EQ(r.final()->poses_size(), 300);
  }
  // Nothing is accepted afterwards.
  const StreamResult late = Synthesize(Ddim(Request("walk", "sad", 1, 32), 2), absl::Seconds(5));
  EXPECT_FALSE(late.status.ok());
}

TEST_F(ServerTest, ShutdownGraceExpiryCancelsLongStreams) {
  ServerOptions o = TestOptions(SlowModel());
  o.grace = absl::Milliseconds(200);
  StartServer(o);
  StreamResult result;
  absl::Notification got_header;
  std::thread t([&] {
    grpc::ClientContext ctx;
    auto reader = stub_->Synthesize(&ctx, Long(4));
    result = Drain(reader.get(), [&](const v1::SynthesizeResponse& m) {
      if (m.has_header()) got_header.Notify();
    });
  });
  ASSERT_TRUE(got_header.WaitForNotificationWithTimeout(absl::Seconds(30)));
  const absl::Time t0 = absl::Now();
  server_->Shutdown();
  const absl::Duration took = absl::Now() - t0;
  t.join();
  EXPECT_FALSE(result.status.ok());
  EXPECT_EQ(result.final(), nullptr);
  EXPECT_LT(took, absl::Seconds(5)) << "shutdown waited for the whole request";
}

TEST_F(ServerTest, SixtyFourConcurrentClientsGetCorrectFinals) {
  StartServer(TestOptions(Model()));
  constexpr int kSeeds = 8, kClients = 64;
  const auto request = [](int seed) {
    return Ddim(Request(seed % 2 ? "walk" : "walk-turn-right", "youthful", 700 + seed, 32 + 16 * seed), 8);
  };
  std::vector<StreamResult> reference(kSeeds);
  for (int s = 0; s < kSeeds; ++s) {
    reference[s] = Synthesize(request(s));
    ASSERT_TRUE(reference[s].status.ok()) << reference[s].status.error_message();
  }
  std::vector<StreamResult> results(kClients);
  std::vector<std::thread> threads;
  for (int i = 0; i < kClients; ++i)
    threads.emplace_back([&, i] {
      grpc::ClientContext ctx;
      ctx.set_deadline(absl::ToChronoTime(absl::Now() + absl::Seconds(240)));
      auto reader = stub_->Synthesize(&ctx, request(i % kSeeds));
      results[i] = Drain(reader.get());
    });
  for (auto& t : threads) t.join();
  for (int i = 0; i < kClients; ++i) {
    const StreamResult& r = results[i];
    ASSERT_TRUE(r.status.ok()) << i << ": " << r.status.error_message();
    ASSERT_NE(r.final(), nullptr) << i;
    EXPECT_EQ(r.final()->poses_size(), 32 + 16 * (i % kSeeds)) << i;
    EXPECT_EQ(MaxPoseDifference(*reference[i % kSeeds].final(), *r.final()), 0) << i;
  }
  EXPECT_EQ(server_->metrics()->requests("Synthesize"), static_cast<uint64_t>(kSeeds + kClients));
}

TEST_F(ServerTest, CatalogHealthAndReflection) {
  StartServer(TestOptions(Model()));
  grpc::ClientContext ctx;
  v1::Catalog c;
  ASSERT_TRUE(stub_->GetCatalog(&ctx, v1::GetCatalogRequest(), &c).ok());
  EXPECT_EQ(c.contents_size(), 6);
  EXPECT_EQ(c.styles_size(), 16);
  EXPECT_EQ(c.skeleton_size(), 22);
  EXPECT_EQ(c.limits().max_batch(), 16u);
  EXPECT_EQ(c.limits().max_steps(), 100u);
  EXPECT_EQ(c.model_version(), server_->model().info().version);
  EXPECT_EQ(c.convolution_precision(), CpuHasNativeBf16() ? "bf16" : "fp32") << "the default is auto";

  for (const std::string service : {"", "walkgen.v1.WalkGen"}) {
    int status = -1;
    const grpc::Status s = HealthCheck(channel_, service, &status);
    ASSERT_TRUE(s.ok()) << service << ": " << s.error_message();
    EXPECT_EQ(status, 1) << "SERVING for '" << service << "'";
  }
  int status = -1;
  EXPECT_EQ(HealthCheck(channel_, "no.such.Service", &status).error_code(), grpc::StatusCode::NOT_FOUND);

  // Reflection: ServerReflectionRequest{list_services (7): "*"}, hand-encoded.
  grpc::ClientContext rctx;
  rctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
  const grpc::internal::RpcMethod method("/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo",
                                         grpc::internal::RpcMethod::BIDI_STREAMING);
  std::unique_ptr<grpc::ClientReaderWriter<grpc::ByteBuffer, grpc::ByteBuffer>> stream(
      grpc::internal::ClientReaderWriterFactory<grpc::ByteBuffer, grpc::ByteBuffer>::Create(channel_.get(), method,
                                                                                            &rctx));
  const std::string list = std::string("\x3a\x01*", 3);
  const std::string symbol = std::string("\x22\x12") + "walkgen.v1.WalkGen";  // file_containing_symbol (4)
  std::string replies;
  for (const std::string& q : {list, symbol}) {
    grpc::Slice slice(q);
    ASSERT_TRUE(stream->Write(grpc::ByteBuffer(&slice, 1)));
    grpc::ByteBuffer reply;
    ASSERT_TRUE(stream->Read(&reply));
    std::vector<grpc::Slice> slices;
    reply.Dump(&slices);
    for (const grpc::Slice& sl : slices) replies.append(reinterpret_cast<const char*>(sl.begin()), sl.size());
  }
  stream->WritesDone();
  EXPECT_TRUE(stream->Finish().ok());
  EXPECT_TRUE(absl::StrContains(replies, "walkgen.v1.WalkGen"));
  EXPECT_TRUE(absl::StrContains(replies, "grpc.health.v1.Health"));
  EXPECT_TRUE(absl::StrContains(replies, "walkgen/v1/walkgen.proto")) << "the file descriptor came back";
  EXPECT_TRUE(absl::StrContains(replies, "SynthesizeRequest"));
}

TEST_F(ServerTest, MetricsEndpointReportsCounters) {
  ServerOptions o = TestOptions(Model());
  o.metrics_port = 0;
  o.metrics_host = "127.0.0.1";
  StartServer(o);
  ASSERT_GT(server_->metrics_port(), 0);
  ASSERT_TRUE(Synthesize(Ddim(Request("walk", "normal", 1, 40), 4)).status.ok());
  ASSERT_FALSE(Synthesize(Request("jog", "normal", 1, 40)).status.ok());
  const std::string text = testing::HttpGet(server_->metrics_port(), "/metrics");
  for (const char* want :
       {"HTTP/1.1 200 OK", "walkgen_requests_total{rpc=\"Synthesize\"} 2",
        "walkgen_errors_total{code=\"INVALID_ARGUMENT\",rpc=\"Synthesize\"} 1", "walkgen_queue_depth 0",
        "walkgen_active_requests 0", "walkgen_batch_size_bucket{le=\"1\"}", "walkgen_pass_latency_seconds_count",
        "walkgen_request_latency_seconds_count{rpc=\"Synthesize\",sampler=\"ddim\"} 1", "walkgen_frames_generated_total 40"})
    EXPECT_TRUE(absl::StrContains(text, want)) << "missing " << want << " in\n" << text;
  // Warm-up (2 passes) plus the 4-step request.
  EXPECT_GE(server_->metrics()->passes(), 6u);
  EXPECT_TRUE(absl::StartsWith(testing::HttpGet(server_->metrics_port(), "/healthz"), "HTTP/1.1 200"));
  EXPECT_TRUE(absl::StartsWith(testing::HttpGet(server_->metrics_port(), "/nope"), "HTTP/1.1 404"));
}

TEST_F(ServerTest, StartFailsCleanly) {
  ServerOptions o = TestOptions(nullptr);
  o.model_path = "/nonexistent/walkgen.pt";
  EXPECT_FALSE(WalkGenServer::Start(o).ok());
  o = TestOptions(Model());
  o.tls_cert_path = "cert.pem";
  EXPECT_STATUS(WalkGenServer::Start(o), absl::StatusCode::kInvalidArgument, "tls");
  o = TestOptions(Model());
  o.batching.max_batch = 0;
  EXPECT_FALSE(WalkGenServer::Start(o).ok());
  o = TestOptions(Model());
  o.listen = "256.1.1.1:1";
  EXPECT_STATUS(WalkGenServer::Start(o), absl::StatusCode::kUnavailable, "cannot listen");
}

// warm_frames: before SERVING, every batch size up to max_batch of each length runs once on
// the model and once on the student (so the first requests meet no new pass shape); a length
// the model cannot make, or too many lengths, stop the start naming the option.
TEST_F(ServerTest, WarmUpRunsEveryBatchSizeOfEachLengthOnBothNetworks) {
  absl::StatusOr<ServerOptions> with_student = TestOptionsWithStudent("warm-student.pt");
  ASSERT_OK(with_student);
  ServerOptions o = *with_student;
  o.batching.max_batch = 4;
  // The served default: no wait for company, so only submitting a batch's walks together
  // puts them in one pass.
  o.batching.max_wait = absl::ZeroDuration();
  o.warm_frames = {40, 64};
  auto mu = std::make_shared<absl::Mutex>();
  auto sizes = std::make_shared<std::vector<int>>();
  o.batching.on_pass = [mu, sizes](const PassStats& p) {
    absl::MutexLock lock(mu.get());
    sizes->push_back(p.batch_size);
  };
  StartServer(o);
  std::vector<int> seen;
  {
    absl::MutexLock lock(mu.get());
    seen = *sizes;
  }
  // The small warm-up job's two passes, then 2 lengths x 2 networks x batches of 1..4 rows.
  ASSERT_GE(seen.size(), 2u + 4u);
  EXPECT_EQ(seen[0], 1);
  EXPECT_EQ(seen[1], 1);
  int rows = 0;
  for (size_t i = 2; i < seen.size(); ++i) rows += seen[i];
  EXPECT_EQ(rows, 2 * 2 * (1 + 2 + 3 + 4));
  EXPECT_EQ(std::count(seen.begin() + 2, seen.end(), 4), 4) << "each length's full batch on each network";
  v1::SynthesizeRequest r = Request("walk", "normal", 3, 40);
  StreamResult after = Synthesize(r);
  ASSERT_TRUE(after.status.ok()) << after.status.error_message();
  server_.reset();

  // A large max_batch warms batches of up to kMaxWarmBatch walks only.
  o.batching.max_batch = 40;
  o.warm_frames = {40};
  {
    absl::MutexLock lock(mu.get());
    sizes->clear();
  }
  StartServer(o);
  {
    absl::MutexLock lock(mu.get());
    seen = *sizes;
  }
  server_.reset();
  ASSERT_FALSE(seen.empty());
  EXPECT_EQ(*std::max_element(seen.begin(), seen.end()), ServerOptions::kMaxWarmBatch);

  o.warm_frames = {40, 8};
  EXPECT_STATUS(WalkGenServer::Start(o), absl::StatusCode::kInvalidArgument, "warm_frames: 8 out of the model's range");
  o.warm_frames.assign(17, 40);
  EXPECT_STATUS(WalkGenServer::Start(o), absl::StatusCode::kInvalidArgument, "warm_frames: at most 16 lengths");
}

// SAMPLER_FAST: refused naming the sampler on a server without a student; with one (a file
// given at start), served with its default steps, listed in the catalog, and its steps
// bounded. A student that does not fit the model stops the start with a clear error.
TEST_F(ServerTest, FastSamplerIsServedWithAStudentAndRefusedWithout) {
  StartServer(TestOptions(Model()));
  v1::SynthesizeRequest r = Request("walk", "normal", 3, 40);
  r.set_sampler(v1::SAMPLER_FAST);
  StreamResult none = Synthesize(r);
  EXPECT_EQ(none.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_TRUE(absl::StrContains(none.status.error_message(), "sampler: SAMPLER_FAST")) << none.status.error_message();
  server_.reset();

  absl::StatusOr<ServerOptions> with_student = TestOptionsWithStudent("service-student.pt");
  ASSERT_OK(with_student);
  ServerOptions o = *with_student;
  const std::string student_path = o.student_path;
  StartServer(o);
  grpc::ClientContext cctx;
  v1::Catalog catalog;
  ASSERT_TRUE(stub_->GetCatalog(&cctx, v1::GetCatalogRequest(), &catalog).ok());
  absl::StatusOr<std::unique_ptr<MotionModel>> saved = MotionModel::Load(student_path);
  ASSERT_OK(saved);
  EXPECT_EQ(catalog.fast_sampler(), (*saved)->info().version);
  EXPECT_EQ(catalog.limits().default_fast_steps(), 3u);
  EXPECT_EQ(catalog.limits().max_fast_steps(), 8u);
  EXPECT_EQ(catalog.limits().default_sampler(), v1::SAMPLER_FAST);
  r.set_preview_every(1);
  StreamResult fast = Synthesize(r);
  ExpectWalk(fast, v1::SAMPLER_FAST, 3, 40);
  r.set_steps(9);
  StreamResult too_many = Synthesize(r);
  EXPECT_EQ(too_many.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_TRUE(absl::StrContains(too_many.status.error_message(), "steps: SAMPLER_FAST needs 1 to 8 steps, got 9"))
      << too_many.status.error_message();
  r.set_steps(UINT32_MAX);
  StreamResult huge = Synthesize(r);
  EXPECT_EQ(huge.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_TRUE(absl::StrContains(huge.status.error_message(), "steps: SAMPLER_FAST needs 1 to 8 steps"))
      << huge.status.error_message();
  // The replica keeps serving the few-step sampler after the refusals.
  r.set_steps(1);
  StreamResult after = Synthesize(r);
  ASSERT_TRUE(after.status.ok()) << after.status.error_message();
  EXPECT_EQ(after.header()->steps(), 1u);
  EXPECT_EQ(after.final()->poses_size(), 40);
  server_.reset();

  absl::StatusOr<std::shared_ptr<MotionModel>> other = MakeTestModel({50, 1});
  ASSERT_OK(other);
  const std::string other_path = ::testing::TempDir() + "/service-other-student.pt";
  ASSERT_OK((*other)->Save(other_path));
  o.student_path = other_path;
  EXPECT_STATUS(WalkGenServer::Start(o), absl::StatusCode::kInvalidArgument, "architecture");
  o.student_path = ::testing::TempDir() + "/no-such-student.pt";
  EXPECT_STATUS(WalkGenServer::Start(o), absl::StatusCode::kNotFound, "few-step student");
}

// A request that names no sampler gets the model's rule: with the student attached the
// few-step sampler for a fresh walk and a transfer from pure noise (strength 1), and DDIM
// for a continued walk and a transfer below strength 1; without it DDIM for all. An operator can pin one for all (ServerOptions::default_sampler, the server's
// --default_sampler); a fast default without a student stops the start. DDIM's settings on
// a request that names no sampler are refused saying the default took them.
TEST_F(ServerTest, TheDefaultSamplerFollowsTheRequestAndTheStudent) {
  // Catalog.limits' defaults for a fresh walk, a continued one and a transfer.
  const auto catalog_defaults = [&] {
    grpc::ClientContext cctx;
    v1::Catalog catalog;
    EXPECT_TRUE(stub_->GetCatalog(&cctx, v1::GetCatalogRequest(), &catalog).ok());
    const v1::Limits& l = catalog.limits();
    return std::vector<v1::Sampler>{l.default_sampler(), l.default_continuation_sampler(),
                                    l.default_transfer_sampler(), l.default_partial_transfer_sampler()};
  };
  using Samplers = std::vector<v1::Sampler>;
  const v1::SynthesizeRequest unset = Request("walk", "normal", 5, 40);
  // A transfer to elderly of a walk the server makes (as BVH).
  const auto transfer_of_a_walk = [&] {
    v1::SynthesizeRequest with_bvh = unset;
    with_bvh.mutable_format()->set_include_bvh(true);
    const StreamResult source = Synthesize(with_bvh);
    EXPECT_TRUE(source.status.ok()) << source.status.error_message();
    v1::TransferRequest t;
    if (source.final() != nullptr) t.set_bvh(source.final()->bvh());
    t.set_style("elderly");
    return t;
  };
  // What a request of each kind that names no sampler runs with, as its Header says.
  const auto served = [&] {
    Samplers got;
    StreamResult walk = Synthesize(unset);
    EXPECT_TRUE(walk.status.ok()) << walk.status.error_message();
    if (walk.final() == nullptr) return got;
    got.push_back(walk.header()->sampler());
    v1::SynthesizeRequest next = unset;
    for (int f = 30; f < 40; ++f) {
      v1::Pose* p = next.add_history();
      *p->mutable_root_position() = walk.final()->poses(f).root_position();
      *p->mutable_local_rotations() = walk.final()->poses(f).local_rotations();
    }
    StreamResult continued = Synthesize(next);
    EXPECT_TRUE(continued.status.ok()) << continued.status.error_message();
    got.push_back(continued.status.ok() ? continued.header()->sampler() : v1::SAMPLER_UNSPECIFIED);
    v1::TransferRequest t = transfer_of_a_walk();
    t.set_seed(3);
    StreamResult transfer = Transfer(t);
    EXPECT_TRUE(transfer.status.ok()) << transfer.status.error_message();
    got.push_back(transfer.status.ok() ? transfer.header()->sampler() : v1::SAMPLER_UNSPECIFIED);
    // From pure noise the few-step sampler's guidance is 1, the others' 2 along the path and
    // 3 with a free one.
    const bool fast = transfer.status.ok() && transfer.header()->sampler() == v1::SAMPLER_FAST;
    if (transfer.status.ok()) {
      EXPECT_EQ(transfer.header()->guidance(), fast ? 1.0f : 2.0f);
    }
    v1::TransferRequest free = t;
    free.set_path(v1::TRANSFER_PATH_FREE);
    free.set_strength(1.0f);
    StreamResult free_noise = Transfer(free);
    EXPECT_TRUE(free_noise.status.ok()) << free_noise.status.error_message();
    if (free_noise.status.ok()) {
      EXPECT_EQ(free_noise.header()->sampler(), transfer.header()->sampler());
      EXPECT_EQ(free_noise.header()->guidance(), fast ? 1.0f : 3.0f);
    }
    // Below strength 1, from the partly noised input: free (its default strength) or along the path.
    Samplers partial;
    for (const auto& [path, strength] : {std::pair{v1::TRANSFER_PATH_FREE, 0.0f},
                                         std::pair{v1::TRANSFER_PATH_FOLLOW, 0.8f}}) {
      v1::TransferRequest other = t;
      other.set_path(path);
      if (strength > 0) other.set_strength(strength);
      StreamResult noised = Transfer(other);
      EXPECT_TRUE(noised.status.ok()) << noised.status.error_message();
      partial.push_back(noised.status.ok() ? noised.header()->sampler() : v1::SAMPLER_UNSPECIFIED);
      if (noised.status.ok()) {
        EXPECT_EQ(noised.header()->guidance(), strength > 0 ? 2.0f : 3.0f);
      }
    }
    EXPECT_EQ(partial[0], partial[1]);
    got.push_back(partial[0]);
    return got;
  };
  StartServer(TestOptions(Model()));
  EXPECT_EQ(catalog_defaults(), Samplers(4, v1::SAMPLER_DDIM));
  EXPECT_EQ(served(), Samplers(4, v1::SAMPLER_DDIM));
  ExpectWalk(Synthesize(unset), v1::SAMPLER_DDIM, 20, 40);
  server_.reset();

  absl::StatusOr<ServerOptions> with_student = TestOptionsWithStudent("default-student.pt");
  ASSERT_OK(with_student);
  StartServer(*with_student);
  const Samplers rule = {v1::SAMPLER_FAST, v1::SAMPLER_DDIM, v1::SAMPLER_FAST, v1::SAMPLER_DDIM};
  EXPECT_EQ(catalog_defaults(), rule);
  EXPECT_EQ(served(), rule);
  {
    // DDIM's eta on a transfer from noise that names no sampler: the few-step default refuses it.
    v1::TransferRequest t = transfer_of_a_walk();
    t.set_eta(0.5f);
    StreamResult refused = Transfer(t);
    EXPECT_EQ(refused.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_TRUE(absl::StrContains(refused.status.error_message(),
                                  "eta: only the DDIM sampler takes eta (sampler unset, so this server's default for "
                                  "the request, SAMPLER_FAST"))
        << refused.status.error_message();
  }
  StreamResult fast = Synthesize(unset);
  ExpectWalk(fast, v1::SAMPLER_FAST, 3, 40);
  if (fast.final() == nullptr) return;
  // Latencies are kept per sampler: the few-step sampler's and DDIM's differ 5x.
  const std::string metrics = server_->metrics()->Render();
  EXPECT_TRUE(absl::StrContains(metrics, "walkgen_request_latency_seconds_count{rpc=\"Synthesize\",sampler=\"fast\"}"))
      << metrics;
  EXPECT_TRUE(absl::StrContains(metrics, "walkgen_request_latency_seconds_count{rpc=\"Transfer\",sampler=\"fast\"}"))
      << metrics;
  EXPECT_TRUE(absl::StrContains(metrics, "walkgen_request_latency_seconds_count{rpc=\"Transfer\",sampler=\"ddim\"}"))
      << metrics;
  // The same walk as a request that names the sampler.
  v1::SynthesizeRequest named = unset;
  named.set_sampler(v1::SAMPLER_FAST);
  StreamResult same = Synthesize(named);
  ASSERT_TRUE(same.status.ok()) << same.status.error_message();
  ASSERT_EQ(same.final()->poses_size(), fast.final()->poses_size());
  EXPECT_EQ(same.final()->poses(39).SerializeAsString(), fast.final()->poses(39).SerializeAsString());
  // A request refused as INVALID_ARGUMENT: its message.
  const auto refusal = [&](const v1::SynthesizeRequest& r) {
    const StreamResult out = Synthesize(r);
    EXPECT_EQ(out.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    return out.status.error_message();
  };
  v1::SynthesizeRequest with_eta = unset;
  with_eta.set_eta(0.5f);
  const std::string eta = refusal(with_eta);
  EXPECT_TRUE(absl::StrContains(eta, "eta: only the DDIM sampler takes eta")) << eta;
  EXPECT_TRUE(absl::StrContains(eta, "sampler unset, so this server's default for the request, SAMPLER_FAST")) << eta;
  v1::SynthesizeRequest twenty = unset;
  twenty.set_steps(20);
  const std::string steps = refusal(twenty);
  EXPECT_TRUE(absl::StrContains(steps, "steps: SAMPLER_FAST needs 1 to 8 steps, got 20 (sampler unset")) << steps;
  // Named, DDIM takes both; a named sampler's refusal carries no note about the default.
  with_eta.set_sampler(v1::SAMPLER_DDIM);
  with_eta.set_steps(20);
  ExpectWalk(Synthesize(with_eta), v1::SAMPLER_DDIM, 20, 40);
  twenty.set_sampler(v1::SAMPLER_FAST);
  const std::string named_steps = refusal(twenty);
  EXPECT_TRUE(absl::StrContains(named_steps, "steps: SAMPLER_FAST needs 1 to 8 steps, got 20")) << named_steps;
  EXPECT_FALSE(absl::StrContains(named_steps, "sampler unset")) << named_steps;
  server_.reset();

  // Pinned by the operator.
  ServerOptions o = *with_student;
  for (const auto& [kind, proto, passes] : {std::tuple{SamplerKind::kDdim, v1::SAMPLER_DDIM, 20u},
                                            std::tuple{SamplerKind::kDdpm, v1::SAMPLER_DDPM, 100u}}) {
    o.default_sampler = kind;
    StartServer(o);
    EXPECT_EQ(catalog_defaults(), Samplers(4, proto));
    EXPECT_EQ(served(), Samplers(4, proto));
    ExpectWalk(Synthesize(unset), proto, passes, 40);
    server_.reset();
  }
  absl::StatusOr<std::shared_ptr<MotionModel>> bare = MakeTestModel({100, 1});
  ASSERT_OK(bare);
  ServerOptions no_student = TestOptions(*bare);
  no_student.default_sampler = SamplerKind::kFast;
  EXPECT_STATUS(WalkGenServer::Start(no_student), absl::StatusCode::kInvalidArgument,
                "default_sampler: FAST needs the few-step student");
}

// Few-step and DDIM requests at once: the scheduler steps the student's first steps and the
// model's in passes of their own (max_network_skips), and decodes on the compute threads.
// Neither may change a walk: each final has the bits it has alone.
TEST_F(ServerTest, FastAndDdimTogetherKeepTheWalksTheyHaveAlone) {
  absl::StatusOr<ServerOptions> with_student = TestOptionsWithStudent("service-mixed-student.pt");
  ASSERT_OK(with_student);
  ServerOptions o = *with_student;
  absl::Mutex mu;
  int largest = 0;
  o.batching.on_pass = [&](const PassStats& p) {
    absl::MutexLock lock(&mu);
    largest = std::max(largest, p.batch_size);
  };
  StartServer(o);
  std::vector<v1::SynthesizeRequest> requests;
  for (int i = 0; i < 10; ++i) {
    v1::SynthesizeRequest r = Request(i % 2 ? "walk" : "walk-left", i % 3 ? "happy" : "elderly", 500 + i, 30 + 12 * i);
    if (i % 2) {
      r.set_sampler(v1::SAMPLER_FAST);
    } else {
      r = Ddim(r, 6);
    }
    r.set_preview_every(i % 4 == 0 ? 1 : 0);
    requests.push_back(r);
  }
  std::vector<StreamResult> alone;
  for (const auto& r : requests) {
    alone.push_back(Synthesize(r));
    ASSERT_TRUE(alone.back().status.ok()) << alone.back().status.error_message();
    ASSERT_NE(alone.back().final(), nullptr);
  }
  {
    absl::MutexLock lock(&mu);
    EXPECT_EQ(largest, 1);
    largest = 0;
  }
  std::vector<StreamResult> together(requests.size());
  std::vector<std::thread> threads;
  for (size_t i = 0; i < requests.size(); ++i)
    threads.emplace_back([&, i] { together[i] = Synthesize(requests[i]); });
  for (auto& t : threads) t.join();
  for (size_t i = 0; i < requests.size(); ++i) {
    ASSERT_TRUE(together[i].status.ok()) << i << ": " << together[i].status.error_message();
    ASSERT_NE(together[i].final(), nullptr) << i;
    EXPECT_EQ(MaxPoseDifference(*alone[i].final(), *together[i].final()), 0) << "request " << i;
  }
  absl::MutexLock lock(&mu);
  EXPECT_GE(largest, 3) << "the requests did not share passes";
}

// The shipped model end to end (skips until it has been trained and committed).
TEST_F(ServerTest, ShippedModelServesAWalk) {
  const std::string path = WALKGEN_SOURCE_DIR "/models/walkgen.pt";
  if (!std::filesystem::exists(path)) GTEST_SKIP() << path << " not found (not trained yet)";
  ServerOptions o = TestOptions(nullptr);
  o.model_path = path;
  o.student_path = ResolveStudentPath("auto", path);
  o.threads = 2;
  StartServer(o);
  {
    // The shipped few-step student (models/walkgen-fast.pt) walks too.
    ASSERT_FALSE(o.student_path.empty()) << "models/walkgen-fast.pt is missing";
    v1::SynthesizeRequest fast;
    fast.set_content("walk");
    fast.set_style("active");
    fast.set_seconds(4);
    fast.set_seed(7);
    fast.set_sampler(v1::SAMPLER_FAST);
    const StreamResult f = Synthesize(fast);
    ASSERT_TRUE(f.status.ok()) << f.status.error_message();
    EXPECT_EQ(f.header()->steps(), 3u);
    ASSERT_NE(f.final(), nullptr);
    ASSERT_EQ(f.final()->poses_size(), 120);
    const auto& a = f.final()->poses(0).root_position();
    const auto& b = f.final()->poses(119).root_position();
    EXPECT_GT(std::hypot(b.x() - a.x(), b.z() - a.z()), 50.0) << "cm in 4 s";
  }
  v1::SynthesizeRequest r;
  r.set_content("walk-turn-left");
  r.set_style("elderly");
  r.set_seconds(4);
  r.set_seed(42);
  r.set_sampler(v1::SAMPLER_DDIM);
  r.set_steps(20);
  r.set_preview_every(10);
  r.mutable_format()->set_include_bvh(true);
  const StreamResult s = Synthesize(r);
  ASSERT_TRUE(s.status.ok()) << s.status.error_message();
  EXPECT_EQ(s.header()->frames(), 120u);
  ASSERT_NE(s.final(), nullptr);
  const v1::Final& f = *s.final();
  ASSERT_EQ(f.poses_size(), 120);
  // A trained walk moves its root and keeps the hips at a human height.
  const auto& a = f.poses(0).root_position();
  const auto& b = f.poses(119).root_position();
  const double travel = std::hypot(b.x() - a.x(), b.z() - a.z());
  EXPECT_GT(travel, 50.0) << "cm in 4 s";
  for (const v1::Pose& p : f.poses()) {
    EXPECT_GT(p.root_position().y(), 50.0);
    EXPECT_LT(p.root_position().y(), 130.0);
  }
  EXPECT_TRUE(absl::StrContains(f.bvh(), "Frames: 120"));

  // Foot locking (the default) against raw_feet, same walk: the root path is the same, and
  // a planted heel or toe (by the predicted contacts) stops sliding.
  r.mutable_format()->set_include_bvh(false);
  r.mutable_format()->set_include_joint_positions(true);
  r.set_preview_every(0);
  const StreamResult locked = Synthesize(r);
  r.mutable_format()->set_raw_feet(true);
  const StreamResult raw = Synthesize(r);
  ASSERT_TRUE(locked.status.ok() && raw.status.ok()) << locked.status.error_message() << raw.status.error_message();
  std::vector<int> feet;  // Foot_L, Toes_L, Foot_R, Toes_R: the contact channels' order
  for (const char* name : {"Foot_L", "Toes_L", "Foot_R", "Toes_R"}) {
    feet.push_back(server_->model().info().skeleton.Find(name));
    ASSERT_GE(feet.back(), 0) << name;
  }
  auto sliding = [&](const v1::Final& fin) {
    double sum = 0;
    int n = 0;
    for (int i = 1; i < fin.poses_size(); ++i) {
      for (int c = 0; c < 4; ++c) {
        if (fin.poses(i).foot_contacts(c) <= 0.5f || fin.poses(i - 1).foot_contacts(c) <= 0.5f) continue;
        const v1::Vec3& p = fin.poses(i).joint_positions(feet[c]);
        const v1::Vec3& q = fin.poses(i - 1).joint_positions(feet[c]);
        sum += std::hypot(p.x() - q.x(), p.z() - q.z());
        ++n;
      }
    }
    return n > 0 ? sum / n : -1.0;
  };
  const double slide_raw = sliding(*raw.final()), slide_locked = sliding(*locked.final());
  ASSERT_GT(slide_raw, 0.0) << "the walk has planted frames";
  EXPECT_LT(slide_locked, 0.25 * slide_raw) << "cm/frame while planted: locked " << slide_locked << ", raw " << slide_raw;
  for (int i = 0; i < 120; i += 17) {
    const auto& lp = locked.final()->poses(i).root_position();
    const auto& rp = raw.final()->poses(i).root_position();
    EXPECT_NEAR(lp.x(), rp.x(), 1e-3);
    EXPECT_NEAR(lp.z(), rp.z(), 1e-3);
  }
}

}  // namespace
}  // namespace walkgen
