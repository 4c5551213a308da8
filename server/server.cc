#include "server/server.h"

#include <algorithm>
#include <fstream>
#include <sstream>
#include <thread>

#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/health_check_service_interface.h>
#include <grpcpp/security/server_credentials.h>
#include <grpcpp/server_builder.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/time/time.h"
#include "absl/time/clock.h"
#include "base/status_macros.h"
#include "server/service.h"
#include "spdlog/spdlog.h"

namespace walkgen {
namespace {

constexpr char kServiceName[] = "walkgen.v1.WalkGen";
// How long connections stay open after the last call of a graceful shutdown finished.
constexpr absl::Duration kCloseLinger = absl::Milliseconds(200);

absl::StatusOr<std::string> ReadFile(const std::string& what, const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat(what, ": cannot read '", path, "'"));
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

// Reports the outcome of `jobs` warm-up jobs to the thread waiting in Start(): done when all
// have finished, or at the first error.
class WarmupSink final : public RequestSink {
 public:
  explicit WarmupSink(int jobs) : left_(jobs) {}
  void OnPreview(const DenoiseJob&) override {}
  void OnFinal(const DenoiseJob&) override {
    if (left_.fetch_sub(1) == 1) done_.Notify();
  }
  void OnError(const absl::Status& status) override {
    absl::MutexLock lock(&mu_);
    if (status_.ok()) status_ = status;
    if (!done_.HasBeenNotified()) done_.Notify();
  }
  absl::Status Wait(absl::Duration timeout) {
    if (!done_.WaitForNotificationWithTimeout(timeout))
      return absl::DeadlineExceededError("warm-up job did not finish in time");
    absl::MutexLock lock(&mu_);
    return status_;
  }

