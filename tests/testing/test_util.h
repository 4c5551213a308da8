// Status matchers for GoogleTest (abseil 20220623 has no status_matchers.h), and the
// data-folder lookup that lets data-dependent tests skip with a clear message.
#pragma once

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "gtest/gtest.h"

namespace walkgen::testing {

// Runs `command` through the shell, stderr folded into stdout, and appends what it printed
// to *output. Its exit status, or -1 when it could not start or did not exit normally.
inline int RunCommand(const std::string& command, std::string* output) {
  FILE* pipe = ::popen((command + " 2>&1").c_str(), "r");
  if (pipe == nullptr) return -1;
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof(buf), pipe)) > 0) output->append(buf, n);
  const int status = ::pclose(pipe);
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

inline const absl::Status& GetStatus(const absl::Status& s) { return s; }
template <typename T>
const absl::Status& GetStatus(const absl::StatusOr<T>& s) {
  return s.status();
}

// The dataset folder used by CI; tests call this and GTEST_SKIP when it is empty.
inline std::string DataDir() {
  const char* env = std::getenv("WALKGEN_DATA");
  std::string dir = env ? env : WALKGEN_DATA_DIR;
  std::error_code ec;
  if (!std::filesystem::is_directory(std::filesystem::path(dir) / "dataset-2", ec)) return "";
  return dir;
}

// A fresh folder under /tmp for one test, removed with everything in it at scope exit.
class TempDir {
 public:
  TempDir() {
    char tmpl[] = "/tmp/walkgen_test_XXXXXX";
    const char* made = mkdtemp(tmpl);
    path_ = made != nullptr ? made : "";
  }
  ~TempDir() {
    std::error_code ec;
    if (!path_.empty()) std::filesystem::remove_all(path_, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  std::string operator/(const std::string& name) const { return path_ + "/" + name; }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

// A file's bytes ("" when it cannot be read).
inline std::string ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

// A loopback port that nothing listens on (bound once, then closed), for "server
// unreachable" cases.
inline int ClosedPort() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr));
  socklen_t len = sizeof(addr);
  getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len);
  close(fd);
  return ntohs(addr.sin_port);
}

}  // namespace walkgen::testing

#define EXPECT_OK(expr) EXPECT_TRUE(::walkgen::testing::GetStatus(expr).ok()) << ::walkgen::testing::GetStatus(expr)
#define ASSERT_OK(expr) ASSERT_TRUE(::walkgen::testing::GetStatus(expr).ok()) << ::walkgen::testing::GetStatus(expr)
// Asserts the status code and that the message contains `substr`.
#define EXPECT_STATUS(expr, want_code, substr)                                    \
  do {                                                                            \
    const ::absl::Status _st = ::walkgen::testing::GetStatus(expr);               \
    EXPECT_EQ(_st.code(), want_code) << _st;                                      \
    EXPECT_NE(std::string(_st.message()).find(substr), std::string::npos) << _st; \
  } while (0)

#define SKIP_WITHOUT_DATA()                                                               \
  if (::walkgen::testing::DataDir().empty())                                              \
  GTEST_SKIP() << "dataset not found at " WALKGEN_DATA_DIR                                \
                  " (set WALKGEN_DATA or -DWALKGEN_DATA_DIR); data-dependent test skipped"
