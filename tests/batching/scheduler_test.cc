// BatchScheduler against a fake engine that can hold a pass open, so every interleaving
// below is forced by the test rather than hoped for with sleeps.
#include "batching/scheduler.h"

#include <algorithm>
#include <atomic>
#include <climits>
#include <cstdlib>
#include <memory>
#include <random>
#include <thread>
#include <tuple>
#include <vector>

#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/testing/test_util.h"

// tests/testing/test_util.h's EXPECT_STATUS names its parameter `code`, which the preprocessor also
// substitutes into `_st.code()`, so it does not compile; this is the same check until it is fixed.
#define EXPECT_STATUS_IS(expr, want_code, substr)                                  \
  do {                                                                            \
    const ::absl::Status _st = ::walkgen::testing::GetStatus(expr);               \
    EXPECT_EQ(_st.code(), want_code) << _st;                                      \
    EXPECT_NE(std::string(_st.message()).find(substr), std::string::npos) << _st; \
  } while (0)

namespace walkgen {
namespace {

using ::testing::ElementsAre;

constexpr absl::Duration kTimeout = absl::Seconds(30);

// What a job went through; outlives the job, which the scheduler destroys on completion.
struct JobLog {
  std::atomic<int> steps{0};
  absl::Mutex mu;
  std::vector<int> batch_sizes ABSL_GUARDED_BY(mu);
  std::vector<int> passes ABSL_GUARDED_BY(mu);  // the engine's pass number of each step
};

class FakeJob : public DenoiseJob {
 public:
  // `networks[k]`: the network step k runs on (0 past its end).
  FakeJob(int id, int total, std::shared_ptr<JobLog> log, std::vector<int> networks = {})
      : id_(id), total_(total), log_(std::move(log)), networks_(std::move(networks)) {}
  int total_steps() const override { return total_; }
  int steps_done() const override { return steps_; }
  int network() const override { return steps_ < static_cast<int>(networks_.size()) ? networks_[steps_] : 0; }
  int id() const { return id_; }
  void Advance(int batch_size, int pass) {
    ++steps_;
    log_->steps.fetch_add(1);
    absl::MutexLock lock(&log_->mu);
    log_->batch_sizes.push_back(batch_size);
    log_->passes.push_back(pass);
  }

 private:
  const int id_;
  const int total_;
  int steps_ = 0;
  std::shared_ptr<JobLog> log_;
  const std::vector<int> networks_;
};

// Records every pass's job ids. A gate lets passes 1..allowed run; later passes block inside
// Step until the test allows them, which holds the scheduler thread mid-pass.
class FakeEngine : public DenoiseEngine {
 public:
  absl::Status Step(absl::Span<DenoiseJob* const> jobs) override {
    std::vector<int> ids;
    bool stepped_done = false;
    bool one_network = true;
    for (DenoiseJob* job : jobs) {
      ids.push_back(static_cast<FakeJob*>(job)->id());
      stepped_done |= job->done();
      one_network &= job->network() == jobs[0]->network();
    }
    bool fail = false;
    int pass = 0;
    {
      absl::MutexLock lock(&mu_);
      passes_.push_back(ids);
      most_at_once_ = std::max(most_at_once_, ++in_step_);
      stepped_done_job_ |= stepped_done;
      mixed_networks_ |= !one_network;
      pass = static_cast<int>(passes_.size());
      auto allowed = [this, pass]() ABSL_NO_THREAD_SAFETY_ANALYSIS { return pass <= allowed_; };
      mu_.Await(absl::Condition(&allowed));
      fail = pass == fail_on_pass_;
      --in_step_;
    }
    if (fail) return absl::InternalError("engine exploded");
    for (DenoiseJob* job : jobs) static_cast<FakeJob*>(job)->Advance(static_cast<int>(jobs.size()), pass);
    return absl::OkStatus();
  }

  // Passes after the first `n` block until Allow/Release.
  void HoldAfter(int n) {
    absl::MutexLock lock(&mu_);
    allowed_ = n;
  }
  void Allow(int k) {
    absl::MutexLock lock(&mu_);
    allowed_ += k;
  }
  void Release() { HoldAfter(INT_MAX); }
  void FailOnPass(int pass) {
    absl::MutexLock lock(&mu_);
    fail_on_pass_ = pass;
  }
  // True once Step has been entered `n` times.
  bool WaitForPass(int n) {
    absl::MutexLock lock(&mu_);
    auto entered = [this, n]() ABSL_NO_THREAD_SAFETY_ANALYSIS { return static_cast<int>(passes_.size()) >= n; };
    return mu_.AwaitWithTimeout(absl::Condition(&entered), kTimeout);
  }
  std::vector<std::vector<int>> passes() {
    absl::MutexLock lock(&mu_);
    return passes_;
  }
  bool stepped_done_job() {
    absl::MutexLock lock(&mu_);
    return stepped_done_job_;
  }
  // The most Step calls that were running at once.
  int most_at_once() {
    absl::MutexLock lock(&mu_);
    return most_at_once_;
  }
  // Whether a Step call was given jobs of more than one network.
  bool mixed_networks() {
    absl::MutexLock lock(&mu_);
    return mixed_networks_;
  }

 private:
  absl::Mutex mu_;
  std::vector<std::vector<int>> passes_ ABSL_GUARDED_BY(mu_);
  int allowed_ ABSL_GUARDED_BY(mu_) = INT_MAX;
  int fail_on_pass_ ABSL_GUARDED_BY(mu_) = -1;
  bool stepped_done_job_ ABSL_GUARDED_BY(mu_) = false;
  bool mixed_networks_ ABSL_GUARDED_BY(mu_) = false;
  int in_step_ ABSL_GUARDED_BY(mu_) = 0;
  int most_at_once_ ABSL_GUARDED_BY(mu_) = 0;
};

std::atomic<int> terminal_sequence{0};

class RecordingSink : public RequestSink {
 public:
  void OnPreview(const DenoiseJob& job) override {
    absl::MutexLock lock(&mu_);
    if (terminal_ > 0) preview_after_terminal_ = true;
    previews_.push_back(job.steps_done());
  }
  void OnFinal(const DenoiseJob& job) override {
    absl::MutexLock lock(&mu_);
    ++terminal_;
    ++finals_;
    final_steps_ = job.steps_done();
    order_ = ++terminal_sequence;
  }
  void OnError(const absl::Status& status) override {
    absl::MutexLock lock(&mu_);
    ++terminal_;
    errors_.push_back(status);
    order_ = ++terminal_sequence;
  }

  bool WaitTerminal(absl::Duration timeout = kTimeout) {
    absl::MutexLock lock(&mu_);
    auto done = [this]() ABSL_NO_THREAD_SAFETY_ANALYSIS { return terminal_ > 0; };
    return mu_.AwaitWithTimeout(absl::Condition(&done), timeout);
  }
  int terminal() {
    absl::MutexLock lock(&mu_);
    return terminal_;
  }
  int finals() {
    absl::MutexLock lock(&mu_);
    return finals_;
  }
  int final_steps() {
    absl::MutexLock lock(&mu_);
    return final_steps_;
  }
  int order() {
    absl::MutexLock lock(&mu_);
    return order_;
  }
  std::vector<int> previews() {
    absl::MutexLock lock(&mu_);
    return previews_;
  }
  std::vector<absl::Status> errors() {
    absl::MutexLock lock(&mu_);
    return errors_;
  }
  bool preview_after_terminal() {
    absl::MutexLock lock(&mu_);
    return preview_after_terminal_;
  }
  // The only error, or OK when there is none (or several).
  absl::Status error() {
    absl::MutexLock lock(&mu_);
    return errors_.size() == 1 ? errors_[0] : absl::OkStatus();
  }

