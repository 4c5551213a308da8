// WalkGenClient against a scripted in-process WalkGen service: retries, deadlines,
// cancellation, error pass-through, health. No model involved.
#include "client/client.h"

#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <thread>

#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "gtest/gtest.h"
#include "tests/testing/grpc_test_server.h"
#include "tests/testing/test_catalog.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

// What the fake does for each Synthesize/Transfer call.
enum class Script {
  kOk,                     // header, 2 previews, final
  kUnavailableThenOk,      // UNAVAILABLE for the first `fail_first` calls
  kAlwaysUnavailable,
  kCancelledThenOk,        // CANCELLED, as a shutting-down gRPC server does, for the first `fail_first`
  kHeaderThenUnavailable,  // a message, then UNAVAILABLE: must not be retried
  kResourceExhausted,
  kInvalidStyle,
  kBlock,                  // header, then wait until the call is cancelled or times out
  kNoFinal,                // header, then OK without a final
  kNanFinal,               // a final with a NaN root position in frame 1
};

class FakeWalkGen final : public v1::WalkGen::Service {
 public:
  std::atomic<Script> script{Script::kOk};
  std::atomic<int> fail_first{0};
  std::atomic<int> calls{0};
  std::atomic<int> saw_cancel{0};
  std::atomic<int> catalog_calls{0};

  grpc::Status Synthesize(grpc::ServerContext* ctx, const v1::SynthesizeRequest* req,
                          grpc::ServerWriter<v1::SynthesizeResponse>* w) override {
    return Run(ctx, req->style(), w);
  }
  grpc::Status Transfer(grpc::ServerContext* ctx, const v1::TransferRequest* req,
                        grpc::ServerWriter<v1::SynthesizeResponse>* w) override {
    if (req->bvh().empty()) return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, "bvh: empty");
    return Run(ctx, req->style(), w);
  }
  grpc::Status GetCatalog(grpc::ServerContext*, const v1::GetCatalogRequest*, v1::Catalog* out) override {
    const int n = ++catalog_calls;
    if (script.load() == Script::kUnavailableThenOk && n <= fail_first.load())
      return grpc::Status(grpc::StatusCode::UNAVAILABLE, "warming up");
    *out = testing::TestCatalog();
    return grpc::Status::OK;
  }

 private:
  grpc::Status Run(grpc::ServerContext* ctx, const std::string& style, grpc::ServerWriter<v1::SynthesizeResponse>* w) {
    const int n = ++calls;
    const Script s = script.load();
    if (s == Script::kAlwaysUnavailable || (s == Script::kUnavailableThenOk && n <= fail_first.load()))
      return grpc::Status(grpc::StatusCode::UNAVAILABLE, "server is shutting down");
    if (s == Script::kCancelledThenOk && n <= fail_first.load())
      return grpc::Status(grpc::StatusCode::CANCELLED, "Server Shutdown");
    if (s == Script::kResourceExhausted)
      return grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED, "queue full (256 waiting); retry later");
    if (s == Script::kInvalidStyle)
      return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, absl::StrCat("style: unknown style '", style, "'"));
    v1::SynthesizeResponse r;
    r.mutable_header()->set_style(style);
    r.mutable_header()->set_seed(7);
    r.mutable_header()->set_frames(3);
    r.mutable_header()->set_steps(10);
    w->Write(r);
    if (s == Script::kHeaderThenUnavailable) return grpc::Status(grpc::StatusCode::UNAVAILABLE, "lost the model");
    if (s == Script::kNoFinal) return grpc::Status::OK;
    if (s == Script::kBlock) {
      while (!ctx->IsCancelled()) absl::SleepFor(absl::Milliseconds(5));
      ++saw_cancel;
      return grpc::Status(grpc::StatusCode::CANCELLED, "cancelled");
    }
    for (int step : {5, 8}) {
      v1::SynthesizeResponse p;
      p.mutable_preview()->set_step(step);
      p.mutable_preview()->set_total_steps(10);
      w->Write(p);
    }
    v1::SynthesizeResponse f;
    f.mutable_final()->set_total_steps(10);
    testing::TestPoses(testing::TestCatalog(), 3, f.mutable_final()->mutable_poses());
    if (s == Script::kNanFinal) f.mutable_final()->mutable_poses(1)->mutable_root_position()->set_y(NAN);
    w->Write(f);
    return grpc::Status::OK;
  }
};

class ClientTest : public ::testing::Test {
 protected:
  void SetUp() override {
    grpc::EnableDefaultHealthCheckService(true);
    server_ = testing::StartFakeServer(&fake_, &port_);
    ASSERT_NE(server_, nullptr);
    ASSERT_GT(port_, 0);
  }
  void TearDown() override { server_->Shutdown(absl::ToChronoTime(absl::Now() + absl::Seconds(1))); }

