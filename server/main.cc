// walkgen-server: serves the walkgen.v1.WalkGen gRPC API. Flags only; everything else
// lives in the walkgen::service library (server/server.h).
#include <fcntl.h>
#include <signal.h>
#include <unistd.h>

#include <cerrno>

#include <cstdio>
#include <cstdlib>
#include <memory>
#include <string>
#include <thread>
#include <tuple>
#include <utility>
#include <vector>

#include "absl/flags/flag.h"
#include "base/flags.h"
#include "base/malloc_name.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "server/server.h"
#include "spdlog/spdlog.h"

ABSL_FLAG(std::string, listen, "0.0.0.0:50051", "gRPC listen address (host:port; port 0 picks one)");
ABSL_FLAG(std::string, model, "models/walkgen.pt", "model file (the shipped model by default)");
ABSL_FLAG(std::string, fast_model, "auto",
          "few-step student for SAMPLER_FAST: a file, \"auto\" (walkgen-fast.pt next to --model, if there) "
          "or \"none\"");
ABSL_FLAG(std::string, default_sampler, "",
          "what every request that names no sampler gets: ddpm, ddim or fast (empty: the model's rule, with the "
          "few-step student fast for a fresh walk and a transfer at strength 1, ddim for a continued walk and a "
          "transfer below strength 1; without it ddim)");
ABSL_FLAG(int, metrics_port, 9090, "Prometheus /metrics and /healthz HTTP port; -1 disables, 0 picks one");
ABSL_FLAG(std::string, metrics_host, "0.0.0.0",
          "IPv4 address the metrics endpoint binds (127.0.0.1 keeps it off the network; 0.0.0.0 for a scraper "
          "on another host, as in Kubernetes)");
ABSL_FLAG(double, unread_timeout_s, 30, "cancel a call whose client has not read a message for this long");
ABSL_FLAG(double, stall_timeout_s, 30,
          "watchdog: a denoising pass running longer than this marks the replica unhealthy and fails its calls");
ABSL_FLAG(int, max_batch, 16, "requests per denoiser pass");
ABSL_FLAG(int, max_queue, 256, "requests waiting for a slot before RESOURCE_EXHAUSTED");
ABSL_FLAG(int, max_wait_ms, static_cast<int>(absl::ToInt64Milliseconds(walkgen::BatchScheduler::Options{}.max_wait)),
          "how long a lone request waits for company before its first pass (0: none; requests join between "
          "passes anyway)");
ABSL_FLAG(bool, finals_thread, walkgen::BatchScheduler::Options{}.finals_thread,
          "decode and send finished walks on a second thread, so the next denoiser pass need not wait for them");
ABSL_FLAG(int, max_network_skips, walkgen::BatchScheduler::Options{}.max_network_skips,
          "passes a job may wait while another network's jobs (the few-step student's first steps, or the "
          "model's) are stepped, so that each pass runs one forward; 0: every job every pass");
ABSL_FLAG(bool, parallel_decode, true, "decode a pass's walks on the LibTorch threads, which idle between passes");
ABSL_FLAG(int, threads, walkgen::ServerOptions{}.threads,
          "compute threads (0: one per hardware thread), shared out between the --lanes: each lane's passes run on "
          "threads / lanes of them");
ABSL_FLAG(int, lanes, walkgen::ServerOptions{}.batching.lanes,
          "denoiser passes that run at once, each on its own thread with its own requests (up to --max_batch each)");
ABSL_FLAG(std::string, precision, "auto", walkgen::kPrecisionFlagHelp);
ABSL_FLAG(std::string, tls_cert, "", "PEM certificate chain; with --tls_key enables TLS");
ABSL_FLAG(std::string, tls_key, "", "PEM private key");
ABSL_FLAG(double, grace_s, 10, "on SIGTERM/SIGINT, seconds in-flight streams get to finish");
ABSL_FLAG(int64_t, max_bvh_bytes, 4 << 20, "largest Transfer input BVH");
ABSL_FLAG(std::string, warm_frames, "120",
          "walk lengths in frames (comma-separated; empty for none) whose passes are made at start, for every "
          "batch size up to --max_batch (at most 32), before health says SERVING: the first requests then pay no "
          "kernel set-up");
ABSL_FLAG(std::string, log_level, "info", "trace, debug, info, warn, error, critical or off");

