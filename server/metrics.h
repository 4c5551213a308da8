// Server metrics in the Prometheus text exposition format (version 0.0.4), and the HTTP
// endpoint that serves them and the health check.
//
// Libraries: the registry, counters, gauges, histograms and the text format are
// prometheus-cpp (core only); the HTTP server is libmicrohttpd. Not prometheus-cpp's own
// Exposer: it runs on civetweb, which is thread-per-connection, so N idle sockets hold N
// workers and ~1,000 idle connections silence /healthz. microhttpd (an internal polling
// thread on epoll) serves every connection from one event loop, closes idle ones after a
// timeout and caps their number. Neither library's headers leak out of metrics.cc.
//
// Families (all prefixed walkgen_):
//   requests_total{rpc}              counter   calls received, valid or not
//   errors_total{rpc,code}           counter   calls that ended with a non-OK gRPC code
//   previews_dropped_total{rpc}      counter   previews not sent because the client had not
//                                              read the previous one
//   unread_cancels_total{rpc}        counter   calls cancelled because the client did not
//                                              read for too long
//   queue_depth                      gauge     requests waiting for a batch slot
//   active_requests                  gauge     requests in the batch (being denoised)
//   scheduler_busy_seconds           gauge     how long the current pass/decode has been
//                                              running, 0 when idle
//   scheduler_stalled                gauge     1 while the scheduler is judged stalled, else 0
//   passes_total                     counter   denoiser passes run
//   watchdog_trips_total             counter   times the scheduler watchdog fired
//   frames_generated_total           counter   frames in finals sent
//   batch_size                       histogram jobs per denoiser pass
//                                              (le 1, 2, 4, 8, 16, 32, 64, 128)
//   pass_latency_seconds             histogram wall time of one pass
//   request_latency_seconds{rpc,sampler}
//                                    histogram call start to the final message, OK calls only,
//                                              by the sampler that made the walk (ddpm,
//                                              ddim, fast: their latencies differ 5-25x)
//   (latency buckets, seconds: 0.001 0.0025 0.005 0.01 0.025 0.05 0.1 0.25 0.5 1 2.5 5 10 30 60)
// Labelled families appear once they have a series. Label values are escaped, and labels
// are written in name order (le last): walkgen_errors_total{code="...",rpc="..."}.
//
// Thread-safety: every ServerMetrics method may be called from any thread. The gauge
// callbacks (SetGauges, SetSchedulerHealth) are called from Render(), on the caller's
// thread (for the HTTP server: its event-loop thread), with an internal lock held: they
// must be fast and must not call back into this ServerMetrics.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/time/time.h"

namespace walkgen {

class ServerMetrics {
 public:
  ServerMetrics();
  ~ServerMetrics();
  ServerMetrics(const ServerMetrics&) = delete;
  ServerMetrics& operator=(const ServerMetrics&) = delete;

  void CountRequest(absl::string_view rpc);
  // `code` is the gRPC code name, e.g. "INVALID_ARGUMENT".
  void CountError(absl::string_view rpc, absl::string_view code);
  void ObserveRequestLatency(absl::string_view rpc, absl::string_view sampler, absl::Duration latency);
  void ObservePass(int batch_size, absl::Duration latency);
  void ObservePassCallbacks(absl::Duration d);  // a pass's decoding/encoding time
  void CountFramesGenerated(int frames);
  // A preview not sent because the client had not read the previous one.
  void CountPreviewDropped(absl::string_view rpc);
  // A call cancelled because the client did not read for too long.
  void CountUnreadCancel(absl::string_view rpc);
  void CountWatchdogTrip();

  // Gauges are read when rendering (the scheduler owns the numbers). A null callback
  // reads as 0.
  void SetGauges(std::function<int()> queue_depth, std::function<int()> active);
  // `busy_seconds`: how long the current pass/decode has been running (0 when idle);
  // `stalled`: whether the scheduler is judged stuck.
  void SetSchedulerHealth(std::function<double()> busy_seconds, std::function<bool()> stalled);

  uint64_t requests(absl::string_view rpc) const;
  uint64_t errors(absl::string_view rpc, absl::string_view code) const;
  uint64_t previews_dropped(absl::string_view rpc) const;
  uint64_t unread_cancels(absl::string_view rpc) const;
  uint64_t passes() const;
  uint64_t watchdog_trips() const;

  // Every family in the Prometheus text format 0.0.4.
  std::string Render() const;

 private:
  struct Impl;
  const std::unique_ptr<Impl> impl_;
};

struct MetricsHttpOptions {
  // A connection with no traffic for this long is closed (rounded up to whole seconds,
  // at least 1 s).
  absl::Duration connection_timeout = absl::Seconds(2);
  // At most this many connections are served at once; more wait in the listen backlog.
  int max_connections = 4096;
};

// Serves, on libmicrohttpd's single event-loop thread (epoll where available):
//   GET /metrics  200, Content-Type "text/plain; version=0.0.4; charset=utf-8", the
//                 metrics handler's text (a query string is ignored)
//   GET /healthz  200 "ok\n" when the health handler returns OK (or is null), else 503
//                 with the status message as the body
//   other paths   404; methods other than GET (HEAD included) 405 with "Allow: GET"
//   malformed     answered by microhttpd: 400, 414/431 when the request line/headers pass
//                 16 KiB, 505 for an unknown HTTP version; a request line it cannot split
//                 at all is closed without an answer
// Every response carries "Connection: close": one request per connection. The server is
// event-driven, so slow or idle clients cost a socket, not a thread, and do not delay
// anyone else. A connection with no traffic for `connection_timeout` is closed; at most
// `max_connections` are served at once, and connections beyond that wait in the kernel's
// listen backlog until one closes. Meant for a Prometheus scraper and a health prober, not
// for the open internet.
class MetricsHttpServer {
 public:
  struct Handlers {
    std::function<std::string()> metrics;  // null: an empty body
    std::function<absl::Status()> health;  // null: always healthy
  };
  // `host` is an IPv4 address ("0.0.0.0" for all); `port` 0 picks an ephemeral port (see
  // port()). InvalidArgument for a bad host or port, Unavailable when the address cannot
  // be bound (e.g. the port is taken). The handlers run on the server's thread: keep them
  // fast, and keep what they touch alive until Stop() returns.
  static absl::StatusOr<std::unique_ptr<MetricsHttpServer>> Start(const std::string& host, int port,
                                                                  Handlers handlers,
                                                                  const MetricsHttpOptions& options = {});
  // Stops (see Stop()).
  ~MetricsHttpServer();
  MetricsHttpServer(const MetricsHttpServer&) = delete;
  MetricsHttpServer& operator=(const MetricsHttpServer&) = delete;

  // The bound port.
  int port() const;
  // Stops serving: closes the port and every open connection (idle or half-sent ones
  // included) and joins the thread; returns promptly. Idempotent, thread-safe.
  void Stop();

 private:
  struct Impl;
  explicit MetricsHttpServer(std::unique_ptr<Impl> impl);
  const std::unique_ptr<Impl> impl_;
};

}  // namespace walkgen
