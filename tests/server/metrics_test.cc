#include "server/metrics.h"

#include <atomic>
#include <string>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "gtest/gtest.h"
#include "server/status_util.h"
#include "tests/http_exchange.h"
#include "tests/test_util.h"

namespace walkgen {
namespace {

using ::walkgen::testing::HttpExchange;

TEST(StatusUtil, MapsCodesAndKeepsShortMessages) {
  EXPECT_TRUE(ToGrpcStatus(absl::OkStatus()).ok());
  const grpc::Status s = ToGrpcStatus(absl::InvalidArgumentError("content: unknown"));
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_EQ(s.error_message(), "content: unknown");
  EXPECT_EQ(ToGrpcStatus(absl::ResourceExhaustedError("full")).error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_EQ(ToGrpcStatus(absl::DeadlineExceededError("late")).error_code(), grpc::StatusCode::DEADLINE_EXCEEDED);
  EXPECT_EQ(ToGrpcStatus(absl::UnavailableError("bye")).error_code(), grpc::StatusCode::UNAVAILABLE);
  EXPECT_EQ(ToGrpcStatus(absl::CancelledError("x")).error_code(), grpc::StatusCode::CANCELLED);
}

TEST(StatusUtil, TruncatesLongMessagesOnACharacterBoundary) {
  const grpc::Status s = ToGrpcStatus(absl::InternalError(std::string(5000, 'a')));
  EXPECT_EQ(s.error_message().size(), kMaxGrpcStatusMessage);
  EXPECT_TRUE(absl::EndsWith(s.error_message(), "..."));
  // Two-byte characters: the cut must not leave half of one.
  std::string utf8;
  for (int i = 0; i < 1000; ++i) utf8 += "\xc3\xa9";  // é
  const grpc::Status u = ToGrpcStatus(absl::InternalError(utf8));
  ASSERT_LE(u.error_message().size(), kMaxGrpcStatusMessage);
  const std::string body = u.error_message().substr(0, u.error_message().size() - 3);
  EXPECT_EQ(body.size() % 2, 0u);
  EXPECT_EQ(static_cast<unsigned char>(body.back()), 0xa9);
}

TEST(Histogram, CumulativeBuckets) {
  Histogram h({1, 2, 4});
  for (double v : {0.5, 1.0, 1.5, 3.0, 100.0}) h.Observe(v);
  std::string out;
  h.Render("x", "", &out);
  EXPECT_TRUE(absl::StrContains(out, "x_bucket{le=\"1\"} 2\n")) << out;
  EXPECT_TRUE(absl::StrContains(out, "x_bucket{le=\"2\"} 3\n")) << out;
  EXPECT_TRUE(absl::StrContains(out, "x_bucket{le=\"4\"} 4\n")) << out;
  EXPECT_TRUE(absl::StrContains(out, "x_bucket{le=\"+Inf\"} 5\n")) << out;
  EXPECT_TRUE(absl::StrContains(out, "x_sum 106\n")) << out;
  EXPECT_TRUE(absl::StrContains(out, "x_count 5\n")) << out;
  std::string labelled;
  h.Render("x", "rpc=\"A\"", &labelled);
  EXPECT_TRUE(absl::StrContains(labelled, "x_bucket{rpc=\"A\",le=\"1\"} 2\n")) << labelled;
  EXPECT_TRUE(absl::StrContains(labelled, "x_count{rpc=\"A\"} 5\n")) << labelled;
}

TEST(ServerMetrics, RendersEveryFamily) {
  ServerMetrics m;
  m.CountRequest("Synthesize");
  m.CountRequest("Synthesize");
  m.CountRequest("GetCatalog");
  m.CountError("Synthesize", "INVALID_ARGUMENT");
  m.ObserveRequestLatency("Synthesize", absl::Milliseconds(300));
  m.ObservePass(4, absl::Milliseconds(3));
  m.ObservePass(16, absl::Milliseconds(20));
  m.CountFramesGenerated(120);
  m.SetGauges([] { return 7; }, [] { return 3; });
  EXPECT_EQ(m.requests("Synthesize"), 2u);
  EXPECT_EQ(m.errors("Synthesize", "INVALID_ARGUMENT"), 1u);
  EXPECT_EQ(m.errors("Synthesize", "INTERNAL"), 0u);
  EXPECT_EQ(m.passes(), 2u);
  const std::string text = m.Render();
  for (const char* want :
       {"# TYPE walkgen_requests_total counter\n", "walkgen_requests_total{rpc=\"Synthesize\"} 2\n",
        "walkgen_requests_total{rpc=\"GetCatalog\"} 1\n",
        "walkgen_errors_total{rpc=\"Synthesize\",code=\"INVALID_ARGUMENT\"} 1\n", "walkgen_queue_depth 7\n",
        "walkgen_active_requests 3\n", "walkgen_passes_total 2\n", "walkgen_frames_generated_total 120\n",
        "# TYPE walkgen_batch_size histogram\n", "walkgen_batch_size_bucket{le=\"4\"} 1\n",
        "walkgen_batch_size_bucket{le=\"16\"} 2\n", "walkgen_pass_latency_seconds_count 2\n",
        "walkgen_request_latency_seconds_bucket{rpc=\"Synthesize\",le=\"0.5\"} 1\n"})
    EXPECT_TRUE(absl::StrContains(text, want)) << "missing " << want << " in\n" << text;
}

TEST(MetricsHttpServer, ServesMetricsHealthAnd404) {
  std::atomic<bool> ready{false};
  MetricsHttpServer::Handlers h;
  h.metrics = [] { return std::string("walkgen_requests_total 1\n"); };
  h.ready = [&] { return ready.load(); };
  absl::StatusOr<std::unique_ptr<MetricsHttpServer>> server = MetricsHttpServer::Start("127.0.0.1", 0, h);
  ASSERT_OK(server);
  const int port = (*server)->port();
  ASSERT_GT(port, 0);

  std::string r = HttpExchange(port, "GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n");
  EXPECT_TRUE(absl::StartsWith(r, "HTTP/1.1 200 OK\r\n")) << r;
  EXPECT_TRUE(absl::StrContains(r, "Content-Type: text/plain; version=0.0.4")) << r;
  EXPECT_TRUE(absl::StrContains(r, "Content-Length: 25\r\n")) << r;
  EXPECT_TRUE(absl::EndsWith(r, "\r\n\r\nwalkgen_requests_total 1\n")) << r;

  EXPECT_TRUE(absl::StartsWith(HttpExchange(port, "GET /metrics?x=1 HTTP/1.0\r\n\r\n"), "HTTP/1.1 200"));
  EXPECT_TRUE(absl::StartsWith(HttpExchange(port, "GET /other HTTP/1.1\r\n\r\n"), "HTTP/1.1 404"));
  EXPECT_TRUE(absl::StartsWith(HttpExchange(port, "POST /metrics HTTP/1.1\r\n\r\n"), "HTTP/1.1 404"));
  EXPECT_TRUE(absl::StartsWith(HttpExchange(port, "garbage\r\n\r\n"), "HTTP/1.1 400"));
  EXPECT_TRUE(absl::StartsWith(HttpExchange(port, "GET /metrics HTTP/1.1\r\nX: " + std::string(20000, 'a')),
                               "HTTP/1.1 400"));
  EXPECT_TRUE(absl::StartsWith(HttpExchange(port, "GET /healthz HTTP/1.1\r\n\r\n"), "HTTP/1.1 503"));
  ready = true;
  EXPECT_TRUE(absl::StartsWith(HttpExchange(port, "GET /healthz HTTP/1.1\r\n\r\n"), "HTTP/1.1 200"));
  // Still answering after all of that.
  EXPECT_TRUE(absl::StartsWith(HttpExchange(port, "GET /metrics HTTP/1.1\r\n\r\n"), "HTTP/1.1 200"));

  (*server)->Stop();
  EXPECT_EQ(HttpExchange(port, "GET /metrics HTTP/1.1\r\n\r\n").rfind("HTTP/1.1 200", 0), std::string::npos);
}

TEST(MetricsHttpServer, RejectsBadAddressesAndTakenPorts) {
  EXPECT_STATUS(MetricsHttpServer::Start("not-an-ip", 0, {}), absl::StatusCode::kInvalidArgument, "metrics host");
  EXPECT_STATUS(MetricsHttpServer::Start("127.0.0.1", 70000, {}), absl::StatusCode::kInvalidArgument, "metrics port");
  absl::StatusOr<std::unique_ptr<MetricsHttpServer>> a = MetricsHttpServer::Start("127.0.0.1", 0, {});
  ASSERT_OK(a);
  EXPECT_STATUS(MetricsHttpServer::Start("127.0.0.1", (*a)->port(), {}), absl::StatusCode::kUnavailable,
                "cannot listen");
}

}  // namespace
}  // namespace walkgen
