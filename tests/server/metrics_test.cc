// ServerMetrics (prometheus-cpp) and MetricsHttpServer (libmicrohttpd) on 127.0.0.1.
#include "server/metrics.h"

#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <iostream>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "gtest/gtest.h"
#include "tests/testing/http_exchange.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

using ::walkgen::testing::ConnectLoopback;
using ::walkgen::testing::HttpExchange;
using ::walkgen::testing::HttpGet;
using Clock = std::chrono::steady_clock;

double SecondsSince(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

// Closes every descriptor it holds when the test ends, whatever happens.
struct Sockets {
  std::vector<int> fds;
  ~Sockets() {
    for (int fd : fds) close(fd);
  }
};

// Waits up to `timeout_ms` for the peer to close `fd`: true on EOF or reset, false when data
// arrives or nothing happens.
bool PeerClosed(int fd, int timeout_ms) {
  timeval tv{timeout_ms / 1000, (timeout_ms % 1000) * 1000};
  setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof(tv));
  char c;
  const ssize_t n = recv(fd, &c, 1, 0);
  return n == 0 || (n < 0 && errno != EAGAIN && errno != EWOULDBLOCK);
}

TEST(ServerMetrics, RendersEveryFamily) {
  ServerMetrics m;
  m.CountRequest("Synthesize");
  m.CountRequest("Synthesize");
  m.CountRequest("GetCatalog");
  m.CountError("Synthesize", "INVALID_ARGUMENT");
  m.ObserveRequestLatency("Synthesize", "fast", absl::Milliseconds(300));
  m.ObservePass(4, absl::Milliseconds(3));
  m.ObservePass(16, absl::Milliseconds(20));
  m.ObservePassCallbacks(absl::Milliseconds(7));
  m.CountFramesGenerated(120);
  m.SetGauges([] { return 7; }, [] { return 3; });
  EXPECT_EQ(m.requests("Synthesize"), 2u);
  EXPECT_EQ(m.requests("Transfer"), 0u);
  EXPECT_EQ(m.errors("Synthesize", "INVALID_ARGUMENT"), 1u);
  EXPECT_EQ(m.errors("Synthesize", "INTERNAL"), 0u);
  EXPECT_EQ(m.passes(), 2u);
  const std::string text = m.Render();
  for (const char* want :
       {"# HELP walkgen_requests_total Calls received, by RPC.\n", "# TYPE walkgen_requests_total counter\n",
        "walkgen_requests_total{rpc=\"Synthesize\"} 2\n", "walkgen_requests_total{rpc=\"GetCatalog\"} 1\n",
        "# TYPE walkgen_errors_total counter\n",
        // prometheus-cpp orders labels by name.
        "walkgen_errors_total{code=\"INVALID_ARGUMENT\",rpc=\"Synthesize\"} 1\n",
        "# TYPE walkgen_queue_depth gauge\n", "walkgen_queue_depth 7\n", "# TYPE walkgen_active_requests gauge\n",
        "walkgen_active_requests 3\n", "# TYPE walkgen_passes_total counter\n", "walkgen_passes_total 2\n",
        "# TYPE walkgen_frames_generated_total counter\n", "walkgen_frames_generated_total 120\n",
        "# TYPE walkgen_batch_size histogram\n", "walkgen_batch_size_bucket{le=\"1\"} 0\n",
        "walkgen_batch_size_bucket{le=\"4\"} 1\n", "walkgen_batch_size_bucket{le=\"8\"} 1\n",
        "walkgen_batch_size_bucket{le=\"16\"} 2\n", "walkgen_batch_size_bucket{le=\"128\"} 2\n",
        "walkgen_batch_size_bucket{le=\"+Inf\"} 2\n", "walkgen_batch_size_sum 20\n", "walkgen_batch_size_count 2\n",
        "# TYPE walkgen_pass_latency_seconds histogram\n", "walkgen_pass_latency_seconds_bucket{le=\"0.001\"} 0\n",
        "walkgen_pass_latency_seconds_bucket{le=\"0.0025\"} 0\n", "walkgen_pass_latency_seconds_bucket{le=\"0.005\"} 1\n",
        "walkgen_pass_latency_seconds_bucket{le=\"0.025\"} 2\n", "walkgen_pass_latency_seconds_bucket{le=\"60\"} 2\n",
        "walkgen_pass_latency_seconds_count 2\n", "# TYPE walkgen_pass_callbacks_seconds histogram\n",
        "walkgen_pass_callbacks_seconds_bucket{le=\"0.005\"} 0\n", "walkgen_pass_callbacks_seconds_bucket{le=\"0.01\"} 1\n",
        "walkgen_pass_callbacks_seconds_count 1\n", "# TYPE walkgen_request_latency_seconds histogram\n",
        "walkgen_request_latency_seconds_bucket{rpc=\"Synthesize\",sampler=\"fast\",le=\"0.25\"} 0\n",
        "walkgen_request_latency_seconds_bucket{rpc=\"Synthesize\",sampler=\"fast\",le=\"0.5\"} 1\n",
        "walkgen_request_latency_seconds_sum{rpc=\"Synthesize\",sampler=\"fast\"} 0.3\n",
        "walkgen_request_latency_seconds_count{rpc=\"Synthesize\",sampler=\"fast\"} 1\n"})
    EXPECT_TRUE(absl::StrContains(text, want)) << "missing " << want << " in\n" << text;
  // Exactly the documented buckets: 8 bounds + Inf for batch size, 15 + Inf for latency.
  auto count = [&](const std::string& needle) {
    size_t n = 0;
    for (size_t at = text.find(needle); at != std::string::npos; at = text.find(needle, at + 1)) ++n;
    return n;
  };
  EXPECT_EQ(count("walkgen_batch_size_bucket{"), 9u) << text;
  EXPECT_EQ(count("walkgen_pass_latency_seconds_bucket{"), 16u) << text;
  EXPECT_EQ(count("walkgen_request_latency_seconds_bucket{rpc=\"Synthesize\""), 16u) << text;
  // A second call to the same RPC and sampler lands in the same series; another sampler's
  // in a series of its own.
  m.ObserveRequestLatency("Synthesize", "fast", absl::Seconds(2));
  m.ObserveRequestLatency("Synthesize", "ddim", absl::Seconds(1));
  const std::string again = m.Render();
  EXPECT_TRUE(absl::StrContains(again, "walkgen_request_latency_seconds_count{rpc=\"Synthesize\",sampler=\"fast\"} 2\n"))
      << again;
  EXPECT_TRUE(absl::StrContains(again, "walkgen_request_latency_seconds_count{rpc=\"Synthesize\",sampler=\"ddim\"} 1\n"))
      << again;
}

