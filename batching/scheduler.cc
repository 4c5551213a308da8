#include "batching/scheduler.h"

#include <algorithm>
#include <deque>
#include <iterator>
#include <thread>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/container/inlined_vector.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "absl/types/span.h"

namespace walkgen {
namespace {

// One accepted request. Its sink hears exactly one terminal callback: Finish and Fail move
// the sink out, so a second call is impossible, and an Entry destroyed without either still
// tells its sink (a scheduler bug must not leave a client stream hanging forever).
class Entry {
 public:
  Entry(ScheduleRequest request, absl::Time enqueued_at, uint64_t group)
      : request_(std::move(request)), enqueued_at_(enqueued_at), group_(group) {}
  ~Entry() {
    if (request_.sink != nullptr) {
      request_.sink->OnError(absl::InternalError("batch scheduler dropped the request without completing it"));
    }
  }
  Entry(const Entry&) = delete;
  Entry& operator=(const Entry&) = delete;

  DenoiseJob* job() const { return request_.job.get(); }
  absl::Time enqueued_at() const { return enqueued_at_; }
  // Requests submitted together (SubmitAll) share a group (0: none), admitted into one lane.
  uint64_t group() const { return group_; }

  // Why this request must leave before the next pass, or OK if it may stay.
  absl::Status CheckAlive(absl::Time now) const {
    if (request_.cancelled != nullptr && request_.cancelled->load(std::memory_order_acquire)) {
      return absl::CancelledError("request cancelled");
    }
    if (request_.deadline <= now) {
      return absl::DeadlineExceededError(
          absl::StrCat("deadline passed after ", request_.job->steps_done(), " of ",
                       request_.job->total_steps(), " steps"));
    }
    return absl::OkStatus();
  }

  bool PreviewDue() const {
    const int every = request_.preview_every;
    return every > 0 && !request_.job->done() && request_.job->steps_done() % every == 0;
  }
  void Preview() { request_.sink->OnPreview(*request_.job); }
  void Finish() {
    std::shared_ptr<RequestSink> sink = std::move(request_.sink);
    sink->OnFinal(*request_.job);
  }
  void Fail(const absl::Status& status) {
    std::shared_ptr<RequestSink> sink = std::move(request_.sink);
    sink->OnError(status);
  }

  // Set by the scheduler thread after a pass: the entry leaves the active set.
  bool leaving = false;
  // Passes in a row this entry was active but not stepped (its network waited).
  int skipped = 0;

 private:
  ScheduleRequest request_;
  const absl::Time enqueued_at_;  // real time, for max_wait
  const uint64_t group_;
};

using Dropped = std::vector<std::pair<std::unique_ptr<Entry>, absl::Status>>;

// Lets Shutdown recognise a call from a sink callback, which must not join its own thread.
thread_local const void* current_scheduler = nullptr;

}  // namespace

class BatchScheduler::Impl {
 public:
  Impl(const Options& options, DenoiseEngine* engine)
      : options_(options),
        engine_(engine),
        now_(options.now ? options.now : [] { return absl::Now(); }),
        active_(options.lanes),
        lanes_(options.lanes),
        finals_thread_(options.finals_thread ? std::thread([this] { RunFinals(); }) : std::thread()) {
    // Last: each lane's thread may read everything above at once.
    for (int lane = 0; lane < options.lanes; ++lane) lanes_[lane].thread = std::thread([this, lane] { Run(lane); });
  }

  ~Impl() { Shutdown(/*drain=*/true); }

  static absl::Status Validate(const ScheduleRequest& request) {
    if (request.job == nullptr) return absl::InvalidArgumentError("request has no job");
    if (request.sink == nullptr) return absl::InvalidArgumentError("request has no sink");
    if (request.preview_every < 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("preview_every must be >= 0, got ", request.preview_every));
    }
    if (request.job->done()) {
      // Step() must advance every job by one step, so a job with nothing left cannot join.
      return absl::InvalidArgumentError(
          absl::StrCat("job has no steps left (steps_done=", request.job->steps_done(),
                       ", total_steps=", request.job->total_steps(), ")"));
    }
    return absl::OkStatus();
  }