namespace {

absl::Mutex g_mu;
walkgen::WalkGenServer* g_server ABSL_GUARDED_BY(g_mu) = nullptr;
std::thread g_shutdown ABSL_GUARDED_BY(g_mu);

int g_signal_pipe[2] = {-1, -1};
absl::Duration g_shutdown_bound = absl::Seconds(60);  // grace + stall timeout + a margin; set in main

// Libraries start threads before main (OpenBLAS, for one), so blocking signals cannot
// steer them to one thread; a handler that only writes to a pipe works on any thread.
extern "C" void OnSignal(int sig) {
  const unsigned char b = static_cast<unsigned char>(sig);
  (void)!write(g_signal_pipe[1], &b, 1);
}

void SignalLoop() {
  for (;;) {
    unsigned char b = 0;
    const ssize_t n = read(g_signal_pipe[0], &b, 1);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return;
    const int sig = b;
    absl::MutexLock lock(&g_mu);
    if (g_server == nullptr) {
      std::fprintf(stderr, "walkgen-server: signal %d while not serving; exiting\n", sig);
      std::_Exit(0);
    }
    if (g_shutdown.joinable()) {
      spdlog::warn("second signal: exiting without waiting for in-flight calls");
      std::_Exit(1);
    }
    spdlog::info("signal {}: graceful shutdown", sig);
    walkgen::WalkGenServer* server = g_server;
    g_shutdown = std::thread([server] { server->Shutdown(); });
    // A stuck scheduler thread cannot be joined; do not let it hold the process for ever.
    const absl::Duration bound = g_shutdown_bound;
    std::thread([bound] {
      absl::SleepFor(bound);
      spdlog::error("shutdown did not complete within {}; exiting", absl::FormatDuration(bound));
      std::_Exit(1);
    }).detach();
  }
}

}  // namespace

