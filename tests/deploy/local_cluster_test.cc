// Integration test of the deployment: deploy/local-cluster.sh starts walkgen-server replicas
// behind nginx (configured from the same deploy/nginx.conf.template as the compose file) on
// loopback, and the walkgen client talks to nginx. Each test starts its own cluster with a
// small random model (no dataset needed) and stops it again.
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <fstream>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/string_view.h"
#include "absl/strings/strip.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "client/client.h"
#include "diffusion/motion_model.h"
#include "gtest/gtest.h"
#include "motion/features.h"
#include "base/status_macros.h"
#include "tests/testing/http_exchange.h"
#include "tests/testing/random_model.h"
#include "tests/testing/skeletons.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

namespace fs = std::filesystem;

const char kScript[] = WALKGEN_SOURCE_DIR "/deploy/local-cluster.sh";

// Runs a shell command, returns its exit status and appends its stdout+stderr to *output.
int Shell(const std::string& command, std::string* output) { return walkgen::testing::RunCommand(command, output); }

bool NginxInstalled() {
  std::string ignored;
  return Shell("command -v nginx || test -x /usr/sbin/nginx", &ignored) == 0;
}

// A small randomly initialised model on the synthetic Bandai-like skeleton: loads and runs
// fast, and is all the load balancer test needs (results only have to be reproducible).
absl::Status WriteRandomModel(const std::string& path) {
  const Skeleton skeleton = testing::BandaiLikeSkeleton();
  ASSIGN_OR_RETURN(FeatureSpec spec, FeatureSpec::ForSkeleton(skeleton));
  const NormStats stats = testing::UnitStats(spec.Dim());
  ModelConfig config = testing::TinyConfig();
  config.diffusion_steps = 8;
  ASSIGN_OR_RETURN(std::unique_ptr<MotionModel> model, MotionModel::CreateRandom(config, skeleton, stats, 7));
  return model->Save(path);
}

std::map<std::string, std::string> ReadEnvFile(const fs::path& path) {
  std::map<std::string, std::string> env;
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line)) {
    const size_t eq = line.find('=');
    if (eq != std::string::npos) env[line.substr(0, eq)] = line.substr(eq + 1);
  }
  return env;
}

std::vector<int> ParseIntList(const std::string& csv) {
  std::vector<int> out;
  for (absl::string_view part : absl::StrSplit(csv, ',', absl::SkipEmpty())) {
    int v = 0;
    if (absl::SimpleAtoi(part, &v)) out.push_back(v);
  }
  return out;
}

// GET http://127.0.0.1:port/path (HTTP/1.0, whole body).
absl::StatusOr<std::string> HttpGet(int port, const std::string& path) {
  const std::string response =
      testing::HttpExchange(port, absl::StrCat("GET ", path, " HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n"));
  if (response == "connect failed") return absl::UnavailableError(absl::StrCat("cannot connect to 127.0.0.1:", port));
  const size_t body = response.find("\r\n\r\n");
  if (response.rfind("HTTP/1.", 0) != 0 || body == std::string::npos)
    return absl::InternalError(absl::StrCat("not an HTTP response from port ", port, ": ", response.substr(0, 80)));
  if (response.find(" 200 ") > response.find("\r\n"))
    return absl::InternalError(absl::StrCat("HTTP error from port ", port, ": ", response.substr(0, response.find("\r\n"))));
  return response.substr(body + 4);
}

// Sum of the walkgen_requests_total samples whose labels mention Synthesize.
absl::StatusOr<double> SynthesizeRequests(int metrics_port) {
  ASSIGN_OR_RETURN(std::string text, HttpGet(metrics_port, "/metrics"));
  double total = 0;
  bool found = false;
  for (absl::string_view line : absl::StrSplit(text, '\n')) {
    if (!absl::ConsumePrefix(&line, "walkgen_requests_total{")) continue;
    const size_t close = line.find('}');
    if (close == absl::string_view::npos || line.substr(0, close).find("Synthesize") == absl::string_view::npos)
      continue;
    double v = 0;
    if (!absl::SimpleAtod(absl::StripAsciiWhitespace(line.substr(close + 1)), &v))
      return absl::InternalError(absl::StrCat("unparsable sample: ", line));
    total += v;
    found = true;
  }
  if (!found) return 0.0;  // no Synthesize call yet: the family has no sample for it
  return total;
}