TEST(ServerMetrics, RendersDefaultsWithoutCallbacksOrSamples) {
  ServerMetrics m;
  const std::string text = m.Render();
  for (const char* want :
       {"walkgen_queue_depth 0\n", "walkgen_active_requests 0\n", "walkgen_scheduler_busy_seconds 0\n",
        "walkgen_scheduler_stalled 0\n", "walkgen_passes_total 0\n", "walkgen_watchdog_trips_total 0\n",
        "walkgen_frames_generated_total 0\n", "walkgen_batch_size_count 0\n", "walkgen_pass_latency_seconds_sum 0\n"})
    EXPECT_TRUE(absl::StrContains(text, want)) << "missing " << want << " in\n" << text;
  EXPECT_EQ(m.passes(), 0u);
  EXPECT_EQ(m.watchdog_trips(), 0u);
  EXPECT_EQ(m.previews_dropped("Synthesize"), 0u);
  EXPECT_EQ(m.unread_cancels("Synthesize"), 0u);
  // Reading a counter does not create its series.
  EXPECT_FALSE(absl::StrContains(m.Render(), "rpc=\"Synthesize\"")) << m.Render();
}

TEST(ServerMetrics, NewCountersAndSchedulerHealth) {
  ServerMetrics m;
  m.CountPreviewDropped("Synthesize");
  m.CountPreviewDropped("Synthesize");
  m.CountPreviewDropped("Transfer");
  m.CountUnreadCancel("Transfer");
  m.CountWatchdogTrip();
  m.CountWatchdogTrip();
  m.CountWatchdogTrip();
  std::atomic<double> busy{12.5};
  std::atomic<bool> stalled{true};
  m.SetSchedulerHealth([&] { return busy.load(); }, [&] { return stalled.load(); });
  EXPECT_EQ(m.previews_dropped("Synthesize"), 2u);
  EXPECT_EQ(m.previews_dropped("Transfer"), 1u);
  EXPECT_EQ(m.previews_dropped("GetCatalog"), 0u);
  EXPECT_EQ(m.unread_cancels("Transfer"), 1u);
  EXPECT_EQ(m.unread_cancels("Synthesize"), 0u);
  EXPECT_EQ(m.watchdog_trips(), 3u);
  std::string text = m.Render();
  for (const char* want :
       {"# TYPE walkgen_previews_dropped_total counter\n", "walkgen_previews_dropped_total{rpc=\"Synthesize\"} 2\n",
        "walkgen_previews_dropped_total{rpc=\"Transfer\"} 1\n", "# TYPE walkgen_unread_cancels_total counter\n",
        "walkgen_unread_cancels_total{rpc=\"Transfer\"} 1\n", "# TYPE walkgen_watchdog_trips_total counter\n",
        "walkgen_watchdog_trips_total 3\n", "# TYPE walkgen_scheduler_busy_seconds gauge\n",
        "walkgen_scheduler_busy_seconds 12.5\n", "# TYPE walkgen_scheduler_stalled gauge\n",
        "walkgen_scheduler_stalled 1\n"})
    EXPECT_TRUE(absl::StrContains(text, want)) << "missing " << want << " in\n" << text;
  // The gauges are read at Render() time.
  busy = 0;
  stalled = false;
  text = m.Render();
  EXPECT_TRUE(absl::StrContains(text, "walkgen_scheduler_busy_seconds 0\n")) << text;
  EXPECT_TRUE(absl::StrContains(text, "walkgen_scheduler_stalled 0\n")) << text;
}

