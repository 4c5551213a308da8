#include "bench/scrape.h"

#include <netdb.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <cerrno>
#include <cstring>
#include <limits>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"

namespace walkgen {
namespace {

// Closes the descriptor on every return path.
struct Fd {
  int fd = -1;
  ~Fd() {
    if (fd >= 0) close(fd);
  }
};

}  // namespace

absl::StatusOr<std::string> FetchMetrics(const std::string& host_port, double timeout_s) {
  const size_t colon = host_port.rfind(':');
  if (colon == std::string::npos || colon == 0 || colon + 1 == host_port.size())
    return absl::InvalidArgumentError(absl::StrCat("metrics: expected host:port, got \"", host_port, "\""));
  const std::string host = host_port.substr(0, colon), port = host_port.substr(colon + 1);
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  addrinfo* res = nullptr;
  if (int rc = getaddrinfo(host.c_str(), port.c_str(), &hints, &res); rc != 0)
    return absl::UnavailableError(absl::StrCat("metrics: cannot resolve ", host_port, ": ", gai_strerror(rc)));
  Fd sock;
  int err = 0;
  for (addrinfo* a = res; a != nullptr; a = a->ai_next) {
    sock.fd = socket(a->ai_family, a->ai_socktype, a->ai_protocol);
    if (sock.fd < 0) continue;
    if (connect(sock.fd, a->ai_addr, a->ai_addrlen) == 0) break;
    err = errno;
    close(sock.fd);
    sock.fd = -1;
  }
  freeaddrinfo(res);
  if (sock.fd < 0) return absl::UnavailableError(absl::StrCat("metrics: cannot connect to ", host_port, ": ", strerror(err)));

  const std::string request = absl::StrCat("GET /metrics HTTP/1.1\r\nHost: ", host_port, "\r\nConnection: close\r\n\r\n");
  if (send(sock.fd, request.data(), request.size(), MSG_NOSIGNAL) != static_cast<ssize_t>(request.size()))
    return absl::UnavailableError(absl::StrCat("metrics: cannot send to ", host_port));
  std::string response;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  char buf[8192];
  while (true) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) return absl::UnavailableError(absl::StrCat("metrics: no complete answer from ", host_port));
    pollfd p{sock.fd, POLLIN, 0};
    if (poll(&p, 1, static_cast<int>(left.count())) <= 0) continue;
    const ssize_t got = recv(sock.fd, buf, sizeof(buf), 0);
    if (got < 0) return absl::UnavailableError(absl::StrCat("metrics: read from ", host_port, " failed: ", strerror(errno)));
    if (got == 0) break;
    response.append(buf, got);
  }
  const size_t body = response.find("\r\n\r\n");
  if (body == std::string::npos || !absl::StartsWith(response, "HTTP/1.") || response.find(" 200 ") > response.find("\r\n"))
    return absl::UnavailableError(
        absl::StrCat("metrics: ", host_port, " answered \"", response.substr(0, response.find("\r\n")), "\""));
  return response.substr(body + 4);
}

absl::StatusOr<double> MetricValue(absl::string_view text, absl::string_view name) {
  for (absl::string_view line : absl::StrSplit(text, '\n')) {
    if (!absl::ConsumePrefix(&line, name) || line.empty() || line[0] != ' ') continue;
    line = absl::StripAsciiWhitespace(line);
    // An optional timestamp may follow the value.
    absl::string_view value = line.substr(0, line.find(' '));
    double v = 0;
    if (value == "+Inf") return std::numeric_limits<double>::infinity();
    if (!absl::SimpleAtod(value, &v))
      return absl::InvalidArgumentError(absl::StrCat("metrics: ", name, " has value \"", value, "\""));
    return v;
  }
  return absl::NotFoundError(absl::StrCat("metrics: no sample named ", name));
}

absl::StatusOr<PassCounters> ReadPassCounters(absl::string_view text) {
  PassCounters c;
  for (auto [name, out] : {std::pair<const char*, double*>{"walkgen_batch_size_count", &c.passes},
                           {"walkgen_batch_size_sum", &c.jobs},
                           {"walkgen_pass_latency_seconds_sum", &c.seconds}}) {
    absl::StatusOr<double> v = MetricValue(text, name);
    if (!v.ok()) return v.status();
    *out = *v;
  }
  absl::StatusOr<double> callbacks = MetricValue(text, "walkgen_pass_callbacks_seconds_sum");
  c.callback_seconds = callbacks.ok() ? *callbacks : std::nan("");
  return c;
}

}  // namespace walkgen