class LocalClusterTest : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!NginxInstalled()) GTEST_SKIP() << "nginx not installed (scripts/install-deps.sh installs nginx-light)";
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() / absl::StrCat("walkgen-deploy-", getpid(), "-", info->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    model_ = (dir_ / "random.pt").string();
    ASSERT_OK(WriteRandomModel(model_));
  }

  void TearDown() override {
    if (started_) {
      std::string out;
      EXPECT_EQ(Shell(absl::StrCat(kScript, " stop --dir ", (dir_ / "cluster").string()), &out), 0) << out;
    }
    // Logs stay for a failed test (the failure messages name the folder via the script).
    if (!dir_.empty() && !HasFailure()) {
      std::error_code ec;
      fs::remove_all(dir_, ec);
    } else if (!dir_.empty()) {
      std::fprintf(stderr, "cluster logs kept in %s\n", dir_.c_str());
    }
  }

  // Starts the cluster; ASSERT-style failures end the test.
  void StartCluster(int replicas) {
    std::string out;
    const int rc = Shell(absl::StrCat(kScript, " start --replicas ", replicas, " --model ", model_, " --bin ",
                                      WALKGEN_BINARY_DIR, " --dir ", (dir_ / "cluster").string(),
                                      " --threads 1 --grace-s 5 --timeout 120"),
                         &out);
    ASSERT_EQ(rc, 0) << out;
    started_ = true;
    env_ = ReadEnvFile(dir_ / "cluster" / "env");
    ASSERT_TRUE(absl::SimpleAtoi(env_["NGINX_PORT"], &nginx_port_)) << out;
    replica_ports_ = ParseIntList(env_["REPLICA_PORTS"]);
    replica_pids_ = ParseIntList(env_["REPLICA_PIDS"]);
    metrics_ports_ = ParseIntList(env_["METRICS_PORTS"]);
    ASSERT_EQ(replica_ports_.size(), static_cast<size_t>(replicas)) << out;
    ASSERT_EQ(replica_pids_.size(), static_cast<size_t>(replicas)) << out;
    ASSERT_EQ(metrics_ports_.size(), static_cast<size_t>(replicas)) << out;
  }

  static std::unique_ptr<WalkGenClient> Client(int port) {
    WalkGenClient::Options options;
    options.target = absl::StrCat("127.0.0.1:", port);
    options.timeout = absl::Seconds(60);
    options.max_attempts = 5;
    options.initial_backoff = absl::Milliseconds(100);
    absl::StatusOr<std::unique_ptr<WalkGenClient>> client = WalkGenClient::Create(options);
    EXPECT_OK(client);
    return client.ok() ? std::move(*client) : nullptr;
  }

  v1::SynthesizeRequest Request(uint64_t seed) {
    if (content_.empty()) {
      auto client = Client(nginx_port_);
      absl::StatusOr<v1::Catalog> catalog = client->GetCatalog();
      EXPECT_OK(catalog);
      if (catalog.ok() && catalog->contents_size() > 0 && catalog->styles_size() > 1) {
        content_ = catalog->contents(0).name();
        style_ = catalog->styles(1).name();
      }
    }
    v1::SynthesizeRequest request;
    request.set_content(content_);
    request.set_style(style_);
    request.set_seed(seed);
    request.set_frames(32);
    return request;
  }

  fs::path dir_;
  std::string model_;
  bool started_ = false;
  std::map<std::string, std::string> env_;
  int nginx_port_ = 0;
  std::vector<int> replica_ports_, replica_pids_, metrics_ports_;
  std::string content_, style_;
};

