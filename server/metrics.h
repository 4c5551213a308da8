// Server metrics in the Prometheus text exposition format (version 0.0.4), and a tiny
// HTTP/1.1 endpoint that serves them.
//
// Families (all prefixed walkgen_):
//   requests_total{rpc}              counter   calls received, valid or not
//   errors_total{rpc,code}           counter   calls that ended with a non-OK gRPC code
//   queue_depth                      gauge     requests waiting for a batch slot
//   active_requests                  gauge     requests in the batch (being denoised)
//   passes_total                     counter   denoiser passes run
//   batch_size                       histogram jobs per denoiser pass
//   pass_latency_seconds             histogram wall time of one pass
//   request_latency_seconds{rpc}     histogram call start to the final message, OK calls only
//   frames_generated_total           counter   frames in finals sent
//
// Thread-safety: every method may be called from any thread.
#pragma once

#include <atomic>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"

namespace walkgen {

// A cumulative histogram with fixed upper bounds (the +Inf bucket is implicit).
class Histogram {
 public:
  explicit Histogram(std::vector<double> bounds);
  void Observe(double value);
  // Appends the _bucket, _sum and _count lines; `labels` is "" or `key="value",...`.
  void Render(absl::string_view name, absl::string_view labels, std::string* out) const;
  uint64_t count() const;

 private:
  mutable absl::Mutex mu_;
  const std::vector<double> bounds_;
  std::vector<uint64_t> counts_ ABSL_GUARDED_BY(mu_);  // per bucket, not cumulative; last is +Inf
  double sum_ ABSL_GUARDED_BY(mu_) = 0;
  uint64_t count_ ABSL_GUARDED_BY(mu_) = 0;
};

class ServerMetrics {
 public:
  ServerMetrics();

  void CountRequest(absl::string_view rpc);
  // `code` is the gRPC code name, e.g. "INVALID_ARGUMENT".
  void CountError(absl::string_view rpc, absl::string_view code);
  void ObserveRequestLatency(absl::string_view rpc, absl::Duration latency);
  void ObservePass(int batch_size, absl::Duration latency);
  void CountFramesGenerated(int frames);
  // Gauges are read when rendering (the scheduler owns the numbers).
  void SetGauges(std::function<int()> queue_depth, std::function<int()> active);

  uint64_t requests(absl::string_view rpc) const;
  uint64_t errors(absl::string_view rpc, absl::string_view code) const;
  uint64_t passes() const;

  std::string Render() const;

 private:
  mutable absl::Mutex mu_;
  std::map<std::string, uint64_t> requests_ ABSL_GUARDED_BY(mu_);
  std::map<std::pair<std::string, std::string>, uint64_t> errors_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, std::unique_ptr<Histogram>> request_latency_ ABSL_GUARDED_BY(mu_);
  std::function<int()> queue_depth_ ABSL_GUARDED_BY(mu_);
  std::function<int()> active_ ABSL_GUARDED_BY(mu_);
  std::atomic<uint64_t> passes_{0};
  std::atomic<uint64_t> frames_{0};
  Histogram batch_size_;
  Histogram pass_latency_;
};

// Serves GET /metrics (the handler's text) and GET /healthz (200 "ok" when the ready
// callback says so, else 503) on one thread with plain POSIX sockets; anything else is 404,
// a malformed or oversized (> 8 KiB) request 400. One connection at a time, each with a
// 2 s receive timeout, so a stalled client cannot hold the endpoint for long. Meant for a
// Prometheus scraper, not for the open internet.
class MetricsHttpServer {
 public:
  struct Handlers {
    std::function<std::string()> metrics;
    std::function<bool()> ready;  // null: always ready
  };
  // `port` 0 picks an ephemeral port; `host` is an IPv4 address ("0.0.0.0" for all).
  static absl::StatusOr<std::unique_ptr<MetricsHttpServer>> Start(const std::string& host, int port,
                                                                  Handlers handlers);
  // Stops and joins the thread.
  ~MetricsHttpServer();

  int port() const { return port_; }
  // Stops serving and closes the port. Idempotent.
  void Stop();

 private:
  MetricsHttpServer(int listen_fd, int wake_fd_read, int wake_fd_write, int port, Handlers handlers);
  void Loop();
  void HandleConnection(int fd);

  const int listen_fd_;
  const int wake_read_, wake_write_;  // self-pipe that interrupts poll() on Stop
  const int port_;
  const Handlers handlers_;
  std::atomic<bool> stopped_{false};
  std::thread thread_;  // last: started after everything it touches exists
};

}  // namespace walkgen