int main(int argc, char** argv) {
  walkgen::InitFlagsUsage("walkgen-server: styled walking motion synthesis over gRPC");
  absl::ParseCommandLine(argc, argv);

  const spdlog::level::level_enum level = spdlog::level::from_str(absl::GetFlag(FLAGS_log_level));
  if (level == spdlog::level::off && absl::GetFlag(FLAGS_log_level) != "off") {
    std::fprintf(stderr, "walkgen-server: --log_level: unknown level '%s'\n", absl::GetFlag(FLAGS_log_level).c_str());
    return 1;
  }
  spdlog::set_level(level);
  spdlog::info("walkgen-server starting; malloc: {}", walkgen::MallocName());

  if (pipe2(g_signal_pipe, O_CLOEXEC) != 0) {
    std::perror("walkgen-server: pipe");
    return 1;
  }
  struct sigaction sa {};
  sa.sa_handler = OnSignal;
  sigemptyset(&sa.sa_mask);
  sa.sa_flags = SA_RESTART;
  sigaction(SIGINT, &sa, nullptr);
  sigaction(SIGTERM, &sa, nullptr);
  std::thread(SignalLoop).detach();

  walkgen::ServerOptions options;
  options.listen = absl::GetFlag(FLAGS_listen);
  options.model_path = absl::GetFlag(FLAGS_model);
  options.student_path = walkgen::ResolveStudentPath(absl::GetFlag(FLAGS_fast_model), options.model_path);
  if (const std::string name = absl::GetFlag(FLAGS_default_sampler); !name.empty()) {
    walkgen::SamplerKind kind;
    if (!walkgen::ParseSamplerName(name, &kind)) {
      std::fprintf(stderr, "walkgen-server: --default_sampler: must be ddpm, ddim or fast (or empty), got '%s'\n",
                   name.c_str());
      return 1;
    }
    options.default_sampler = kind;
  }
  options.metrics_port = absl::GetFlag(FLAGS_metrics_port);
  options.batching.max_batch = absl::GetFlag(FLAGS_max_batch);
  options.batching.max_queue = absl::GetFlag(FLAGS_max_queue);
  options.batching.max_wait = absl::Milliseconds(absl::GetFlag(FLAGS_max_wait_ms));
  options.batching.finals_thread = absl::GetFlag(FLAGS_finals_thread);
  options.batching.max_network_skips = absl::GetFlag(FLAGS_max_network_skips);
  if (options.batching.max_network_skips < 0 ||  // before the model loads, as --precision
      options.batching.max_network_skips > walkgen::BatchScheduler::Options::kMaxNetworkSkips) {
    std::fprintf(stderr, "walkgen-server: --max_network_skips: must be in [0, %d], got %d\n",
                 walkgen::BatchScheduler::Options::kMaxNetworkSkips, options.batching.max_network_skips);
    return 1;
  }
  options.batching.lanes = absl::GetFlag(FLAGS_lanes);
  if (options.batching.lanes < 1 || options.batching.lanes > walkgen::BatchScheduler::Options::kMaxLanes) {
    std::fprintf(stderr, "walkgen-server: --lanes: must be in [1, %d], got %d\n",
                 walkgen::BatchScheduler::Options::kMaxLanes, options.batching.lanes);
    return 1;
  }
  options.parallel_decode = absl::GetFlag(FLAGS_parallel_decode);
  options.threads = absl::GetFlag(FLAGS_threads);
  if (absl::StatusOr<walkgen::ConvPrecision> p = walkgen::ParseConvPrecision(absl::GetFlag(FLAGS_precision), "--precision");
      p.ok()) {
    options.precision = *p;
  } else {
    std::fprintf(stderr, "walkgen-server: %s\n", std::string(p.status().message()).c_str());
    return 1;
  }
  options.tls_cert_path = absl::GetFlag(FLAGS_tls_cert);
  options.tls_key_path = absl::GetFlag(FLAGS_tls_key);
  options.grace = absl::Seconds(absl::GetFlag(FLAGS_grace_s));
  options.metrics_host = absl::GetFlag(FLAGS_metrics_host);
  for (const auto& [name, value, min] : {std::tuple<const char*, double, double>{"unread_timeout_s", absl::GetFlag(FLAGS_unread_timeout_s), 1e-3},
                                         {"stall_timeout_s", absl::GetFlag(FLAGS_stall_timeout_s), 1e-3},
                                         {"grace_s", absl::GetFlag(FLAGS_grace_s), 0}}) {
    if (!(value >= min) || value > 86400) {
      std::fprintf(stderr, "walkgen-server: --%s must be in [%g, 86400] seconds, got %g\n", name, min, value);
      return 1;
    }
  }
  options.unread_timeout = absl::Seconds(absl::GetFlag(FLAGS_unread_timeout_s));
  options.stall_timeout = absl::Seconds(absl::GetFlag(FLAGS_stall_timeout_s));
  g_shutdown_bound = options.grace + options.stall_timeout + absl::Seconds(5);
  if (absl::GetFlag(FLAGS_max_bvh_bytes) <= 0) {
    std::fprintf(stderr, "walkgen-server: --max_bvh_bytes must be positive\n");
    return 1;
  }
  options.limits.max_bvh_bytes = static_cast<size_t>(absl::GetFlag(FLAGS_max_bvh_bytes));
  if (absl::StatusOr<std::vector<int>> warm =
          walkgen::ParseIntList("warm_frames", absl::GetFlag(FLAGS_warm_frames), 1, /*allow_empty=*/true);
      warm.ok()) {
    options.warm_frames = *std::move(warm);
  } else {
    std::fprintf(stderr, "walkgen-server: %s\n", std::string(warm.status().message()).c_str());
    return 1;
  }

  absl::StatusOr<std::unique_ptr<walkgen::WalkGenServer>> server = walkgen::WalkGenServer::Start(options);
  if (!server.ok()) {
    std::fprintf(stderr, "walkgen-server: cannot start: %s\n", std::string(server.status().message()).c_str());
    if (server.status().code() == absl::StatusCode::kNotFound)
      std::fprintf(stderr, "walkgen-server: (model '%s'; pass --model=PATH)\n", options.model_path.c_str());
    return 1;
  }
  {
    // Start-up may have replaced our handlers (LibTorch installs its own for some
    // signals); take them back now that the server is up.
    struct sigaction current {};
    sigaction(SIGTERM, nullptr, &current);
    if (current.sa_handler != OnSignal) spdlog::debug("SIGTERM handler was replaced during start-up; restoring");
    sigaction(SIGINT, &sa, nullptr);
    sigaction(SIGTERM, &sa, nullptr);
    absl::MutexLock lock(&g_mu);
    g_server = server->get();
  }
  (*server)->Wait();
  std::thread shutdown;
  {
    absl::MutexLock lock(&g_mu);
    g_server = nullptr;
    shutdown = std::move(g_shutdown);
  }
  if (shutdown.joinable()) shutdown.join();
  server->reset();
  spdlog::info("walkgen-server stopped");
  return 0;
}