TEST_F(LocalClusterTest, ConcurrentCallsThroughNginxReachEveryReplica) {
  ASSERT_NO_FATAL_FAILURE(StartCluster(2));
  std::vector<double> before;
  for (int port : metrics_ports_) {
    absl::StatusOr<double> n = SynthesizeRequests(port);
    ASSERT_OK(n);
    before.push_back(*n);
  }
  const v1::SynthesizeRequest base = Request(0);
  auto client = Client(nginx_port_);
  ASSERT_NE(client, nullptr);
  constexpr int kThreads = 6, kPerThread = 4;
  absl::Mutex mu;
  std::vector<absl::Status> failures;
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      for (int i = 0; i < kPerThread; ++i) {
        v1::SynthesizeRequest request = base;
        request.set_seed(100 + t * kPerThread + i);
        absl::StatusOr<SynthesisResult> result = client->Synthesize(request);
        absl::Status st = result.status();
        if (st.ok() && result->final.poses_size() != 32)
          st = absl::InternalError(absl::StrCat("final has ", result->final.poses_size(), " poses, want 32"));
        if (!st.ok()) {
          absl::MutexLock lock(&mu);
          failures.push_back(st);
        }
      }
    });
  }
  for (auto& th : threads) th.join();
  for (const absl::Status& st : failures) ADD_FAILURE() << st;

  // One client, one HTTP/2 connection to nginx: only per-call balancing reaches both.
  double served_total = 0;
  for (size_t r = 0; r < metrics_ports_.size(); ++r) {
    absl::StatusOr<double> n = SynthesizeRequests(metrics_ports_[r]);
    ASSERT_OK(n);
    const double served = *n - before[r];
    EXPECT_GT(served, 0) << "replica " << r + 1 << " (port " << replica_ports_[r] << ") served no call";
    served_total += served;
  }
  EXPECT_EQ(served_total, kThreads * kPerThread);
}

TEST_F(LocalClusterTest, ResultThroughNginxEqualsDirectCallsWithTheSameSeed) {
  ASSERT_NO_FATAL_FAILURE(StartCluster(2));
  const v1::SynthesizeRequest request = Request(4242);
  std::vector<std::string> finals;
  std::vector<int> ports = {nginx_port_};
  ports.insert(ports.end(), replica_ports_.begin(), replica_ports_.end());
  ports.push_back(nginx_port_);  // twice through nginx: least_conn may pick either replica
  for (int port : ports) {
    auto client = Client(port);
    ASSERT_NE(client, nullptr);
    absl::StatusOr<SynthesisResult> result = client->Synthesize(request);
    ASSERT_OK(result) << "via port " << port;
    EXPECT_EQ(result->header.seed(), 4242u);
    ASSERT_EQ(result->final.poses_size(), 32);
    finals.push_back(result->final.SerializeAsString());
  }
  for (size_t i = 1; i < finals.size(); ++i)
    EXPECT_EQ(finals[i], finals[0]) << "final via port " << ports[i] << " differs from the one via nginx";

  // A different seed gives a different walk (the comparison above can detect a difference).
  auto client = Client(nginx_port_);
  v1::SynthesizeRequest other = request;
  other.set_seed(4243);
  absl::StatusOr<SynthesisResult> result = client->Synthesize(other);
  ASSERT_OK(result);
  EXPECT_NE(result->final.SerializeAsString(), finals[0]);
}

TEST_F(LocalClusterTest, InvalidRequestErrorPassesThroughNginxUnchanged) {
  ASSERT_NO_FATAL_FAILURE(StartCluster(2));
  v1::SynthesizeRequest request = Request(1);
  request.set_style("no-such-style");
  auto client = Client(nginx_port_);
  EXPECT_STATUS(client->Synthesize(request), absl::StatusCode::kInvalidArgument, "style");
}

// Runs `calls` sequential calls on each of `threads` threads against nginx; `event` runs on
// the main thread after `after_calls` calls have completed. Returns per-call (start time,
// status).
struct CallRecord {
  absl::Time start;
  absl::Status status;
};

