// Parsing the server's Prometheus text, and fetching it from a real MetricsHttpServer.
#include "bench/scrape.h"

#include <sys/socket.h>
#include <netinet/in.h>
#include <unistd.h>

#include <cmath>

#include "absl/strings/str_cat.h"
#include "gtest/gtest.h"
#include "server/metrics.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

constexpr char kText[] =
    "# HELP walkgen_batch_size Jobs per denoiser pass.\n"
    "# TYPE walkgen_batch_size histogram\n"
    "walkgen_batch_size_bucket{le=\"1\"} 3\n"
    "walkgen_batch_size_sum 42.5\n"
    "walkgen_batch_size_count 7\n"
    "walkgen_batch_size_sum_extra 1\n"
    "walkgen_pass_latency_seconds_sum 0.125 1700000000\n"
    "walkgen_pass_latency_seconds_count 7\n";

TEST(ScrapeTest, MetricValueMatchesTheExactName) {
  absl::StatusOr<double> v = MetricValue(kText, "walkgen_batch_size_sum");
  ASSERT_OK(v);
  EXPECT_DOUBLE_EQ(*v, 42.5);
  absl::StatusOr<double> t = MetricValue(kText, "walkgen_pass_latency_seconds_sum");
  ASSERT_OK(t);
  EXPECT_DOUBLE_EQ(*t, 0.125);  // the timestamp is not the value
  EXPECT_STATUS(MetricValue(kText, "walkgen_batch"), absl::StatusCode::kNotFound, "walkgen_batch");
  EXPECT_STATUS(MetricValue("walkgen_x abc\n", "walkgen_x"), absl::StatusCode::kInvalidArgument, "abc");
}

TEST(ScrapeTest, ReadPassCounters) {
  absl::StatusOr<PassCounters> c = ReadPassCounters(kText);
  ASSERT_OK(c);
  EXPECT_DOUBLE_EQ(c->passes, 7);
  EXPECT_DOUBLE_EQ(c->jobs, 42.5);
  EXPECT_DOUBLE_EQ(c->seconds, 0.125);
  EXPECT_TRUE(std::isnan(c->callback_seconds)) << "a server without the callbacks histogram";
  EXPECT_STATUS(ReadPassCounters("walkgen_batch_size_sum 1\n"), absl::StatusCode::kNotFound,
                "walkgen_batch_size_count");
}

TEST(ScrapeTest, FetchFromTheServersEndpoint) {
  ServerMetrics metrics;
  metrics.ObservePass(4, absl::Milliseconds(20));
  metrics.ObservePass(2, absl::Milliseconds(10));
  metrics.ObservePassCallbacks(absl::Milliseconds(4));
  MetricsHttpServer::Handlers h;
  h.metrics = [&] { return metrics.Render(); };
  absl::StatusOr<std::unique_ptr<MetricsHttpServer>> server = MetricsHttpServer::Start("127.0.0.1", 0, h);
  ASSERT_OK(server);
  absl::StatusOr<std::string> text = FetchMetrics(absl::StrCat("127.0.0.1:", (*server)->port()));
  ASSERT_OK(text);
  absl::StatusOr<PassCounters> c = ReadPassCounters(*text);
  ASSERT_OK(c);
  EXPECT_DOUBLE_EQ(c->passes, 2);
  EXPECT_DOUBLE_EQ(c->jobs, 6);
  EXPECT_NEAR(c->seconds, 0.030, 1e-9);
  EXPECT_NEAR(c->callback_seconds, 0.004, 1e-9);
}

TEST(ScrapeTest, FetchErrors) {
  EXPECT_STATUS(FetchMetrics("no-port"), absl::StatusCode::kInvalidArgument, "host:port");
  EXPECT_STATUS(FetchMetrics("127.0.0.1:"), absl::StatusCode::kInvalidArgument, "host:port");
  // A port nobody listens on: bind one, then close it.
  int fd = socket(AF_INET, SOCK_STREAM, 0);
  ASSERT_GE(fd, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ASSERT_EQ(bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)), 0);
  socklen_t len = sizeof(addr);
  ASSERT_EQ(getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len), 0);
  const int port = ntohs(addr.sin_port);
  close(fd);
  EXPECT_STATUS(FetchMetrics(absl::StrCat("127.0.0.1:", port)), absl::StatusCode::kUnavailable, "cannot connect");
}

}  // namespace
}  // namespace walkgen
