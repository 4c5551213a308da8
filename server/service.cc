#include "server/service.h"

#include <chrono>
#include <deque>
#include <memory>
#include <optional>
#include <string>
#include <utility>

#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "server/status_util.h"
#include "spdlog/spdlog.h"

namespace walkgen {
namespace {

absl::Time DeadlineOf(const grpc::CallbackServerContext* context) {
  const auto deadline = context->deadline();
  if (deadline == std::chrono::system_clock::time_point::max()) return absl::InfiniteFuture();
  return absl::FromChrono(deadline);
}

const char* SamplerName(SamplerKind s) { return s == SamplerKind::kDdim ? "DDIM" : "DDPM"; }

MotionModel::DecodeOptions DecodeFor(const PoseOptions& format) {
  MotionModel::DecodeOptions o;
  o.lock_feet = !format.raw_feet;
  return o;
}

std::string CodeName(grpc::StatusCode code) {
  return absl::StatusCodeToString(static_cast<absl::StatusCode>(code));
}

// One streaming call (Synthesize or Transfer). See service.h for the lifetime rules.
class StreamCall final : public grpc::ServerWriteReactor<v1::SynthesizeResponse> {
 public:
  struct Setup {
    const MotionModel* model;
    ServerMetrics* metrics;
    const char* rpc;
    uint64_t id;
    absl::Time deadline;
  };

  // Owned by itself until OnDone and by any sink that refers to it.
  static std::shared_ptr<StreamCall> Create(const Setup& setup) {
    std::shared_ptr<StreamCall> call(new StreamCall(setup));
    call->self_ = call;
    return call;
  }

  // Ends the call with `status` before anything was written (validation failed, queue full).
  void Reject(const absl::Status& status, const std::string& summary) {
    if (!summary.empty()) summary_ = summary;
    {
      absl::MutexLock lock(&mu_);
      pending_.clear();
      if (!finish_) finish_ = ToGrpcStatus(status);
      started_ = true;
    }
    Pump();
  }

  // Queues the header and hands the job to the scheduler.
  void Begin(const std::string& summary, v1::Header header, std::unique_ptr<DenoiseJob> job, int preview_every,
             const PoseOptions& format, BatchScheduler* scheduler);

  // --- called by the sink on the scheduler thread ---
  void OnJobPreview(const DenoiseJob& job) {
    if (!Wanted()) return;
    absl::StatusOr<GeneratedMotion> motion = setup_.model->Decode(job, DecodeFor(format_));
    if (!motion.ok()) return FailInternal(motion.status());
    v1::SynthesizeResponse response;
    *response.mutable_preview() = MakePreview(*motion, setup_.model->info(), format_);
    Enqueue(std::move(response), std::nullopt);
  }

  void OnJobFinal(const DenoiseJob& job) {
    if (!Wanted()) return;
    absl::StatusOr<GeneratedMotion> motion = setup_.model->Decode(job, DecodeFor(format_));
    if (!motion.ok()) return FailInternal(motion.status());
    v1::SynthesizeResponse response;
    *response.mutable_final() = MakeFinal(*motion, setup_.model->info(), format_);
    frames_ = motion->motion.num_frames;
    Enqueue(std::move(response), grpc::Status::OK);
  }

  void OnJobError(const absl::Status& status) {
    {
      absl::MutexLock lock(&mu_);
      if (finish_called_ || finish_) return;  // we already know how this call ends
      pending_.clear();  // a call that failed sends no further poses
      finish_ = ToGrpcStatus(status);
    }
    Pump();
  }

  // --- grpc reactions ---
  void OnWriteDone(bool ok) override {
    {
      absl::MutexLock lock(&mu_);
      write_in_flight_ = false;
      if (!ok) {
        // The client is gone (or the call was cancelled): stop denoising for it.
        cancelled_->store(true);
        pending_.clear();
        if (!finish_ || finish_->ok()) finish_ = grpc::Status(grpc::StatusCode::CANCELLED, "write failed: client gone");
      }
    }
    Pump();
  }

  void OnCancel() override {
    cancelled_->store(true);
    {
      absl::MutexLock lock(&mu_);
      pending_.clear();
      // The client's own deadline timer usually fires (and cancels) a moment before ours.
      if (absl::Now() + absl::Milliseconds(250) >= setup_.deadline)
        finish_ = grpc::Status(grpc::StatusCode::DEADLINE_EXCEEDED, "deadline exceeded");
      else
        finish_ = grpc::Status(grpc::StatusCode::CANCELLED, "cancelled by the client");
    }
    Pump();
  }