  // Submit and SubmitAll: validates every request, then queues all or none.
  absl::Status Enqueue(absl::Span<ScheduleRequest> requests) {
    for (const ScheduleRequest& r : requests)
      if (absl::Status s = Validate(r); !s.ok()) return s;
    absl::MutexLock lock(&mu_);
    if (stopping_) return absl::UnavailableError("batch scheduler is shutting down");
    // Requests that fit a free slot are admitted at the next pass, so they do not count as
    // waiting; max_queue bounds only the backlog beyond every lane's max_batch.
    const int free_slots = std::max(0, options_.lanes * options_.max_batch - TotalActiveLocked());
    if (static_cast<int64_t>(queue_.size() + requests.size()) > int64_t{options_.max_queue} + free_slots) {
      return absl::ResourceExhaustedError(
          absl::StrCat("queue full (max_queue=", options_.max_queue, ")"));
    }
    const absl::Time now = absl::Now();
    const uint64_t group = requests.size() > 1 ? ++groups_ : 0;
    for (ScheduleRequest& r : requests) queue_.push_back(std::make_unique<Entry>(std::move(r), now, group));
    return absl::OkStatus();
  }

  void Shutdown(bool drain) {
    {
      absl::MutexLock lock(&mu_);
      stopping_ = true;
      if (!drain) drain_ = false;  // a later non-draining call may cut a drain short
    }
    if (current_scheduler == this) return;  // called from a sink: the loop ends on its own
    absl::MutexLock lock(&join_mu_);
    for (Lane& lane : lanes_)
      if (lane.thread.joinable()) lane.thread.join();
    // The pass loop has ended, so no final is added any more: deliver the last ones.
    {
      absl::MutexLock finals_lock(&finals_mu_);
      finals_stop_ = true;
    }
    if (finals_thread_.joinable()) finals_thread_.join();
  }

  int queue_depth() const {
    absl::MutexLock lock(&mu_);
    return static_cast<int>(queue_.size());
  }
  int active() const {
    absl::MutexLock lock(&mu_);
    return TotalActiveLocked();
  }
  absl::Duration busy_for() const {
    const absl::Time now = absl::Now();
    auto since = [&](const std::atomic<int64_t>& ns) {
      const int64_t v = ns.load(std::memory_order_acquire);
      return v == 0 ? absl::ZeroDuration() : std::max(absl::ZeroDuration(), now - absl::FromUnixNanos(v));
    };
    absl::Duration longest = since(final_since_ns_);
    for (const Lane& lane : lanes_) longest = std::max(longest, since(lane.busy_since_ns));
    return longest;
  }

