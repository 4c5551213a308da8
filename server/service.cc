#include "server/service.h"

#include <algorithm>
#include <chrono>
#include <deque>
#include <memory>
#include <optional>
#include <string>
#include <utility>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "base/text.h"
#include "server/status_util.h"
#include "spdlog/spdlog.h"

namespace walkgen {
namespace {

absl::Time DeadlineOf(const grpc::CallbackServerContext* context) {
  const auto deadline = context->deadline();
  if (deadline == std::chrono::system_clock::time_point::max()) return absl::InfiniteFuture();
  return absl::FromChrono(deadline);
}



MotionModel::DecodeOptions DecodeFor(const PoseOptions& format) {
  MotionModel::DecodeOptions o;
  o.lock_feet = !format.raw_feet;
  return o;
}

std::string CodeName(grpc::StatusCode code) {
  return absl::StatusCodeToString(static_cast<absl::StatusCode>(code));
}

}  // namespace

// One streaming call (Synthesize or Transfer). See service.h for the lifetime rules.
class StreamCall final : public grpc::ServerWriteReactor<v1::SynthesizeResponse> {
 public:
  struct Setup {
    const MotionModel* model;
    ServerMetrics* metrics;
    const char* rpc;
    uint64_t id;
    absl::Time deadline;
    grpc::CallbackServerContext* context;  // valid until OnDone
    const std::atomic<bool>* shutting_down;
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
  void Begin(const std::string& summary, v1::Header header, SamplerKind sampler, std::unique_ptr<DenoiseJob> job,
             int preview_every, const PoseOptions& format, BatchScheduler* scheduler);

  // --- called by the sink on the scheduler thread ---
  void OnJobPreview(const DenoiseJob& job) {
    {
      absl::MutexLock lock(&mu_);
      if (finish_ || finish_called_) return;
      // The client has not taken the last preview yet: skip this one, undecoded. Previews
      // are progress reports; queueing them for a slow reader only costs memory.
      if (preview_pending_) {
        setup_.metrics->CountPreviewDropped(setup_.rpc);
        return;
      }
    }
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
    if (format_.include_glb)
      if (absl::Status st = AddGlb(*motion, setup_.model->info(), response.mutable_final()); !st.ok())
        return FailInternal(st);
    frames_ = motion->motion.num_frames;
    Enqueue(std::move(response), grpc::Status::OK);
  }

  void OnJobError(const absl::Status& status) {
    {
      absl::MutexLock lock(&mu_);
      if (finish_called_ || finish_) return;  // we already know how this call ends
      ClearPendingLocked();  // a call that failed sends no further poses
      finish_ = ToGrpcStatus(status);
    }
    Pump();
  }

  // Fails the call from outside the scheduler (the watchdog): the scheduler may never
  // report on it again, so it is told to drop the job too.
  void FailFromOutside(const absl::Status& status) {
    cancelled_->store(true);
    OnJobError(status);
  }

  // Cancels the call when its current write has waited longer than `timeout` for the client.
  void CancelIfUnread(absl::Time now, absl::Duration timeout) {
    {
      absl::MutexLock lock(&mu_);
      if (!write_in_flight_ || finish_called_ || unread_cancel_ || now - write_started_ < timeout) return;
      unread_cancel_ = true;
      // No Finish (hence no OnDone, which ends the context's life) until TryCancel returned.
      hold_finish_ = true;
      finish_ = grpc::Status(grpc::StatusCode::CANCELLED,
                             absl::StrCat("the client read nothing for ", absl::FormatDuration(timeout)));
      ClearPendingLocked();
    }
    cancelled_->store(true);
    spdlog::warn("[{}] {}: cancelling: the client has not read for {}", setup_.id, setup_.rpc,
                 absl::FormatDuration(timeout));
    setup_.context->TryCancel();  // fails the stuck write; OnWriteDone(false) follows
    {
      absl::MutexLock lock(&mu_);
      hold_finish_ = false;
    }
    Pump();
  }

