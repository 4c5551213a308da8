#include "server/metrics.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace walkgen {
namespace {

std::string FormatDouble(double v) { return absl::StrFormat("%.9g", v); }

void Family(absl::string_view name, absl::string_view type, absl::string_view help, std::string* out) {
  absl::StrAppend(out, "# HELP ", name, " ", help, "\n# TYPE ", name, " ", type, "\n");
}

// Label values come from our own code (rpc and code names) but escape anyway.
std::string Escape(absl::string_view v) {
  std::string s;
  for (char c : v) {
    if (c == '\\' || c == '"') s.push_back('\\');
    if (c == '\n') {
      s += "\\n";
      continue;
    }
    s.push_back(c);
  }
  return s;
}

std::vector<double> LatencyBounds() {
  return {0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60};
}

}  // namespace

Histogram::Histogram(std::vector<double> bounds) : bounds_(std::move(bounds)), counts_(bounds_.size() + 1, 0) {}

void Histogram::Observe(double value) {
  size_t i = 0;
  while (i < bounds_.size() && value > bounds_[i]) ++i;
  absl::MutexLock lock(&mu_);
  ++counts_[i];
  sum_ += value;
  ++count_;
}

uint64_t Histogram::count() const {
  absl::MutexLock lock(&mu_);
  return count_;
}

void Histogram::Render(absl::string_view name, absl::string_view labels, std::string* out) const {
  absl::MutexLock lock(&mu_);
  const std::string sep = labels.empty() ? "" : ",";
  uint64_t cumulative = 0;
  for (size_t i = 0; i <= bounds_.size(); ++i) {
    cumulative += counts_[i];
    const std::string le = i < bounds_.size() ? FormatDouble(bounds_[i]) : "+Inf";
    absl::StrAppend(out, name, "_bucket{", labels, sep, "le=\"", le, "\"} ", cumulative, "\n");
  }
  const std::string braces = labels.empty() ? "" : absl::StrCat("{", labels, "}");
  absl::StrAppend(out, name, "_sum", braces, " ", FormatDouble(sum_), "\n");
  absl::StrAppend(out, name, "_count", braces, " ", count_, "\n");
}

ServerMetrics::ServerMetrics()
    : batch_size_({1, 2, 4, 8, 16, 32, 64, 128}), pass_latency_(LatencyBounds()) {}

void ServerMetrics::CountRequest(absl::string_view rpc) {
  absl::MutexLock lock(&mu_);
  ++requests_[std::string(rpc)];
}

void ServerMetrics::CountError(absl::string_view rpc, absl::string_view code) {
  absl::MutexLock lock(&mu_);
  ++errors_[{std::string(rpc), std::string(code)}];
}

void ServerMetrics::ObserveRequestLatency(absl::string_view rpc, absl::Duration latency) {
  Histogram* h;
  {
    absl::MutexLock lock(&mu_);
    auto& slot = request_latency_[std::string(rpc)];
    if (!slot) slot = std::make_unique<Histogram>(LatencyBounds());
    h = slot.get();  // never erased, so the pointer outlives the lock
  }
  h->Observe(absl::ToDoubleSeconds(latency));
}

void ServerMetrics::ObservePass(int batch_size, absl::Duration latency) {
  passes_.fetch_add(1, std::memory_order_relaxed);
  batch_size_.Observe(batch_size);
  pass_latency_.Observe(absl::ToDoubleSeconds(latency));
}

void ServerMetrics::CountFramesGenerated(int frames) { frames_.fetch_add(frames, std::memory_order_relaxed); }

void ServerMetrics::SetGauges(std::function<int()> queue_depth, std::function<int()> active) {
  absl::MutexLock lock(&mu_);
  queue_depth_ = std::move(queue_depth);
  active_ = std::move(active);
}

uint64_t ServerMetrics::requests(absl::string_view rpc) const {
  absl::MutexLock lock(&mu_);
  auto it = requests_.find(std::string(rpc));
  return it == requests_.end() ? 0 : it->second;
}