TEST(ServerMetrics, EscapesLabelValues) {
  ServerMetrics m;
  m.CountRequest("a\"b\\c\nd");
  EXPECT_EQ(m.requests("a\"b\\c\nd"), 1u);
  const std::string text = m.Render();
  EXPECT_TRUE(absl::StrContains(text, "walkgen_requests_total{rpc=\"a\\\"b\\\\c\\nd\"} 1\n")) << text;
}

TEST(ServerMetrics, CountsFromManyThreads) {
  ServerMetrics m;
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t)
    threads.emplace_back([&] {
      for (int i = 0; i < 1000; ++i) {
        m.CountRequest("Synthesize");
        m.ObserveRequestLatency("Synthesize", "ddim", absl::Milliseconds(1));
        m.ObservePass(2, absl::Milliseconds(1));
        if (i % 100 == 0) m.Render();
      }
    });
  for (std::thread& t : threads) t.join();
  EXPECT_EQ(m.requests("Synthesize"), 4000u);
  EXPECT_EQ(m.passes(), 4000u);
  EXPECT_TRUE(
      absl::StrContains(m.Render(), "walkgen_request_latency_seconds_count{rpc=\"Synthesize\",sampler=\"ddim\"} 4000\n"));
}

TEST(MetricsHttpServer, ServesMetricsHealthAnd404) {
  MetricsHttpServer::Handlers h;
  h.metrics = [] { return std::string("walkgen_requests_total 1\n"); };
  absl::StatusOr<std::unique_ptr<MetricsHttpServer>> server = MetricsHttpServer::Start("127.0.0.1", 0, h);
  ASSERT_OK(server);
  const int port = (*server)->port();
  ASSERT_GT(port, 0);

  std::string r = HttpExchange(port, "GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n");
  EXPECT_TRUE(absl::StartsWith(r, "HTTP/1.1 200 OK\r\n")) << r;
  EXPECT_TRUE(absl::StrContains(r, "Content-Type: text/plain; version=0.0.4; charset=utf-8\r\n")) << r;
  EXPECT_TRUE(absl::StrContains(r, "Content-Length: 25\r\n")) << r;
  EXPECT_TRUE(absl::StrContains(r, "Connection: close\r\n")) << r;
  EXPECT_TRUE(absl::EndsWith(r, "\r\n\r\nwalkgen_requests_total 1\n")) << r;

  EXPECT_TRUE(absl::StartsWith(HttpExchange(port, "GET /metrics?x=1 HTTP/1.0\r\n\r\n"), "HTTP/1.1 200")) << port;
  // No health handler: always healthy.
  r = HttpGet(port, "/healthz");
  EXPECT_TRUE(absl::StartsWith(r, "HTTP/1.1 200 OK\r\n")) << r;
  EXPECT_TRUE(absl::EndsWith(r, "\r\n\r\nok\n")) << r;
  EXPECT_TRUE(absl::StrContains(r, "Connection: close\r\n")) << r;

  r = HttpExchange(port, "GET /other HTTP/1.1\r\nHost: x\r\n\r\n");
  EXPECT_TRUE(absl::StartsWith(r, "HTTP/1.1 404")) << r;
  EXPECT_TRUE(absl::StrContains(r, "Connection: close\r\n")) << r;
  r = HttpExchange(port, "POST /metrics HTTP/1.1\r\nHost: x\r\nContent-Length: 3\r\n\r\nabc");
  EXPECT_TRUE(absl::StartsWith(r, "HTTP/1.1 405")) << r;
  EXPECT_TRUE(absl::StrContains(r, "Allow: GET\r\n")) << r;
  EXPECT_TRUE(absl::StrContains(r, "Connection: close\r\n")) << r;
  EXPECT_TRUE(absl::StartsWith(HttpExchange(port, "DELETE /healthz HTTP/1.1\r\nHost: x\r\n\r\n"), "HTTP/1.1 405"));
  // Malformed and oversized requests: microhttpd answers them itself (a request line it
  // cannot split at all, it just closes).
  r = HttpExchange(port, "GET /metrics FOO/1.1\r\nHost: x\r\n\r\n");
  EXPECT_TRUE(absl::StartsWith(r, "HTTP/1.1 400")) << r;
  r = HttpExchange(port, "GET /metrics HTTP/1.1\r\nHost: x\r\nno colon\r\n\r\n");
  EXPECT_TRUE(absl::StartsWith(r, "HTTP/1.1 400")) << r;
  EXPECT_FALSE(absl::StartsWith(HttpExchange(port, "garbage\r\n\r\n"), "HTTP/1.1 200"));
  r = HttpExchange(port, "GET /metrics HTTP/1.1\r\nX: " + std::string(20000, 'a'));
  EXPECT_TRUE(absl::StartsWith(r, "HTTP/1.1 431")) << r.substr(0, 200);
  r = HttpExchange(port, "GET /" + std::string(20000, 'a') + " HTTP/1.1\r\n\r\n");
  EXPECT_TRUE(absl::StartsWith(r, "HTTP/1.1 414")) << r.substr(0, 200);
  // Still answering after all of that.
  EXPECT_TRUE(absl::StartsWith(HttpGet(port, "/metrics"), "HTTP/1.1 200"));

  (*server)->Stop();
  EXPECT_EQ(HttpGet(port, "/metrics"), "connect failed");
  (*server)->Stop();  // idempotent
}

