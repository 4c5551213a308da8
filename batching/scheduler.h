// BatchScheduler: iteration-level (continuous) batching of reverse-diffusion passes.
//
// Requests enter a bounded queue. Each lane (one, unless Options::lanes says more) is a
// thread with its own active requests that runs passes one after another; each pass
//   1. drops active and queued requests that were cancelled or whose deadline passed,
//   2. admits queued requests into free slots (up to max_batch active in the lane; with
//      several lanes, up to the lane's even share of all active and waiting requests),
//   3. calls DenoiseEngine::Step once for the active jobs (each at its own step) that
//      share a network (DenoiseJob::network; usually all of them),
//   4. tells each request's sink about a preview (every `preview_every` steps) and
//      completes finished requests, freeing their slots.
// Requests join and leave between passes, so a late arrival never waits for a whole
// sampling run. When nothing is active, the first request to arrive waits up to
// `max_wait` for company before the first pass (or less, if max_batch fill up sooner).
//
// Thread-safety: Submit, Shutdown, queue_depth, active and busy_for may be called from any thread. Sink callbacks
// run on the thread of the request's lane, one at a time per lane, unless `parallel` is given
// (a pass's callbacks, one per request, may then run concurrently) or `finals_thread` is set
// (OnFinal then runs on a thread of its own, one at a time); they must not block for long and
// must not call back into the scheduler. A sink's previews always come before its final.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <vector>

#include "absl/functional/function_ref.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "batching/denoise_engine.h"

namespace walkgen {

// Receives one request's progress. Exactly one of OnFinal / OnError is called, exactly once,
// after which the scheduler drops its reference.
class RequestSink {
 public:
  virtual ~RequestSink() = default;
  // The job has just completed step `job.steps_done()` (< total) and a preview was due.
  virtual void OnPreview(const DenoiseJob& job) = 0;
  // The job has completed all its steps.
  virtual void OnFinal(const DenoiseJob& job) = 0;
  // CANCELLED (the cancel flag was set), DEADLINE_EXCEEDED, UNAVAILABLE (shutdown with
  // drain disabled) or the engine's error.
  virtual void OnError(const absl::Status& status) = 0;
};

struct ScheduleRequest {
  std::unique_ptr<DenoiseJob> job;
  std::shared_ptr<RequestSink> sink;
  int preview_every = 0;  // 0: no previews
  absl::Time deadline = absl::InfiniteFuture();
  // Set (from any thread) to cancel; the request leaves before the next pass.
  std::shared_ptr<std::atomic<bool>> cancelled;
};

// What one pass did, for metrics.
struct PassStats {
  int batch_size = 0;
  int queue_depth = 0;  // still waiting after admission
  absl::Duration latency;  // wall time of the DenoiseEngine::Step call
};

class BatchScheduler {
 public:
  struct Options {
    int max_batch = 16;        // jobs per denoiser forward, >= 1
    // waiting (not yet admitted) requests, >= 0. Requests that fit a free slot are admitted
    // at the next pass and do not count, so max_queue = 0 means "no backlog beyond max_batch"
    // (lanes x max_batch with several lanes).
    int max_queue = 256;
    // How long the first request to reach an idle scheduler waits for company before its
    // first pass. 0: none. Requests join between passes anyway, so waiting only delays a lone
    // walk: at 5 ms, fast 3 alone took 15 ms against 10, and open arrivals at 10-50 walks/s
    // 17-19 ms at p50 against 12-13, while 16 closed-loop clients served the same walks/s
    // (bench/README.md, "2026-12-24 (eleventh session)").
    absl::Duration max_wait = absl::ZeroDuration();
    // Called on the lane's thread after every denoiser step, before the sink callbacks (so a
    // client holding its final finds the pass counted); with several lanes, from each lane's
    // thread, possibly at once.
    std::function<void(const PassStats&)> on_pass;
    // Called on the lane's thread after a pass's sink callbacks (decoding and encoding the
    // previews and finals), with how long they took: time in which the lane runs no pass.
    // With several lanes, possibly at once.
    std::function<void(absl::Duration)> on_callbacks;
    // Deliver finals (OnFinal: for the service, decoding, foot locking and encoding the whole
    // walk) on a second thread, so the next pass starts as soon as its jobs' states are
    // known. A finished job is touched by no pass again, so it needs no copy. Few-step
    // samplers finish jobs on most passes, which made this the scheduler's largest cost after
    // the denoiser (bench/README.md). At most max_batch finals wait for that thread; past
    // that the next pass waits, so memory stays bounded when decoding cannot keep up.
    bool finals_thread = false;
    // When active jobs need different networks (DenoiseJob::network), a pass steps the
    // jobs of one: the largest group, unless a job has waited `max_network_skips` passes,
    // whose group then goes first (with two networks no job waits longer). Meanwhile the
    // waiting group grows, so the few-step student's first steps run in fewer, fuller
    // forwards: at 16 clients fast 3 served 1.06-1.10x the walks/s of 0 and of 1 in paired
    // runs of both orders (p50 latency 0.8-0.9x, p95 up to 1.15x; bench/README.md). 1 gained
    // nothing over 0: it only moves the student's small forward into a pass of its own.
    // 0 steps every active job each pass (the engine then runs one forward per network). In
    // [0, kMaxNetworkSkips]: beyond a few passes a job's wait only adds latency, and an
    // unbounded one would let a steady stream of the other network's jobs starve it.
    int max_network_skips = 2;
    static constexpr int kMaxNetworkSkips = 16;
    // Runs fn(0) ... fn(n - 1), possibly concurrently, and returns when all are done. Given,
    // a pass's previews and finals (each a different request) are delivered through it; the
    // server passes LibTorch's thread pool, whose threads idle between passes. A request's
    // own callbacks still never overlap. None: one at a time on the scheduler thread.
    std::function<void(int n, absl::FunctionRef<void(int)> fn)> parallel;
    // Passes that run at once, each lane on a thread of its own with its own active jobs
    // (up to max_batch each), in [1, kMaxLanes]. DenoiseEngine::Step is then called from
    // every lane's thread at once, each call with jobs of its own, so the engine must allow
    // that. With 2 lanes of one compute thread each, a 2-core replica served 1.03-1.27x the
    // walks/s of one lane of two threads at 4-64 clients (bench/README.md, 2026-12-25
    // thirteenth session): a lane's pass and its callbacks need no other thread, so neither
    // core waits for the other at a join, and one lane decodes while the other computes.
    int lanes = 1;
    static constexpr int kMaxLanes = 16;
    // Injected for tests; defaults to absl::Now.
    std::function<absl::Time()> now;
  };

