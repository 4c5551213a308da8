// The walkgen.v1.WalkGen service on gRPC's callback API.
//
// Synthesize and Transfer validate the request (server/convert.h), create a DenoiseJob
// through the model and submit it to the BatchScheduler. Each call owns one
// ServerWriteReactor; the scheduler thread feeds it through a RequestSink: the header is
// queued first, previews (x̂0 decoded on the scheduler thread) as they come, then the final.
// At most one write is in flight; the next starts from OnWriteDone. A client cancel, a
// passed deadline or a failed write sets the request's cancel flag, so the scheduler drops
// the job before its next pass and the slot frees up.
//
// Lifetime: the reactor is co-owned by the sink (held by the scheduler until it reports a
// final or an error) and by itself until gRPC calls OnDone, so whichever finishes first,
// nobody touches freed memory; after Finish() no reactor method is called again.
//
// Errors: INVALID_ARGUMENT naming the field, RESOURCE_EXHAUSTED when the scheduler queue is
// full (at once, no header), UNAVAILABLE while shutting down, DEADLINE_EXCEEDED, CANCELLED,
// INTERNAL if decoding fails.
//
// Memory per call is bounded whatever the client does: besides the message being written,
// a call holds at most the header, one preview and the final. A preview that comes due while
// an earlier one is still unsent is dropped before it is decoded (counted in
// walkgen_previews_dropped_total); the final is always kept. A call whose current write has
// not completed within `unread_timeout` (a client that stopped reading) is cancelled and
// its memory freed (walkgen_unread_cancels_total).
//
// Every call gets a request id (process-wide counter) that appears in its log lines.
#pragma once

#include <atomic>
#include <cstdint>
#include <list>
#include <memory>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "batching/scheduler.h"
#include "diffusion/motion_model.h"
#include "server/convert.h"
#include "server/metrics.h"
#include "walkgen/v1/walkgen.grpc.pb.h"

namespace walkgen {

class StreamCall;

struct ServiceOptions {
  RequestLimits limits;
  // A write the client has not taken in this long cancels the call.
  absl::Duration unread_timeout = absl::Seconds(30);
};

class WalkGenService final : public v1::WalkGen::CallbackService {
 public:
  // None of the pointers is owned; all must outlive the service and every call it started
  // (in practice: shut the grpc::Server and then the scheduler down before destroying them).
  WalkGenService(const MotionModel* model, BatchScheduler* scheduler, ServerMetrics* metrics,
                 const ServiceOptions& options);
  ~WalkGenService() override;

  // While `status` is not OK (the watchdog found the scheduler stalled), new calls are
  // refused with UNAVAILABLE and its message. Any thread.
  void SetAvailability(const absl::Status& status);
  // Ends every call still in progress with `status` (the scheduler may never report on
  // them again). Any thread.
  void FailAllCalls(const absl::Status& status);
  // From now on new calls are refused with UNAVAILABLE, and a cancelled call is logged as
  // cut by the shutdown, not by its client.
  void BeginShutdown() { shutting_down_.store(true); }
  // Whether a Synthesize or Transfer call has not yet finished. Any thread.
  bool HasLiveCalls() { return !LiveCalls().empty(); }

  grpc::ServerWriteReactor<v1::SynthesizeResponse>* Synthesize(grpc::CallbackServerContext* context,
                                                               const v1::SynthesizeRequest* request) override;
  grpc::ServerWriteReactor<v1::SynthesizeResponse>* Transfer(grpc::CallbackServerContext* context,
                                                             const v1::TransferRequest* request) override;
  grpc::ServerUnaryReactor* GetCatalog(grpc::CallbackServerContext* context, const v1::GetCatalogRequest* request,
                                       v1::Catalog* response) override;

 private:
  // Registers the call for the unread reaper and FailAllCalls; creates it or explains why not.
  std::shared_ptr<StreamCall> NewCall(grpc::CallbackServerContext* context, const char* rpc);
  // Every live call, pruned of finished ones.
  std::vector<std::shared_ptr<StreamCall>> LiveCalls();
  absl::Status Availability();
  void ReapUnread();

  const MotionModel* model_;
  BatchScheduler* scheduler_;
  ServerMetrics* metrics_;
  const ServiceOptions options_;
  const v1::Catalog catalog_;
  std::atomic<uint64_t> next_id_{1};
  std::atomic<bool> shutting_down_{false};

  absl::Mutex mu_;
  absl::Status availability_ ABSL_GUARDED_BY(mu_);
  std::list<std::weak_ptr<StreamCall>> calls_ ABSL_GUARDED_BY(mu_);
  bool stop_reaper_ ABSL_GUARDED_BY(mu_) = false;
  std::thread reaper_;  // last: started once everything it reads exists
};

}  // namespace walkgen