uint64_t ServerMetrics::errors(absl::string_view rpc, absl::string_view code) const {
  absl::MutexLock lock(&mu_);
  auto it = errors_.find({std::string(rpc), std::string(code)});
  return it == errors_.end() ? 0 : it->second;
}

uint64_t ServerMetrics::passes() const { return passes_.load(); }

std::string ServerMetrics::Render() const {
  std::string out;
  absl::MutexLock lock(&mu_);
  Family("walkgen_requests_total", "counter", "Calls received, by RPC.", &out);
  for (const auto& [rpc, n] : requests_) absl::StrAppend(&out, "walkgen_requests_total{rpc=\"", Escape(rpc), "\"} ", n, "\n");
  Family("walkgen_errors_total", "counter", "Calls that ended with a non-OK gRPC status, by RPC and code.", &out);
  for (const auto& [key, n] : errors_)
    absl::StrAppend(&out, "walkgen_errors_total{rpc=\"", Escape(key.first), "\",code=\"", Escape(key.second), "\"} ", n,
                    "\n");
  Family("walkgen_queue_depth", "gauge", "Requests waiting for a batch slot.", &out);
  absl::StrAppend(&out, "walkgen_queue_depth ", queue_depth_ ? queue_depth_() : 0, "\n");
  Family("walkgen_active_requests", "gauge", "Requests in the batch being denoised.", &out);
  absl::StrAppend(&out, "walkgen_active_requests ", active_ ? active_() : 0, "\n");
  Family("walkgen_passes_total", "counter", "Denoiser passes run.", &out);
  absl::StrAppend(&out, "walkgen_passes_total ", passes_.load(), "\n");
  Family("walkgen_frames_generated_total", "counter", "Frames in final motions sent.", &out);
  absl::StrAppend(&out, "walkgen_frames_generated_total ", frames_.load(), "\n");
  Family("walkgen_batch_size", "histogram", "Jobs per denoiser pass.", &out);
  batch_size_.Render("walkgen_batch_size", "", &out);
  Family("walkgen_pass_latency_seconds", "histogram", "Wall time of one denoiser pass.", &out);
  pass_latency_.Render("walkgen_pass_latency_seconds", "", &out);
  Family("walkgen_request_latency_seconds", "histogram", "Call start to final message, OK calls, by RPC.", &out);
  for (const auto& [rpc, h] : request_latency_)
    h->Render("walkgen_request_latency_seconds", absl::StrCat("rpc=\"", Escape(rpc), "\""), &out);
  return out;
}

// ---------------------------------------------------------------------------------------

absl::StatusOr<std::unique_ptr<MetricsHttpServer>> MetricsHttpServer::Start(const std::string& host, int port,
                                                                             Handlers handlers) {
  if (port < 0 || port > 65535) return absl::InvalidArgumentError(absl::StrCat("metrics port: ", port, " out of range"));
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<uint16_t>(port));
  if (inet_pton(AF_INET, host.c_str(), &addr.sin_addr) != 1)
    return absl::InvalidArgumentError(absl::StrCat("metrics host: '", host, "' is not an IPv4 address"));
  const int fd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd < 0) return absl::InternalError(absl::StrCat("metrics: socket: ", std::strerror(errno)));
  const int one = 1;
  setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof(one));
  if (bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) != 0 || listen(fd, 16) != 0) {
    const int err = errno;
    close(fd);
    return absl::UnavailableError(absl::StrCat("metrics: cannot listen on ", host, ":", port, ": ", std::strerror(err)));
  }
  socklen_t len = sizeof(addr);
  getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len);
  int pipe_fds[2];
  if (pipe2(pipe_fds, O_CLOEXEC) != 0) {
    close(fd);
    return absl::InternalError(absl::StrCat("metrics: pipe: ", std::strerror(errno)));
  }
  return std::unique_ptr<MetricsHttpServer>(
      new MetricsHttpServer(fd, pipe_fds[0], pipe_fds[1], ntohs(addr.sin_port), std::move(handlers)));
}

MetricsHttpServer::MetricsHttpServer(int listen_fd, int wake_read, int wake_write, int port, Handlers handlers)
    : listen_fd_(listen_fd), wake_read_(wake_read), wake_write_(wake_write), port_(port),
      handlers_(std::move(handlers)), thread_([this] { Loop(); }) {}