 private:
  absl::Mutex mu_;
  int terminal_ ABSL_GUARDED_BY(mu_) = 0;
  int finals_ ABSL_GUARDED_BY(mu_) = 0;
  int final_steps_ ABSL_GUARDED_BY(mu_) = -1;
  int order_ ABSL_GUARDED_BY(mu_) = 0;
  bool preview_after_terminal_ ABSL_GUARDED_BY(mu_) = false;
  std::vector<int> previews_ ABSL_GUARDED_BY(mu_);
  std::vector<absl::Status> errors_ ABSL_GUARDED_BY(mu_);
};

class FakeClock {
 public:
  absl::Time Now() {
    absl::MutexLock lock(&mu_);
    return now_;
  }
  void Advance(absl::Duration d) {
    absl::MutexLock lock(&mu_);
    now_ += d;
  }

 private:
  absl::Mutex mu_;
  absl::Time now_ ABSL_GUARDED_BY(mu_) = absl::FromUnixSeconds(1'700'000'000);
};

// One caller's view of a request.
struct Client {
  int id = 0;
  std::shared_ptr<JobLog> log = std::make_shared<JobLog>();
  std::shared_ptr<RecordingSink> sink = std::make_shared<RecordingSink>();
  std::shared_ptr<std::atomic<bool>> cancelled = std::make_shared<std::atomic<bool>>(false);
};

class SchedulerTest : public ::testing::Test {
 protected:
  SchedulerTest() {
    options_.max_batch = 16;
    options_.max_queue = 64;
    options_.max_wait = absl::ZeroDuration();  // tests that need company set it
    options_.now = [this] { return clock_.Now(); };
    options_.on_pass = [this](const PassStats& stats) {
      absl::MutexLock lock(&stats_mu_);
      stats_.push_back(stats);
    };
  }

  void Start() {
    auto scheduler = BatchScheduler::Create(options_, &engine_);
    ASSERT_OK(scheduler);
    scheduler_ = std::move(scheduler).value();
  }

  absl::Status Submit(Client* client, int id, int steps, int preview_every = 0,
                      absl::Time deadline = absl::InfiniteFuture(), std::vector<int> networks = {}) {
    client->id = id;
    ScheduleRequest request;
    request.job = std::make_unique<FakeJob>(id, steps, client->log, std::move(networks));
    request.sink = client->sink;
    request.preview_every = preview_every;
    request.deadline = deadline;
    request.cancelled = client->cancelled;
    return scheduler_->Submit(std::move(request));
  }

  // Requests for SubmitAll: a `steps`-step job for each of `cs`, ids from `first_id`.
  static std::vector<ScheduleRequest> Group(std::vector<Client>& cs, int first_id, int steps = 1) {
    std::vector<ScheduleRequest> requests;
    for (size_t i = 0; i < cs.size(); ++i) {
      Client& c = cs[i];
      c.id = first_id + static_cast<int>(i);
      ScheduleRequest r;
      r.job = std::make_unique<FakeJob>(c.id, steps, c.log, std::vector<int>{});
      r.sink = c.sink;
      r.cancelled = c.cancelled;
      requests.push_back(std::move(r));
    }
    return requests;
  }

  // Starts the scheduler with a one-step job (id 0) held inside its pass, so that everything
  // submitted next is queued and admitted together when the engine is released.
  void StartHeldInAFirstPass(Client* first) {
    engine_.HoldAfter(0);
    Start();
    ASSERT_OK(Submit(first, 0, 1));
    ASSERT_TRUE(engine_.WaitForPass(1));
  }

  // Polls Submit until it reports UNAVAILABLE: shutdown has begun on another thread.
  // Probes accepted before that carry job id kProbe and run like any request.
  static constexpr int kProbe = 999;
  bool WaitUntilRejecting() {
    const absl::Time give_up = absl::Now() + kTimeout;
    while (absl::Now() < give_up) {
      Client probe;
      absl::Status s = Submit(&probe, kProbe, 1);
      if (s.code() == absl::StatusCode::kUnavailable) return probe.sink->terminal() == 0;
      if (!s.ok()) return false;
      absl::SleepFor(absl::Milliseconds(1));
    }
    return false;
  }
  // Passes that stepped any job other than a probe.
  int PassesWithoutProbes() {
    int n = 0;
    for (const auto& pass : engine_.passes()) {
      n += std::any_of(pass.begin(), pass.end(), [](int id) { return id != kProbe; });
    }
    return n;
  }

  std::vector<PassStats> stats() {
    absl::MutexLock lock(&stats_mu_);
    return stats_;
  }