  std::unique_ptr<WalkGenClient> Client(absl::Duration timeout = absl::Seconds(10), int attempts = 4) {
    WalkGenClient::Options o;
    o.target = absl::StrCat("127.0.0.1:", port_);
    o.timeout = timeout;
    o.max_attempts = attempts;
    o.initial_backoff = absl::Milliseconds(10);
    absl::StatusOr<std::unique_ptr<WalkGenClient>> c = WalkGenClient::Create(o);
    EXPECT_OK(c);
    return *std::move(c);
  }

  FakeWalkGen fake_;
  std::unique_ptr<grpc::Server> server_;
  int port_ = 0;
};

v1::SynthesizeRequest Request() {
  v1::SynthesizeRequest r;
  r.set_content("walk");
  r.set_style("elderly");
  r.set_frames(3);
  return r;
}

TEST_F(ClientTest, BlockingSynthesizeReturnsHeaderAndFinal) {
  auto client = Client();
  absl::StatusOr<SynthesisResult> r = client->Synthesize(Request());
  ASSERT_OK(r);
  EXPECT_EQ(r->header.style(), "elderly");
  EXPECT_EQ(r->header.seed(), 7u);
  EXPECT_EQ(r->final.poses_size(), 3);
  EXPECT_EQ(fake_.calls.load(), 1);
}

TEST_F(ClientTest, StreamCallbacksSeeHeaderPreviewsFinalInOrder) {
  auto client = Client();
  std::vector<std::string> seen;
  StreamCallbacks cb;
  cb.on_header = [&](const v1::Header&) { seen.push_back("header"); };
  cb.on_preview = [&](const v1::Preview& p) { seen.push_back(absl::StrCat("preview ", p.step())); };
  cb.on_final = [&](const v1::Final& f) { seen.push_back(absl::StrCat("final ", f.poses_size())); };
  ASSERT_OK(client->SynthesizeStream(Request(), cb));
  EXPECT_EQ(seen, (std::vector<std::string>{"header", "preview 5", "preview 8", "final 3"}));
  v1::TransferRequest t;
  t.set_bvh("HIERARCHY");
  t.set_style("normal");
  seen.clear();
  ASSERT_OK(client->TransferStream(t, cb));
  EXPECT_EQ(seen.size(), 4u);
  absl::StatusOr<SynthesisResult> tr = client->Transfer(t);
  ASSERT_OK(tr);
  EXPECT_EQ(tr->header.style(), "normal");
}

TEST_F(ClientTest, RetriesUnavailableWithBackoffUntilItSucceeds) {
  fake_.script = Script::kUnavailableThenOk;
  fake_.fail_first = 2;
  auto client = Client();
  const absl::Time t0 = absl::Now();
  ASSERT_OK(client->Synthesize(Request()));
  EXPECT_EQ(fake_.calls.load(), 3);
  EXPECT_GE(absl::Now() - t0, absl::Milliseconds(8 + 16));  // 10 ms then 20 ms, -20% jitter
  ASSERT_OK(client->GetCatalog());                          // unary calls retry too
  EXPECT_EQ(fake_.catalog_calls.load(), 3);
}

TEST_F(ClientTest, GivesUpAfterMaxAttemptsWithTheServersMessage) {
  fake_.script = Script::kAlwaysUnavailable;
  auto client = Client(absl::Seconds(10), 3);
  EXPECT_STATUS(client->Synthesize(Request()), absl::StatusCode::kUnavailable,
                "is unavailable: server is shutting down (Synthesize: 3 attempts)");
  EXPECT_EQ(fake_.calls.load(), 3);
}

TEST_F(ClientTest, RetriesACancelThatTheServerMadeBeforeAnswering) {
  fake_.script = Script::kCancelledThenOk;
  fake_.fail_first = 1;
  auto client = Client();
  ASSERT_OK(client->Synthesize(Request()));
  EXPECT_EQ(fake_.calls.load(), 2);

  fake_.calls = 0;
  fake_.fail_first = 100;
  auto two_tries = Client(absl::Seconds(10), 2);
  EXPECT_STATUS(two_tries->Synthesize(Request()), absl::StatusCode::kCancelled,
                "cancelled the call before answering (it was shutting down): Server Shutdown (Synthesize: 2 attempts)");
  EXPECT_EQ(fake_.calls.load(), 2);
}

TEST_F(ClientTest, DoesNotRetryAStreamThatAlreadyDeliveredMessages) {
  fake_.script = Script::kHeaderThenUnavailable;
  auto client = Client();
  int headers = 0;
  StreamCallbacks cb;
  cb.on_header = [&](const v1::Header&) { ++headers; };
  EXPECT_STATUS(client->SynthesizeStream(Request(), cb), absl::StatusCode::kUnavailable, "lost the model");
  EXPECT_EQ(fake_.calls.load(), 1);
  EXPECT_EQ(headers, 1);
}

