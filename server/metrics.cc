#include "server/metrics.h"

#include <arpa/inet.h>
#include <microhttpd.h>
#include <netinet/in.h>
#include <sys/socket.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <exception>
#include <map>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "prometheus/counter.h"
#include "prometheus/family.h"
#include "prometheus/gauge.h"
#include "prometheus/histogram.h"
#include "prometheus/registry.h"
#include "prometheus/text_serializer.h"

namespace walkgen {
namespace {

using prometheus::Counter;
using prometheus::Family;
using prometheus::Gauge;
using prometheus::Histogram;
using prometheus::Labels;

const Histogram::BucketBoundaries& BatchSizeBounds() {
  static const Histogram::BucketBoundaries* const b = new Histogram::BucketBoundaries{1, 2, 4, 8, 16, 32, 64, 128};
  return *b;
}

const Histogram::BucketBoundaries& LatencyBounds() {
  static const Histogram::BucketBoundaries* const b = new Histogram::BucketBoundaries{
      0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60};
  return *b;
}

Labels RpcLabel(absl::string_view rpc) { return {{"rpc", std::string(rpc)}}; }

// The value of the series with `labels`, 0 when it does not exist (without creating it).
uint64_t CounterValue(Family<Counter>& family, const Labels& labels) {
  if (!family.Has(labels)) return 0;
  return static_cast<uint64_t>(family.Add(labels).Value());
}

}  // namespace

struct ServerMetrics::Impl {
  prometheus::Registry registry;

  Family<Counter>& requests = prometheus::BuildCounter()
                                  .Name("walkgen_requests_total")
                                  .Help("Calls received, by RPC.")
                                  .Register(registry);
  Family<Counter>& errors = prometheus::BuildCounter()
                                .Name("walkgen_errors_total")
                                .Help("Calls that ended with a non-OK gRPC status, by RPC and code.")
                                .Register(registry);
  Family<Counter>& previews_dropped =
      prometheus::BuildCounter()
          .Name("walkgen_previews_dropped_total")
          .Help("Previews not sent because the client had not read the previous one, by RPC.")
          .Register(registry);
  Family<Counter>& unread_cancels =
      prometheus::BuildCounter()
          .Name("walkgen_unread_cancels_total")
          .Help("Calls cancelled because the client did not read for too long, by RPC.")
          .Register(registry);
  Counter& passes = prometheus::BuildCounter()
                        .Name("walkgen_passes_total")
                        .Help("Denoiser passes run.")
                        .Register(registry)
                        .Add({});
  Counter& watchdog_trips = prometheus::BuildCounter()
                                .Name("walkgen_watchdog_trips_total")
                                .Help("Times the scheduler watchdog fired.")
                                .Register(registry)
                                .Add({});
  Counter& frames = prometheus::BuildCounter()
                        .Name("walkgen_frames_generated_total")
                        .Help("Frames in final motions sent.")
                        .Register(registry)
                        .Add({});

  Gauge& queue_depth = prometheus::BuildGauge()
                           .Name("walkgen_queue_depth")
                           .Help("Requests waiting for a batch slot.")
                           .Register(registry)
                           .Add({});
  Gauge& active = prometheus::BuildGauge()
                      .Name("walkgen_active_requests")
                      .Help("Requests in the batch being denoised.")
                      .Register(registry)
                      .Add({});
  Gauge& busy_seconds = prometheus::BuildGauge()
                            .Name("walkgen_scheduler_busy_seconds")
                            .Help("How long the current pass or decode has been running; 0 when idle.")
                            .Register(registry)
                            .Add({});
  Gauge& stalled = prometheus::BuildGauge()
                       .Name("walkgen_scheduler_stalled")
                       .Help("1 while the scheduler is judged stalled, else 0.")
                       .Register(registry)
                       .Add({});