  FakeClock clock_;
  FakeEngine engine_;
  BatchScheduler::Options options_;
  absl::Mutex stats_mu_;
  std::vector<PassStats> stats_ ABSL_GUARDED_BY(stats_mu_);
  std::unique_ptr<BatchScheduler> scheduler_;  // last: destroyed (drained) before the fakes
};

std::vector<int> Sorted(std::vector<int> v) {
  std::sort(v.begin(), v.end());
  return v;
}

TEST_F(SchedulerTest, SingleRequestGetsPreviewsThenOneFinal) {
  Start();
  Client a;
  ASSERT_OK(Submit(&a, 0, 10, /*preview_every=*/3));
  ASSERT_TRUE(a.sink->WaitTerminal());
  EXPECT_THAT(a.sink->previews(), ElementsAre(3, 6, 9));
  EXPECT_EQ(a.sink->finals(), 1);
  EXPECT_EQ(a.sink->final_steps(), 10);
  EXPECT_TRUE(a.sink->errors().empty());

  // No preview for the last step: the final carries it.
  Client b;
  ASSERT_OK(Submit(&b, 1, 9, /*preview_every=*/3));
  ASSERT_TRUE(b.sink->WaitTerminal());
  EXPECT_THAT(b.sink->previews(), ElementsAre(3, 6));
  EXPECT_EQ(b.sink->finals(), 1);

  Client c;
  ASSERT_OK(Submit(&c, 2, 4));  // preview_every = 0: none
  ASSERT_TRUE(c.sink->WaitTerminal());
  EXPECT_TRUE(c.sink->previews().empty());

  scheduler_->Shutdown();
  EXPECT_EQ(a.sink->terminal(), 1);
  EXPECT_EQ(b.sink->terminal(), 1);
  EXPECT_EQ(c.sink->terminal(), 1);
  EXPECT_EQ(a.log->steps, 10);
  EXPECT_EQ(engine_.passes().size(), 10u + 9u + 4u);
  EXPECT_FALSE(engine_.stepped_done_job());
}

// The watchdog's input: busy while a pass runs, however long; zero once it ends and between passes.
TEST_F(SchedulerTest, BusyForMeasuresTheRunningPassOnly) {
  engine_.HoldAfter(0);
  Start();
  EXPECT_EQ(scheduler_->busy_for(), absl::ZeroDuration());
  Client a;
  ASSERT_OK(Submit(&a, 0, 2));
  ASSERT_TRUE(engine_.WaitForPass(1));
  absl::SleepFor(absl::Milliseconds(50));
  const absl::Duration held = scheduler_->busy_for();
  EXPECT_GE(held, absl::Milliseconds(50));
  EXPECT_LT(held, kTimeout);
  engine_.Release();
  ASSERT_TRUE(a.sink->WaitTerminal());
  scheduler_->Shutdown();
  EXPECT_EQ(scheduler_->busy_for(), absl::ZeroDuration());
}

TEST_F(SchedulerTest, OneStepCallPerPassWithAllActiveJobs) {
  Client first;
  ASSERT_NO_FATAL_FAILURE(StartHeldInAFirstPass(&first));
  std::vector<Client> clients(8);
  for (int i = 0; i < 8; ++i) ASSERT_OK(Submit(&clients[i], i + 1, 3));
  EXPECT_EQ(scheduler_->queue_depth(), 8);
  EXPECT_EQ(scheduler_->active(), 1);
  engine_.Release();
  for (auto& c : clients) ASSERT_TRUE(c.sink->WaitTerminal());
  scheduler_->Shutdown();

  const auto passes = engine_.passes();
  ASSERT_EQ(passes.size(), 4u);  // [first], then all eight together, three times
  EXPECT_THAT(passes[0], ElementsAre(0));
  for (int p = 1; p < 4; ++p) EXPECT_THAT(Sorted(passes[p]), ElementsAre(1, 2, 3, 4, 5, 6, 7, 8));
  for (auto& c : clients) {
    EXPECT_EQ(c.sink->finals(), 1);
    absl::MutexLock lock(&c.log->mu);
    EXPECT_THAT(c.log->batch_sizes, ElementsAre(8, 8, 8));
  }
}

// Jobs whose next step needs another network wait for a pass of their own, and the groups
// merge once they need the same one: the shape of the few-step student's first step.
TEST_F(SchedulerTest, PassesStepOneNetworkAndGroupsMerge) {
  options_.max_network_skips = 1;
  Client first;
  ASSERT_NO_FATAL_FAILURE(StartHeldInAFirstPass(&first));
  std::vector<Client> clients(8);
  for (int i = 0; i < 3; ++i)  // the student first, then the model
    ASSERT_OK(Submit(&clients[i], i + 1, 3, 0, absl::InfiniteFuture(), {1, 0, 0}));
  for (int i = 3; i < 8; ++i) ASSERT_OK(Submit(&clients[i], i + 1, 3));
  engine_.Release();
  for (auto& c : clients) ASSERT_TRUE(c.sink->WaitTerminal());
  scheduler_->Shutdown();

  EXPECT_FALSE(engine_.mixed_networks());
  const auto passes = engine_.passes();
  ASSERT_EQ(passes.size(), 5u) << "[0], the larger group, the waiting one, then all eight twice";
  EXPECT_THAT(Sorted(passes[1]), ElementsAre(4, 5, 6, 7, 8));
  EXPECT_THAT(Sorted(passes[2]), ElementsAre(1, 2, 3));
  for (int p = 3; p < 5; ++p) EXPECT_THAT(Sorted(passes[p]), ElementsAre(1, 2, 3, 4, 5, 6, 7, 8));
  for (auto& c : clients) EXPECT_EQ(c.sink->finals(), 1);
}

// max_network_skips = 0 keeps the old shape: every active job in every Step, networks mixed.
TEST_F(SchedulerTest, ZeroNetworkSkipsStepsEveryJobEveryPass) {
  options_.max_network_skips = 0;
  Client first;
  ASSERT_NO_FATAL_FAILURE(StartHeldInAFirstPass(&first));
  std::vector<Client> clients(4);
  for (int i = 0; i < 4; ++i)
    ASSERT_OK(Submit(&clients[i], i + 1, 2, 0, absl::InfiniteFuture(), {i % 2, 0}));
  engine_.Release();
  for (auto& c : clients) ASSERT_TRUE(c.sink->WaitTerminal());
  scheduler_->Shutdown();
  EXPECT_TRUE(engine_.mixed_networks());
  const auto passes = engine_.passes();
  ASSERT_EQ(passes.size(), 3u);
  for (int p = 1; p < 3; ++p) EXPECT_THAT(Sorted(passes[p]), ElementsAre(1, 2, 3, 4));
}

// With two networks, a job never waits more than max_network_skips passes in a row, however
// the groups' sizes fall (random step plans, arrivals while passes run).
class NetworkSkipsTest : public SchedulerTest, public ::testing::WithParamInterface<int> {};

TEST_P(NetworkSkipsTest, NoJobWaitsLongerThanTheBound) {
  const int skips = GetParam();
  options_.max_network_skips = skips;
  options_.max_batch = 6;
  Client first;
  ASSERT_NO_FATAL_FAILURE(StartHeldInAFirstPass(&first));
  std::mt19937 rng(static_cast<unsigned>(skips));
  std::vector<Client> clients(40);
  auto submit = [&](int i) {
    const int steps = 1 + static_cast<int>(rng() % 5);
    std::vector<int> networks(steps);
    for (int& n : networks) n = static_cast<int>(rng() % 4 == 0);  // a quarter on network 1
    return Submit(&clients[i], i + 1, steps, 0, absl::InfiniteFuture(), networks);
  };
  for (int i = 0; i < 20; ++i) ASSERT_OK(submit(i));
  engine_.HoldAfter(6);
  ASSERT_TRUE(engine_.WaitForPass(7));
  for (int i = 20; i < 40; ++i) ASSERT_OK(submit(i));  // these join mid-run
  engine_.Release();
  for (auto& c : clients) ASSERT_TRUE(c.sink->WaitTerminal());
  scheduler_->Shutdown();

  EXPECT_FALSE(engine_.mixed_networks());
  // Once a job has stepped, it is active until done: its steps' passes are at most `skips`
  // apart beyond the one it needs.
  int longest = 0;
  for (auto& c : clients) {
    EXPECT_EQ(c.sink->finals(), 1);
    absl::MutexLock lock(&c.log->mu);
    for (size_t k = 1; k < c.log->passes.size(); ++k)
      longest = std::max(longest, c.log->passes[k] - c.log->passes[k - 1] - 1);
  }
  EXPECT_LE(longest, skips);
  EXPECT_GE(longest, 1) << "the plans should have made some job wait";
}

INSTANTIATE_TEST_SUITE_P(OneTwoThree, NetworkSkipsTest, ::testing::Values(1, 2, 3));

// A `parallel` hook for the tests: odd indices on a second thread, even ones on the caller.
void OddOnASecondThread(int n, absl::FunctionRef<void(int)> fn) {
  std::thread other([&] {
    for (int i = 1; i < n; i += 2) fn(i);
  });
  for (int i = 0; i < n; i += 2) fn(i);
  other.join();
}

// Given `parallel`, a pass's callbacks go through it, each request's exactly once, and a
// request's previews still come before its final.
TEST_F(SchedulerTest, ParallelDeliversEveryCallbackOnceThroughTheHook) {
  absl::Mutex hook_mu;
  std::vector<int> calls;  // n of each call
  options_.parallel = [&](int n, absl::FunctionRef<void(int)> fn) {
    {
      absl::MutexLock lock(&hook_mu);
      calls.push_back(n);
    }
    OddOnASecondThread(n, fn);
  };
  Client first;
  ASSERT_NO_FATAL_FAILURE(StartHeldInAFirstPass(&first));
  std::vector<Client> clients(6);
  for (int i = 0; i < 6; ++i) ASSERT_OK(Submit(&clients[i], i + 1, 3, /*preview_every=*/1));
  engine_.Release();
  for (auto& c : clients) ASSERT_TRUE(c.sink->WaitTerminal());
  scheduler_->Shutdown();
  for (auto& c : clients) {
    EXPECT_EQ(c.sink->terminal(), 1);
    EXPECT_EQ(c.sink->finals(), 1);
    EXPECT_THAT(c.sink->previews(), ElementsAre(1, 2));
    EXPECT_FALSE(c.sink->preview_after_terminal());
  }
  absl::MutexLock lock(&hook_mu);
  // The lone first job's final went inline; then two preview passes and the finals' pass.
  EXPECT_THAT(calls, ElementsAre(6, 6, 6));
}

// A sink that shuts the scheduler down from its final, as a server's last request might.
class ShutdownSink : public RequestSink {
 public:
  ShutdownSink(BatchScheduler* scheduler, std::atomic<int>* returned) : scheduler_(scheduler), returned_(returned) {}
  void OnPreview(const DenoiseJob&) override {}
  void OnFinal(const DenoiseJob&) override {
    scheduler_->Shutdown(/*drain=*/true);  // must not join the thread it runs for
    returned_->fetch_add(1);
  }
  void OnError(const absl::Status&) override { returned_->fetch_add(1); }