TEST(MetricsHttpServer, HealthzReportsTheHealthMessage) {
  absl::Mutex mu;
  absl::Status health = absl::UnavailableError("scheduler stalled: pass running for 12 s");
  MetricsHttpServer::Handlers h;
  h.health = [&] {
    absl::MutexLock lock(&mu);
    return health;
  };
  absl::StatusOr<std::unique_ptr<MetricsHttpServer>> server = MetricsHttpServer::Start("127.0.0.1", 0, h);
  ASSERT_OK(server);
  const int port = (*server)->port();

  std::string r = HttpGet(port, "/healthz");
  EXPECT_TRUE(absl::StartsWith(r, "HTTP/1.1 503")) << r;
  EXPECT_TRUE(absl::EndsWith(r, "\r\n\r\nscheduler stalled: pass running for 12 s\n")) << r;
  EXPECT_TRUE(absl::StrContains(r, "Connection: close\r\n")) << r;

  {
    absl::MutexLock lock(&mu);
    health = absl::OkStatus();
  }
  r = HttpGet(port, "/healthz");
  EXPECT_TRUE(absl::StartsWith(r, "HTTP/1.1 200")) << r;
  EXPECT_TRUE(absl::EndsWith(r, "\r\n\r\nok\n")) << r;

  {
    absl::MutexLock lock(&mu);
    health = absl::FailedPreconditionError("");  // no message: the code name
  }
  r = HttpGet(port, "/healthz");
  EXPECT_TRUE(absl::StartsWith(r, "HTTP/1.1 503")) << r;
  EXPECT_TRUE(absl::EndsWith(r, "\r\n\r\nFAILED_PRECONDITION\n")) << r;
}