  Histogram& batch_size = prometheus::BuildHistogram()
                              .Name("walkgen_batch_size")
                              .Help("Jobs per denoiser pass.")
                              .Register(registry)
                              .Add({}, BatchSizeBounds());
  Histogram& pass_latency = prometheus::BuildHistogram()
                                .Name("walkgen_pass_latency_seconds")
                                .Help("Wall time of one denoiser pass.")
                                .Register(registry)
                                .Add({}, LatencyBounds());
  Histogram& pass_callbacks = prometheus::BuildHistogram()
                                  .Name("walkgen_pass_callbacks_seconds")
                                  .Help("Wall time after a pass spent decoding and encoding its previews and finals "
                                        "(on the scheduler thread: no pass runs meanwhile).")
                                  .Register(registry)
                                  .Add({}, LatencyBounds());
  Family<Histogram>& request_latency = prometheus::BuildHistogram()
                                           .Name("walkgen_request_latency_seconds")
                                           .Help("Call start to final message, OK calls, by RPC and sampler.")
                                           .Register(registry);

  // Family::Add builds a histogram before looking the labels up; remember the series.
  absl::Mutex latency_mu;
  std::map<std::pair<std::string, std::string>, Histogram*, std::less<>> latency_series ABSL_GUARDED_BY(latency_mu);

  // Held across Render so that the gauges set from the callbacks are the ones serialized.
  mutable absl::Mutex mu;
  std::function<int()> queue_depth_fn ABSL_GUARDED_BY(mu);
  std::function<int()> active_fn ABSL_GUARDED_BY(mu);
  std::function<double()> busy_seconds_fn ABSL_GUARDED_BY(mu);
  std::function<bool()> stalled_fn ABSL_GUARDED_BY(mu);
};

ServerMetrics::ServerMetrics() : impl_(std::make_unique<Impl>()) {}
ServerMetrics::~ServerMetrics() = default;

void ServerMetrics::CountRequest(absl::string_view rpc) { impl_->requests.Add(RpcLabel(rpc)).Increment(); }

void ServerMetrics::CountError(absl::string_view rpc, absl::string_view code) {
  impl_->errors.Add({{"rpc", std::string(rpc)}, {"code", std::string(code)}}).Increment();
}

void ServerMetrics::CountPreviewDropped(absl::string_view rpc) {
  impl_->previews_dropped.Add(RpcLabel(rpc)).Increment();
}

void ServerMetrics::CountUnreadCancel(absl::string_view rpc) { impl_->unread_cancels.Add(RpcLabel(rpc)).Increment(); }

void ServerMetrics::CountWatchdogTrip() { impl_->watchdog_trips.Increment(); }

void ServerMetrics::ObserveRequestLatency(absl::string_view rpc, absl::string_view sampler, absl::Duration latency) {
  Histogram* h;
  {
    absl::MutexLock lock(&impl_->latency_mu);
    std::pair<std::string, std::string> key(rpc, sampler);
    auto it = impl_->latency_series.find(key);
    if (it == impl_->latency_series.end()) {
      // Series are never removed, so the pointer stays valid.
      Labels labels = RpcLabel(rpc);
      labels.emplace("sampler", std::string(sampler));
      it = impl_->latency_series.emplace(std::move(key), &impl_->request_latency.Add(labels, LatencyBounds())).first;
    }
    h = it->second;
  }
  h->Observe(absl::ToDoubleSeconds(latency));
}

void ServerMetrics::ObservePass(int batch_size, absl::Duration latency) {
  impl_->passes.Increment();
  impl_->batch_size.Observe(batch_size);
  impl_->pass_latency.Observe(absl::ToDoubleSeconds(latency));
}

void ServerMetrics::ObservePassCallbacks(absl::Duration d) { impl_->pass_callbacks.Observe(absl::ToDoubleSeconds(d)); }

void ServerMetrics::CountFramesGenerated(int frames) {
  if (frames > 0) impl_->frames.Increment(frames);  // a counter never goes down
}

void ServerMetrics::SetGauges(std::function<int()> queue_depth, std::function<int()> active) {
  absl::MutexLock lock(&impl_->mu);
  impl_->queue_depth_fn = std::move(queue_depth);
  impl_->active_fn = std::move(active);
}

void ServerMetrics::SetSchedulerHealth(std::function<double()> busy_seconds, std::function<bool()> stalled) {
  absl::MutexLock lock(&impl_->mu);
  impl_->busy_seconds_fn = std::move(busy_seconds);
  impl_->stalled_fn = std::move(stalled);
}

uint64_t ServerMetrics::requests(absl::string_view rpc) const { return CounterValue(impl_->requests, RpcLabel(rpc)); }

uint64_t ServerMetrics::errors(absl::string_view rpc, absl::string_view code) const {
  return CounterValue(impl_->errors, {{"rpc", std::string(rpc)}, {"code", std::string(code)}});
}

uint64_t ServerMetrics::previews_dropped(absl::string_view rpc) const {
  return CounterValue(impl_->previews_dropped, RpcLabel(rpc));
}

uint64_t ServerMetrics::unread_cancels(absl::string_view rpc) const {
  return CounterValue(impl_->unread_cancels, RpcLabel(rpc));
}

uint64_t ServerMetrics::passes() const { return static_cast<uint64_t>(impl_->passes.Value()); }

uint64_t ServerMetrics::watchdog_trips() const { return static_cast<uint64_t>(impl_->watchdog_trips.Value()); }

std::string ServerMetrics::Render() const {
  absl::MutexLock lock(&impl_->mu);
  impl_->queue_depth.Set(impl_->queue_depth_fn ? impl_->queue_depth_fn() : 0);
  impl_->active.Set(impl_->active_fn ? impl_->active_fn() : 0);
  const double busy = impl_->busy_seconds_fn ? impl_->busy_seconds_fn() : 0;
  impl_->busy_seconds.Set(std::isfinite(busy) && busy > 0 ? busy : 0);
  impl_->stalled.Set(impl_->stalled_fn && impl_->stalled_fn() ? 1 : 0);
  return prometheus::TextSerializer().Serialize(impl_->registry.Collect());
}

// ---------------------------------------------------------------------------------------

struct MetricsHttpServer::Impl {
  explicit Impl(Handlers h) : handlers(std::move(h)) {}