  void OnDone() override {
    // Drop our own reference; the sink may still hold one until the scheduler lets go.
    std::shared_ptr<StreamCall> self = std::move(self_);
  }

 private:
  explicit StreamCall(const Setup& setup)
      : setup_(setup), start_(absl::Now()), cancelled_(std::make_shared<std::atomic<bool>>(false)) {}

  // Whether decoding another message is worth it.
  bool Wanted() {
    absl::MutexLock lock(&mu_);
    return !finish_ && !finish_called_;
  }

  void FailInternal(const absl::Status& status) {
    spdlog::error("[{}] {}: decoding failed: {}", setup_.id, setup_.rpc, status.ToString());
    cancelled_->store(true);
    OnJobError(absl::InternalError(absl::StrCat("decoding the motion failed: ", status.message())));
  }

  void Enqueue(v1::SynthesizeResponse response, std::optional<grpc::Status> then_finish) {
    {
      absl::MutexLock lock(&mu_);
      if (finish_ || finish_called_) return;
      pending_.push_back(std::move(response));
      if (then_finish) finish_ = *then_finish;
    }
    Pump();
  }

  // Starts the next write, or finishes once everything queued went out. The reactor calls
  // run without our lock: gRPC may run reactions on other threads that take it.
  void Pump() {
    bool write = false;
    grpc::Status status;
    {
      absl::MutexLock lock(&mu_);
      if (!started_ || write_in_flight_ || finish_called_) return;
      if (!pending_.empty()) {
        current_ = std::move(pending_.front());
        pending_.pop_front();
        write_in_flight_ = true;  // keeps everyone else out until OnWriteDone
        write = true;
      } else if (finish_) {
        finish_called_ = true;  // nothing touches the reactor after this
        status = *finish_;
      } else {
        return;
      }
    }
    if (write) {
      StartWrite(&current_);
      return;
    }
    Record(status);
    Finish(status);
  }

  void Record(const grpc::Status& status) {
    const absl::Duration latency = absl::Now() - start_;
    if (status.ok()) {
      setup_.metrics->ObserveRequestLatency(setup_.rpc, latency);
      setup_.metrics->CountFramesGenerated(frames_);
    } else {
      setup_.metrics->CountError(setup_.rpc, CodeName(status.error_code()));
    }
    spdlog::info("[{}] {} {} -> {}{}{} in {:.1f} ms", setup_.id, setup_.rpc, summary_, CodeName(status.error_code()),
                 status.ok() ? "" : ": ", status.error_message(), absl::ToDoubleMilliseconds(latency));
  }

  const Setup setup_;
  const absl::Time start_;
  const std::shared_ptr<std::atomic<bool>> cancelled_;
  std::string summary_;  // set before the call is started, then read-only
  PoseOptions format_;   // likewise
  int frames_ = 0;       // written on the scheduler thread before the final is queued

  absl::Mutex mu_;
  std::deque<v1::SynthesizeResponse> pending_ ABSL_GUARDED_BY(mu_);
  v1::SynthesizeResponse current_;  // the message being written; stable until OnWriteDone
  bool started_ ABSL_GUARDED_BY(mu_) = false;
  bool write_in_flight_ ABSL_GUARDED_BY(mu_) = false;
  bool finish_called_ ABSL_GUARDED_BY(mu_) = false;
  std::optional<grpc::Status> finish_ ABSL_GUARDED_BY(mu_);  // how the call ends once drained
  std::shared_ptr<StreamCall> self_;
};

class CallSink final : public RequestSink {
 public:
  explicit CallSink(std::shared_ptr<StreamCall> call) : call_(std::move(call)) {}
  void OnPreview(const DenoiseJob& job) override { call_->OnJobPreview(job); }
  void OnFinal(const DenoiseJob& job) override { call_->OnJobFinal(job); }
  void OnError(const absl::Status& status) override { call_->OnJobError(status); }