MetricsHttpServer::~MetricsHttpServer() {
  Stop();
  close(wake_read_);
  close(wake_write_);
}

void MetricsHttpServer::Stop() {
  if (stopped_.exchange(true)) return;
  const char b = 1;
  (void)!write(wake_write_, &b, 1);
  if (thread_.joinable()) thread_.join();
  // Closed here, not in the destructor, so clients see a refused connection at once
  // rather than a connection nobody serves.
  close(listen_fd_);
}

void MetricsHttpServer::Loop() {
  while (!stopped_.load()) {
    pollfd fds[2] = {{listen_fd_, POLLIN, 0}, {wake_read_, POLLIN, 0}};
    if (poll(fds, 2, -1) < 0) {
      if (errno == EINTR) continue;
      return;
    }
    if (fds[1].revents != 0) return;
    if (fds[0].revents & POLLIN) {
      const int conn = accept4(listen_fd_, nullptr, nullptr, SOCK_CLOEXEC);
      if (conn < 0) continue;
      HandleConnection(conn);
      close(conn);
    }
  }
}

void MetricsHttpServer::HandleConnection(int fd) {
  constexpr size_t kMaxRequest = 8192;
  timeval tv{2, 0};
  setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof(tv));
  setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &tv, sizeof(tv));
  std::string request;
  char buf[1024];
  bool complete = false;
  while (request.size() <= kMaxRequest) {
    const ssize_t n = recv(fd, buf, sizeof(buf), 0);
    if (n <= 0) break;
    request.append(buf, static_cast<size_t>(n));
    if (request.find("\r\n\r\n") != std::string::npos || request.find("\n\n") != std::string::npos) {
      complete = true;
      break;
    }
  }

  int code = 200;
  std::string body;
  std::string type = "text/plain; charset=utf-8";
  const size_t line_end = request.find_first_of("\r\n");
  const std::string line = request.substr(0, line_end);
  const size_t sp1 = line.find(' ');
  const size_t sp2 = sp1 == std::string::npos ? std::string::npos : line.find(' ', sp1 + 1);
  if (!complete || sp2 == std::string::npos || line.compare(sp2 + 1, 5, "HTTP/") != 0) {
    code = 400;
    body = "bad request\n";
  } else {
    const std::string method = line.substr(0, sp1);
    std::string path = line.substr(sp1 + 1, sp2 - sp1 - 1);
    path = path.substr(0, path.find('?'));
    if (method != "GET" || (path != "/metrics" && path != "/healthz")) {
      code = 404;
      body = "not found; try GET /metrics\n";
    } else if (path == "/metrics") {
      type = "text/plain; version=0.0.4; charset=utf-8";
      body = handlers_.metrics ? handlers_.metrics() : "";
    } else if (!handlers_.ready || handlers_.ready()) {
      body = "ok\n";
    } else {
      code = 503;
      body = "not serving\n";
    }
  }
  const char* reason = code == 200 ? "OK" : code == 400 ? "Bad Request" : code == 404 ? "Not Found" : "Service Unavailable";
  std::string response = absl::StrCat("HTTP/1.1 ", code, " ", reason, "\r\nContent-Type: ", type,
                                      "\r\nContent-Length: ", body.size(), "\r\nConnection: close\r\n\r\n", body);
  size_t sent = 0;
  while (sent < response.size()) {
    const ssize_t n = send(fd, response.data() + sent, response.size() - sent, MSG_NOSIGNAL);
    if (n <= 0) break;
    sent += static_cast<size_t>(n);
  }
  // Closing with unread input makes the kernel send a reset, which can destroy the
  // response before the client reads it (an oversized request): half-close, then
  // discard a bounded amount of what the client still sends.
  shutdown(fd, SHUT_WR);
  timeval drain{0, 200000};
  setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &drain, sizeof(drain));
  for (size_t discarded = 0; discarded < (1u << 20);) {
    const ssize_t n = recv(fd, buf, sizeof(buf), 0);
    if (n <= 0) break;
    discarded += static_cast<size_t>(n);
  }
}

}  // namespace walkgen