  const Handlers handlers;
  int port = 0;
  absl::Mutex mu;
  MHD_Daemon* daemon ABSL_GUARDED_BY(mu) = nullptr;
};

namespace {

constexpr char kMetricsType[] = "text/plain; version=0.0.4; charset=utf-8";
constexpr char kTextType[] = "text/plain; charset=utf-8";

MHD_Result Respond(MHD_Connection* connection, unsigned int code, const char* type, const std::string& body,
                   bool allow_get = false) {
  MHD_Response* response =
      MHD_create_response_from_buffer(body.size(), const_cast<char*>(body.data()), MHD_RESPMEM_MUST_COPY);
  if (response == nullptr) return MHD_NO;  // out of memory: MHD closes the connection
  MHD_add_response_header(response, MHD_HTTP_HEADER_CONTENT_TYPE, type);
  // One request per connection: scrapers reconnect, and nothing lingers between scrapes.
  MHD_add_response_header(response, MHD_HTTP_HEADER_CONNECTION, "close");
  if (allow_get) MHD_add_response_header(response, MHD_HTTP_HEADER_ALLOW, "GET");
  const MHD_Result result = MHD_queue_response(connection, code, response);
  MHD_destroy_response(response);
  return result;
}

// Called by MHD once the request headers are in (and again per body chunk, which never
// happens: every request is answered on the first call, and MHD discards any body and
// closes the connection).
MHD_Result Answer(void* cls, MHD_Connection* connection, const char* url, const char* method, const char* version,
                  const char* upload_data, size_t* upload_data_size, void** request_state) {
  const MetricsHttpServer::Handlers& handlers = *static_cast<const MetricsHttpServer::Handlers*>(cls);
  const std::string path = url == nullptr ? "" : url;  // MHD has already cut the query string
  if (path != "/metrics" && path != "/healthz") return Respond(connection, MHD_HTTP_NOT_FOUND, kTextType,
                                                              "not found; try GET /metrics or GET /healthz\n");
  if (method == nullptr || std::strcmp(method, MHD_HTTP_METHOD_GET) != 0)
    return Respond(connection, MHD_HTTP_METHOD_NOT_ALLOWED, kTextType, "method not allowed; use GET\n",
                   /*allow_get=*/true);
  // The handlers are ours, but an exception must not unwind through MHD's C frames.
  try {
    if (path == "/metrics")
      return Respond(connection, MHD_HTTP_OK, kMetricsType, handlers.metrics ? handlers.metrics() : std::string());
    const absl::Status health = handlers.health ? handlers.health() : absl::OkStatus();
    if (health.ok()) return Respond(connection, MHD_HTTP_OK, kTextType, "ok\n");
    const std::string why =
        health.message().empty() ? absl::StatusCodeToString(health.code()) : std::string(health.message());
    return Respond(connection, MHD_HTTP_SERVICE_UNAVAILABLE, kTextType, absl::StrCat(why, "\n"));
  } catch (const std::exception& e) {
    return Respond(connection, MHD_HTTP_INTERNAL_SERVER_ERROR, kTextType, absl::StrCat("internal error: ", e.what(), "\n"));
  } catch (...) {
    return Respond(connection, MHD_HTTP_INTERNAL_SERVER_ERROR, kTextType, "internal error\n");
  }
}

}  // namespace

absl::StatusOr<std::unique_ptr<MetricsHttpServer>> MetricsHttpServer::Start(const std::string& host, int port,
                                                                             Handlers handlers,
                                                                             const MetricsHttpOptions& options) {
  if (port < 0 || port > 65535) return absl::InvalidArgumentError(absl::StrCat("metrics port: ", port, " out of range"));
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<uint16_t>(port));
  if (inet_pton(AF_INET, host.c_str(), &addr.sin_addr) != 1)
    return absl::InvalidArgumentError(absl::StrCat("metrics host: '", host, "' is not an IPv4 address"));
  if (options.max_connections < 1)
    return absl::InvalidArgumentError(
        absl::StrCat("metrics max_connections: ", options.max_connections, " (must be at least 1)"));
  if (options.connection_timeout <= absl::ZeroDuration())
    return absl::InvalidArgumentError(
        absl::StrCat("metrics connection_timeout: ", absl::FormatDuration(options.connection_timeout),
                     " (must be positive)"));
  const double timeout_s = std::ceil(absl::ToDoubleSeconds(options.connection_timeout));
  const unsigned int timeout = timeout_s > 86400 ? 86400u : static_cast<unsigned int>(timeout_s);