std::vector<CallRecord> RunLoad(WalkGenClient* client, const v1::SynthesizeRequest& base, int threads, int calls,
                                int after_calls, const std::function<void()>& event) {
  absl::Mutex mu;
  std::vector<CallRecord> records;
  std::atomic<int> done{0};
  std::vector<std::thread> workers;
  for (int t = 0; t < threads; ++t) {
    workers.emplace_back([&, t] {
      for (int i = 0; i < calls; ++i) {
        v1::SynthesizeRequest request = base;
        request.set_seed(1000 + t * calls + i);
        CallRecord record{absl::Now(), absl::OkStatus()};
        record.status = client->Synthesize(request).status();
        {
          absl::MutexLock lock(&mu);
          records.push_back(record);
        }
        ++done;
      }
    });
  }
  while (done.load() < after_calls) absl::SleepFor(absl::Milliseconds(2));
  event();
  for (auto& w : workers) w.join();
  return records;
}

TEST_F(LocalClusterTest, CallsKeepSucceedingWhenAReplicaIsKilled) {
  ASSERT_NO_FATAL_FAILURE(StartCluster(2));
  const v1::SynthesizeRequest base = Request(0);
  auto client = Client(nginx_port_);
  ASSERT_NE(client, nullptr);
  absl::Time killed_at;
  const std::vector<CallRecord> records = RunLoad(client.get(), base, 4, 8, 6, [&] {
    ASSERT_EQ(kill(replica_pids_[0], SIGKILL), 0);
    killed_at = absl::Now();
  });
  ASSERT_EQ(records.size(), 32u);
  int after = 0, failed_in_flight = 0;
  for (const CallRecord& r : records) {
    if (r.start > killed_at) {
      ++after;
      EXPECT_OK(r.status) << "a call started after the kill failed";
    } else if (!r.status.ok()) {
      // Only a stream already running on the killed replica may fail, and with a clean
      // transport error, never a wrong answer.
      ++failed_in_flight;
      EXPECT_TRUE(absl::IsUnavailable(r.status) || absl::IsInternal(r.status)) << r.status;
    }
  }
  EXPECT_GT(after, 10) << "the kill came too late to test anything";
  EXPECT_LE(failed_in_flight, 4);  // at most one call per client thread was in flight
  // The survivor took every call after the kill.
  absl::StatusOr<double> survivor = SynthesizeRequests(metrics_ports_[1]);
  ASSERT_OK(survivor);
  EXPECT_GE(*survivor, after);
}

TEST_F(LocalClusterTest, DrainingReplicaFinishesItsCallsAndNoCallFails) {
  ASSERT_NO_FATAL_FAILURE(StartCluster(2));
  const v1::SynthesizeRequest base = Request(0);
  auto client = Client(nginx_port_);
  ASSERT_NE(client, nullptr);
  const std::vector<CallRecord> records = RunLoad(client.get(), base, 4, 8, 6, [&] {
    ASSERT_EQ(kill(replica_pids_[0], SIGTERM), 0);
  });
  ASSERT_EQ(records.size(), 32u);
  for (const CallRecord& r : records) EXPECT_OK(r.status);
  // The drained replica exits on its own, with status 0, within its grace (5 s) + slack.
  const absl::Time deadline = absl::Now() + absl::Seconds(15);
  while (kill(replica_pids_[0], 0) == 0 && absl::Now() < deadline) absl::SleepFor(absl::Milliseconds(50));
  EXPECT_NE(kill(replica_pids_[0], 0), 0) << "replica 1 still running after SIGTERM";
}

TEST_F(LocalClusterTest, StartFailsCleanlyWhenTheModelIsUnusable) {
  const fs::path bad = dir_ / "bad.pt";
  std::ofstream(bad) << "not a model";
  std::string out;
  const int rc = Shell(absl::StrCat(kScript, " start --replicas 2 --model ", bad.string(), " --bin ",
                                    WALKGEN_BINARY_DIR, " --dir ", (dir_ / "cluster").string(), " --timeout 60"),
                       &out);
  EXPECT_NE(rc, 0) << out;
  EXPECT_NE(out.find("exited during start-up"), std::string::npos) << out;
  EXPECT_FALSE(fs::exists(dir_ / "cluster" / "env")) << "a failed start left an env file";

  out.clear();
  EXPECT_NE(Shell(absl::StrCat(kScript, " start --replicas 0 --model ", model_), &out), 0);
  EXPECT_NE(out.find("--replicas must be a positive number"), std::string::npos) << out;
}

}  // namespace
}  // namespace walkgen