// A client that sends its request one byte at a time (a "slowloris") must not hold the
// endpoint: the health probe keeps answering promptly meanwhile.
TEST(MetricsHttpServer, TricklingClientDoesNotBlockHealthz) {
  absl::StatusOr<std::unique_ptr<MetricsHttpServer>> server = MetricsHttpServer::Start("127.0.0.1", 0, {});
  ASSERT_OK(server);
  const int port = (*server)->port();

  std::atomic<bool> done{false};
  std::string trickled;
  std::thread trickler([&] {
    const int fd = ConnectLoopback(port);
    if (fd < 0) {
      done = true;
      return;
    }
    // One byte every 1.5 s (inside the 2 s idle timeout) for 6 s, then the rest.
    const std::string request = "GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n";
    for (size_t i = 0; i < 4; ++i) {
      send(fd, &request[i], 1, MSG_NOSIGNAL);
      std::this_thread::sleep_for(std::chrono::milliseconds(1500));
    }
    send(fd, request.data() + 4, request.size() - 4, MSG_NOSIGNAL);
    timeval tv{5, 0};
    setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof(tv));
    char buf[1024];
    for (ssize_t n; (n = recv(fd, buf, sizeof(buf), 0)) > 0;) trickled.append(buf, static_cast<size_t>(n));
    close(fd);
    done = true;
  });

  int probes = 0;
  double slowest = 0;
  while (!done) {
    const Clock::time_point start = Clock::now();
    const std::string r = HttpGet(port, "/healthz", 1000);
    const double took = SecondsSince(start);
    slowest = std::max(slowest, took);
    EXPECT_TRUE(absl::StartsWith(r, "HTTP/1.1 200")) << "probe " << probes << ": " << r;
    EXPECT_LT(took, 1.0) << "probe " << probes;
    ++probes;
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
  }
  trickler.join();
  EXPECT_GE(probes, 10);
  // The trickled request itself was served in the end.
  EXPECT_TRUE(absl::StartsWith(trickled, "HTTP/1.1 200")) << trickled;
  std::cout << probes << " probes while trickling, slowest " << slowest * 1000 << " ms\n";
}

// 1,000 idle connections hold 1,000 sockets, not the event loop: /healthz answers at once,
// and Stop() closes them all promptly.
TEST(MetricsHttpServer, ThousandIdleConnections) {
  constexpr int kIdle = 1000;
  rlimit fds{};
  ASSERT_EQ(getrlimit(RLIMIT_NOFILE, &fds), 0);
  const rlim_t need = 2 * kIdle + 256;  // both ends live in this process
  if (fds.rlim_cur < need) {
    fds.rlim_cur = std::min<rlim_t>(need, fds.rlim_max);
    setrlimit(RLIMIT_NOFILE, &fds);
    getrlimit(RLIMIT_NOFILE, &fds);
    if (fds.rlim_cur < need) GTEST_SKIP() << "needs " << need << " descriptors, the limit is " << fds.rlim_cur;
  }
  MetricsHttpOptions options;
  options.connection_timeout = absl::Seconds(60);  // they stay open until Stop()
  absl::StatusOr<std::unique_ptr<MetricsHttpServer>> server = MetricsHttpServer::Start("127.0.0.1", 0, {}, options);
  ASSERT_OK(server);
  const int port = (*server)->port();

  Sockets idle;
  for (int i = 0; i < kIdle; ++i) {
    const int fd = ConnectLoopback(port);
    ASSERT_GE(fd, 0) << "connection " << i << ": " << std::strerror(errno);
    idle.fds.push_back(fd);
  }

  for (int i = 0; i < 3; ++i) {
    const Clock::time_point start = Clock::now();
    const std::string r = HttpGet(port, "/healthz", 1000);
    const double took = SecondsSince(start);
    EXPECT_TRUE(absl::StartsWith(r, "HTTP/1.1 200")) << r;
    EXPECT_LT(took, 1.0);
    std::cout << "healthz with " << kIdle << " idle connections: " << took * 1000 << " ms\n";
  }
  // They are still open (the server has not closed them).
  EXPECT_FALSE(PeerClosed(idle.fds.front(), 50));
  EXPECT_FALSE(PeerClosed(idle.fds.back(), 50));

  const Clock::time_point start = Clock::now();
  (*server)->Stop();
  const double took = SecondsSince(start);
  EXPECT_LT(took, 3.0);
  std::cout << "Stop() with " << kIdle << " idle connections: " << took * 1000 << " ms\n";
  // Stop closed them.
  EXPECT_TRUE(PeerClosed(idle.fds.front(), 1000));
  EXPECT_TRUE(PeerClosed(idle.fds.back(), 1000));
  EXPECT_EQ(HttpGet(port, "/healthz", 1000), "connect failed");
}