 private:
  std::shared_ptr<StreamCall> call_;
};

void StreamCall::Begin(const std::string& summary, v1::Header header, std::unique_ptr<DenoiseJob> job,
                       int preview_every, const PoseOptions& format, BatchScheduler* scheduler) {
  summary_ = summary;
  format_ = format;
  {
    // Queued before Submit so it is first even if the scheduler reports at once; the
    // write waits for started_.
    absl::MutexLock lock(&mu_);
    v1::SynthesizeResponse response;
    *response.mutable_header() = std::move(header);
    pending_.push_back(std::move(response));
  }
  ScheduleRequest request;
  request.job = std::move(job);
  request.sink = std::make_shared<CallSink>(self_);
  request.preview_every = preview_every;
  request.deadline = setup_.deadline;
  request.cancelled = cancelled_;
  const absl::Status submitted = scheduler->Submit(std::move(request));
  if (!submitted.ok()) {
    Reject(submitted, "");
    return;
  }
  {
    absl::MutexLock lock(&mu_);
    started_ = true;
  }
  Pump();
}

}  // namespace

WalkGenService::WalkGenService(const MotionModel* model, BatchScheduler* scheduler, ServerMetrics* metrics,
                               const RequestLimits& limits)
    : model_(model), scheduler_(scheduler), metrics_(metrics), limits_(limits),
      catalog_(MakeCatalog(model->info(), limits)) {}

grpc::ServerWriteReactor<v1::SynthesizeResponse>* WalkGenService::Synthesize(grpc::CallbackServerContext* context,
                                                                             const v1::SynthesizeRequest* request) {
  const char* rpc = "Synthesize";
  metrics_->CountRequest(rpc);
  std::shared_ptr<StreamCall> call =
      StreamCall::Create({model_, metrics_, rpc, next_id_.fetch_add(1), DeadlineOf(context)});
  absl::StatusOr<ResolvedSynthesize> resolved = ResolveSynthesize(*request, model_->info(), limits_);
  absl::StatusOr<std::unique_ptr<DenoiseJob>> job =
      resolved.ok() ? model_->NewJob(resolved->spec) : absl::StatusOr<std::unique_ptr<DenoiseJob>>(resolved.status());
  if (!job.ok()) {
    call->Reject(job.status(), absl::StrFormat("content='%s' style='%s'", absl::CEscape(request->content().substr(0, 64)),
                                               absl::CEscape(request->style().substr(0, 64))));
    return call.get();
  }
  const SampleSpec& s = resolved->spec;
  const ModelInfo& info = model_->info();
  const int total = (*job)->total_steps();
  const std::string summary =
      absl::StrFormat("content=%s style=%s seed=%d%s frames=%d %s/%d guidance=%g", info.contents[s.content],
                      info.styles[s.style], s.seed, resolved->seed_chosen ? "(picked)" : "", s.frames,
                      SamplerName(s.sampler), total, s.guidance);
  call->Begin(summary, MakeHeader(info, s, total), std::move(job).value(), resolved->preview_every, resolved->format,
              scheduler_);
  return call.get();
}

grpc::ServerWriteReactor<v1::SynthesizeResponse>* WalkGenService::Transfer(grpc::CallbackServerContext* context,
                                                                           const v1::TransferRequest* request) {
  const char* rpc = "Transfer";
  metrics_->CountRequest(rpc);
  std::shared_ptr<StreamCall> call =
      StreamCall::Create({model_, metrics_, rpc, next_id_.fetch_add(1), DeadlineOf(context)});
  absl::StatusOr<ResolvedTransfer> resolved = ResolveTransfer(*request, model_->info(), limits_);
  if (!resolved.ok()) {
    call->Reject(resolved.status(), absl::StrFormat("style='%s' bvh=%d bytes", absl::CEscape(request->style().substr(0, 64)),
                                                    request->bvh().size()));
    return call.get();
  }
  TransferSpec& s = resolved->spec;
  // Inferred here rather than in the job so the header can report it.
  if (s.content < 0) s.content = model_->InferContent(s.input);
  absl::StatusOr<std::unique_ptr<DenoiseJob>> job = model_->NewTransferJob(s);
  if (!job.ok()) {
    call->Reject(job.status(), "");
    return call.get();
  }
  const ModelInfo& info = model_->info();
  const int total = (*job)->total_steps();
  const std::string summary = absl::StrFormat(
      "content=%s style=%s seed=%d%s frames=%d strength=%g %s/%d guidance=%g", info.contents[s.content],
      info.styles[s.style], s.seed, resolved->seed_chosen ? "(picked)" : "", s.input.num_frames, s.strength,
      SamplerName(s.sampler), total, s.guidance);
  call->Begin(summary, MakeTransferHeader(info, s, s.content, total), std::move(job).value(), resolved->preview_every,
              resolved->format, scheduler_);
  return call.get();
}

grpc::ServerUnaryReactor* WalkGenService::GetCatalog(grpc::CallbackServerContext* context,
                                                     const v1::GetCatalogRequest* request, v1::Catalog* response) {
  metrics_->CountRequest("GetCatalog");
  *response = catalog_;
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  reactor->Finish(grpc::Status::OK);
  return reactor;
}

}  // namespace walkgen
