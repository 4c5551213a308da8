// Issue 10, end to end in process: inputs that once stalled a replica or came back as NaN,
// clients that never read, a scheduler pass that hangs, and what the operator sees then.
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include <grpcpp/grpcpp.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/synchronization/notification.h"
#include "absl/time/clock.h"
#include "gtest/gtest.h"
#include "server/server.h"
#include "tests/testing/http_exchange.h"
#include "tests/testing/random_model.h"
#include "tests/testing/test_server.h"
#include "tests/testing/test_util.h"
#include "walkgen/v1/walkgen.grpc.pb.h"

namespace walkgen {
namespace {

std::shared_ptr<MotionModel> Model() { return testing::SharedTestModel(100, 1); }

struct Outcome {
  grpc::Status status;
  std::vector<v1::SynthesizeResponse> messages;
  const v1::Final* final() const {
    return !messages.empty() && messages.back().has_final() ? &messages.back().final() : nullptr;
  }
};

template <typename Reader>
Outcome Drain(Reader* reader) {
  Outcome out;
  v1::SynthesizeResponse m;
  while (reader->Read(&m)) out.messages.push_back(m);
  out.status = reader->Finish();
  return out;
}

bool AllFinite(const v1::Final& f) {
  for (const v1::Pose& p : f.poses()) {
    if (!std::isfinite(p.root_position().x()) || !std::isfinite(p.root_position().y()) ||
        !std::isfinite(p.root_position().z()))
      return false;
    for (const v1::Quaternion& q : p.local_rotations())
      if (!std::isfinite(q.w()) || !std::isfinite(q.x()) || !std::isfinite(q.y()) || !std::isfinite(q.z())) return false;
    for (const v1::Vec3& v : p.joint_positions())
      if (!std::isfinite(v.x()) || !std::isfinite(v.y()) || !std::isfinite(v.z())) return false;
  }
  return true;
}

// Resident set size of this process (server and clients alike), MiB.
double RssMiB() {
  std::ifstream statm("/proc/self/statm");
  long pages_total = 0, pages_resident = 0;
  statm >> pages_total >> pages_resident;
  return static_cast<double>(pages_resident) * static_cast<double>(sysconf(_SC_PAGESIZE)) / (1 << 20);
}

class ReliabilityTest : public ::testing::Test {
 protected:
  void SetUp() override { ASSERT_NE(Model(), nullptr); }

  ServerOptions Options() {
    ServerOptions o = testing::InProcessServerOptions(Model());
    o.grace = absl::Seconds(5);
    return o;
  }
  void Start(ServerOptions o) {
    absl::StatusOr<std::unique_ptr<WalkGenServer>> s = WalkGenServer::Start(std::move(o));
    ASSERT_OK(s);
    server_ = std::move(s).value();
    channel_ = testing::LoopbackChannel(server_->port());
    stub_ = v1::WalkGen::NewStub(channel_);
  }
  Outcome Synthesize(const v1::SynthesizeRequest& r) {
    grpc::ClientContext ctx;
    ctx.set_deadline(absl::ToChronoTime(absl::Now() + absl::Seconds(60)));
    auto reader = stub_->Synthesize(&ctx, r);
    return Drain(reader.get());
  }
  Outcome Transfer(const v1::TransferRequest& r) {
    grpc::ClientContext ctx;
    ctx.set_deadline(absl::ToChronoTime(absl::Now() + absl::Seconds(60)));
    auto reader = stub_->Transfer(&ctx, r);
    return Drain(reader.get());
  }
  static v1::SynthesizeRequest Walk(uint64_t seed, int frames, int steps) {
    v1::SynthesizeRequest r;
    r.set_content("walk");
    r.set_style("normal");
    r.set_seed(seed);
    r.set_frames(frames);
    r.set_sampler(v1::SAMPLER_DDIM);
    r.set_steps(steps);
    return r;
  }
  // A BVH on the model skeleton, made by the server itself.
  std::string WalkBvh(int frames) {
    v1::SynthesizeRequest r = Walk(3, frames, 3);
    r.mutable_format()->set_include_bvh(true);
    const Outcome o = Synthesize(r);
    EXPECT_TRUE(o.status.ok()) << o.status.error_message();
    return o.final() ? o.final()->bvh() : "";
  }
  // Replaces value `index` (0-based) of the frame lines [first, last) with `value`.
  static std::string SetFrameValue(const std::string& bvh, int first, int last, int index, const std::string& value) {
    std::vector<std::string> lines = absl::StrSplit(bvh, '\n');
    size_t frame0 = 0;
    while (frame0 < lines.size() && !absl::StartsWith(lines[frame0], "Frame Time:")) ++frame0;
    ++frame0;
    for (int f = first; f < last; ++f) {
      std::vector<std::string> values = absl::StrSplit(lines[frame0 + f], ' ', absl::SkipEmpty());
      values[index] = value;
      lines[frame0 + f] = absl::StrJoin(values, " ");
    }
    return absl::StrJoin(lines, "\n");
  }
  void ExpectServing() {
    EXPECT_OK(server_->Health());
    const Outcome o = Synthesize(Walk(1, 32, 2));
    EXPECT_TRUE(o.status.ok()) << o.status.error_message();
  }