TEST(MetricsHttpServer, ClosesIdleConnectionsAfterTheTimeout) {
  MetricsHttpOptions options;
  options.connection_timeout = absl::Seconds(1);
  absl::StatusOr<std::unique_ptr<MetricsHttpServer>> server = MetricsHttpServer::Start("127.0.0.1", 0, {}, options);
  ASSERT_OK(server);
  Sockets s;
  s.fds.push_back(ConnectLoopback((*server)->port()));
  ASSERT_GE(s.fds[0], 0);
  const Clock::time_point start = Clock::now();
  EXPECT_TRUE(PeerClosed(s.fds[0], 5000));
  const double took = SecondsSince(start);
  EXPECT_GT(took, 0.5);
  EXPECT_LT(took, 4.0);
}

TEST(MetricsHttpServer, StopsPromptlyWithATricklingClientMidRequest) {
  absl::StatusOr<std::unique_ptr<MetricsHttpServer>> server = MetricsHttpServer::Start("127.0.0.1", 0, {});
  ASSERT_OK(server);
  Sockets s;
  s.fds.push_back(ConnectLoopback((*server)->port()));
  ASSERT_GE(s.fds[0], 0);
  ASSERT_EQ(send(s.fds[0], "GET /hea", 8, MSG_NOSIGNAL), 8);
  std::this_thread::sleep_for(std::chrono::milliseconds(100));  // let the server read it
  const Clock::time_point start = Clock::now();
  server->reset();  // the destructor stops
  EXPECT_LT(SecondsSince(start), 3.0);
  EXPECT_TRUE(PeerClosed(s.fds[0], 1000));
}

TEST(MetricsHttpServer, CapsConnections) {
  MetricsHttpOptions options;
  options.max_connections = 2;
  options.connection_timeout = absl::Seconds(30);
  absl::StatusOr<std::unique_ptr<MetricsHttpServer>> server = MetricsHttpServer::Start("127.0.0.1", 0, {}, options);
  ASSERT_OK(server);
  const int port = (*server)->port();
  Sockets s;
  for (int i = 0; i < 2; ++i) {
    s.fds.push_back(ConnectLoopback(port));
    ASSERT_GE(s.fds.back(), 0);
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(100));  // accepted
  // A third one is not served while both are open (it waits in the listen backlog)...
  const std::string r = HttpGet(port, "/healthz", 500);
  EXPECT_FALSE(absl::StartsWith(r, "HTTP/1.1 200")) << r;
  // ... and is once one of them closes.
  close(s.fds.back());
  s.fds.pop_back();
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  EXPECT_TRUE(absl::StartsWith(HttpGet(port, "/healthz", 2000), "HTTP/1.1 200"));
}

TEST(MetricsHttpServer, RejectsBadAddressesOptionsAndTakenPorts) {
  EXPECT_STATUS(MetricsHttpServer::Start("not-an-ip", 0, {}), absl::StatusCode::kInvalidArgument, "metrics host");
  EXPECT_STATUS(MetricsHttpServer::Start("::1", 0, {}), absl::StatusCode::kInvalidArgument, "metrics host");
  EXPECT_STATUS(MetricsHttpServer::Start("", 0, {}), absl::StatusCode::kInvalidArgument, "metrics host");
  EXPECT_STATUS(MetricsHttpServer::Start("127.0.0.1", 70000, {}), absl::StatusCode::kInvalidArgument, "metrics port");
  EXPECT_STATUS(MetricsHttpServer::Start("127.0.0.1", -1, {}), absl::StatusCode::kInvalidArgument, "metrics port");
  MetricsHttpOptions bad;
  bad.max_connections = 0;
  EXPECT_STATUS(MetricsHttpServer::Start("127.0.0.1", 0, {}, bad), absl::StatusCode::kInvalidArgument,
                "max_connections");
  bad = {};
  bad.connection_timeout = absl::ZeroDuration();
  EXPECT_STATUS(MetricsHttpServer::Start("127.0.0.1", 0, {}, bad), absl::StatusCode::kInvalidArgument,
                "connection_timeout");

  absl::StatusOr<std::unique_ptr<MetricsHttpServer>> a = MetricsHttpServer::Start("127.0.0.1", 0, {});
  ASSERT_OK(a);
  const int port = (*a)->port();
  EXPECT_STATUS(MetricsHttpServer::Start("127.0.0.1", port, {}), absl::StatusCode::kUnavailable,
                absl::StrCat("cannot listen on 127.0.0.1:", port));
  // All addresses includes the taken one.
  EXPECT_STATUS(MetricsHttpServer::Start("0.0.0.0", port, {}), absl::StatusCode::kUnavailable,
                absl::StrCat("0.0.0.0:", port));
}

}  // namespace
}  // namespace walkgen