 private:
  std::atomic<int> left_;
  absl::Mutex mu_;
  absl::Notification done_;
  absl::Status status_ ABSL_GUARDED_BY(mu_);
};

}  // namespace

absl::StatusOr<std::unique_ptr<WalkGenServer>> WalkGenServer::Start(ServerOptions options) {
  if (options.tls_cert_path.empty() != options.tls_key_path.empty())
    return absl::InvalidArgumentError("tls: give both a certificate and a key, or neither");
  if (options.threads < 0) return absl::InvalidArgumentError("threads: must be >= 0");
  if (options.batching.lanes < 1 || options.batching.lanes > BatchScheduler::Options::kMaxLanes)
    return absl::InvalidArgumentError(absl::StrCat("lanes: must be in [1, ", BatchScheduler::Options::kMaxLanes,
                                                   "], got ", options.batching.lanes));
  // Before the model loads (and perhaps measures its walking speeds): bad options fail fast.
  if (options.unread_timeout <= absl::ZeroDuration())
    return absl::InvalidArgumentError("unread_timeout: must be positive");
  if (options.stall_timeout <= absl::ZeroDuration())
    return absl::InvalidArgumentError("stall_timeout: must be positive");
  // Each warm length costs up to kMaxWarmBatch passes per network at start.
  constexpr size_t kMaxWarmLengths = 16;
  if (options.warm_frames.size() > kMaxWarmLengths)
    return absl::InvalidArgumentError(
        absl::StrCat("warm_frames: at most ", kMaxWarmLengths, " lengths, got ", options.warm_frames.size()));
  std::unique_ptr<WalkGenServer> s(new WalkGenServer());
  const absl::Time t0 = absl::Now();
  if (options.model) {
    s->model_ = options.model;
  } else {
    absl::StatusOr<std::unique_ptr<MotionModel>> model = MotionModel::Load(options.model_path);
    if (!model.ok()) return model.status();
    s->model_ = std::move(model).value();
  }
  if (!options.student_path.empty()) {
    RETURN_IF_ERROR(s->model_->AttachStudentFile(options.student_path));
    spdlog::info("few-step student {} attached ({} steps by default)", s->model_->info().student_version,
                 s->model_->info().sampling.default_fast_steps);
  }
  if (options.default_sampler) {
    if (*options.default_sampler == SamplerKind::kFast && !s->model_->info().HasFastSampler())
      return absl::InvalidArgumentError(
          "default_sampler: FAST needs the few-step student (student_path; walkgen-server --fast_model)");
    SamplingLimits sampling = s->model_->info().sampling;
    sampling.default_sampler = sampling.continuation_default_sampler = sampling.transfer_default_sampler =
        sampling.partial_transfer_default_sampler = *options.default_sampler;
    RETURN_IF_ERROR(s->model_->SetSampling(sampling));
  }
  spdlog::info("requests that name no sampler get {} (continued walks {}, transfers at strength 1 {}, below it {})",
               SamplerName(s->model_->info().DefaultSampler(RequestKind::kWalk)),
               SamplerName(s->model_->info().DefaultSampler(RequestKind::kContinuation)),
               SamplerName(s->model_->info().DefaultSampler(RequestKind::kTransfer)),
               SamplerName(s->model_->info().DefaultSampler(RequestKind::kPartialTransfer)));
  {
    const ModelInfo& info = s->model_->info();
    for (int frames : options.warm_frames)
      if (frames < info.min_frames || frames > info.max_frames)
        return absl::InvalidArgumentError(absl::StrCat("warm_frames: ", frames, " out of the model's range [",
                                                       info.min_frames, ", ", info.max_frames, "]"));
  }
  {
    const int threads =
        options.threads > 0 ? options.threads : std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
    const int per_lane = std::max(1, threads / options.batching.lanes);  // lanes checked above
    SetComputeThreads(per_lane);
    spdlog::info("{} lane(s) of {} compute thread(s)", options.batching.lanes, per_lane);
  }
  ASSIGN_OR_RETURN(const ConvPrecision precision, SetConvPrecision(options.precision));
  spdlog::info("convolutions in {} (this CPU {} bf16 natively)", std::string(ConvPrecisionName(precision)),
               CpuHasNativeBf16() ? "multiplies" : "does not multiply");
  // Before any call: path requests without a length need the styles' paces, and the
  // calibration runs the denoiser on this thread (the scheduler does not exist yet).
  const absl::Time c0 = absl::Now();
  const bool from_file = s->model_->info().walk_speed_measured;
  if (absl::Status calibrated = s->model_->CalibrateWalkSpeeds(); !calibrated.ok())
    return absl::Status(calibrated.code(), absl::StrCat("measuring the styles' walking speeds failed: ",
                                                        calibrated.message()));
  if (from_file) {
    spdlog::info("walking speeds of {} content x style pairs from the model file", s->model_->info().walk_speed.size());
  } else {
    spdlog::info("walking speeds of {} content x style pairs measured in {:.0f} ms (the model file has none)",
                 s->model_->info().walk_speed.size(), absl::ToDoubleMilliseconds(absl::Now() - c0));
  }
  const ModelInfo& info = s->model_->info();
  spdlog::info("model {} loaded in {:.0f} ms: {} parameters, {} contents, {} styles, T={}", info.version,
               absl::ToDoubleMilliseconds(absl::Now() - t0), info.parameters, info.contents.size(),
               info.styles.size(), info.diffusion_steps);

  s->metrics_ = std::make_unique<ServerMetrics>();
  BatchScheduler::Options batching = options.batching;
  ServerMetrics* metrics = s->metrics_.get();
  batching.on_pass = [metrics, user = options.batching.on_pass](const PassStats& p) {
    metrics->ObservePass(p.batch_size, p.latency);
    if (user) user(p);
  };
  batching.on_callbacks = [metrics, user = options.batching.on_callbacks](absl::Duration d) {
    metrics->ObservePassCallbacks(d);
    if (user) user(d);
  };
  if (options.parallel_decode && !batching.parallel) batching.parallel = ParallelFor;
  ASSIGN_OR_RETURN(s->scheduler_, BatchScheduler::Create(batching, s->model_.get()));
  BatchScheduler* scheduler = s->scheduler_.get();
  metrics->SetGauges([scheduler] { return scheduler->queue_depth(); }, [scheduler] { return scheduler->active(); });

  RequestLimits limits = options.limits;
  limits.max_batch = options.batching.max_batch;
  ServiceOptions service_options;
  service_options.limits = limits;
  service_options.unread_timeout = options.unread_timeout;
  s->service_ = std::make_unique<WalkGenService>(s->model_.get(), scheduler, metrics, service_options);
  WalkGenServer* self = s.get();
  metrics->SetSchedulerHealth([scheduler] { return absl::ToDoubleSeconds(scheduler->busy_for()); },
                              [self] { return self->stalled_.load(); });

  // Before gRPC, so a taken metrics port fails the start without a half-running server.
  if (options.metrics_port >= 0) {
    MetricsHttpServer::Handlers handlers;
    handlers.metrics = [metrics] { return metrics->Render(); };
    handlers.health = [self] { return self->Health(); };
    ASSIGN_OR_RETURN(s->metrics_http_, MetricsHttpServer::Start(options.metrics_host, options.metrics_port, handlers));
  }

  std::shared_ptr<grpc::ServerCredentials> creds = grpc::InsecureServerCredentials();
  if (!options.tls_cert_path.empty()) {
    ASSIGN_OR_RETURN(std::string cert, ReadFile("tls certificate", options.tls_cert_path));
    ASSIGN_OR_RETURN(std::string key, ReadFile("tls key", options.tls_key_path));
    // gRPC only reports a bad pair as a failure to listen; catch the swapped or wrong files
    // here, where the message can say which one.
    if (!absl::StrContains(cert, "-----BEGIN CERTIFICATE-----"))
      return absl::InvalidArgumentError(absl::StrCat("tls certificate: ", options.tls_cert_path, " has no PEM certificate"));
    if (!absl::StrContains(key, "PRIVATE KEY-----"))
      return absl::InvalidArgumentError(absl::StrCat("tls key: ", options.tls_key_path, " has no PEM private key"));
    grpc::SslServerCredentialsOptions ssl;
    ssl.pem_key_cert_pairs.push_back({key, cert});
    creds = grpc::SslServerCredentials(ssl);
  }

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  builder.AddListeningPort(options.listen, creds, &s->port_);
  builder.RegisterService(s->service_.get());
  // A 600-frame final with joint positions and BVH text is a few MB; requests carry at
  // most a BVH, which the service checks itself so an oversize one gets a clear message.
  builder.SetMaxSendMessageSize(64 << 20);
  builder.SetMaxReceiveMessageSize(static_cast<int>(std::min<size_t>(2 * limits.max_bvh_bytes + (1 << 20), 1 << 30)));
  s->server_ = builder.BuildAndStart();
  if (!s->server_ || s->port_ == 0) {
    if (!options.tls_cert_path.empty())
      return absl::UnavailableError(absl::StrCat("cannot listen on '", options.listen, "' with TLS: is the address ",
                                                 "free, and does the key ", options.tls_key_path,
                                                 " belong to the certificate ", options.tls_cert_path, "?"));
    return absl::UnavailableError(absl::StrCat("cannot listen on '", options.listen, "'"));
  }
  s->options_ = std::move(options);
  s->SetServing(false);
  s->watchdog_ = std::thread([self] { self->Watch(); });

  const absl::Status warm = s->WarmUp();
  if (!warm.ok()) {
    s->Shutdown();
    return absl::Status(warm.code(), absl::StrCat("warm-up failed: ", warm.message()));
  }
  s->ready_.store(true);
  if (!s->stalled_.load()) s->SetServing(true);
  spdlog::info(
      "walkgen-server listening on port {} ({}), metrics on {}, max_batch={} max_queue={} max_wait={} "
      "max_network_skips={} parallel_decode={} lanes={}",
      s->port_, s->options_.tls_cert_path.empty() ? "plaintext" : "TLS", s->metrics_port(),
      s->options_.batching.max_batch, s->options_.batching.max_queue, absl::FormatDuration(s->options_.batching.max_wait),
      s->options_.batching.max_network_skips, s->options_.parallel_decode ? "on" : "off", s->options_.batching.lanes);
  return s;
}

absl::Status WalkGenServer::RunWarmupJobs(const SampleSpec& spec, int count) {
  auto sink = std::make_shared<WarmupSink>(count);
  // Submitted together, so that an idle scheduler runs them as one pass of `count` rows.
  std::vector<ScheduleRequest> requests(count);
  for (ScheduleRequest& request : requests) {
    ASSIGN_OR_RETURN(request.job, model_->NewJob(spec));
    request.sink = sink;
    request.cancelled = std::make_shared<std::atomic<bool>>(false);
  }
  RETURN_IF_ERROR(scheduler_->SubmitAll(std::move(requests)));
  return sink->Wait(absl::Minutes(5));
}

absl::Status WalkGenServer::WarmUp() {
  const ModelInfo& info = model_->info();
  SampleSpec spec;
  spec.frames = std::max(16, info.min_frames);
  spec.sampler = SamplerKind::kDdim;
  spec.steps = std::min(2, info.diffusion_steps);
  absl::Time t0 = absl::Now();
  RETURN_IF_ERROR(RunWarmupJobs(spec, 1));
  spdlog::info("warm-up job done in {:.0f} ms", absl::ToDoubleMilliseconds(absl::Now() - t0));
  if (options_.warm_frames.empty()) return absl::OkStatus();

  // One-pass jobs in batches of every size: DDIM's first step runs the model's network, the
  // few-step sampler's first pass the student's (where one is attached).
  std::vector<SamplerKind> networks = {SamplerKind::kDdim};
  SampleSpec fast;
  fast.frames = spec.frames;
  fast.sampler = SamplerKind::kFast;
  fast.steps = 1;
  if (model_->NewJob(fast).ok()) networks.push_back(SamplerKind::kFast);
  t0 = absl::Now();
  int passes = 0;
  for (int frames : options_.warm_frames)
    for (SamplerKind sampler : networks)
      for (int rows = 1; rows <= std::min(options_.batching.max_batch, ServerOptions::kMaxWarmBatch); ++rows) {
        SampleSpec one;
        one.frames = frames;
        one.sampler = sampler;
        one.steps = 1;
        one.seed = static_cast<uint64_t>(rows);
        if (absl::Status done = RunWarmupJobs(one, rows); !done.ok()) {
          // Calls may already arrive (the port is open): a full queue only ends the warming
          // early, while a failing pass is a broken model or student and stops the start.
          if (!absl::IsResourceExhausted(done)) return done;
          spdlog::warn("warm-up stopped after {} batches: {}", passes, done.ToString());
          return absl::OkStatus();
        }
        ++passes;
      }
  spdlog::info("warm-up: {} batches of {} walk length(s) on {} network(s) in {:.0f} ms", passes,
               options_.warm_frames.size(), networks.size(), absl::ToDoubleMilliseconds(absl::Now() - t0));
  return absl::OkStatus();
}

absl::Status WalkGenServer::Health() const {
  if (stalled_.load())
    return absl::UnavailableError(absl::StrCat("scheduler stalled: the current pass has run for ",
                                               absl::FormatDuration(absl::Trunc(scheduler_->busy_for(), absl::Milliseconds(1))),
                                               " (limit ", absl::FormatDuration(options_.stall_timeout), ")"));
  if (!serving_.load()) return absl::UnavailableError(ready_.load() ? "not serving" : "starting or shutting down");
  return absl::OkStatus();
}

void WalkGenServer::Watch() {
  const absl::Duration limit = options_.stall_timeout;
  const absl::Duration period = std::clamp(limit / 10, absl::Milliseconds(10), absl::Milliseconds(500));
  for (;;) {
    {
      absl::MutexLock lock(&watch_mu_);
      auto stop = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(watch_mu_) { return stop_watch_; };
      if (watch_mu_.AwaitWithTimeout(absl::Condition(&stop), period)) return;
    }
    const absl::Duration busy = scheduler_->busy_for();
    if (busy > limit && !stalled_.load()) {
      const std::string why = absl::StrCat("a denoising pass has run for ", absl::FormatDuration(absl::Trunc(busy, absl::Milliseconds(1))),
                                           " (limit ", absl::FormatDuration(limit), ")");
      spdlog::error("watchdog: {}; marking the replica unhealthy and failing its calls", why);
      stalled_.store(true);
      metrics_->CountWatchdogTrip();
      SetServing(false);
      service_->SetAvailability(absl::UnavailableError(absl::StrCat("replica unhealthy: ", why)));
      service_->FailAllCalls(absl::InternalError(absl::StrCat("the server's denoiser stalled (", why,
                                                              "); this call was abandoned")));
    } else if (busy <= limit && stalled_.load()) {
      spdlog::warn("watchdog: the stalled pass ended; serving again");
      stalled_.store(false);
      service_->SetAvailability(absl::OkStatus());
      if (ready_.load()) SetServing(true);
    }
  }
}

void WalkGenServer::SetServing(bool serving) {
  serving_.store(serving);
  grpc::HealthCheckServiceInterface* health = server_ ? server_->GetHealthCheckService() : nullptr;
  if (!health) return;
  health->SetServingStatus(serving);  // every service, including ""
  health->SetServingStatus(kServiceName, serving);
}

int WalkGenServer::metrics_port() const { return metrics_http_ ? metrics_http_->port() : -1; }

void WalkGenServer::Shutdown() {
  bool first = false;
  {
    absl::MutexLock lock(&shutdown_mu_);
    first = !shutdown_started_;
    shutdown_started_ = true;
  }
  if (!first) {
    shutdown_done_.WaitForNotification();
    return;
  }
  const absl::Time t0 = absl::Now();
  spdlog::info("shutting down: finishing in-flight calls (grace {})", absl::FormatDuration(options_.grace));
  // The watchdog stops first so it cannot report SERVING again behind our back.
  if (watchdog_.joinable()) {
    {
      absl::MutexLock lock(&watch_mu_);
      stop_watch_ = true;
    }
    watchdog_.join();
  }
  ready_.store(false);
  SetServing(false);
  if (service_) service_->BeginShutdown();
  const absl::Time deadline = absl::Now() + options_.grace;
  // The calls in flight finish while the connections are still open, and the connections stay
  // open a moment longer: gRPC closes them as soon as the last call is done, and closing a
  // socket with unread input (the client's window updates for the last frames) resets it,
  // which discards whatever the client had not yet read. Under CPU load 1 graceful shutdown
  // in 10 lost a final that way (ServerTest.GracefulShutdownCompletesInFlightStreams).
  if (service_ && server_) {
    bool had_calls = false;
    while (service_->HasLiveCalls() && absl::Now() < deadline) {
      had_calls = true;
      absl::SleepFor(absl::Milliseconds(5));
    }
    if (had_calls) absl::SleepFor(std::min(kCloseLinger, deadline - absl::Now()));
  }
  if (server_) server_->Shutdown(absl::ToChronoTime(deadline));
  if (scheduler_) scheduler_->Shutdown(/*drain=*/true);
  if (metrics_http_) metrics_http_->Stop();
  spdlog::info("shutdown complete in {:.0f} ms", absl::ToDoubleMilliseconds(absl::Now() - t0));
  shutdown_done_.Notify();
}

void WalkGenServer::Wait() {
  shutdown_done_.WaitForNotification();
  if (server_) server_->Wait();
}

WalkGenServer::~WalkGenServer() {
  Shutdown();
  // Calls hold the service, the scheduler holds sinks that hold calls: tear down in order.
  server_.reset();
  service_.reset();
  scheduler_.reset();
}

}  // namespace walkgen