  std::unique_ptr<WalkGenServer> server_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::WalkGen::Stub> stub_;
};

// The replica-stalling request of issue 10 and its relatives: INVALID_ARGUMENT naming the
// frame and channel, at once, and the next request is served.
TEST_F(ReliabilityTest, OverflowingBvhValuesAreRefusedAndTheReplicaKeepsServing) {
  Start(Options());
  const std::string bvh = WalkBvh(48);
  ASSERT_FALSE(bvh.empty());
  struct Case {
    std::string bvh;
    const char* want;
  };
  const std::vector<Case> cases = {
      {SetFrameValue(bvh, 5, 6, 0, "1e308"), "bvh: BVH line"},
      {SetFrameValue(bvh, 5, 6, 0, "1e100"), "frame 5, value 1 ('joint_Root' Xposition) '1e100' is out of range"},
      {SetFrameValue(bvh, 0, 48, 0, "1e200"), "frame 0, value 1 ('joint_Root' Xposition) '1e200' is out of range"},
      {SetFrameValue(bvh, 7, 8, 10, "-1e39"), "frame 7, value 11 ('Hips' Xrotation) '-1e39' is out of range"},
  };
  for (bool raw_feet : {false, true}) {
    for (const Case& c : cases) {
      v1::TransferRequest t;
      t.set_bvh(c.bvh);
      t.set_style("elderly");
      t.set_seed(4);
      t.mutable_format()->set_raw_feet(raw_feet);
      const absl::Time t0 = absl::Now();
      const Outcome o = Transfer(t);
      EXPECT_EQ(o.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << o.status.error_message();
      EXPECT_TRUE(absl::StrContains(o.status.error_message(), c.want)) << o.status.error_message();
      EXPECT_LT(absl::Now() - t0, absl::Seconds(5));
    }
  }
  ExpectServing();
}

// Values in range, however odd (a character 900 km away, or jumping 900 km in one frame),
// give finite poses both ways and in every path mode; a path to the end that long still
// ends within the length limits.
TEST_F(ReliabilityTest, FarButInRangeInputGivesFinitePoses) {
  Start(Options());
  const std::string far = SetFrameValue(WalkBvh(48), 0, 48, 0, "9e7");
  const std::string jump = SetFrameValue(WalkBvh(48), 24, 48, 0, "9e7");
  for (const std::string& bvh : {far, jump}) {
    for (v1::TransferPath path : {v1::TRANSFER_PATH_FOLLOW, v1::TRANSFER_PATH_FOLLOW_TIMED,
                                  v1::TRANSFER_PATH_FOLLOW_TO_END, v1::TRANSFER_PATH_FREE}) {
      for (bool raw_feet : {false, true}) {
        v1::TransferRequest t;
        t.set_bvh(bvh);
        t.set_style("elderly");
        t.set_seed(4);
        t.set_sampler(v1::SAMPLER_DDIM);
        t.set_path(path);
        t.mutable_format()->set_raw_feet(raw_feet);
        t.mutable_format()->set_include_joint_positions(true);
        const Outcome o = Transfer(t);
        ASSERT_TRUE(o.status.ok()) << path << ": " << o.status.error_message();
        ASSERT_NE(o.final(), nullptr);
        EXPECT_TRUE(AllFinite(*o.final())) << path;
        EXPECT_GE(o.final()->poses_size(), 24) << path;  // half to twice the input's 48
        EXPECT_LE(o.final()->poses_size(), 96) << path;
      }
    }
  }
  ExpectServing();
}

// TransferRequest.bvh is `bytes`: a Latin-1 joint name reaches the service and gets a field
// error it can read (before, protobuf refused the message: UNIMPLEMENTED, no message).
TEST_F(ReliabilityTest, Latin1AndEscapeBytesGetFieldErrorsPrintably) {
  Start(Options());
  std::string bvh = WalkBvh(32);
  // A renamed joint makes it a foreign skeleton; its (flat) rest pose is refused, naming the
  // joint escaped.
  bvh.replace(bvh.find("JOINT UpperLeg_L"), 16, "JOINT UpperLeg_\xe9L");
  v1::TransferRequest t;
  t.set_bvh(bvh);
  t.set_style("elderly");
  Outcome o = Transfer(t);
  EXPECT_EQ(o.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_TRUE(absl::StrContains(o.status.error_message(), R"(the left leg 'UpperLeg_\xe9L' to 'Foot_L')"))
      << o.status.error_message();

  t.set_bvh("HIERARCHY\nROOT \x1b]0;owned\x07\x1b[2J\n{\n  OFFSET 0 0 \x1b[31m\n}\n");
  o = Transfer(t);
  EXPECT_EQ(o.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  for (char c : o.status.error_message()) EXPECT_TRUE(c >= 0x20 && c < 0x7f) << static_cast<int>(c);
  EXPECT_TRUE(absl::StrContains(o.status.error_message(), R"('\x1b[31m')")) << o.status.error_message();

  v1::SynthesizeRequest r = Walk(1, 32, 2);
  r.set_style("\x1b[31mred");
  o = Synthesize(r);
  EXPECT_EQ(o.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_TRUE(absl::StrContains(o.status.error_message(), R"(style: unknown style '\x1b[31mred')"))
      << o.status.error_message();

  r.set_style(std::string(1 << 20, 'x'));
  o = Synthesize(r);
  EXPECT_EQ(o.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_TRUE(absl::StartsWith(o.status.error_message(), "style: a name of 1048576 bytes; names are at most 256"))
      << o.status.error_message().substr(0, 200);
  ExpectServing();
}

// Streams whose clients never read: at most a header, one preview and the final wait per
// call, and each call is cancelled once it stays unread past unread_timeout.
TEST_F(ReliabilityTest, NeverReadingClientsHoldBoundedMemoryAndAreCancelled) {
  ServerOptions o = Options();
  o.unread_timeout = absl::Seconds(6);  // longer than the jobs take: all of them finish first
  o.batching.max_batch = 16;
  Start(o);
  // Clients that never read and never grow their window (see LoopbackChannel): one run on
  // CI's machine, with probing on, had the client take in every preview (0 dropped).
  channel_ = testing::LoopbackChannel(server_->port(), /*grow_window=*/false);
  stub_ = v1::WalkGen::NewStub(channel_);
  constexpr int kStreams = 16;
  // 600 frames with joint positions: ~1.5 MiB a preview in memory. Queued unread, 40 previews
  // would hold ~60 MiB a stream (~1 GiB in all).
  v1::SynthesizeRequest r = Walk(1, 600, 40);
  r.set_preview_every(1);
  r.mutable_format()->set_include_joint_positions(true);
  ASSERT_TRUE(Synthesize(Walk(2, 600, 2)).status.ok());  // warm the allocator
  const double rss_before = RssMiB();

  std::vector<std::unique_ptr<grpc::ClientContext>> contexts;
  std::vector<std::unique_ptr<grpc::ClientReader<v1::SynthesizeResponse>>> readers;
  for (int i = 0; i < kStreams; ++i) {
    contexts.push_back(std::make_unique<grpc::ClientContext>());
    contexts.back()->set_deadline(absl::ToChronoTime(absl::Now() + absl::Seconds(120)));
    r.set_seed(100 + i);
    readers.push_back(stub_->Synthesize(contexts.back().get(), r));
  }
  // Every job runs to its end (its batch slot frees) although nobody reads...
  absl::SleepFor(absl::Milliseconds(200));
  const absl::Time end = absl::Now() + absl::Seconds(60);
  while (absl::Now() < end && (server_->scheduler()->active() > 0 || server_->scheduler()->queue_depth() > 0))
    absl::SleepFor(absl::Milliseconds(20));
  const double rss_done = RssMiB();
  EXPECT_EQ(server_->metrics()->unread_cancels("Synthesize"), 0u) << "the jobs took longer than unread_timeout";
  EXPECT_GT(server_->metrics()->previews_dropped("Synthesize"), static_cast<uint64_t>(kStreams * 20));
  // ... holding a few messages a stream, with gRPC's buffers on both sides (measured: about
  // 10 MiB a stream, 4 of them without previews), not 40 previews.
#ifndef __SANITIZE_ADDRESS__  // ASan's quarantine keeps freed memory resident: RSS says nothing there
  EXPECT_LT(rss_done - rss_before, kStreams * 16.0) << "MiB for " << kStreams << " unread streams; before "
                                                    << rss_before << ", after " << rss_done;
#endif
  std::printf("RSS %.0f -> %.0f MiB with %d never-reading streams\n", rss_before, rss_done, kStreams);
  // Then the unread calls are cancelled.
  while (absl::Now() < end && server_->metrics()->unread_cancels("Synthesize") < static_cast<uint64_t>(kStreams))
    absl::SleepFor(absl::Milliseconds(50));
  EXPECT_EQ(server_->metrics()->unread_cancels("Synthesize"), static_cast<uint64_t>(kStreams));
  for (auto& reader : readers) {
    const Outcome out = Drain(reader.get());
    EXPECT_EQ(out.status.error_code(), grpc::StatusCode::CANCELLED) << out.status.error_message();
  }
  ExpectServing();
}

// A pass that hangs: health and /healthz say so, the calls in progress fail, new calls are
// refused as UNAVAILABLE, and all of it clears when the pass ends.
TEST_F(ReliabilityTest, WatchdogMarksAStalledSchedulerUnhealthyUntilItRecovers) {
  auto stall = std::make_shared<std::atomic<bool>>(false);
  auto release = std::make_shared<absl::Notification>();
  ServerOptions o = Options();
  o.stall_timeout = absl::Milliseconds(300);
  o.metrics_port = 0;
  o.metrics_host = "127.0.0.1";
  o.batching.on_pass = [stall, release](const PassStats&) {
    if (stall->exchange(false)) release->WaitForNotificationWithTimeout(absl::Seconds(30));
  };
  Start(o);
  ASSERT_TRUE(absl::StartsWith(testing::HttpGet(server_->metrics_port(), "/healthz"), "HTTP/1.1 200"));

  stall->store(true);
  grpc::ClientContext ctx;
  ctx.set_deadline(absl::ToChronoTime(absl::Now() + absl::Seconds(30)));
  auto reader = stub_->Synthesize(&ctx, Walk(5, 32, 50));
  const absl::Time t0 = absl::Now();
  while (server_->Health().ok() && absl::Now() - t0 < absl::Seconds(10)) absl::SleepFor(absl::Milliseconds(20));
  const absl::Duration noticed = absl::Now() - t0;
  EXPECT_LT(noticed, absl::Seconds(3));
  EXPECT_TRUE(absl::StrContains(server_->Health().message(), "scheduler stalled")) << server_->Health();
  const std::string healthz = testing::HttpGet(server_->metrics_port(), "/healthz");
  EXPECT_TRUE(absl::StartsWith(healthz, "HTTP/1.1 503")) << healthz;
  EXPECT_TRUE(absl::StrContains(healthz, "scheduler stalled")) << healthz;
  EXPECT_TRUE(absl::StrContains(testing::HttpGet(server_->metrics_port(), "/metrics"), "walkgen_scheduler_stalled 1"));

  const Outcome stuck = Drain(reader.get());
  EXPECT_EQ(stuck.status.error_code(), grpc::StatusCode::INTERNAL);
  EXPECT_TRUE(absl::StrContains(stuck.status.error_message(), "stalled")) << stuck.status.error_message();
  const Outcome refused = Synthesize(Walk(6, 32, 2));
  EXPECT_EQ(refused.status.error_code(), grpc::StatusCode::UNAVAILABLE);
  EXPECT_TRUE(absl::StrContains(refused.status.error_message(), "replica unhealthy")) << refused.status.error_message();
  EXPECT_EQ(server_->metrics()->watchdog_trips(), 1u);

  release->Notify();
  const absl::Time t1 = absl::Now();
  while (!server_->Health().ok() && absl::Now() - t1 < absl::Seconds(10)) absl::SleepFor(absl::Milliseconds(20));
  ExpectServing();
  EXPECT_TRUE(absl::StartsWith(testing::HttpGet(server_->metrics_port(), "/healthz"), "HTTP/1.1 200"));
}

// Idle metrics connections hold neither /healthz nor the shutdown.
TEST_F(ReliabilityTest, IdleMetricsConnectionsDoNotHoldHealthOrShutdown) {
  ServerOptions o = Options();
  o.metrics_port = 0;
  o.metrics_host = "127.0.0.1";
  o.grace = absl::Seconds(2);
  Start(o);
  std::vector<int> fds;
  for (int i = 0; i < 1000; ++i) {
    const int fd = testing::ConnectLoopback(server_->metrics_port());
    ASSERT_GE(fd, 0);
    fds.push_back(fd);
  }
  const absl::Time t0 = absl::Now();
  const std::string healthz = testing::HttpGet(server_->metrics_port(), "/healthz", 1000);
  EXPECT_TRUE(absl::StartsWith(healthz, "HTTP/1.1 200")) << healthz;
  EXPECT_LT(absl::Now() - t0, absl::Seconds(1));
  const absl::Time t1 = absl::Now();
  server_->Shutdown();
  EXPECT_LT(absl::Now() - t1, absl::Seconds(2) + absl::Milliseconds(500));
  for (int fd : fds) close(fd);
}

// Every Abseil-flags binary lists its flags for --help (it printed "No flags matched.").
TEST(FlagsHelp, ServerHelpListsItsFlags) {
  const std::string binary = std::string(WALKGEN_BINARY_DIR) + "/server/walkgen-server";
  FILE* pipe = popen((binary + " --help 2>&1").c_str(), "r");
  ASSERT_NE(pipe, nullptr);
  std::string out;
  char buf[4096];
  for (size_t n; (n = fread(buf, 1, sizeof(buf), pipe)) > 0;) out.append(buf, n);
  pclose(pipe);
  EXPECT_FALSE(absl::StrContains(out, "No flags matched")) << out;
  for (const char* flag : {"--listen", "--stall_timeout_s", "--unread_timeout_s", "--metrics_host", "--precision",
                           "--max_network_skips", "--parallel_decode", "--lanes"})
    EXPECT_TRUE(absl::StrContains(out, flag)) << flag << " missing from\n" << out;
}

// The server says which malloc it runs on before it loads anything: tcmalloc wherever the
// build found it (CMakeLists.txt, walkgen_fast_malloc), glibc's otherwise.
TEST(FlagsHelp, ServerSaysWhichMallocItRunsOn) {
  const std::string binary = std::string(WALKGEN_BINARY_DIR) + "/server/walkgen-server";
  std::string out;
  EXPECT_EQ(testing::RunCommand(binary + " --model=/nonexistent.pt --metrics_port=-1", &out), 1) << out;
#ifdef WALKGEN_EXPECT_TCMALLOC
  EXPECT_TRUE(absl::StrContains(out, "walkgen-server starting; malloc: tcmalloc")) << out;
#else
  EXPECT_TRUE(absl::StrContains(out, "walkgen-server starting; malloc: glibc")) << out;
#endif
}

// A bad --precision stops the server before it loads anything, naming the flag.
TEST(FlagsHelp, ServerRefusesAnUnknownPrecision) {
  const std::string binary = std::string(WALKGEN_BINARY_DIR) + "/server/walkgen-server";
  std::string out;
  EXPECT_EQ(testing::RunCommand(binary + " --precision=fp16 --model=/nonexistent.pt --metrics_port=-1", &out), 1)
      << out;
  EXPECT_TRUE(absl::StrContains(out, "--precision: must be auto, fp32 or bf16, got \"fp16\"")) << out;
  EXPECT_FALSE(absl::StrContains(out, "nonexistent")) << "the model was opened first:\n" << out;
}

TEST(FlagsHelp, ServerRefusesSchedulerFlagsOutOfRange) {
  const std::string binary = std::string(WALKGEN_BINARY_DIR) + "/server/walkgen-server";
  struct Case {
    const char* flag;
    const char* range;
    std::vector<const char*> values;
  };
  for (const Case& c : {Case{"max_network_skips", "[0, 16]", {"-1", "17", "2147483647"}},
                        Case{"lanes", "[1, 16]", {"0", "-2", "17"}}}) {
    for (const char* value : c.values) {
      std::string out;
      EXPECT_EQ(testing::RunCommand(absl::StrCat(binary, " --", c.flag, "=", value,
                                                 " --model=/nonexistent.pt --metrics_port=-1"),
                                    &out),
                1)
          << out;
      EXPECT_TRUE(absl::StrContains(out, absl::StrCat("--", c.flag, ": must be in ", c.range, ", got ", value))) << out;
      EXPECT_FALSE(absl::StrContains(out, "nonexistent")) << "the model was opened first:\n" << out;
    }
  }
}

// An unknown --default_sampler stops the server before it loads anything, naming the flag.
TEST(FlagsHelp, ServerRefusesAnUnknownDefaultSampler) {
  const std::string binary = std::string(WALKGEN_BINARY_DIR) + "/server/walkgen-server";
  for (const char* value : {"dpm", "DDIM", "fast3"}) {
    std::string out;
    EXPECT_EQ(testing::RunCommand(absl::StrCat(binary, " --default_sampler=", value,
                                               " --model=/nonexistent.pt --metrics_port=-1"),
                                  &out),
              1)
        << out;
    EXPECT_TRUE(absl::StrContains(out, absl::StrCat("--default_sampler: must be ddpm, ddim or fast (or empty), got '",
                                                    value, "'")))
        << out;
    EXPECT_FALSE(absl::StrContains(out, "nonexistent")) << "the model was opened first:\n" << out;
  }
}

// A bad --warm_frames stops the server before it loads anything, naming the flag and entry.
TEST(FlagsHelp, ServerRefusesBadWarmFrames) {
  const std::string binary = std::string(WALKGEN_BINARY_DIR) + "/server/walkgen-server";
  for (const char* warm : {"12x", "-4", "120,,0"}) {
    std::string out;
    EXPECT_EQ(
        testing::RunCommand(absl::StrCat(binary, " --warm_frames=", warm, " --model=/nonexistent.pt --metrics_port=-1"), &out),
        1)
        << out;
    EXPECT_TRUE(absl::StrContains(out, "--warm_frames: \"")) << out;
    EXPECT_TRUE(absl::StrContains(out, "is not a positive integer")) << out;
    EXPECT_FALSE(absl::StrContains(out, "nonexistent")) << "the model was opened first:\n" << out;
  }
}

}  // namespace
}  // namespace walkgen