TEST_F(ClientTest, OtherErrorsPassThroughUnretried) {
  auto client = Client();
  fake_.script = Script::kResourceExhausted;
  EXPECT_STATUS(client->Synthesize(Request()), absl::StatusCode::kResourceExhausted, "queue full (256 waiting)");
  EXPECT_EQ(fake_.calls.load(), 1);
  fake_.script = Script::kInvalidStyle;
  v1::SynthesizeRequest r = Request();
  r.set_style("grumpy");
  absl::StatusOr<SynthesisResult> res = client->Synthesize(r);
  EXPECT_EQ(res.status(), absl::InvalidArgumentError("style: unknown style 'grumpy'"));
  EXPECT_EQ(fake_.calls.load(), 2);
}

TEST_F(ClientTest, AStreamWithoutAFinalIsAnError) {
  fake_.script = Script::kNoFinal;
  auto client = Client();
  EXPECT_STATUS(client->Synthesize(Request()), absl::StatusCode::kInternal, "ended without a final");
}

// Issue 10: a game server using the library must never be handed a NaN pose with OK.
TEST_F(ClientTest, ANonFinitePoseIsAnErrorAndNeverReachesTheCallback) {
  fake_.script = Script::kNanFinal;
  auto client = Client();
  bool final_seen = false;
  StreamCallbacks callbacks;
  callbacks.on_final = [&](const v1::Final&) { final_seen = true; };
  EXPECT_STATUS(client->SynthesizeStream(Request(), callbacks), absl::StatusCode::kInternal,
                "server sent a non-finite pose in the final (frame 1)");
  EXPECT_FALSE(final_seen);
}

// Protobuf cannot send a non-UTF-8 proto3 string; the client says so, naming the field.
TEST_F(ClientTest, BadNamesAreRefusedBeforeSending) {
  auto client = Client();
  v1::SynthesizeRequest r = Request();
  r.set_style("\xe9lderly");
  EXPECT_STATUS(client->Synthesize(r), absl::StatusCode::kInvalidArgument, R"(style: not valid UTF-8: '\xe9lderly')");
  r = Request();
  r.set_content(std::string(300, 'w'));
  EXPECT_STATUS(client->Synthesize(r), absl::StatusCode::kInvalidArgument, "content: a name of 300 bytes");
  EXPECT_EQ(fake_.calls.load(), 0);
  r = Request();
  r.set_style("\xc3\xa9lderly");  // "élderly" in UTF-8 is fine to send
  EXPECT_OK(client->Synthesize(r));
}

TEST_F(ClientTest, CancelFromAnotherThreadEndsTheCallPromptly) {
  fake_.script = Script::kBlock;
  auto client = Client(absl::Seconds(30));
  CancelToken token;
  std::atomic<bool> got_header{false};
  StreamCallbacks cb;
  cb.on_header = [&](const v1::Header&) { got_header = true; };
  std::thread canceller([&] {
    while (!got_header.load()) absl::SleepFor(absl::Milliseconds(2));
    absl::SleepFor(absl::Milliseconds(50));
    token.Cancel();
  });
  const absl::Time t0 = absl::Now();
  EXPECT_STATUS(client->SynthesizeStream(Request(), cb, &token), absl::StatusCode::kCancelled, "cancelled by the caller");
  canceller.join();
  EXPECT_LT(absl::Now() - t0, absl::Seconds(5));
  for (int i = 0; i < 200 && fake_.saw_cancel.load() == 0; ++i) absl::SleepFor(absl::Milliseconds(10));
  EXPECT_EQ(fake_.saw_cancel.load(), 1);  // the server learned of it (and can free the slot)
  // A cancelled token stays cancelled: nothing is sent.
  EXPECT_STATUS(client->Synthesize(Request(), &token), absl::StatusCode::kCancelled, "cancelled");
  EXPECT_EQ(fake_.calls.load(), 1);
}

TEST_F(ClientTest, CancelInterruptsTheBackoffSleep) {
  fake_.script = Script::kAlwaysUnavailable;
  WalkGenClient::Options o;
  o.target = absl::StrCat("127.0.0.1:", port_);
  o.initial_backoff = absl::Seconds(20);
  auto client = *WalkGenClient::Create(o);
  CancelToken token;
  std::thread canceller([&] {
    while (fake_.calls.load() == 0) absl::SleepFor(absl::Milliseconds(2));
    absl::SleepFor(absl::Milliseconds(50));
    token.Cancel();
  });
  const absl::Time t0 = absl::Now();
  EXPECT_STATUS(client->Synthesize(Request(), &token), absl::StatusCode::kCancelled, "cancelled");
  canceller.join();
  EXPECT_LT(absl::Now() - t0, absl::Seconds(5));
}