 private:
  BatchScheduler* scheduler_;
  std::atomic<int>* returned_;
};

// Through `parallel`, a callback may run on another thread than the scheduler's; a Shutdown
// from it must still be recognised as the scheduler's own (else it joins the thread that is
// waiting for it).
TEST_F(SchedulerTest, ShutdownFromACallbackOnAParallelThreadReturns) {
  options_.parallel = OddOnASecondThread;
  Client first;
  ASSERT_NO_FATAL_FAILURE(StartHeldInAFirstPass(&first));
  std::atomic<int> returned{0};
  for (int i = 0; i < 2; ++i) {
    ScheduleRequest request;
    request.job = std::make_unique<FakeJob>(i + 1, 1, std::make_shared<JobLog>());
    request.sink = std::make_shared<ShutdownSink>(scheduler_.get(), &returned);
    ASSERT_OK(scheduler_->Submit(std::move(request)));
  }
  engine_.Release();
  const absl::Time give_up = absl::Now() + kTimeout;
  while (returned.load() < 2 && absl::Now() < give_up) absl::SleepFor(absl::Milliseconds(1));
  if (returned.load() < 2) {
    ADD_FAILURE() << "a Shutdown from a parallel callback did not return";
    std::_Exit(1);  // the scheduler is deadlocked; its destructor would hang too
  }
  scheduler_->Shutdown();
  EXPECT_EQ(engine_.passes().size(), 2u);
}

TEST_F(SchedulerTest, MaxBatchIsRespected) {
  options_.max_batch = 3;
  Client first;
  ASSERT_NO_FATAL_FAILURE(StartHeldInAFirstPass(&first));
  std::vector<Client> clients(7);
  for (int i = 0; i < 7; ++i) ASSERT_OK(Submit(&clients[i], i + 1, 2));
  engine_.Release();
  for (auto& c : clients) ASSERT_TRUE(c.sink->WaitTerminal());
  scheduler_->Shutdown();

  const auto passes = engine_.passes();
  ASSERT_EQ(passes.size(), 7u);
  EXPECT_THAT(Sorted(passes[1]), ElementsAre(1, 2, 3));
  EXPECT_THAT(Sorted(passes[2]), ElementsAre(1, 2, 3));
  EXPECT_THAT(Sorted(passes[3]), ElementsAre(4, 5, 6));
  EXPECT_THAT(Sorted(passes[4]), ElementsAre(4, 5, 6));
  EXPECT_THAT(passes[5], ElementsAre(7));
  EXPECT_THAT(passes[6], ElementsAre(7));
  for (const auto& pass : passes) EXPECT_LE(pass.size(), 3u);
  for (auto& c : clients) EXPECT_EQ(c.sink->finals(), 1);
}

TEST_F(SchedulerTest, RequestsJoinBetweenPasses) {
  engine_.HoldAfter(0);
  Start();
  Client a, b;
  ASSERT_OK(Submit(&a, 0, 10));
  ASSERT_TRUE(engine_.WaitForPass(1));
  ASSERT_OK(Submit(&b, 1, 3));
  engine_.Allow(1);
  ASSERT_TRUE(engine_.WaitForPass(2));
  // B is stepped in the very next pass, while A still has 9 steps to go.
  EXPECT_THAT(Sorted(engine_.passes()[1]), ElementsAre(0, 1));
  EXPECT_EQ(a.log->steps, 1);
  engine_.Release();
  ASSERT_TRUE(a.sink->WaitTerminal());
  ASSERT_TRUE(b.sink->WaitTerminal());
  EXPECT_LT(b.sink->order(), a.sink->order());
  EXPECT_EQ(a.sink->final_steps(), 10);
  EXPECT_EQ(b.sink->final_steps(), 3);
}

TEST_F(SchedulerTest, JobsWithDifferentStepCountsLeaveIndependently) {
  engine_.HoldAfter(0);
  Start();
  Client x, a, b;
  ASSERT_OK(Submit(&x, 0, 1));
  ASSERT_TRUE(engine_.WaitForPass(1));
  ASSERT_OK(Submit(&a, 1, 2, /*preview_every=*/1));
  ASSERT_OK(Submit(&b, 2, 5, /*preview_every=*/1));
  engine_.Release();
  ASSERT_TRUE(a.sink->WaitTerminal());
  ASSERT_TRUE(b.sink->WaitTerminal());
  scheduler_->Shutdown();

  const auto passes = engine_.passes();
  ASSERT_EQ(passes.size(), 6u);
  EXPECT_THAT(Sorted(passes[1]), ElementsAre(1, 2));
  EXPECT_THAT(Sorted(passes[2]), ElementsAre(1, 2));
  for (int p = 3; p < 6; ++p) EXPECT_THAT(passes[p], ElementsAre(2));
  EXPECT_LT(a.sink->order(), b.sink->order());
  EXPECT_THAT(a.sink->previews(), ElementsAre(1));
  EXPECT_THAT(b.sink->previews(), ElementsAre(1, 2, 3, 4));
  EXPECT_FALSE(a.sink->preview_after_terminal());
  EXPECT_FALSE(b.sink->preview_after_terminal());
}

TEST_F(SchedulerTest, CancelledRequestLeavesAtNextPassAndFreesItsSlot) {
  options_.max_batch = 1;
  engine_.HoldAfter(0);
  Start();
  Client a, b, c;
  ASSERT_OK(Submit(&a, 0, 100));
  ASSERT_TRUE(engine_.WaitForPass(1));
  ASSERT_OK(Submit(&b, 1, 2));
  ASSERT_OK(Submit(&c, 2, 2));
  a.cancelled->store(true);  // active: leaves before pass 2
  c.cancelled->store(true);  // queued: never stepped
  engine_.Release();
  ASSERT_TRUE(a.sink->WaitTerminal());
  ASSERT_TRUE(b.sink->WaitTerminal());
  ASSERT_TRUE(c.sink->WaitTerminal());
  scheduler_->Shutdown();

  EXPECT_STATUS_IS(a.sink->error(), absl::StatusCode::kCancelled, "cancelled");
  EXPECT_STATUS_IS(c.sink->error(), absl::StatusCode::kCancelled, "cancelled");
  EXPECT_EQ(a.sink->finals(), 0);
  EXPECT_EQ(a.log->steps, 1);
  EXPECT_EQ(c.log->steps, 0);
  EXPECT_EQ(b.sink->finals(), 1);
  const auto passes = engine_.passes();
  ASSERT_EQ(passes.size(), 3u);
  EXPECT_THAT(passes[1], ElementsAre(1));  // A's slot went to B at once
  EXPECT_THAT(passes[2], ElementsAre(1));
}

TEST_F(SchedulerTest, DeadlineExceededUsesInjectedClock) {
  options_.max_batch = 2;
  engine_.HoldAfter(0);
  Start();
  Client a, b, d;
  ASSERT_OK(Submit(&a, 0, 100, 0, clock_.Now() + absl::Seconds(1)));
  ASSERT_TRUE(engine_.WaitForPass(1));
  ASSERT_OK(Submit(&b, 1, 2, 0, clock_.Now() + absl::Seconds(1)));
  ASSERT_OK(Submit(&d, 2, 2, 0, clock_.Now() + absl::Hours(1)));
  clock_.Advance(absl::Seconds(2));
  engine_.Release();
  ASSERT_TRUE(a.sink->WaitTerminal());
  ASSERT_TRUE(b.sink->WaitTerminal());
  ASSERT_TRUE(d.sink->WaitTerminal());

  EXPECT_STATUS_IS(a.sink->error(), absl::StatusCode::kDeadlineExceeded, "deadline");
  EXPECT_STATUS_IS(b.sink->error(), absl::StatusCode::kDeadlineExceeded, "deadline");
  EXPECT_EQ(a.log->steps, 1);
  EXPECT_EQ(b.log->steps, 0);
  EXPECT_EQ(d.sink->finals(), 1);

  // Already expired on arrival: accepted (Submit never judges time), failed before any step.
  Client late;
  ASSERT_OK(Submit(&late, 3, 2, 0, clock_.Now() - absl::Seconds(1)));
  ASSERT_TRUE(late.sink->WaitTerminal());
  EXPECT_STATUS_IS(late.sink->error(), absl::StatusCode::kDeadlineExceeded, "deadline");
  EXPECT_EQ(late.log->steps, 0);
}

TEST_F(SchedulerTest, FullQueueIsRejectedAtOnceWithoutCallback) {
  options_.max_batch = 1;
  options_.max_queue = 2;
  engine_.HoldAfter(0);
  Start();
  Client a, b, c, d;
  ASSERT_OK(Submit(&a, 0, 1));
  ASSERT_TRUE(engine_.WaitForPass(1));
  ASSERT_OK(Submit(&b, 1, 1));
  ASSERT_OK(Submit(&c, 2, 1));
  // The engine is held, so returning at all proves Submit does not wait for room.
  EXPECT_STATUS_IS(Submit(&d, 3, 1), absl::StatusCode::kResourceExhausted, "queue full (max_queue=2)");
  EXPECT_EQ(scheduler_->queue_depth(), 2);
  engine_.Release();
  for (Client* client : {&a, &b, &c}) ASSERT_TRUE(client->sink->WaitTerminal());
  Client e;  // room again
  ASSERT_OK(Submit(&e, 4, 1));
  ASSERT_TRUE(e.sink->WaitTerminal());
  scheduler_->Shutdown();
  EXPECT_EQ(d.sink->terminal(), 0);
  EXPECT_EQ(d.log->steps, 0);
  for (Client* client : {&a, &b, &c, &e}) EXPECT_EQ(client->sink->finals(), 1);
}

TEST_F(SchedulerTest, ZeroMaxQueueAdmitsOnlyIntoFreeSlots) {
  options_.max_batch = 2;
  options_.max_queue = 0;
  engine_.HoldAfter(0);
  Start();
  Client a, b, c;
  ASSERT_OK(Submit(&a, 0, 1));
  ASSERT_OK(Submit(&b, 1, 1));
  EXPECT_STATUS_IS(Submit(&c, 2, 1), absl::StatusCode::kResourceExhausted, "max_queue=0");
  engine_.Release();
  ASSERT_TRUE(a.sink->WaitTerminal());
  ASSERT_TRUE(b.sink->WaitTerminal());
  scheduler_->Shutdown();
  EXPECT_EQ(c.sink->terminal(), 0);
}

TEST_F(SchedulerTest, SubmitAfterShutdownIsUnavailable) {
  Start();
  scheduler_->Shutdown();
  scheduler_->Shutdown(false);  // idempotent
  Client a;
  EXPECT_STATUS_IS(Submit(&a, 0, 1), absl::StatusCode::kUnavailable, "shutting down");
  EXPECT_EQ(a.sink->terminal(), 0);
  EXPECT_TRUE(engine_.passes().empty());
}

TEST_F(SchedulerTest, InvalidRequestsAreRejectedWithoutCallback) {
  Start();
  auto sink = std::make_shared<RecordingSink>();
  ScheduleRequest no_job;
  no_job.sink = sink;
  EXPECT_STATUS_IS(scheduler_->Submit(std::move(no_job)), absl::StatusCode::kInvalidArgument, "no job");

  ScheduleRequest no_sink;
  no_sink.job = std::make_unique<FakeJob>(0, 1, std::make_shared<JobLog>());
  EXPECT_STATUS_IS(scheduler_->Submit(std::move(no_sink)), absl::StatusCode::kInvalidArgument, "no sink");

  Client a, b;
  EXPECT_STATUS_IS(Submit(&a, 1, 3, /*preview_every=*/-1), absl::StatusCode::kInvalidArgument, "preview_every");
  EXPECT_STATUS_IS(Submit(&b, 2, 0), absl::StatusCode::kInvalidArgument, "total_steps=0");
  scheduler_->Shutdown();
  EXPECT_EQ(sink->terminal(), 0);
  EXPECT_EQ(a.sink->terminal(), 0);
  EXPECT_EQ(b.sink->terminal(), 0);
  EXPECT_TRUE(engine_.passes().empty());
}

TEST_F(SchedulerTest, DrainingShutdownCompletesInFlightAndQueuedRequests) {
  options_.max_batch = 1;
  engine_.HoldAfter(0);
  Start();
  Client a, b, c;
  ASSERT_OK(Submit(&a, 0, 3, /*preview_every=*/1));
  ASSERT_TRUE(engine_.WaitForPass(1));
  ASSERT_OK(Submit(&b, 1, 2));
  ASSERT_OK(Submit(&c, 2, 2));

  std::atomic<int> returned{0};
  // Two concurrent calls: both must block until the scheduler is idle.
  std::thread t1([&] { scheduler_->Shutdown(true); returned.fetch_add(1); });
  std::thread t2([&] { scheduler_->Shutdown(true); returned.fetch_add(1); });
  ASSERT_TRUE(WaitUntilRejecting());
  EXPECT_EQ(returned.load(), 0);  // the engine still holds pass 1
  engine_.Release();
  t1.join();
  t2.join();
  EXPECT_EQ(returned.load(), 2);
  for (Client* client : {&a, &b, &c}) {
    EXPECT_EQ(client->sink->terminal(), 1);
    EXPECT_EQ(client->sink->finals(), 1);
  }
  EXPECT_THAT(a.sink->previews(), ElementsAre(1, 2));
  EXPECT_EQ(scheduler_->active(), 0);
  EXPECT_EQ(scheduler_->queue_depth(), 0);
  EXPECT_EQ(PassesWithoutProbes(), 3 + 2 + 2);
}

TEST_F(SchedulerTest, NonDrainingShutdownFailsEverythingUnavailable) {
  options_.max_batch = 1;
  engine_.HoldAfter(0);
  Start();
  Client a, b, c;
  ASSERT_OK(Submit(&a, 0, 5));
  ASSERT_TRUE(engine_.WaitForPass(1));
  ASSERT_OK(Submit(&b, 1, 2));
  ASSERT_OK(Submit(&c, 2, 2));
  std::thread t([&] { scheduler_->Shutdown(false); });
  ASSERT_TRUE(WaitUntilRejecting());
  engine_.Release();
  t.join();
  for (Client* client : {&a, &b, &c}) {
    EXPECT_EQ(client->sink->terminal(), 1);
    EXPECT_STATUS_IS(client->sink->error(), absl::StatusCode::kUnavailable, "shut down");
  }
  EXPECT_EQ(a.log->steps, 1);
  EXPECT_EQ(b.log->steps, 0);
  EXPECT_EQ(engine_.passes().size(), 1u);
}

TEST_F(SchedulerTest, NonDrainingShutdownCutsADrainShort) {
  options_.max_batch = 1;
  engine_.HoldAfter(0);
  Start();
  Client a, b;
  ASSERT_OK(Submit(&a, 0, 5));
  ASSERT_TRUE(engine_.WaitForPass(1));
  ASSERT_OK(Submit(&b, 1, 2));
  std::thread draining([&] { scheduler_->Shutdown(true); });
  ASSERT_TRUE(WaitUntilRejecting());
  // Shutdown(false) sets its flag before it blocks; the release comes long after that.
  std::thread releaser([&] {
    absl::SleepFor(absl::Milliseconds(200));
    engine_.Release();
  });
  scheduler_->Shutdown(false);
  releaser.join();
  draining.join();
  EXPECT_EQ(a.sink->terminal(), 1);
  EXPECT_EQ(b.sink->terminal(), 1);
  EXPECT_STATUS_IS(b.sink->error(), absl::StatusCode::kUnavailable, "shut down");
  EXPECT_EQ(b.log->steps, 0);
}

TEST_F(SchedulerTest, EngineErrorFailsAllJobsOfThePass) {
  engine_.HoldAfter(0);
  engine_.FailOnPass(2);
  Start();
  Client a, b, c;
  ASSERT_OK(Submit(&a, 0, 5));
  ASSERT_TRUE(engine_.WaitForPass(1));
  ASSERT_OK(Submit(&b, 1, 5));
  engine_.Release();
  ASSERT_TRUE(a.sink->WaitTerminal());
  ASSERT_TRUE(b.sink->WaitTerminal());
  EXPECT_STATUS_IS(a.sink->error(), absl::StatusCode::kInternal, "engine exploded");
  EXPECT_STATUS_IS(b.sink->error(), absl::StatusCode::kInternal, "engine exploded");
  // The scheduler keeps serving after a failed pass.
  ASSERT_OK(Submit(&c, 2, 2));
  ASSERT_TRUE(c.sink->WaitTerminal());
  scheduler_->Shutdown();
  EXPECT_EQ(c.sink->finals(), 1);
  EXPECT_EQ(a.sink->terminal(), 1);
  const auto passes = engine_.passes();
  ASSERT_EQ(passes.size(), 4u);
  EXPECT_THAT(Sorted(passes[1]), ElementsAre(0, 1));
  EXPECT_THAT(passes[2], ElementsAre(2));
}

TEST_F(SchedulerTest, LoneRequestWaitsForCompanyUpToMaxWait) {
  options_.max_batch = 4;
  // Generous so a loaded 2-core machine cannot stretch 20 ms past it.
  options_.max_wait = absl::Milliseconds(1000);
  Start();
  Client a, b;
  ASSERT_OK(Submit(&a, 0, 2));
  absl::SleepFor(absl::Milliseconds(20));
  ASSERT_OK(Submit(&b, 1, 2));
  ASSERT_TRUE(a.sink->WaitTerminal());
  ASSERT_TRUE(b.sink->WaitTerminal());
  const auto passes = engine_.passes();
  ASSERT_EQ(passes.size(), 2u);
  EXPECT_THAT(Sorted(passes[0]), ElementsAre(0, 1));
}

TEST_F(SchedulerTest, LoneRequestRunsAfterMaxWaitWithoutCompany) {
  options_.max_batch = 4;
  options_.max_wait = absl::Milliseconds(100);
  Start();
  Client a;
  const absl::Time start = absl::Now();
  ASSERT_OK(Submit(&a, 0, 1));
  ASSERT_TRUE(a.sink->WaitTerminal());
  EXPECT_GE(absl::Now() - start, absl::Milliseconds(100));
  EXPECT_EQ(a.sink->finals(), 1);
}

TEST_F(SchedulerTest, FullBatchOrShutdownEndsTheWaitEarly) {
  options_.max_batch = 2;
  options_.max_wait = absl::Hours(1);
  Start();
  Client a, b;
  ASSERT_OK(Submit(&a, 0, 1));
  ASSERT_OK(Submit(&b, 1, 1));
  ASSERT_TRUE(a.sink->WaitTerminal());  // would take an hour if a full batch still waited
  ASSERT_TRUE(b.sink->WaitTerminal());
  EXPECT_THAT(Sorted(engine_.passes()[0]), ElementsAre(0, 1));

  Client lone;
  ASSERT_OK(Submit(&lone, 2, 1));
  scheduler_->Shutdown(true);  // drains without waiting out max_wait
  EXPECT_EQ(lone.sink->finals(), 1);
}

// SubmitAll: an idle scheduler without max_wait runs the whole group in its first pass (Submit
// one by one could start a pass with the first alone); a group that does not fit the queue, or
// holds an invalid request, is refused whole.
TEST_F(SchedulerTest, SubmitAllRunsTheGroupInOnePassOrRefusesItWhole) {
  options_.max_batch = 8;
  options_.max_queue = 0;
  ASSERT_EQ(options_.max_wait, absl::ZeroDuration());
  Start();
  std::vector<Client> clients(5);
  ASSERT_OK(scheduler_->SubmitAll(Group(clients, 0)));
  for (Client& c : clients) ASSERT_TRUE(c.sink->WaitTerminal());
  ASSERT_EQ(engine_.passes().size(), 1u);
  EXPECT_THAT(Sorted(engine_.passes()[0]), ElementsAre(0, 1, 2, 3, 4));

  // 9 requests, 8 free slots and no backlog allowed: none is queued.
  std::vector<Client> more(9);
  EXPECT_STATUS_IS(scheduler_->SubmitAll(Group(more, 10)), absl::StatusCode::kResourceExhausted, "queue full");
  std::vector<Client> two(2);
  std::vector<ScheduleRequest> bad = Group(two, 20);
  bad[1].sink = nullptr;
  EXPECT_STATUS_IS(scheduler_->SubmitAll(std::move(bad)), absl::StatusCode::kInvalidArgument, "no sink");
  scheduler_->Shutdown(true);
  EXPECT_EQ(engine_.passes().size(), 1u);  // nothing of the refused groups ran
  for (const Client& c : more) EXPECT_EQ(c.sink->terminal(), 0);
  for (const Client& c : two) EXPECT_EQ(c.sink->terminal(), 0);
}

TEST_F(SchedulerTest, InvalidOptionsAreRejected) {
  BatchScheduler::Options bad = options_;
  bad.max_batch = 0;
  EXPECT_STATUS_IS(BatchScheduler::Create(bad, &engine_), absl::StatusCode::kInvalidArgument, "max_batch");
  bad = options_;
  bad.max_queue = -1;
  EXPECT_STATUS_IS(BatchScheduler::Create(bad, &engine_), absl::StatusCode::kInvalidArgument, "max_queue");
  bad = options_;
  for (int skips : {-1, BatchScheduler::Options::kMaxNetworkSkips + 1, INT_MAX}) {
    bad.max_network_skips = skips;
    EXPECT_STATUS_IS(BatchScheduler::Create(bad, &engine_), absl::StatusCode::kInvalidArgument,
                     "max_network_skips must be in [0, 16]");
  }
  bad.max_network_skips = BatchScheduler::Options::kMaxNetworkSkips;
  EXPECT_OK(BatchScheduler::Create(bad, &engine_));
  bad = options_;
  bad.max_wait = absl::Milliseconds(-1);
  EXPECT_STATUS_IS(BatchScheduler::Create(bad, &engine_), absl::StatusCode::kInvalidArgument, "max_wait");
  EXPECT_STATUS_IS(BatchScheduler::Create(options_, nullptr), absl::StatusCode::kInvalidArgument, "engine");
  BatchScheduler::Options defaults;  // real clock, no on_pass
  EXPECT_OK(BatchScheduler::Create(defaults, &engine_));
}

TEST_F(SchedulerTest, ReportsPassStats) {
  options_.max_batch = 2;
  engine_.HoldAfter(0);
  Start();
  Client a, b, c, d;
  ASSERT_OK(Submit(&a, 0, 1));
  ASSERT_TRUE(engine_.WaitForPass(1));
  absl::SleepFor(absl::Milliseconds(30));  // a lower bound on pass 1's latency, not a race
  ASSERT_OK(Submit(&b, 1, 1));
  ASSERT_OK(Submit(&c, 2, 1));
  ASSERT_OK(Submit(&d, 3, 1));
  engine_.Release();
  scheduler_->Shutdown();  // joins the thread: every on_pass call has happened
  const auto s = stats();
  ASSERT_EQ(s.size(), 3u);
  EXPECT_EQ(s[0].batch_size, 1);
  EXPECT_EQ(s[0].queue_depth, 0);
  EXPECT_GE(s[0].latency, absl::Milliseconds(30));
  EXPECT_EQ(s[1].batch_size, 2);
  EXPECT_EQ(s[1].queue_depth, 1);
  EXPECT_EQ(s[2].batch_size, 1);
  EXPECT_EQ(s[2].queue_depth, 0);
  for (const auto& stat : s) EXPECT_GE(stat.latency, absl::ZeroDuration());
}

// The sinks' time (decoding, in the server) is reported once per pass, after the sinks ran:
// a sink that takes 20 ms shows up in its pass and not in the others.
TEST_F(SchedulerTest, ReportsTheSinkCallbacksTimeOfEveryPass) {
  struct SlowSink : RequestSink {
    void OnPreview(const DenoiseJob&) override {}
    void OnFinal(const DenoiseJob&) override { absl::SleepFor(absl::Milliseconds(20)); }
    void OnError(const absl::Status&) override {}
  };
  absl::Mutex mu;
  std::vector<absl::Duration> callbacks;
  options_.finals_thread = false;  // the final's decoding is on the pass thread, and counted there
  options_.on_callbacks = [&](absl::Duration d) {
    absl::MutexLock lock(&mu);
    callbacks.push_back(d);
  };
  Start();
  ScheduleRequest request;
  request.job = std::make_unique<FakeJob>(1, 3, std::make_shared<JobLog>());
  request.sink = std::make_shared<SlowSink>();
  request.cancelled = std::make_shared<std::atomic<bool>>(false);
  ASSERT_OK(scheduler_->Submit(std::move(request)));
  scheduler_->Shutdown();
  absl::MutexLock lock(&mu);
  ASSERT_EQ(callbacks.size(), 3u);
  EXPECT_LT(callbacks[0], absl::Milliseconds(15));
  EXPECT_LT(callbacks[1], absl::Milliseconds(15));
  EXPECT_GE(callbacks[2], absl::Milliseconds(20));
}

TEST_F(SchedulerTest, DestructorDrains) {
  Start();
  std::vector<Client> clients(5);
  for (int i = 0; i < 5; ++i) ASSERT_OK(Submit(&clients[i], i, 50));
  scheduler_.reset();
  for (auto& c : clients) {
    EXPECT_EQ(c.sink->finals(), 1);
    EXPECT_EQ(c.log->steps, 50);
  }
}

// A sink whose OnFinal blocks until the test opens its gate, and which records the thread
// it ran on and the order finals arrived in.
class GatedFinalSink : public RequestSink {
 public:
  GatedFinalSink(int id, absl::Mutex* mu, bool* open, std::vector<int>* order, std::thread::id* thread)
      : id_(id), mu_(mu), open_(open), order_(order), thread_(thread) {}
  void OnPreview(const DenoiseJob&) override {}
  void OnFinal(const DenoiseJob&) override {
    absl::MutexLock lock(mu_);
    mu_->Await(absl::Condition(open_));
    order_->push_back(id_);
    *thread_ = std::this_thread::get_id();
  }
  void OnError(const absl::Status&) override {}