  // InvalidArgument for bad options. `engine` is not owned and must outlive the scheduler.
  static absl::StatusOr<std::unique_ptr<BatchScheduler>> Create(const Options& options, DenoiseEngine* engine);
  // Drains (as Shutdown(true)) and joins the thread.
  ~BatchScheduler();

  // Never blocks. On OK the scheduler owns the request and will call its sink exactly once
  // with a final or an error. Otherwise the request is dropped without any sink callback:
  // RESOURCE_EXHAUSTED when max_queue requests are already waiting, UNAVAILABLE after
  // Shutdown began, INVALID_ARGUMENT for a request without job or sink, with a negative
  // preview_every, or whose job has no steps left. A deadline already passed is accepted
  // and answered DEADLINE_EXCEEDED at the next pass.
  absl::Status Submit(ScheduleRequest request);
  // Submit for several requests at once, all or none (the first invalid one's error, or
  // RESOURCE_EXHAUSTED unless the queue holds them all): an idle scheduler admits them into
  // one pass of one lane (up to max_batch), whatever max_wait is.
  absl::Status SubmitAll(std::vector<ScheduleRequest> requests);

  // Stops accepting. With drain, queued and active requests run to completion; otherwise
  // they fail with UNAVAILABLE. Blocks until the scheduler is idle. Idempotent.
  void Shutdown(bool drain = true);

  int queue_depth() const;
  int active() const;
  // How long a lane has been inside its current pass (the denoiser step and the sink
  // callbacks that follow it, i.e. decoding), or the finals thread inside one OnFinal,
  // whichever is longest; zero when all are idle. A watchdog reads this: a pass
  // (or a final) that never ends must not look like a healthy, idle scheduler.
  absl::Duration busy_for() const;

 private:
  class Impl;
  explicit BatchScheduler(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace walkgen