  bool finished() {
    absl::MutexLock lock(&mu_);
    return finish_called_;
  }

  // --- grpc reactions ---
  void OnWriteDone(bool ok) override {
    {
      absl::MutexLock lock(&mu_);
      write_in_flight_ = false;
      if (!ok) {
        // The client is gone (or the call was cancelled): stop denoising for it.
        cancelled_->store(true);
        ClearPendingLocked();
        if (!finish_ || finish_->ok()) finish_ = grpc::Status(grpc::StatusCode::CANCELLED, "write failed: client gone");
      }
    }
    Pump();
  }

  void OnCancel() override {
    cancelled_->store(true);
    {
      absl::MutexLock lock(&mu_);
      ClearPendingLocked();
      if (unread_cancel_) {
        // finish_ already says why
      } else if (setup_.shutting_down->load()) {
        finish_ = grpc::Status(grpc::StatusCode::CANCELLED, "cut by the server's shutdown grace");
      } else if (absl::Now() + absl::Milliseconds(250) >= setup_.deadline) {
        // The client's own deadline timer usually fires (and cancels) a moment before ours.
        finish_ = grpc::Status(grpc::StatusCode::DEADLINE_EXCEEDED, "deadline exceeded");
      } else {
        finish_ = grpc::Status(grpc::StatusCode::CANCELLED, "cancelled by the client");
      }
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

  void ClearPendingLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    pending_.clear();
    preview_pending_ = false;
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
      if (response.has_preview()) preview_pending_ = true;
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
        if (current_.has_preview()) preview_pending_ = false;
        write_in_flight_ = true;  // keeps everyone else out until OnWriteDone
        write_started_ = absl::Now();
        write = true;
      } else if (finish_ && !hold_finish_) {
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
      setup_.metrics->ObserveRequestLatency(setup_.rpc, sampler_label_, latency);
      setup_.metrics->CountFramesGenerated(frames_);
    } else {
      setup_.metrics->CountError(setup_.rpc, CodeName(status.error_code()));
    }
    if (unread_cancel_) setup_.metrics->CountUnreadCancel(setup_.rpc);
    spdlog::info("[{}] {} {} -> {}{}{} in {:.1f} ms", setup_.id, setup_.rpc, summary_, CodeName(status.error_code()),
                 status.ok() ? "" : ": ", status.error_message(), absl::ToDoubleMilliseconds(latency));
  }

  const Setup setup_;
  const absl::Time start_;
  const std::shared_ptr<std::atomic<bool>> cancelled_;
  std::string summary_;  // set before the call is started, then read-only
  PoseOptions format_;   // likewise
  int frames_ = 0;       // written on the scheduler thread before the final is queued
  std::string sampler_label_;  // set in Begin, before any job can finish

  absl::Mutex mu_;
  // At most: the header, one preview, the final (see service.h).
  std::deque<v1::SynthesizeResponse> pending_ ABSL_GUARDED_BY(mu_);
  bool preview_pending_ ABSL_GUARDED_BY(mu_) = false;  // pending_ holds a preview
  v1::SynthesizeResponse current_;  // the message being written; stable until OnWriteDone
  bool started_ ABSL_GUARDED_BY(mu_) = false;
  bool write_in_flight_ ABSL_GUARDED_BY(mu_) = false;
  absl::Time write_started_ ABSL_GUARDED_BY(mu_);
  bool finish_called_ ABSL_GUARDED_BY(mu_) = false;
  bool hold_finish_ ABSL_GUARDED_BY(mu_) = false;
  bool unread_cancel_ = false;  // written under mu_; read in Record after finish_called_
  std::optional<grpc::Status> finish_ ABSL_GUARDED_BY(mu_);  // how the call ends once drained
  std::shared_ptr<StreamCall> self_;
};

namespace {

// " eta=E" for DDIM, so a log line tells deterministic and stochastic DDIM apart.
std::string EtaSuffix(const ModelInfo& info, SamplerKind sampler, std::optional<float> eta) {
  if (sampler != SamplerKind::kDdim) return "";
  return absl::StrFormat(" eta=%g", ResolveEta(info, sampler, eta).value_or(0.0f));
}

class CallSink final : public RequestSink {
 public:
  explicit CallSink(std::shared_ptr<StreamCall> call) : call_(std::move(call)) {}
  void OnPreview(const DenoiseJob& job) override { call_->OnJobPreview(job); }
  void OnFinal(const DenoiseJob& job) override { call_->OnJobFinal(job); }
  void OnError(const absl::Status& status) override { call_->OnJobError(status); }

