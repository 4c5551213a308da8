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
// Every call gets a request id (process-wide counter) that appears in its log lines.
#pragma once

#include <atomic>
#include <cstdint>

#include "batching/scheduler.h"
#include "diffusion/motion_model.h"
#include "server/convert.h"
#include "server/metrics.h"
#include "walkgen/v1/walkgen.grpc.pb.h"

namespace walkgen {

class WalkGenService final : public v1::WalkGen::CallbackService {
 public:
  // None of the pointers is owned; all must outlive the service and every call it started
  // (in practice: shut the grpc::Server and then the scheduler down before destroying them).
  WalkGenService(const MotionModel* model, BatchScheduler* scheduler, ServerMetrics* metrics,
                 const RequestLimits& limits);

  grpc::ServerWriteReactor<v1::SynthesizeResponse>* Synthesize(grpc::CallbackServerContext* context,
                                                               const v1::SynthesizeRequest* request) override;
  grpc::ServerWriteReactor<v1::SynthesizeResponse>* Transfer(grpc::CallbackServerContext* context,
                                                             const v1::TransferRequest* request) override;
  grpc::ServerUnaryReactor* GetCatalog(grpc::CallbackServerContext* context, const v1::GetCatalogRequest* request,
                                       v1::Catalog* response) override;

 private:
  const MotionModel* model_;
  BatchScheduler* scheduler_;
  ServerMetrics* metrics_;
  const RequestLimits limits_;
  const v1::Catalog catalog_;
  std::atomic<uint64_t> next_id_{1};
};

}  // namespace walkgen