  auto impl = std::make_unique<Impl>(std::move(handlers));
  errno = 0;
  MHD_Daemon* daemon = MHD_start_daemon(
      // One internal thread with an event loop (epoll on Linux) for every connection.
      MHD_USE_AUTO | MHD_USE_INTERNAL_POLLING_THREAD, static_cast<uint16_t>(port),
      /*apc=*/nullptr, /*apc_cls=*/nullptr, &Answer, const_cast<Handlers*>(&impl->handlers),
      MHD_OPTION_SOCK_ADDR, reinterpret_cast<const sockaddr*>(&addr),
      MHD_OPTION_CONNECTION_TIMEOUT, timeout,
      MHD_OPTION_CONNECTION_LIMIT, static_cast<unsigned int>(options.max_connections),
      // Requests are one line and a few headers; a client sending more gets 431.
      MHD_OPTION_CONNECTION_MEMORY_LIMIT, static_cast<size_t>(16 * 1024),
      MHD_OPTION_END);
  if (daemon == nullptr) {
    const int err = errno;
    return absl::UnavailableError(absl::StrCat("metrics: cannot listen on ", host, ":", port,
                                               err != 0 ? absl::StrCat(": ", std::strerror(err)) : std::string()));
  }
  const MHD_DaemonInfo* info = MHD_get_daemon_info(daemon, MHD_DAEMON_INFO_BIND_PORT);
  impl->port = info != nullptr && info->port != 0 ? info->port : port;
  {
    absl::MutexLock lock(&impl->mu);
    impl->daemon = daemon;
  }
  return std::unique_ptr<MetricsHttpServer>(new MetricsHttpServer(std::move(impl)));
}

MetricsHttpServer::MetricsHttpServer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

MetricsHttpServer::~MetricsHttpServer() { Stop(); }

int MetricsHttpServer::port() const { return impl_->port; }

void MetricsHttpServer::Stop() {
  // Held while stopping, so a concurrent Stop returns only once the daemon is gone.
  absl::MutexLock lock(&impl_->mu);
  if (impl_->daemon == nullptr) return;
  // Joins the polling thread and closes the listening socket and every connection.
  MHD_stop_daemon(impl_->daemon);
  impl_->daemon = nullptr;
}

}  // namespace walkgen