 private:
  int TotalActiveLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    int total = 0;
    for (const auto& jobs : active_) total += static_cast<int>(jobs.size());
    return total;
  }
  // Whether `lane` may admit the queue's front request: it has a free slot and fewer jobs
  // than its even share of all active and waiting ones, so that the lanes' batches stay
  // alike in size (with one lane: whenever a slot is free). The least loaded lane with a
  // free slot always may, so no request waits while a lane could take it.
  bool MayAdmitLocked(int lane) const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    if (queue_.empty()) return false;
    const int have = static_cast<int>(active_[lane].size());
    if (have >= options_.max_batch) return false;
    const int64_t all = int64_t{TotalActiveLocked()} + static_cast<int64_t>(queue_.size());
    return have < (all + options_.lanes - 1) / options_.lanes;
  }
  bool HasWorkOrStopping(int lane) const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    return stopping_ || !active_[lane].empty() || MayAdmitLocked(lane);
  }
  bool BatchFullOrStopping() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    return stopping_ || static_cast<int>(queue_.size()) >= options_.max_batch;
  }
  bool FinalsDueOrStopping() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(finals_mu_) {
    return finals_stop_ || !finals_.empty();
  }
  bool FinalsHaveRoom() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(finals_mu_) {
    return static_cast<int>(finals_.size()) <= options_.max_batch;
  }

  // The finals thread: delivers finished requests in the order they finished.
  void RunFinals() {
    current_scheduler = this;
    for (;;) {
      std::unique_ptr<Entry> entry;
      {
        absl::MutexLock lock(&finals_mu_);
        finals_mu_.Await(absl::Condition(this, &Impl::FinalsDueOrStopping));
        if (finals_.empty()) return;  // stopping, and every final delivered
        entry = std::move(finals_.front());
        finals_.pop_front();
      }
      final_since_ns_.store(absl::ToUnixNanos(absl::Now()), std::memory_order_release);
      entry->Finish();
      entry.reset();
      final_since_ns_.store(0, std::memory_order_release);
    }
  }

  // Moves cancelled and expired requests (the lane's active ones and every queued one) into `dropped`.
  void SweepLocked(int lane, absl::Time now, Dropped* dropped) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    auto sweep = [&](auto& container) {
      auto keep = container.begin();
      for (auto it = container.begin(); it != container.end(); ++it) {
        absl::Status alive = (*it)->CheckAlive(now);
        if (alive.ok()) {
          if (keep != it) *keep = std::move(*it);
          ++keep;
        } else {
          dropped->emplace_back(std::move(*it), std::move(alive));
        }
      }
      container.erase(keep, container.end());
    };
    sweep(active_[lane]);
    sweep(queue_);
  }

  void AbortAllLocked(int lane, Dropped* dropped) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    const absl::Status status =
        absl::UnavailableError("batch scheduler shut down before the request completed");
    for (auto& entry : active_[lane]) dropped->emplace_back(std::move(entry), status);
    for (auto& entry : queue_) dropped->emplace_back(std::move(entry), status);
    active_[lane].clear();
    queue_.clear();
  }

  // Moves queued requests into the lane's free slots while its share allows; a request
  // submitted with others follows the first of its group into the lane (SubmitAll).
  void AdmitLocked(int lane) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    auto& active = active_[lane];
    uint64_t group = 0;
    while (!queue_.empty() && static_cast<int>(active.size()) < options_.max_batch) {
      const uint64_t next = queue_.front()->group();
      if (!(group != 0 && next == group) && !MayAdmitLocked(lane)) break;
      group = next;
      active.push_back(std::move(queue_.front()));
      queue_.pop_front();
    }
  }

  void Run(int lane) {
    current_scheduler = this;
    auto has_work = [this, lane]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return HasWorkOrStopping(lane); };
    for (;;) {
      Dropped dropped;
      std::vector<Entry*> batch;
      int depth = 0;
      bool finished = false;
      {
        absl::MutexLock lock(&mu_);
        mu_.Await(absl::Condition(&has_work));
        if (active_[lane].empty() && !BatchFullOrStopping() && options_.max_wait > absl::ZeroDuration() &&
            !queue_.empty()) {
          // A lone request waits (real time) for company, measured from its arrival.
          mu_.AwaitWithDeadline(absl::Condition(this, &Impl::BatchFullOrStopping),
                                queue_.front()->enqueued_at() + options_.max_wait);
        }
        if (stopping_ && !drain_) {
          AbortAllLocked(lane, &dropped);
        } else {
          SweepLocked(lane, now_(), &dropped);
          AdmitLocked(lane);
        }
        batch.reserve(active_[lane].size());
        for (const auto& entry : active_[lane]) batch.push_back(entry.get());
        depth = static_cast<int>(queue_.size());
        finished = stopping_ && queue_.empty() && active_[lane].empty();
      }
      // Callbacks (and any entry destruction) happen without the lock.
      for (auto& [entry, status] : dropped) entry->Fail(status);
      dropped.clear();
      if (!batch.empty()) RunPass(lane, batch, depth);
      if (finished) return;
    }
  }

  // Keeps in `batch` the jobs of the one network this pass steps (Options::max_network_skips).
  void ChooseNetwork(std::vector<Entry*>* batch) const {
    if (options_.max_network_skips == 0 || batch->size() < 2) return;
    struct Group {
      int network, size, most_skipped;
    };
    absl::InlinedVector<Group, 2> groups;
    for (Entry* entry : *batch) {
      const int network = entry->job()->network();
      auto it = std::find_if(groups.begin(), groups.end(), [&](const Group& g) { return g.network == network; });
      if (it == groups.end()) it = groups.insert(groups.end(), Group{network, 0, 0});
      ++it->size;
      it->most_skipped = std::max(it->most_skipped, entry->skipped);
    }
    if (groups.size() == 1) return;
    // A group with a job that has waited long enough goes first (the longest wait); else the
    // largest. Ties keep the group seen first, whose oldest job was admitted first.
    auto better = [&](const Group& a, const Group& b) {
      const bool a_due = a.most_skipped >= options_.max_network_skips;
      const bool b_due = b.most_skipped >= options_.max_network_skips;
      if (a_due != b_due) return a_due;
      if (a_due && a.most_skipped != b.most_skipped) return a.most_skipped > b.most_skipped;
      return a.size > b.size;
    };
    const Group* chosen = &groups[0];
    for (const Group& g : groups)
      if (better(g, *chosen)) chosen = &g;
    // In place and in order (std::stable_partition would take a buffer from the heap each pass).
    const int network = chosen->network;
    auto keep = batch->begin();
    for (auto it = batch->begin(); it != batch->end(); ++it) {
      if ((*it)->job()->network() == network) {
        *keep++ = *it;
      } else {
        ++(*it)->skipped;
      }
    }
    batch->erase(keep, batch->end());
  }

  // One entry's callback after a pass, if it has one.
  static bool HasCallback(const Entry& entry, bool pass_ok, bool finals_thread) {
    return !pass_ok || (entry.leaving ? !finals_thread : entry.PreviewDue());
  }
  void Deliver(Entry* entry, const absl::Status& status) {
    if (!status.ok()) {
      entry->Fail(status);
    } else if (entry->leaving) {
      entry->Finish();
    } else {
      entry->Preview();
    }
  }

  void RunPass(int lane, std::vector<Entry*>& batch, int depth) {
    Lane& self = lanes_[lane];
    // Cleared on every way out, so a pass that ends is never reported as running.
    self.busy_since_ns.store(absl::ToUnixNanos(absl::Now()), std::memory_order_release);
    struct Idle {
      std::atomic<int64_t>* since;
      ~Idle() { since->store(0, std::memory_order_release); }
    } idle{&self.busy_since_ns};
    ChooseNetwork(&batch);
    for (Entry* entry : batch) entry->skipped = 0;
    std::vector<DenoiseJob*> jobs;
    jobs.reserve(batch.size());
    for (Entry* entry : batch) jobs.push_back(entry->job());

    const absl::Time start = absl::Now();
    const absl::Status status = engine_->Step(absl::MakeConstSpan(jobs));
    const absl::Duration latency = absl::Now() - start;

    for (Entry* entry : batch) entry->leaving = !status.ok() || entry->job()->done();
    std::vector<std::unique_ptr<Entry>> leaving;
    {
      absl::MutexLock lock(&mu_);
      auto& active = active_[lane];
      auto keep = std::stable_partition(active.begin(), active.end(),
                                        [](const std::unique_ptr<Entry>& e) { return !e->leaving; });
      std::move(keep, active.end(), std::back_inserter(leaving));
      active.erase(keep, active.end());
    }
    // Before the callbacks: a client that has its final must find the pass counted.
    if (options_.on_pass) {
      PassStats stats;
      stats.batch_size = static_cast<int>(batch.size());
      stats.queue_depth = depth;
      stats.latency = latency;
      options_.on_pass(stats);
    }
    // `batch` still points at the leaving entries: `leaving` owns them until the end.
    const absl::Time callbacks = absl::Now();
    std::vector<Entry*>& due = self.due;
    due.clear();
    for (Entry* entry : batch)
      if (HasCallback(*entry, status.ok(), options_.finals_thread)) due.push_back(entry);
    if (options_.parallel && due.size() > 1) {
      options_.parallel(static_cast<int>(due.size()), [&](int i) {
        // Whichever thread runs it, a callback is the scheduler's (see Shutdown).
        const void* outer = current_scheduler;
        current_scheduler = this;
        Deliver(due[i], status);
        current_scheduler = outer;
      });
    } else {
      for (Entry* entry : due) Deliver(entry, status);
    }
    due.clear();
    if (options_.finals_thread && status.ok() && !leaving.empty()) {
      absl::MutexLock lock(&finals_mu_);
      for (auto& entry : leaving) finals_.push_back(std::move(entry));
      // Waiting for room here is time in which no pass runs, so it counts as callbacks.
      finals_mu_.Await(absl::Condition(this, &Impl::FinalsHaveRoom));
    }
    leaving.clear();
    if (options_.on_callbacks) options_.on_callbacks(absl::Now() - callbacks);
  }

  const Options options_;
  DenoiseEngine* const engine_;
  const std::function<absl::Time()> now_;

  mutable absl::Mutex mu_;
  std::deque<std::unique_ptr<Entry>> queue_ ABSL_GUARDED_BY(mu_);
  uint64_t groups_ ABSL_GUARDED_BY(mu_) = 0;  // SubmitAll groups so far
  // Each lane's active jobs. A lane's are changed only by its own thread (under mu_), so the
  // Entry objects it holds stay valid for that thread between its locked sections.
  std::vector<std::vector<std::unique_ptr<Entry>>> active_ ABSL_GUARDED_BY(mu_);
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;
  bool drain_ ABSL_GUARDED_BY(mu_) = true;

  // What only a lane's own thread touches, besides its Unix ns when its running pass began
  // (0 when idle), which busy_for reads from any thread.
  struct Lane {
    std::atomic<int64_t> busy_since_ns{0};
    std::vector<Entry*> due;  // a pass's entries with a callback
    std::thread thread;
  };
  absl::Mutex join_mu_;  // concurrent Shutdown calls: one joins, the others wait for it

  // Finished requests waiting for the finals thread (Options::finals_thread).
  mutable absl::Mutex finals_mu_;
  std::deque<std::unique_ptr<Entry>> finals_ ABSL_GUARDED_BY(finals_mu_);
  bool finals_stop_ ABSL_GUARDED_BY(finals_mu_) = false;  // set once the pass loop has ended
  std::atomic<int64_t> final_since_ns_{0};  // Unix ns when the final being delivered began; 0 when idle

  // Last members: their threads start after everything above is initialised.
  std::vector<Lane> lanes_;
  std::thread finals_thread_;
};