 private:
  std::shared_ptr<StreamCall> call_;
};

}  // namespace

void StreamCall::Begin(const std::string& summary, v1::Header header, SamplerKind sampler,
                       std::unique_ptr<DenoiseJob> job, int preview_every, const PoseOptions& format,
                       BatchScheduler* scheduler) {
  summary_ = summary;
  sampler_label_ = absl::AsciiStrToLower(SamplerName(sampler));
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


WalkGenService::WalkGenService(const MotionModel* model, BatchScheduler* scheduler, ServerMetrics* metrics,
                               const ServiceOptions& options)
    : model_(model), scheduler_(scheduler), metrics_(metrics), options_(options),
      catalog_(MakeCatalog(model->info(), options.limits, CurrentConvPrecision())), reaper_([this] { ReapUnread(); }) {}

WalkGenService::~WalkGenService() {
  {
    absl::MutexLock lock(&mu_);
    stop_reaper_ = true;
  }
  reaper_.join();
}

void WalkGenService::ReapUnread() {
  // A quarter of the timeout between looks: a stuck call is cancelled within 1.25x of it.
  const absl::Duration period =
      std::clamp(options_.unread_timeout / 4, absl::Milliseconds(10), absl::Seconds(1));
  for (;;) {
    {
      absl::MutexLock lock(&mu_);
      auto stop = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return stop_reaper_; };
      if (mu_.AwaitWithTimeout(absl::Condition(&stop), period)) return;
    }
    const absl::Time now = absl::Now();
    for (const std::shared_ptr<StreamCall>& call : LiveCalls()) call->CancelIfUnread(now, options_.unread_timeout);
  }
}

std::vector<std::shared_ptr<StreamCall>> WalkGenService::LiveCalls() {
  std::vector<std::shared_ptr<StreamCall>> live;
  absl::MutexLock lock(&mu_);
  for (auto it = calls_.begin(); it != calls_.end();) {
    std::shared_ptr<StreamCall> call = it->lock();
    if (call == nullptr || call->finished()) {
      it = calls_.erase(it);
    } else {
      live.push_back(std::move(call));
      ++it;
    }
  }
  return live;
}

void WalkGenService::SetAvailability(const absl::Status& status) {
  absl::MutexLock lock(&mu_);
  availability_ = status;
}

void WalkGenService::FailAllCalls(const absl::Status& status) {
  for (const std::shared_ptr<StreamCall>& call : LiveCalls()) call->FailFromOutside(status);
}

std::shared_ptr<StreamCall> WalkGenService::NewCall(grpc::CallbackServerContext* context, const char* rpc) {
  metrics_->CountRequest(rpc);
  std::shared_ptr<StreamCall> call = StreamCall::Create(
      {model_, metrics_, rpc, next_id_.fetch_add(1), DeadlineOf(context), context, &shutting_down_});
  absl::MutexLock lock(&mu_);
  calls_.push_back(call);
  return call;
}

absl::Status WalkGenService::Availability() {
  // The server drains its calls before it stops accepting them (WalkGenServer::Shutdown).
  if (shutting_down_.load()) return absl::UnavailableError("the server is shutting down; retry on another replica");
  absl::MutexLock lock(&mu_);
  return availability_;
}

grpc::ServerWriteReactor<v1::SynthesizeResponse>* WalkGenService::Synthesize(grpc::CallbackServerContext* context,
                                                                             const v1::SynthesizeRequest* request) {
  std::shared_ptr<StreamCall> call = NewCall(context, "Synthesize");
  if (absl::Status available = Availability(); !available.ok()) {
    call->Reject(available, "");
    return call.get();
  }
  absl::StatusOr<ResolvedSynthesize> resolved = ResolveSynthesize(*request, model_->info(), options_.limits);
  absl::StatusOr<std::unique_ptr<DenoiseJob>> job =
      resolved.ok() ? model_->NewJob(resolved->spec) : absl::StatusOr<std::unique_ptr<DenoiseJob>>(resolved.status());
  if (!job.ok()) {
    call->Reject(job.status(), absl::StrCat("content=", Quote(request->content()), " style=", Quote(request->style())));
    return call.get();
  }
  const SampleSpec& s = resolved->spec;
  const ModelInfo& info = model_->info();
  const int total = (*job)->total_steps();
  const MotionModel::JobShape shape = model_->Shape(**job);
  const SteeringSpec& steer = s.steering;
  const std::string summary = absl::StrFormat(
      "content=%s style=%s%s seed=%d%s frames=%d %s/%d%s guidance=%g temperature=%g%s%s%s", info.contents[s.content],
      info.styles[s.style], s.style_mix.size() > 1 ? absl::StrCat("(mix of ", s.style_mix.size(), ")") : "", s.seed,
      resolved->seed_chosen ? "(picked)" : "", shape.frames, SamplerName(s.sampler), total,
      EtaSuffix(info, s.sampler, s.eta), s.guidance, ResolveTemperature(info, s.sampler, s.temperature).value_or(1.0f),
      steer.start ? " placed" : "",
      steer.history.num_frames > 0 ? absl::StrCat(" history=", steer.history.num_frames) : "",
      steer.path.empty() ? "" : absl::StrCat(" path=", steer.path.size()));
  call->Begin(summary, MakeHeader(info, s, total, shape), s.sampler, std::move(job).value(), resolved->preview_every,
              resolved->format, scheduler_);
  return call.get();
}

grpc::ServerWriteReactor<v1::SynthesizeResponse>* WalkGenService::Transfer(grpc::CallbackServerContext* context,
                                                                           const v1::TransferRequest* request) {
  std::shared_ptr<StreamCall> call = NewCall(context, "Transfer");
  if (absl::Status available = Availability(); !available.ok()) {
    call->Reject(available, "");
    return call.get();
  }
  absl::StatusOr<ResolvedTransfer> resolved = ResolveTransfer(*request, model_->info(), options_.limits);
  if (!resolved.ok()) {
    call->Reject(resolved.status(),
                 absl::StrCat("style=", Quote(request->style()), " bvh=", request->bvh().size(), " bytes"));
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
  const int frames = model_->Shape(**job).frames;
  const SourceRig* rig = resolved->format.source.get();
  const std::string summary = absl::StrFormat(
      "content=%s style=%s seed=%d%s frames=%d strength=%g %s/%d%s guidance=%g path=%s%s", info.contents[s.content],
      info.styles[s.style], s.seed, resolved->seed_chosen ? "(picked)" : "", frames, s.strength,
      SamplerName(s.sampler), total, EtaSuffix(info, s.sampler, s.eta), s.guidance, !s.keep_path ? "free" : s.keep_timing ? "timed" : s.own_pace ? "to-end" : "follow",
      rig == nullptr ? ""
                     : absl::StrFormat(" retargeted from %d joints (%d mapped) at %.4g fps, scale %.4g",
                                       rig->retargeter.source().NumJoints(), rig->retargeter.map().MappedCount(),
                                       1.0 / rig->input.frame_time, rig->retargeter.scale()));
  call->Begin(summary, MakeTransferHeader(info, s, s.content, total, frames, rig), s.sampler, std::move(job).value(),
              resolved->preview_every, resolved->format, scheduler_);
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