 private:
  const int id_;
  absl::Mutex* mu_;
  bool* open_;
  std::vector<int>* order_;
  std::thread::id* thread_;
};

// With finals_thread, a final that takes long does not hold up the next pass, and it is
// delivered on another thread than the passes.
TEST_F(SchedulerTest, FinalsThreadLetsPassesRunWhileAFinalIsDelivered) {
  options_.finals_thread = true;
  Start();
  absl::Mutex mu;
  bool open = false;
  std::vector<int> order;
  std::thread::id final_thread;
  ScheduleRequest quick;
  quick.job = std::make_unique<FakeJob>(1, 1, std::make_shared<JobLog>());
  quick.sink = std::make_shared<GatedFinalSink>(1, &mu, &open, &order, &final_thread);
  quick.cancelled = std::make_shared<std::atomic<bool>>(false);
  Client slow;
  ASSERT_OK(scheduler_->Submit(std::move(quick)));
  ASSERT_OK(Submit(&slow, 2, 5));
  // All five passes of the long job run while the short job's final is still held (the
  // long job's own final then waits behind it: finals arrive in the order they finished).
  ASSERT_TRUE(engine_.WaitForPass(5));
  const absl::Time give_up = absl::Now() + kTimeout;
  while (slow.log->steps < 5 && absl::Now() < give_up) absl::SleepFor(absl::Milliseconds(1));
  EXPECT_EQ(slow.log->steps, 5);
  EXPECT_EQ(slow.sink->terminal(), 0);
  // The finals thread picks the held final up on its own time; once it has, it is busy.
  while (scheduler_->busy_for() == absl::ZeroDuration() && absl::Now() < give_up) absl::SleepFor(absl::Milliseconds(1));
  EXPECT_GT(scheduler_->busy_for(), absl::ZeroDuration()) << "a final in progress counts as busy";
  {
    absl::MutexLock lock(&mu);
    EXPECT_TRUE(order.empty());
    open = true;
  }
  scheduler_->Shutdown();
  EXPECT_EQ(slow.sink->finals(), 1);
  absl::MutexLock lock(&mu);
  EXPECT_THAT(order, ElementsAre(1));
  EXPECT_NE(final_thread, std::thread::id());
  EXPECT_NE(final_thread, std::this_thread::get_id());
  EXPECT_EQ(scheduler_->busy_for(), absl::ZeroDuration());
}

// Finals that cannot be delivered as fast as passes make them stop the passes once
// max_batch of them are waiting (bounded memory), and all arrive, in order, on Shutdown.
TEST_F(SchedulerTest, FinalsThreadBacklogIsBoundedAndDrainedByShutdown) {
  options_.finals_thread = true;
  options_.max_batch = 1;
  Start();
  absl::Mutex mu;
  bool open = false;
  std::vector<int> order;
  std::thread::id final_thread;
  constexpr int kJobs = 6;
  for (int i = 0; i < kJobs; ++i) {
    ScheduleRequest r;
    r.job = std::make_unique<FakeJob>(i, 1, std::make_shared<JobLog>());
    r.sink = std::make_shared<GatedFinalSink>(i, &mu, &open, &order, &final_thread);
    r.cancelled = std::make_shared<std::atomic<bool>>(false);
    ASSERT_OK(scheduler_->Submit(std::move(r)));
  }
  // Pass 1's final is being delivered (held), pass 2's waits, pass 3's is one too many.
  ASSERT_TRUE(engine_.WaitForPass(3));
  absl::SleepFor(absl::Milliseconds(50));
  EXPECT_EQ(engine_.passes().size(), 3u);
  std::thread shutdown([&] { scheduler_->Shutdown(); });
  absl::SleepFor(absl::Milliseconds(20));
  {
    absl::MutexLock lock(&mu);
    EXPECT_TRUE(order.empty()) << "Shutdown returned no final yet";
    open = true;
  }
  shutdown.join();
  absl::MutexLock lock(&mu);
  EXPECT_THAT(order, ElementsAre(0, 1, 2, 3, 4, 5));
  EXPECT_EQ(engine_.passes().size(), static_cast<size_t>(kJobs));
}

// Many threads, random lengths, cancellations and expired deadlines: every accepted request
// hears exactly one terminal callback and the engine never sees a finished job.
class EveryRequestTest : public SchedulerTest, public ::testing::WithParamInterface<std::tuple<bool, int>> {};

TEST_P(EveryRequestTest, EveryAcceptedRequestCompletesExactlyOnce) {
  options_.finals_thread = std::get<0>(GetParam());
  options_.lanes = std::get<1>(GetParam());
  options_.max_batch = 8;
  options_.max_queue = 1000;
  options_.max_wait = absl::Milliseconds(1);
  Start();
  constexpr int kThreads = 4, kPerThread = 60;
  std::vector<Client> clients(kThreads * kPerThread);
  std::vector<int> totals(clients.size());
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      std::mt19937 rng(t);
      for (int k = 0; k < kPerThread; ++k) {
        const int i = t * kPerThread + k;
        totals[i] = 1 + static_cast<int>(rng() % 20);
        const bool expired = i % 11 == 0 && i % 7 != 0;
        const absl::Time deadline = expired ? clock_.Now() - absl::Seconds(1) : absl::InfiniteFuture();
        ASSERT_OK(Submit(&clients[i], i, totals[i], /*preview_every=*/i % 3, deadline));
        if (i % 7 == 0) clients[i].cancelled->store(true);
        if (k % 10 == 0) absl::SleepFor(absl::Milliseconds(1));
      }
    });
  }
  for (auto& th : threads) th.join();
  scheduler_->Shutdown(true);
  for (size_t i = 0; i < clients.size(); ++i) {
    RecordingSink& sink = *clients[i].sink;
    ASSERT_EQ(sink.terminal(), 1) << "request " << i;
    EXPECT_FALSE(sink.preview_after_terminal());
    if (i % 7 == 0) {
      // Cancelled right after Submit; it may have finished first.
      if (sink.finals() == 0) {
        EXPECT_EQ(sink.error().code(), absl::StatusCode::kCancelled);
      }
    } else if (i % 11 == 0) {  // expired on arrival
      EXPECT_EQ(sink.error().code(), absl::StatusCode::kDeadlineExceeded) << "request " << i;
      EXPECT_EQ(clients[i].log->steps, 0);
    } else {
      EXPECT_EQ(sink.finals(), 1) << "request " << i;
      EXPECT_EQ(sink.final_steps(), totals[i]);
      EXPECT_EQ(clients[i].log->steps, totals[i]);
    }
  }
  EXPECT_FALSE(engine_.stepped_done_job());
  EXPECT_LE(engine_.most_at_once(), options_.lanes);
  // Passes and jobs of the lanes all told: a job stepped in two lanes would show here.
  std::vector<int> stepped(clients.size(), 0);
  for (const auto& pass : engine_.passes())
    for (int id : pass) ++stepped[id];
  for (size_t i = 0; i < clients.size(); ++i) EXPECT_EQ(stepped[i], clients[i].log->steps.load()) << "request " << i;
  for (const auto& pass : engine_.passes()) {
    EXPECT_LE(pass.size(), 8u);
    EXPECT_EQ(Sorted(pass), [&] {
      auto v = Sorted(pass);
      v.erase(std::unique(v.begin(), v.end()), v.end());
      return v;
    }()) << "a job appeared twice in one pass";
  }
}