absl::StatusOr<std::unique_ptr<BatchScheduler>> BatchScheduler::Create(const Options& options,
                                                                       DenoiseEngine* engine) {
  if (engine == nullptr) return absl::InvalidArgumentError("engine must not be null");
  if (options.max_batch < 1) {
    return absl::InvalidArgumentError(absl::StrCat("max_batch must be >= 1, got ", options.max_batch));
  }
  if (options.lanes < 1 || options.lanes > Options::kMaxLanes) {
    return absl::InvalidArgumentError(
        absl::StrCat("lanes must be in [1, ", Options::kMaxLanes, "], got ", options.lanes));
  }
  if (options.max_queue < 0) {
    return absl::InvalidArgumentError(absl::StrCat("max_queue must be >= 0, got ", options.max_queue));
  }
  if (options.max_network_skips < 0 || options.max_network_skips > Options::kMaxNetworkSkips) {
    return absl::InvalidArgumentError(absl::StrCat("max_network_skips must be in [0, ", Options::kMaxNetworkSkips,
                                                   "], got ", options.max_network_skips));
  }
  if (options.max_wait < absl::ZeroDuration()) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_wait must be >= 0, got ", absl::FormatDuration(options.max_wait)));
  }
  return std::unique_ptr<BatchScheduler>(
      new BatchScheduler(std::make_unique<Impl>(options, engine)));
}

BatchScheduler::BatchScheduler(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

BatchScheduler::~BatchScheduler() {
  if (impl_ != nullptr) impl_->Shutdown(/*drain=*/true);
}

absl::Status BatchScheduler::Submit(ScheduleRequest request) { return impl_->Enqueue(absl::MakeSpan(&request, 1)); }
absl::Status BatchScheduler::SubmitAll(std::vector<ScheduleRequest> requests) {
  return impl_->Enqueue(absl::MakeSpan(requests));
}
void BatchScheduler::Shutdown(bool drain) { impl_->Shutdown(drain); }
int BatchScheduler::queue_depth() const { return impl_->queue_depth(); }
int BatchScheduler::active() const { return impl_->active(); }
absl::Duration BatchScheduler::busy_for() const { return impl_->busy_for(); }

}  // namespace walkgen