TEST_F(ClientTest, DeadlineCoversTheWholeCall) {
  fake_.script = Script::kBlock;
  auto client = Client(absl::Milliseconds(300));
  const absl::Time t0 = absl::Now();
  EXPECT_STATUS(client->Synthesize(Request()), absl::StatusCode::kDeadlineExceeded, "no complete answer from 127.0.0.1:");
  const absl::Duration took = absl::Now() - t0;
  EXPECT_GE(took, absl::Milliseconds(250));
  EXPECT_LT(took, absl::Seconds(3));
}

using ::walkgen::testing::ClosedPort;

TEST(ClientUnreachable, ConnectionFailuresNameTheTarget) {
  WalkGenClient::Options o;
  o.target = absl::StrCat("127.0.0.1:", ClosedPort());
  o.max_attempts = 2;
  o.initial_backoff = absl::Milliseconds(5);
  o.timeout = absl::Seconds(10);
  auto client = *WalkGenClient::Create(o);
  const absl::Time t0 = absl::Now();
  EXPECT_STATUS(client->GetCatalog(), absl::StatusCode::kUnavailable,
                absl::StrCat("server unreachable at ", o.target, ": "));
  EXPECT_LT(absl::Now() - t0, absl::Seconds(5));  // fails fast, no wait-for-ready
  EXPECT_STATUS(client->Synthesize(Request()), absl::StatusCode::kUnavailable, "server unreachable at");
  EXPECT_STATUS(client->CheckHealth(), absl::StatusCode::kUnavailable, "server unreachable at");
}

TEST(ClientCreate, ValidatesOptions) {
  WalkGenClient::Options o;
  o.max_attempts = 0;
  EXPECT_STATUS(WalkGenClient::Create(o), absl::StatusCode::kInvalidArgument, "max_attempts");
  o = {};
  o.target = "";
  EXPECT_STATUS(WalkGenClient::Create(o), absl::StatusCode::kInvalidArgument, "target");
  o = {};
  o.timeout = absl::ZeroDuration();
  EXPECT_STATUS(WalkGenClient::Create(o), absl::StatusCode::kInvalidArgument, "timeout");
  o = {};
  o.tls = true;
  o.tls_root_certs_path = "/nonexistent/roots.pem";
  EXPECT_STATUS(WalkGenClient::Create(o), absl::StatusCode::kNotFound, "/nonexistent/roots.pem");
  o.tls_root_certs_path = "";
  EXPECT_OK(WalkGenClient::Create(o));  // system roots
}

TEST_F(ClientTest, HealthFollowsTheServingStatus) {
  auto client = Client();
  EXPECT_OK(client->CheckHealth());
  server_->GetHealthCheckService()->SetServingStatus(false);
  EXPECT_STATUS(client->CheckHealth(), absl::StatusCode::kUnavailable, "reports NOT_SERVING");
  server_->GetHealthCheckService()->SetServingStatus(true);
  EXPECT_OK(client->CheckHealth());
}

// One client, two servers behind one target: calls are spread over both (round_robin), as
// over the replicas of a headless Kubernetes Service.
TEST_F(ClientTest, SpreadsCallsOverEveryAddressOfTheTarget) {
  FakeWalkGen second;
  int port2 = 0;
  std::unique_ptr<grpc::Server> server2 = testing::StartFakeServer(&second, &port2);
  ASSERT_NE(server2, nullptr);
  WalkGenClient::Options o;
  o.target = absl::StrCat("ipv4:127.0.0.1:", port_, ",127.0.0.1:", port2);
  absl::StatusOr<std::unique_ptr<WalkGenClient>> c = WalkGenClient::Create(o);
  ASSERT_OK(c);
  for (int i = 0; i < 12; ++i) ASSERT_OK((*c)->Synthesize(Request()));
  EXPECT_GE(fake_.calls.load(), 3) << "first server";
  EXPECT_GE(second.calls.load(), 3) << "second server";
  EXPECT_EQ(fake_.calls.load() + second.calls.load(), 12);
  server2->Shutdown(absl::ToChronoTime(absl::Now() + absl::Seconds(1)));
}

TEST_F(ClientTest, OneClientServesManyThreads) {
  auto client = Client();
  std::vector<std::thread> threads;
  std::atomic<int> ok{0};
  for (int t = 0; t < 8; ++t)
    threads.emplace_back([&] {
      for (int i = 0; i < 5; ++i)
        if (client->Synthesize(Request()).ok()) ++ok;
    });
  for (auto& t : threads) t.join();
  EXPECT_EQ(ok.load(), 40);
  absl::StatusOr<v1::Catalog> cat = client->GetCatalog();
  ASSERT_OK(cat);
  EXPECT_EQ(cat->skeleton_size(), 12);
}

}  // namespace
}  // namespace walkgen