INSTANTIATE_TEST_SUITE_P(FinalsThreadAndLanes, EveryRequestTest,
                         ::testing::Combine(::testing::Bool(), ::testing::Values(1, 3)));

// Lanes (Options::lanes): passes that run at once, each with jobs of its own.
TEST_F(SchedulerTest, LanesRunTheirPassesAtOnceAndShareTheJobsEvenly) {
  options_.lanes = 2;
  // One job each: the second lane takes the second while the first is held in its pass.
  Client a, b;
  StartHeldInAFirstPass(&a);
  ASSERT_OK(Submit(&b, 1, 1));
  ASSERT_TRUE(engine_.WaitForPass(2));
  EXPECT_EQ(engine_.most_at_once(), 2);
  EXPECT_EQ(scheduler_->active(), 2);
  // Eight more wait; once both lanes are free, each takes about half (their next passes are
  // held, so neither lane can finish its share and take more before the other has taken its).
  std::vector<Client> more(8);
  for (int i = 0; i < 8; ++i) ASSERT_OK(Submit(&more[i], 10 + i, 1));
  EXPECT_EQ(scheduler_->queue_depth(), 8);
  engine_.Allow(2);
  ASSERT_TRUE(engine_.WaitForPass(4));
  const auto passes = engine_.passes();
  ASSERT_EQ(passes.size(), 4u);
  EXPECT_THAT(passes[0], ElementsAre(0));
  EXPECT_THAT(passes[1], ElementsAre(1));
  // 4 and 4; or 5 and 3 when the first lane back still counts the other's last job as
  // active (its share of 9 is 5).
  EXPECT_EQ(passes[2].size() + passes[3].size(), 8u);
  EXPECT_GE(std::min(passes[2].size(), passes[3].size()), 3u);
  EXPECT_EQ(scheduler_->queue_depth(), 0);
  engine_.Release();
  for (Client& c : more) ASSERT_TRUE(c.sink->WaitTerminal());
  for (Client* c : {&a, &b}) EXPECT_EQ(c->sink->finals(), 1);
}

