// WalkGenServer: the model, the batch scheduler, the gRPC server (WalkGen service, the
// standard health service, server reflection) and the metrics endpoint, wired together.
//
// Start() loads the model (or takes the one given), starts listening, reports NOT_SERVING
// on the health service while one warm-up job (16 frames, DDIM, 2 steps) and the passes of
// ServerOptions::warm_frames run through the scheduler and the model, then reports SERVING
// for "" and "walkgen.v1.WalkGen".
//
// A watchdog thread compares the scheduler's busy_for() with `stall_timeout` (see
// ServerOptions) and takes the replica out of service while a pass is stuck.
//
// Shutdown() is graceful: health goes NOT_SERVING, new calls are refused with UNAVAILABLE,
// in-flight streams finish for up to `grace` (then are cancelled, which frees their batch
// slots) and the connections stay open 200 ms after the last one so that clients read their
// finals, then the gRPC server stops, the scheduler drains, and the metrics endpoint stops.
// Idempotent and safe from any thread except a gRPC callback.
#pragma once

#include <atomic>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <grpcpp/server.h>

#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/synchronization/notification.h"
#include "absl/time/time.h"
#include "batching/scheduler.h"
#include "diffusion/motion_model.h"
#include "server/convert.h"
#include "server/metrics.h"

namespace walkgen {

class WalkGenService;

struct ServerOptions {
  std::string listen = "0.0.0.0:50051";  // host:port; port 0 picks a free one (see port())
  std::string model_path = "models/walkgen.pt";
  std::shared_ptr<MotionModel> model;  // if set, used instead of loading model_path
  // The few-step student for SAMPLER_FAST (walkgen-train --teacher), attached to the model
  // at start; "" for none (fast requests are then INVALID_ARGUMENT naming the sampler).
  std::string student_path;
  // What a request that names no sampler gets on this replica, whatever it asks for; unset:
  // the model's rule (ModelInfo::DefaultSampler: with the student attached the few-step
  // sampler for a fresh walk and a transfer at strength 1, DDIM for a continued walk and a
  // transfer below strength 1; without it DDIM). Fast without a student fails the start.
  // Applied to the model itself (SetSampling), so a model shared between servers (`model`)
  // takes the last one's.
  std::optional<SamplerKind> default_sampler;
  // on_pass, if set, is called after the metrics hook. Two lanes by default: on 2 cores, two
  // lanes of one thread served 1.03-1.27x the walks/s of one lane of two at 4 to 64 clients,
  // and a lone walk (on one thread) 0.89-0.99x (bench/README.md, 2026-12-25 thirteenth session).
  BatchScheduler::Options batching = [] {
    BatchScheduler::Options o;
    o.lanes = 2;
    return o;
  }();
  // Compute threads, shared out between the scheduler's lanes (batching.lanes): each lane's
  // passes run on threads / lanes LibTorch threads, at least one (process-wide, set at
  // start). 0: one per hardware thread.
  int threads = 2;
  // Decode a pass's walks on the LibTorch threads (ParallelFor), which idle between passes,
  // unless `batching.parallel` is given already.
  bool parallel_decode = true;
  // The convolutions' arithmetic (process-wide, diffusion/precision.h): auto takes bf16 where
  // the CPU has it; an explicit bf16 on a CPU without it fails the start.
  ConvPrecision precision = ConvPrecision::kAuto;
  int metrics_port = -1;               // -1: no metrics endpoint; 0: ephemeral
  std::string metrics_host = "0.0.0.0";
  std::string tls_cert_path, tls_key_path;  // both or neither; PEM files
  absl::Duration grace = absl::Seconds(10);
  RequestLimits limits;  // max_batch is taken from `batching`
  // A call whose client has not taken a message for this long is cancelled.
  absl::Duration unread_timeout = absl::Seconds(30);
  // The watchdog: a pass (denoiser step plus decoding) running longer than this marks the
  // replica unhealthy (health NOT_SERVING, /healthz 503, new calls UNAVAILABLE) and fails
  // every call in progress with INTERNAL, until the pass ends. A 600-frame pass at batch 16
  // takes well under a second on 2 cores, so 30 s only trips on a real hang.
  absl::Duration stall_timeout = absl::Seconds(30);
  // Walk lengths (frames) whose passes the warm-up makes before the replica reports SERVING:
  // every batch of 1 to max_batch such walks, on the model and on the student. oneDNN makes
  // its kernels for each pass shape the first time it meets one (18-49 ms against 3-17 after,
  // bench/README.md), which otherwise the first requests of a fresh replica pay. Each in
  // [min_frames, max_frames] of the model; empty: the one small warm-up job only. Batches go
  // up to kMaxWarmBatch walks, so that a large max_batch does not make the start quadratic.
  std::vector<int> warm_frames;
  static constexpr int kMaxWarmBatch = 32;
};

class WalkGenServer {
 public:
  // Errors: the model's load error (NotFound / InvalidArgument), InvalidArgument for bad
  // options, Unavailable when a port cannot be bound, the warm-up's error.
  static absl::StatusOr<std::unique_ptr<WalkGenServer>> Start(ServerOptions options);
  ~WalkGenServer();  // Shutdown()

  int port() const { return port_; }
  int metrics_port() const;  // -1 without an endpoint
  grpc::Server* grpc_server() { return server_.get(); }
  BatchScheduler* scheduler() { return scheduler_.get(); }
  ServerMetrics* metrics() { return metrics_.get(); }
  const MotionModel& model() const { return *model_; }
  bool serving() const { return serving_.load(); }
  // OK while serving with a live scheduler; otherwise UNAVAILABLE saying why (starting,
  // shutting down, or which pass has stalled for how long). What /healthz reports.
  absl::Status Health() const;

  void Shutdown();
  // Blocks until Shutdown() has completed (from another thread).
  void Wait();

 private:
  WalkGenServer() = default;
  absl::Status WarmUp();
  // Submits `count` jobs of `spec` at once and waits for all of them.
  absl::Status RunWarmupJobs(const SampleSpec& spec, int count);
  void SetServing(bool serving);
  void Watch();  // the watchdog thread

  ServerOptions options_;
  std::shared_ptr<MotionModel> model_;
  std::unique_ptr<ServerMetrics> metrics_;
  std::unique_ptr<BatchScheduler> scheduler_;
  std::unique_ptr<WalkGenService> service_;
  std::unique_ptr<grpc::Server> server_;
  std::unique_ptr<MetricsHttpServer> metrics_http_;
  int port_ = 0;
  std::atomic<bool> serving_{false};
  std::atomic<bool> ready_{false};     // warm-up done and not shutting down
  std::atomic<bool> stalled_{false};   // the watchdog's verdict

  absl::Mutex watch_mu_;
  bool stop_watch_ ABSL_GUARDED_BY(watch_mu_) = false;
  std::thread watchdog_;

  absl::Mutex shutdown_mu_;
  bool shutdown_started_ ABSL_GUARDED_BY(shutdown_mu_) = false;
  absl::Notification shutdown_done_;
};

}  // namespace walkgen
