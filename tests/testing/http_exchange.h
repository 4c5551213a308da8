// A raw HTTP exchange with a metrics endpoint, for the server and deployment suites: no
// HTTP client library, so malformed and oversized requests can be sent as they are.
#pragma once

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <string>

namespace walkgen::testing {

// A TCP connection to 127.0.0.1:port that sends nothing (yet): -1 when it cannot connect.
// With `timeout_ms` > 0, sends and receives on it give up after that long without progress
// (set before connecting, so the connect is bounded too). The caller closes it.
inline int ConnectLoopback(int port, int timeout_ms = 0) {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return -1;
  if (timeout_ms > 0) {
    timeval timeout{timeout_ms / 1000, (timeout_ms % 1000) * 1000};
    setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &timeout, sizeof(timeout));
    setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &timeout, sizeof(timeout));
  }
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<uint16_t>(port));
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) != 0) {
    close(fd);
    return -1;
  }
  return fd;
}

// Sends `request` to 127.0.0.1:port as it is and returns everything the server answers
// until it closes the connection, or `timeout_ms` pass without data ("connect failed" when
// nothing listens).
inline std::string HttpExchange(int port, const std::string& request, int timeout_ms) {
  // A server that never answers must not hang the suite.
  const int fd = ConnectLoopback(port, timeout_ms);
  if (fd < 0) return "connect failed";
  size_t sent = 0;
  while (sent < request.size()) {
    const ssize_t n = send(fd, request.data() + sent, request.size() - sent, MSG_NOSIGNAL);
    if (n <= 0) break;
    sent += static_cast<size_t>(n);
  }
  std::string out;
  char buf[4096];
  for (ssize_t n; (n = recv(fd, buf, sizeof(buf), 0)) > 0;) out.append(buf, static_cast<size_t>(n));
  close(fd);
  return out;
}

// The same, waiting at most 5 s for data.
inline std::string HttpExchange(int port, const std::string& request) { return HttpExchange(port, request, 5000); }

inline std::string HttpGet(int port, const std::string& path, int timeout_ms = 5000) {
  return HttpExchange(port, "GET " + path + " HTTP/1.1\r\nHost: localhost\r\n\r\n", timeout_ms);
}

}  // namespace walkgen::testing