// A lane with free slots takes a request even while another lane has a full batch: no
// request waits while some lane could run it.
TEST_F(SchedulerTest, AnIdleLaneTakesWhatAFullLaneCannot) {
  options_.lanes = 2;
  options_.max_batch = 2;
  engine_.HoldAfter(0);
  Start();
  std::vector<Client> first(2);
  ASSERT_OK(scheduler_->SubmitAll(Group(first, 0, /*steps=*/3)));
  ASSERT_TRUE(engine_.WaitForPass(1));
  Client late;
  ASSERT_OK(Submit(&late, 7, 1));
  ASSERT_TRUE(engine_.WaitForPass(2));  // the other lane, while the first still holds its pass
  EXPECT_THAT(engine_.passes()[1], ElementsAre(7));
  engine_.Release();
  ASSERT_TRUE(late.sink->WaitTerminal());
  for (Client& c : first) ASSERT_TRUE(c.sink->WaitTerminal());
  EXPECT_EQ(first[0].log->steps, 3);
}

// max_queue counts beyond every lane's free slots; SubmitAll's group stays in one lane.
TEST_F(SchedulerTest, LanesQueueBoundAndGroupsInOneLane) {
  options_.lanes = 2;
  options_.max_batch = 2;
  options_.max_queue = 0;
  std::vector<Client> c(5);
  StartHeldInAFirstPass(&c[0]);
  ASSERT_OK(Submit(&c[1], 1, 1));
  ASSERT_TRUE(engine_.WaitForPass(2));
  // Two lanes of two slots, two taken: two more fit, a fifth does not.
  ASSERT_OK(Submit(&c[2], 2, 1));
  ASSERT_OK(Submit(&c[3], 3, 1));
  EXPECT_STATUS_IS(Submit(&c[4], 4, 1), absl::StatusCode::kResourceExhausted, "queue full");
  engine_.Release();
  for (int i = 0; i < 4; ++i) ASSERT_TRUE(c[i].sink->WaitTerminal());
  EXPECT_EQ(c[4].sink->terminal(), 0);

  // An idle scheduler puts a group of three into one lane's pass, not two here and one there
  // (each lane's even share would be two).
  options_.max_batch = 3;
  scheduler_.reset();
  FakeEngine engine;
  auto scheduler = BatchScheduler::Create(options_, &engine);
  ASSERT_OK(scheduler);
  std::vector<Client> g(3);
  ASSERT_OK((*scheduler)->SubmitAll(Group(g, 20)));
  for (Client& x : g) ASSERT_TRUE(x.sink->WaitTerminal());
  (*scheduler)->Shutdown(true);
  ASSERT_EQ(engine.passes().size(), 1u);
  EXPECT_THAT(Sorted(engine.passes()[0]), ElementsAre(20, 21, 22));
}

TEST_F(SchedulerTest, LanesOutOfRangeAreRejected) {
  BatchScheduler::Options bad = options_;
  for (int lanes : {0, -1, BatchScheduler::Options::kMaxLanes + 1}) {
    bad.lanes = lanes;
    EXPECT_STATUS_IS(BatchScheduler::Create(bad, &engine_), absl::StatusCode::kInvalidArgument,
                     "lanes must be in [1, 16]");
  }
  bad.lanes = BatchScheduler::Options::kMaxLanes;
  EXPECT_OK(BatchScheduler::Create(bad, &engine_));
}

}  // namespace
}  // namespace walkgen
