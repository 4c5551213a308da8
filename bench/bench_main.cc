// walkgen-bench: a closed-loop load generator for the walkgen service.
//
// N client threads each send their walks one after another (a new request as soon as the
// previous final arrives) over one shared channel, against an existing server (--target)
// or against in-process servers started here, one per --max_batch_list entry, so batching
// and no batching are compared in the same run on the same model. Prints one Markdown
// table row per (max_batch, sampler, clients); with --peak also the denoiser's achieved
// GFLOP/s against the machine's measured matrix-product peak. With --arrival_rates it also
// runs open-loop rows: walks arriving as a Poisson process at each rate, whether or not the
// earlier ones are done, as NPCs start walking in a game; their latency counts from arrival.
//
//   walkgen-bench                                   # in-process, models/walkgen.pt
//   walkgen-bench --random_model --tiny --clients_list=1,4 --samplers=ddim:5
//   walkgen-bench --target=host:50051 --metrics=host:9090
//   walkgen-bench --samplers=fast:3 --clients_list=16 --arrival_rates=50,100,150
#include <sys/resource.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <functional>
#include <memory>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "spdlog/spdlog.h"

#include "absl/flags/flag.h"
#include "base/flags.h"
#include "base/malloc_name.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "absl/synchronization/mutex.h"
#include "absl/synchronization/notification.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "bench/flops.h"
#include "bench/peak.h"
#include "bench/scrape.h"
#include "client/client.h"
#include "diffusion/motion_model.h"
#include "motion/dataset.h"
#include "motion/features.h"
#include "base/status_macros.h"
#include "diffusion/channels_last_conv.h"
#include "server/server.h"

ABSL_FLAG(std::string, target, "", "host:port of a running server; empty starts in-process servers");
ABSL_FLAG(std::string, metrics, "", "with --target: host:port of its metrics endpoint, for the batch-size column");
ABSL_FLAG(std::string, model, "models/walkgen.pt", "model file for in-process servers and --peak");
ABSL_FLAG(bool, random_model, false,
          "use a randomly initialised model of the default architecture (also the fallback when --model is missing)");
ABSL_FLAG(bool, tiny, false, "with a random model: a tiny U-Net (16 channels, one block per level) for smoke runs");
ABSL_FLAG(std::string, max_batch_list, "1,16", "in-process: one fresh server per max_batch");
ABSL_FLAG(std::string, finals_thread_list, "0",
          "in-process: 0 and/or 1, whether finals are decoded on the scheduler's finals thread (one server per entry "
          "and max_batch)");
ABSL_FLAG(std::string, network_skips_list, absl::StrCat(walkgen::BatchScheduler::Options{}.max_network_skips),
          "in-process: the scheduler's max_network_skips per server (0: the student's and the model's jobs share "
          "every pass as two forwards)");
ABSL_FLAG(std::string, parallel_decode_list, "1",
          "in-process: 0 and/or 1, whether a pass's walks are decoded on the LibTorch threads");
ABSL_FLAG(std::string, rows_per_thread_list, "1",
          "in-process: 0 and/or 1, whether a pass's rows are shared out between the LibTorch threads, each share "
          "through the whole network on one core (SetRowsPerThread)");
ABSL_FLAG(std::string, channels_last_list, "1",
          "in-process: 0 and/or 1, whether the denoiser keeps its activations channels-last (SetChannelsLast; "
          "0 is the plain layout, a rounding apart)");
ABSL_FLAG(std::string, lanes_list, absl::StrCat(walkgen::ServerOptions{}.batching.lanes),
          "in-process: the scheduler's lanes per server (passes that run at once, the --threads shared out "
          "between them)");
ABSL_FLAG(std::string, clients_list, "1,4,16,64", "concurrent clients per configuration");
ABSL_FLAG(std::string, samplers, "ddpm,ddim:20", "comma list of ddpm | ddim:<steps> | fast[:<steps>]");
ABSL_FLAG(std::string, fast_model, "auto",
          "few-step student for fast samplers: a file, \"auto\" (walkgen-fast.pt next to --model) or \"none\"");
ABSL_FLAG(std::string, arrival_rates, "",
          "also open-loop rows: walks arriving as a Poisson process at each of these rates (walks/s, comma list, each "
          "in (0, 10000]; empty: none); a walk's latency counts from its arrival, waiting for a free sender included");
ABSL_FLAG(int, arrival_walks, 64, "with --arrival_rates: walks per open-loop row (1 to 100000)");
ABSL_FLAG(int, arrival_senders, 64,
          "with --arrival_rates: at most this many walks in flight (1 to 1024), each sent from its own thread; a walk "
          "that arrives while all are busy waits for one, and its wait counts in its latency");
ABSL_FLAG(int, requests_per_client, 0, "walks per client; 0: ceil(max(clients, 16) / clients)");
ABSL_FLAG(double, seconds, 4.0, "walk length in seconds");
ABSL_FLAG(double, seconds_max, 0,
          "above --seconds: each walk's length drawn from [--seconds, this] by its seed (a mix of lengths, as games "
          "ask for; every pass then meets other shapes); 0: every walk --seconds long");
ABSL_FLAG(int, preview_every, 10, "ask for a preview every k steps (0: none, and no time-to-first-preview column)");
ABSL_FLAG(int, threads, 2, "LibTorch intra-op threads (in-process servers and --peak)");
ABSL_FLAG(std::string, precision, "auto", walkgen::kPrecisionFlagHelp);
ABSL_FLAG(int, max_wait_ms, static_cast<int>(absl::ToInt64Milliseconds(walkgen::BatchScheduler::Options{}.max_wait)),
          "in-process: scheduler max_wait (the server's default)");
ABSL_FLAG(int, max_queue, 256, "in-process: scheduler max_queue");
ABSL_FLAG(double, max_seconds_per_config, 120, "after this, a configuration's remaining requests are cancelled (row marked partial)");
ABSL_FLAG(bool, warmup, true,
          "one untimed short request per server before its configurations; in-process servers also make the passes "
          "of --warm_frames first, as walkgen-server does");
ABSL_FLAG(std::string, warm_frames, "120",
          "in-process, with --warmup: walk lengths in frames (comma list; empty for none) whose passes each server "
          "makes for every batch size before its rows, as walkgen-server --warm_frames (same default)");
ABSL_FLAG(bool, warm_rows, false,
          "before each row, one untimed round of it (one walk per client): the row then measures the steady "
          "state, without oneDNN making the kernels of each pass shape it meets first");
ABSL_FLAG(bool, peak, false, "also measure matmul peak and the denoiser's achieved GFLOP/s");
ABSL_FLAG(int, shape_mix_passes, 0,
          "with --peak and --seconds_max: time this many passes, each a new mix of 1 to 16 walks of lengths drawn "
          "from [--seconds, --seconds_max] (as open arrivals make them), against as many passes of the same walk "
          "counts at the longest length, whose shapes are made first");
ABSL_FLAG(std::string, peak_batches, "1,16", "with --peak: batch sizes at which MotionModel::Step is timed");
ABSL_FLAG(int, peak_steps, 10, "with --peak: timed Step calls per batch size (after 2 untimed)");
ABSL_FLAG(bool, server_logs, false, "in-process: keep the servers' per-request info logs (default: warnings only)");
ABSL_FLAG(uint64_t, seed, 1, "seed of the first walk; walk i uses seed + i");

namespace walkgen {
namespace {

struct SamplerChoice {
  v1::Sampler sampler = v1::SAMPLER_DDPM;
  int steps = 0;  // 0: the model's T (DDPM)
  std::string name;
};

// A list of 0s and 1s (a switch per in-process server).
absl::StatusOr<std::vector<int>> ParseOnOffList(const std::string& flag, const std::string& text) {
  absl::StatusOr<std::vector<int>> out = ParseIntList(flag, text, 0);
  if (!out.ok()) return out;
  for (int v : *out)
    if (v != 0 && v != 1) return absl::InvalidArgumentError(absl::StrCat("--", flag, ": each entry is 0 or 1"));
  return out;
}

absl::StatusOr<std::vector<SamplerChoice>> ParseSamplers(const std::string& text) {
  std::vector<SamplerChoice> out;
  for (absl::string_view part : absl::StrSplit(text, ',', absl::SkipWhitespace())) {
    SamplerChoice s;
    std::vector<absl::string_view> kv = absl::StrSplit(part, ':');
    if (kv[0] == "ddpm" && kv.size() == 1) {
      s.sampler = v1::SAMPLER_DDPM;
    } else if (kv[0] == "ddim" && kv.size() <= 2) {
      s.sampler = v1::SAMPLER_DDIM;
      s.steps = 20;
      if (kv.size() == 2 && (!absl::SimpleAtoi(kv[1], &s.steps) || s.steps < 1))
        return absl::InvalidArgumentError(absl::StrCat("--samplers: bad DDIM step count in \"", part, "\""));
    } else if (kv[0] == "fast" && kv.size() <= 2) {
      s.sampler = v1::SAMPLER_FAST;
      s.steps = SamplingLimits{}.default_fast_steps;
      if (kv.size() == 2 && (!absl::SimpleAtoi(kv[1], &s.steps) || s.steps < 1))
        return absl::InvalidArgumentError(absl::StrCat("--samplers: bad fast step count in \"", part, "\""));
    } else {
      return absl::InvalidArgumentError(
          absl::StrCat("--samplers: \"", part, "\" is not ddpm, ddim:<steps> or fast[:<steps>]"));
    }
    out.push_back(s);
  }
  if (out.empty()) return absl::InvalidArgumentError("--samplers: empty list");
  return out;
}

std::string CpuModel() {
  std::ifstream in("/proc/cpuinfo");
  std::string line;
  while (std::getline(in, line)) {
    if (absl::StartsWith(line, "model name")) {
      const size_t colon = line.find(':');
      if (colon != std::string::npos) return std::string(absl::StripAsciiWhitespace(line.substr(colon + 1)));
    }
  }
  return "unknown";
}

// The 1-minute load average, or -1 when /proc/loadavg cannot be read.
double LoadAverage() {
  std::ifstream in("/proc/loadavg");
  double v = -1;
  in >> v;
  return v;
}

// User + system CPU seconds this process has used.
double CpuSeconds() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return u.ru_utime.tv_sec + u.ru_stime.tv_sec + 1e-6 * (u.ru_utime.tv_usec + u.ru_stime.tv_usec);
}

// Nearest-rank percentile of an unsorted sample; NaN when empty.
double Percentile(std::vector<double> v, double p) {
  if (v.empty()) return std::nan("");
  std::sort(v.begin(), v.end());
  size_t rank = static_cast<size_t>(std::ceil(p / 100.0 * v.size()));
  rank = std::clamp<size_t>(rank, 1, v.size());
  return v[rank - 1];
}

std::string Fmt(double v, const char* format = "%.3f") {
  return std::isnan(v) ? std::string("-") : absl::StrFormat(format, v);
}

// Pass statistics of one configuration, fed by the in-process scheduler's on_pass hook.
struct PassTally {
  absl::Mutex mu;
  int64_t passes ABSL_GUARDED_BY(mu) = 0;
  int64_t jobs ABSL_GUARDED_BY(mu) = 0;
  double seconds ABSL_GUARDED_BY(mu) = 0;
  double callback_seconds ABSL_GUARDED_BY(mu) = 0;

  void AddCallbacks(absl::Duration d) {
    absl::MutexLock l(&mu);
    callback_seconds += absl::ToDoubleSeconds(d);
  }
  void Add(const PassStats& p) {
    absl::MutexLock l(&mu);
    ++passes;
    jobs += p.batch_size;
    seconds += absl::ToDoubleSeconds(p.latency);
  }
  PassCounters Snapshot() {
    absl::MutexLock l(&mu);
    return PassCounters{static_cast<double>(passes), static_cast<double>(jobs), seconds, callback_seconds};
  }
};

// How an in-process server schedules; -1 everywhere: a --target's own settings.
struct Scheduling {
  int finals_thread = -1;    // 0 or 1
  int network_skips = -1;    // BatchScheduler::Options::max_network_skips
  int parallel_decode = -1;  // 0 or 1
  int rows_per_thread = -1;  // 0 or 1 (SetRowsPerThread)
  int channels_last = -1;    // 0 or 1 (SetChannelsLast)
  int lanes = -1;            // BatchScheduler::Options::lanes
  bool SameBesidesFinals(const Scheduling& o) const {
    return network_skips == o.network_skips && parallel_decode == o.parallel_decode &&
           rows_per_thread == o.rows_per_thread && channels_last == o.channels_last && lanes == o.lanes;
  }
};

struct Row {
  int max_batch = 0;
  Scheduling scheduling;
  int clients = 0;
  double arrival_rate = 0;  // > 0: an open-loop row, walks arriving at this many a second
  std::string sampler;
  int requested = 0, completed = 0, cancelled = 0, failed = 0;
  double wall_s = 0;
  int64_t frames = 0;
  std::vector<double> latency_s, first_preview_s;
  double mean_batch = std::nan(""), mean_pass_ms = std::nan("");
  double mean_callbacks_ms = std::nan("");  // decoding and encoding after each pass
  std::string first_error;
  bool partial() const { return completed < requested; }
};

// Where pass counters come from: the in-process hook, a scrape, or nowhere.
using CounterSource = std::function<absl::StatusOr<PassCounters>()>;

// Walk `index` of a configuration. It cycles through the catalog so the load looks like
// many different callers; the seed makes each walk reproducible.
// A walk's length: --seconds, or with --seconds_max one drawn from its seed, so that every
// configuration of a run asks for the same mix.
float WalkSeconds(uint64_t seed) {
  const double lo = absl::GetFlag(FLAGS_seconds), hi = absl::GetFlag(FLAGS_seconds_max);
  if (!(hi > lo)) return static_cast<float>(lo);
  std::mt19937_64 rng(seed);
  return static_cast<float>(std::uniform_real_distribution<double>(lo, hi)(rng));
}

v1::SynthesizeRequest MakeRequest(const v1::Catalog& catalog, const SamplerChoice& sampler, uint64_t seed, int index) {
  v1::SynthesizeRequest r;
  r.set_content(catalog.contents(index % catalog.contents_size()).name());
  r.set_style(catalog.styles(index % catalog.styles_size()).name());
  r.set_seed(seed);
  r.set_seconds(WalkSeconds(seed));
  r.set_sampler(sampler.sampler);
  if (sampler.sampler != v1::SAMPLER_DDPM) r.set_steps(sampler.steps);
  r.set_preview_every(absl::GetFlag(FLAGS_preview_every));
  return r;
}

// One walk, its latency and time to first preview counted from `since` (when it was sent, or
// in an open-loop row when it arrived); the outcome is added to `row` under `mu`.
void RunWalk(WalkGenClient& client, const v1::SynthesizeRequest& request, absl::Time since, CancelToken* cancel,
             absl::Mutex* mu, Row* row) {
  absl::Time first_preview = absl::InfinitePast();
  int frames = 0;
  StreamCallbacks cb;
  cb.on_preview = [&](const v1::Preview&) {
    if (first_preview == absl::InfinitePast()) first_preview = absl::Now();
  };
  cb.on_final = [&](const v1::Final& f) { frames = f.poses_size(); };
  absl::Status s = client.SynthesizeStream(request, cb, cancel);
  const absl::Time done = absl::Now();
  absl::MutexLock l(mu);
  if (s.ok()) {
    ++row->completed;
    row->frames += frames;
    row->latency_s.push_back(absl::ToDoubleSeconds(done - since));
    if (first_preview != absl::InfinitePast())
      row->first_preview_s.push_back(absl::ToDoubleSeconds(first_preview - since));
  } else if (s.code() == absl::StatusCode::kCancelled && cancel->cancelled()) {
    ++row->cancelled;
  } else {
    ++row->failed;
    if (row->first_error.empty()) row->first_error = s.ToString();
  }
}

// One client's walks, one after another.
void RunClient(WalkGenClient& client, const std::function<v1::SynthesizeRequest(int)>& make_request, int first,
               int count, CancelToken* cancel, absl::Mutex* mu, Row* row) {
  for (int i = 0; i < count; ++i) {
    const v1::SynthesizeRequest request = make_request(first + i);
    RunWalk(client, request, absl::Now(), cancel, mu, row);
  }
}

// The mean batch size and pass time over the configuration, from the counters' difference.
void AddPassMeans(const absl::StatusOr<PassCounters>& before, const CounterSource& counters, Row* row) {
  if (!before.ok()) return;
  absl::StatusOr<PassCounters> after = counters();
  if (after.ok() && after->passes > before->passes) {
    const double passes = after->passes - before->passes;
    row->mean_batch = (after->jobs - before->jobs) / passes;
    row->mean_pass_ms = 1e3 * (after->seconds - before->seconds) / passes;
    row->mean_callbacks_ms = 1e3 * (after->callback_seconds - before->callback_seconds) / passes;
  }
}

// "ddpm/100", "ddim/20", "fast/3": the sampler and the passes it runs.
std::string SamplerLabel(const SamplerChoice& s, const v1::Catalog& catalog) {
  const int steps = s.sampler == v1::SAMPLER_DDPM ? static_cast<int>(catalog.limits().max_steps()) : s.steps;
  return absl::StrCat(s.sampler == v1::SAMPLER_DDPM ? "ddpm" : s.sampler == v1::SAMPLER_FAST ? "fast" : "ddim", "/", steps);
}

// Runs `body(thread, start, cancel, mu)` on `threads` threads and times the row: its wall time
// and, from `counters`, its passes. Past --max_seconds_per_config the walks in flight are
// cancelled and later ones fail at once (a cancelled token stays cancelled).
void TimeRow(int threads, const CounterSource& counters, Row* row,
             const std::function<void(int, absl::Time, CancelToken*, absl::Mutex*)>& body) {
  absl::StatusOr<PassCounters> before = absl::UnavailableError("no counters");
  if (counters) before = counters();
  CancelToken cancel;
  absl::Mutex mu;
  absl::Notification all_done;
  std::atomic<int> running{threads};
  const absl::Time start = absl::Now();
  std::vector<std::thread> pool;
  for (int c = 0; c < threads; ++c) {
    pool.emplace_back([&, c] {
      body(c, start, &cancel, &mu);
      if (running.fetch_sub(1) == 1) all_done.Notify();
    });
  }
  const absl::Duration budget = absl::Seconds(absl::GetFlag(FLAGS_max_seconds_per_config));
  if (!all_done.WaitForNotificationWithTimeout(budget)) cancel.Cancel();
  for (auto& t : pool) t.join();
  row->wall_s = absl::ToDoubleSeconds(absl::Now() - start);
  AddPassMeans(before, counters, row);
}

// `per_client` walks per client; 0: --requests_per_client's.
Row RunConfig(WalkGenClient& client, const v1::Catalog& catalog, int max_batch, const Scheduling& scheduling,
              int clients, const SamplerChoice& sampler, const CounterSource& counters, uint64_t* next_seed,
              int per_client = 0) {
  Row row;
  row.max_batch = max_batch;
  row.scheduling = scheduling;
  row.clients = clients;
  row.sampler = SamplerLabel(sampler, catalog);
  if (per_client <= 0) per_client = absl::GetFlag(FLAGS_requests_per_client);
  if (per_client <= 0) per_client = (std::max(clients, 16) + clients - 1) / clients;
  row.requested = per_client * clients;

  const uint64_t seed0 = *next_seed;
  *next_seed += row.requested;
  auto make_request = [&](int index) { return MakeRequest(catalog, sampler, seed0 + index, index); };
  TimeRow(clients, counters, &row, [&](int c, absl::Time, CancelToken* cancel, absl::Mutex* mu) {
    RunClient(client, make_request, c * per_client, per_client, cancel, mu, &row);
  });
  return row;
}

// An open-loop row: --arrival_walks walks arriving at `rate` a second, walk i due at the sum
// of i + 1 exponential gaps (drawn from --seed, so every configuration meets the same
// arrivals), sent by the first of --arrival_senders threads that is free.
Row RunOpenLoop(WalkGenClient& client, const v1::Catalog& catalog, int max_batch, const Scheduling& scheduling,
                double rate, const SamplerChoice& sampler, const CounterSource& counters, uint64_t* next_seed) {
  Row row;
  row.max_batch = max_batch;
  row.scheduling = scheduling;
  row.arrival_rate = rate;
  row.sampler = SamplerLabel(sampler, catalog);
  row.requested = absl::GetFlag(FLAGS_arrival_walks);
  const uint64_t seed0 = *next_seed;
  *next_seed += row.requested;
  std::vector<absl::Duration> due(row.requested);
  std::mt19937_64 rng(absl::GetFlag(FLAGS_seed) ^ 0xa441u);
  std::exponential_distribution<double> gap(rate);
  double t = 0;
  for (absl::Duration& d : due) d = absl::Seconds(t += gap(rng));
  std::atomic<int> next{0};
  const int senders = std::min(absl::GetFlag(FLAGS_arrival_senders), row.requested);
  TimeRow(senders, counters, &row, [&](int, absl::Time start, CancelToken* cancel, absl::Mutex* mu) {
    for (int i; (i = next.fetch_add(1)) < row.requested;) {
      const absl::Time arrival = start + due[i];
      // In short sleeps, so that a row cancelled at its budget does not wait out its arrivals.
      while (!cancel->cancelled() && absl::Now() < arrival)
        absl::SleepFor(std::min(arrival - absl::Now(), absl::Milliseconds(50)));
      RunWalk(client, MakeRequest(catalog, sampler, seed0 + i, i), arrival, cancel, mu, &row);
    }
  });
  return row;
}

std::string TableHeader() {
  return "| max_batch | finals thread | clients | sampler/steps | walks done | walks/s | frames/s | latency p50 s | p95 s | p99 s | "
         "first preview p50 s | p95 s | mean batch | pass ms | decode ms/pass | network skips | parallel decode | "
         "rows per thread | channels-last | lanes | note |\n"
         "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|";
}

// "16", or for an open-loop row "open 50/s".
std::string ClientsLabel(const Row& r) {
  return r.arrival_rate > 0 ? absl::StrCat("open ", r.arrival_rate, "/s") : absl::StrCat(r.clients);
}

// "16 clients", or "arrivals at 50/s".
std::string LoadLabel(const Row& r) {
  return r.arrival_rate > 0 ? absl::StrCat("arrivals at ", r.arrival_rate, "/s") : absl::StrCat(r.clients, " clients");
}

std::string TableRow(const Row& r) {
  std::string note;
  if (r.partial()) note = absl::StrCat("partial: ", r.cancelled, " cancelled at the time budget");
  if (r.failed > 0) absl::StrAppend(&note, note.empty() ? "" : "; ", r.failed, " failed");
  const Scheduling& v = r.scheduling;
  auto on_off = [](int x) -> std::string { return x < 0 ? "-" : x ? "on" : "off"; };
  return absl::StrCat("| ", r.max_batch, " | ", on_off(v.finals_thread), " | ",
                      ClientsLabel(r), " | ", r.sampler, " | ", r.completed, "/", r.requested, " | ",
                      Fmt(r.completed / r.wall_s, "%.2f"), " | ", Fmt(r.frames / r.wall_s, "%.0f"), " | ",
                      Fmt(Percentile(r.latency_s, 50)), " | ", Fmt(Percentile(r.latency_s, 95)), " | ",
                      Fmt(Percentile(r.latency_s, 99)), " | ", Fmt(Percentile(r.first_preview_s, 50)), " | ",
                      Fmt(Percentile(r.first_preview_s, 95)), " | ", Fmt(r.mean_batch, "%.2f"), " | ",
                      Fmt(r.mean_pass_ms, "%.1f"), " | ", Fmt(r.mean_callbacks_ms, "%.1f"), " | ",
                      v.network_skips < 0 ? "-" : absl::StrCat(v.network_skips), " | ", on_off(v.parallel_decode),
                      " | ", on_off(v.rows_per_thread), " | ", on_off(v.channels_last), " | ",
                      v.lanes < 0 ? "-" : absl::StrCat(v.lanes), " | ", note, " |");
}

absl::StatusOr<std::shared_ptr<MotionModel>> GetModel() {
  const std::string path = absl::GetFlag(FLAGS_model);
  if (!absl::GetFlag(FLAGS_random_model)) {
    if (std::ifstream(path).good()) {
      absl::StatusOr<std::unique_ptr<MotionModel>> m = MotionModel::Load(path);
      if (!m.ok()) return m.status();
      if (const std::string student = ResolveStudentPath(absl::GetFlag(FLAGS_fast_model), path); !student.empty()) {
        RETURN_IF_ERROR((*m)->AttachStudentFile(student));
        std::fprintf(stderr, "few-step student: %s (%s)\n", student.c_str(), (*m)->info().student_version.c_str());
      }
      std::fprintf(stderr, "model: %s (%s)\n", path.c_str(), (*m)->info().version.c_str());
      return std::shared_ptr<MotionModel>(std::move(m).value());
    }
    std::fprintf(stderr, "model: %s not found, falling back to --random_model\n", path.c_str());
  }
  ModelConfig config;  // the shipped architecture, so timings are representative
  if (absl::GetFlag(FLAGS_tiny)) {
    config.base_channels = 16;
    config.embed_dim = 16;
    config.blocks_per_level = 1;
  }
  // The dataset's skeleton, so the feature size (and the FLOPs per frame) is the real model's;
  // identity normalisation, since a random model was never fitted to data.
  const Skeleton skeleton = BandaiNamcoSkeleton();
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(skeleton);
  if (!spec.ok()) return spec.status();
  NormStats unit;
  unit.mean.assign(spec->Dim(), 0.f);
  unit.std.assign(spec->Dim(), 1.f);
  absl::StatusOr<std::unique_ptr<MotionModel>> m = MotionModel::CreateRandom(config, skeleton, unit, /*seed=*/1);
  if (!m.ok()) return m.status();
  std::fprintf(stderr, "model: random, base_channels=%d embed_dim=%d blocks_per_level=%d (%lld parameters)\n",
               config.base_channels, config.embed_dim, config.blocks_per_level,
               static_cast<long long>((*m)->info().parameters));
  return std::shared_ptr<MotionModel>(std::move(m).value());
}

// Times MotionModel::Step for `batch` jobs of `frames` frames: the median of `timed` calls
// after 2 untimed ones. Each call is one forward plus every job's sampler update.
// `batch` fresh DDIM jobs of `frames` frames with enough steps for `steps` calls of Step.
struct StepJobs {
  std::vector<std::unique_ptr<DenoiseJob>> jobs;
  std::vector<DenoiseJob*> ptrs;
};
// DDIM jobs of the given lengths, with all of the model's steps to take.
absl::StatusOr<StepJobs> MakeStepJobsOf(MotionModel& model, const std::vector<int>& lengths) {
  const ModelInfo& info = model.info();
  StepJobs out;
  for (size_t b = 0; b < lengths.size(); ++b) {
    SampleSpec spec;
    spec.content = static_cast<int>(b % info.contents.size());
    spec.style = static_cast<int>(b % info.styles.size());
    spec.seed = 1000 + b;
    spec.frames = lengths[b];
    spec.sampler = SamplerKind::kDdim;
    spec.steps = info.diffusion_steps;  // enough steps for every call below
    ASSIGN_OR_RETURN(std::unique_ptr<DenoiseJob> job, model.NewJob(spec));
    out.ptrs.push_back(job.get());
    out.jobs.push_back(std::move(job));
  }
  return out;
}

absl::StatusOr<StepJobs> MakeStepJobs(MotionModel& model, int batch, int frames, int steps) {
  const ModelInfo& info = model.info();
  if (steps > info.diffusion_steps)
    return absl::InvalidArgumentError(
        absl::StrCat("--peak_steps: ", steps - 2, " + 2 warm-up exceed the model's ", info.diffusion_steps, " steps"));
  return MakeStepJobsOf(model, std::vector<int>(batch, frames));
}

// Seconds of one Step over `jobs`.
absl::StatusOr<double> TimeOneStep(MotionModel& model, StepJobs* jobs) {
  const absl::Time t0 = absl::Now();
  if (absl::Status s = model.Step(absl::MakeSpan(jobs->ptrs)); !s.ok()) return s;
  return absl::ToDoubleSeconds(absl::Now() - t0);
}

// Median time of one Step at `batch` over `timed` steps after 2 untimed.
absl::StatusOr<double> TimeStep(MotionModel& model, int batch, int frames, int timed) {
  ASSIGN_OR_RETURN(StepJobs jobs, MakeStepJobs(model, batch, frames, timed + 2));
  std::vector<double> times;
  for (int i = 0; i < timed + 2; ++i) {
    ASSIGN_OR_RETURN(double t, TimeOneStep(model, &jobs));
    if (i >= 2) times.push_back(t);
  }
  return Percentile(times, 50);
}

constexpr char kOneThreadNorms[] = "group norms on one thread";
constexpr char kSeparateFilm[] = "FiLM in passes of its own (not in the group norm's)";
constexpr char kWholeBatch[] = "every layer over the whole batch on all threads (rows not shared out)";
constexpr char kSerialPrep[] = "the jobs' rows gathered and their noise drawn on one thread";
constexpr char kPlainLayout[] = "activations in the plain layout (not channels-last; other bits)";
constexpr char kSeparateSilu[] =
    "SiLU and the bf16 narrowing in passes of their own (not in the group norm's; other bits)";

// A step lever: what to switch on before its step and back after.
struct StepVariant {
  std::string name;
  std::function<void()> on, off;
};

// Median step time of each variant at `batch`, the variants taking turns in short blocks (2
// untimed steps after each switch, then 3 timed), so that drift falls on all alike. Timed one
// whole variant after the other, whichever ran second looked up to 20% faster; switched every
// step, each change of the thread count cost about 10 ms (bench/README.md).
absl::StatusOr<std::vector<double>> TimeVariants(MotionModel& model, int batch, int frames, int timed,
                                                 const std::vector<StepVariant>& variants) {
  constexpr int kWarm = 2, kTimed = 3;
  const int rounds = std::max(1, (timed + kTimed - 1) / kTimed);
  std::vector<StepJobs> jobs;
  for (size_t v = 0; v < variants.size(); ++v) {
    ASSIGN_OR_RETURN(StepJobs j, MakeStepJobs(model, batch, frames, rounds * (kWarm + kTimed)));
    jobs.push_back(std::move(j));
  }
  std::vector<std::vector<double>> times(variants.size());
  for (int r = 0; r < rounds; ++r) {
    for (size_t v = 0; v < variants.size(); ++v) {
      if (variants[v].on) variants[v].on();
      for (int i = 0; i < kWarm + kTimed; ++i) {
        absl::StatusOr<double> t = TimeOneStep(model, &jobs[v]);
        if (!t.ok()) {
          if (variants[v].off) variants[v].off();
          return t.status();
        }
        if (i >= kWarm) times[v].push_back(*t);
      }
      if (variants[v].off) variants[v].off();
    }
  }
  std::vector<double> out;
  for (const auto& t : times) out.push_back(Percentile(t, 50));
  return out;
}

absl::StatusOr<std::string> PeakReport(MotionModel& model, int frames) {
  ASSIGN_OR_RETURN(std::vector<int> batches, ParseIntList("peak_batches", absl::GetFlag(FLAGS_peak_batches)));
  ASSIGN_OR_RETURN(DenoiserFlops flops, CountDenoiserFlops(model.config()));
  ASSIGN_OR_RETURN(double per_sample_step, FlopsPerSampleStep(model.config(), frames));
  // The denoiser first: the peak measurement changes the BLAS thread count while it runs.
  // And in the other precision where the CPU has both, so the two compare in one run.
  const ConvPrecision precision = CurrentConvPrecision();
  const ConvPrecision other = precision == ConvPrecision::kBfloat16 ? ConvPrecision::kFloat32 : ConvPrecision::kBfloat16;
  const bool both = CpuHasNativeBf16();
  std::vector<double> step_s, other_s;
  for (int b : batches) {
    ASSIGN_OR_RETURN(double t, TimeStep(model, b, frames, absl::GetFlag(FLAGS_peak_steps)));
    step_s.push_back(t);
    if (!both) continue;
    RETURN_IF_ERROR(SetConvPrecision(other).status());
    absl::StatusOr<double> o = TimeStep(model, b, frames, absl::GetFlag(FLAGS_peak_steps));
    RETURN_IF_ERROR(SetConvPrecision(precision).status());
    if (!o.ok()) return o.status();
    other_s.push_back(*o);
  }
  double peak = 0;
  std::string out = "### Compute\n\n";
  for (int n : {1024, 2048}) {
    ASSIGN_OR_RETURN(MatmulPeak p, MeasureMatmulPeak(n, 5));
    absl::StrAppendFormat(&out, "- fp32 matmul %dx%d, %d threads, best of 5: %.1f GFLOP/s (%.2f ms)\n", n, n,
                          p.threads, p.gflops, 1e3 * p.best_s);
    peak = std::max(peak, p.gflops);
  }
  // The peaks of the denoiser's own kernels, per precision and in both layouts (the
  // activations' plain one, and channels-last, which oneDNN runs faster): the step's honest
  // reference is the best of them. A bf16 step is judged against the better of both
  // precisions (it could have run in fp32).
  double conv_peak[2] = {0, 0};  // fp32, bf16
  for (int bf16 = 0; bf16 <= (both ? 1 : 0); ++bf16)
    for (bool channels_last : {false, true}) {
      constexpr int kChannels = 1024, kFrames = 4096;
      ASSIGN_OR_RETURN(MatmulPeak p, MeasureConvPeak(kChannels, kFrames, 5, bf16 == 1, channels_last));
      absl::StrAppendFormat(&out,
                            "- %s 1x1 convolution (oneDNN), %d channels x %d frames, %s layout, %d threads, best of "
                            "5: %.1f GFLOP/s (%.2f ms)\n",
                            bf16 ? "bf16" : "fp32", kChannels, kFrames, channels_last ? "channels-last" : "plain",
                            p.threads, p.gflops, 1e3 * p.best_s);
      conv_peak[bf16] = std::max(conv_peak[bf16], p.gflops);
    }
  const double fp32_peak = std::max(peak, conv_peak[0]);
  auto precision_peak = [&](ConvPrecision p) {
    return p == ConvPrecision::kBfloat16 ? std::max(fp32_peak, conv_peak[1]) : fp32_peak;
  };
  auto against_precision = [&](ConvPrecision p, double gflops) {
    return absl::StrFormat("; %.0f%% of the %s peak (%.1f GFLOP/s)", 100 * gflops / precision_peak(p),
                           ConvPrecisionName(p), precision_peak(p));
  };
  absl::StrAppendFormat(&out,
                        "- denoiser FLOPs per step: %.3f MFLOP per frame + %.3f MFLOP per sample "
                        "(%.1f MFLOP for one %d-frame sample)\n",
                        flops.per_frame / 1e6, flops.per_sample / 1e6, per_sample_step / 1e6, frames);
  // The single-request levers against the default, taking turns step by step: the unpadded
  // fast path (no masking ops) off, the thread split (1 thread), the packed oneDNN weights off
  // (convolutions and condition layers), the group norms on one thread, FiLM apart, the plain
  // activation layout, SiLU apart from the norms, and the other precision where the CPU has bf16.
  const int threads = TorchThreads();
  std::vector<StepVariant> variants = {
      {"the default, timed in turn with those below", nullptr, nullptr},
      {"masking every layer (unpadded fast path off)", [] { SetUnpaddedFastPath(false); },
       [] { SetUnpaddedFastPath(true); }},
      {"1 LibTorch thread instead of the configured ones", [] { SetTorchThreads(1); },
       [threads] { SetTorchThreads(threads); }},
      {"convolutions as LibTorch picks them (no packed oneDNN weights)", [] { SetPackedConvolutions(false); },
       [] { SetPackedConvolutions(true); }},
      {kOneThreadNorms, [] { SetParallelGroupNorms(false); }, [] { SetParallelGroupNorms(true); }},
      {kSeparateFilm, [] { SetFusedFilm(false); }, [] { SetFusedFilm(true); }},
      {kPlainLayout, [] { SetChannelsLast(false); }, [] { SetChannelsLast(true); }},
      {kSeparateSilu, [] { SetFusedNormSilu(false); }, [] { SetFusedNormSilu(true); }}};
  const std::string other_name = absl::StrCat("convolutions in ", ConvPrecisionName(other));
  if (both)
    variants.push_back({other_name, [other] { (void)SetConvPrecision(other); },
                        [precision] { (void)SetConvPrecision(precision); }});
  ASSIGN_OR_RETURN(std::vector<double> variant_s, TimeVariants(model, 1, frames, absl::GetFlag(FLAGS_peak_steps), variants));
  // The levers of a batch of several rows (the norms' thread split, FiLM in their pass, the
  // layout, the rows shared out between the threads), at every batch size asked for above 1:
  // sharing rows out gains most where a batch is a few rows, the norms' split where it is full.
  std::vector<StepVariant> batch_levers = {variants.front()};
  for (const StepVariant& v : variants)
    if (v.name == kOneThreadNorms || v.name == kSeparateFilm || v.name == kPlainLayout || v.name == kSeparateSilu)
      batch_levers.push_back(v);
  batch_levers.push_back({kWholeBatch, [] { SetRowsPerThread(false); }, [] { SetRowsPerThread(true); }});
  batch_levers.push_back({kSerialPrep, [] { SetParallelStepPrep(false); }, [] { SetParallelStepPrep(true); }});
  std::vector<std::pair<int, std::vector<double>>> levers_s;
  for (int b : batches) {
    if (b <= 1) continue;
    ASSIGN_OR_RETURN(std::vector<double> t, TimeVariants(model, b, frames, absl::GetFlag(FLAGS_peak_steps), batch_levers));
    levers_s.emplace_back(b, std::move(t));
  }
  for (size_t i = 0; i < batches.size(); ++i) {
    const int b = batches[i];
    const double t = step_s[i];
    const double gflops = b * per_sample_step / t / 1e9;
    absl::StrAppendFormat(&out,
                          "- MotionModel::Step, batch %d x %d frames: %.2f ms per step (median of %d), "
                          "%.1f GFLOP/s achieved = %.0f%% of the measured matmul peak (%.1f GFLOP/s)%s\n",
                          b, frames, 1e3 * t, absl::GetFlag(FLAGS_peak_steps), gflops, 100 * gflops / peak, peak,
                          against_precision(precision, gflops));
    if (!both) continue;
    const double o = other_s[i];
    absl::StrAppendFormat(&out,
                          "- MotionModel::Step, batch %d, %s: %.2f ms per step (%.2fx the %s step), %.1f GFLOP/s = "
                          "%.0f%% of the peak%s\n",
                          b, other_name, 1e3 * o, o / t, ConvPrecisionName(precision), b * per_sample_step / o / 1e9,
                          100 * b * per_sample_step / o / 1e9 / peak, against_precision(other, b * per_sample_step / o / 1e9));
  }
  for (size_t v = 0; v < variants.size(); ++v) {
    const double t = variant_s[v];
    const double gflops = per_sample_step / t / 1e9;
    absl::StrAppendFormat(&out, "- MotionModel::Step, batch 1, %s: %.2f ms per step (%.2fx the default's), %.0f%% of the peak\n",
                          variants[v].name, 1e3 * t, t / variant_s[0], 100 * gflops / peak);
  }
  for (const auto& [b, t] : levers_s)
    for (size_t v = 1; v < t.size(); ++v)
      absl::StrAppendFormat(&out, "- MotionModel::Step, batch %d, %s: %.2f ms per step against %.2f (%.2fx), in turns\n",
                            b, batch_levers[v].name, 1e3 * t[v], 1e3 * t[0], t[v] / t[0]);
  return out;
}

// Passes of a new composition each (--shape_mix_passes): how much of their time goes to making
// oneDNN kernels for shapes not cached, against passes of the same walk counts whose shapes are
// made once (every walk at the longest length, so at least the work of the mixed pass).
absl::StatusOr<std::string> ShapeMixReport(MotionModel& model) {
  const int passes = absl::GetFlag(FLAGS_shape_mix_passes);
  const double lo_s = absl::GetFlag(FLAGS_seconds), hi_s = absl::GetFlag(FLAGS_seconds_max);
  if (passes == 0 || !(hi_s > lo_s)) return std::string();
  const ModelInfo& info = model.info();
  auto frames_of = [&](double seconds) {
    return std::clamp(static_cast<int>(std::lround(seconds * info.fps)), info.min_frames, info.max_frames);
  };
  const int lo = frames_of(lo_s), hi = frames_of(hi_s);
  constexpr int kMaxRows = 16;
  std::mt19937_64 rng(absl::GetFlag(FLAGS_seed));
  std::vector<std::vector<int>> mixes(passes);
  for (auto& m : mixes) {
    m.resize(std::uniform_int_distribution<int>(1, kMaxRows)(rng));
    for (int& f : m) f = std::uniform_int_distribution<int>(lo, hi)(rng);
  }
  auto time_pass = [&](const std::vector<int>& lengths) -> absl::StatusOr<double> {
    ASSIGN_OR_RETURN(StepJobs jobs, MakeStepJobsOf(model, lengths));
    return TimeOneStep(model, &jobs);
  };
  // The reference's shapes first, untimed: one pass per walk count.
  for (int rows = 1; rows <= kMaxRows; ++rows) RETURN_IF_ERROR(time_pass(std::vector<int>(rows, hi)).status());
  std::vector<double> mixed, longest;
  for (const auto& m : mixes) {
    ASSIGN_OR_RETURN(double t, time_pass(m));
    mixed.push_back(t);
    ASSIGN_OR_RETURN(double r, time_pass(std::vector<int>(m.size(), hi)));
    longest.push_back(r);
  }
  auto mean = [](const std::vector<double>& v, size_t from) {
    double sum = 0;
    for (size_t i = from; i < v.size(); ++i) sum += v[i];
    return sum / static_cast<double>(v.size() - from);
  };
  const double mixed_mean = mean(mixed, 0), longest_mean = mean(longest, 0);
  return absl::StrFormat(
      "- %d passes of 1 to %d walks of %d to %d frames, a new mix each: mean %.1f ms (second half %.1f ms, p90 "
      "%.1f ms) against %.1f ms for the same walk counts at %d frames with their shapes made (%.2fx); "
      "%zu oneDNN primitives cached at the end (at most %zu)\n",
      passes, kMaxRows, lo, hi, 1e3 * mixed_mean, 1e3 * mean(mixed, mixed.size() / 2), 1e3 * Percentile(mixed, 90),
      1e3 * longest_mean, hi, mixed_mean / longest_mean, ChannelsLastConv1d::CachedPlans(),
      ChannelsLastConv1d::kMaxCachedPlans);
}

// The parsed lists and checked numbers of the command line.
struct BenchPlan {
  std::string target;  // empty: in-process servers
  bool in_process = true;
  std::vector<int> clients_list, batch_list, finals_list, skips_list, parallel_list, rows_list, layout_list, lanes_list;
  std::vector<SamplerChoice> samplers;
  std::vector<double> arrival_rates;  // open-loop rows; empty: none
  std::vector<int> warm_frames;       // in-process servers' ServerOptions::warm_frames
  int threads = 0;
  ConvPrecision precision = ConvPrecision::kAuto;  // resolved once a model is loaded
};

// --arrival_rates: walks/s, each in (0, 10000] (an empty list: no open-loop rows).
absl::StatusOr<std::vector<double>> ParseArrivalRates(const std::string& text) {
  std::vector<double> out;
  for (absl::string_view part : absl::StrSplit(text, ',', absl::SkipWhitespace())) {
    double v = 0;
    if (!absl::SimpleAtod(part, &v) || !(v > 0 && v <= 10000))
      return absl::InvalidArgumentError(
          absl::StrCat("--arrival_rates: \"", part, "\" is not a rate in (0, 10000] walks/s"));
    out.push_back(v);
  }
  return out;
}

absl::StatusOr<BenchPlan> ParsePlan() {
  BenchPlan plan;
  plan.target = absl::GetFlag(FLAGS_target);
  plan.in_process = plan.target.empty();
  absl::StatusOr<std::vector<int>> clients_list = ParseIntList("clients_list", absl::GetFlag(FLAGS_clients_list));
  absl::StatusOr<std::vector<int>> batch_list = ParseIntList("max_batch_list", absl::GetFlag(FLAGS_max_batch_list));
  absl::StatusOr<std::vector<SamplerChoice>> samplers = ParseSamplers(absl::GetFlag(FLAGS_samplers));
  absl::StatusOr<std::vector<int>> finals_list = ParseOnOffList("finals_thread_list", absl::GetFlag(FLAGS_finals_thread_list));
  absl::StatusOr<std::vector<int>> skips_list = ParseIntList("network_skips_list", absl::GetFlag(FLAGS_network_skips_list), 0);
  absl::StatusOr<std::vector<int>> parallel_list =
      ParseOnOffList("parallel_decode_list", absl::GetFlag(FLAGS_parallel_decode_list));
  absl::StatusOr<std::vector<int>> rows_list =
      ParseOnOffList("rows_per_thread_list", absl::GetFlag(FLAGS_rows_per_thread_list));
  absl::StatusOr<std::vector<int>> layout_list =
      ParseOnOffList("channels_last_list", absl::GetFlag(FLAGS_channels_last_list));
  absl::StatusOr<std::vector<int>> lanes_list = ParseIntList("lanes_list", absl::GetFlag(FLAGS_lanes_list));
  for (const absl::Status& s : {clients_list.status(), batch_list.status(), samplers.status(), finals_list.status(),
                                skips_list.status(), parallel_list.status(), rows_list.status(), layout_list.status(),
                                lanes_list.status()})
    if (!s.ok()) return s;
  for (int k : *lanes_list)
    if (k > BatchScheduler::Options::kMaxLanes)
      return absl::InvalidArgumentError(
          absl::StrCat("--lanes_list: each entry is at most ", BatchScheduler::Options::kMaxLanes, ", got ", k));
  plan.lanes_list = *std::move(lanes_list);
  for (int k : *skips_list)
    if (k > BatchScheduler::Options::kMaxNetworkSkips)
      return absl::InvalidArgumentError(absl::StrCat("--network_skips_list: each entry is at most ",
                                                     BatchScheduler::Options::kMaxNetworkSkips, ", got ", k));
  plan.finals_list = *std::move(finals_list);
  plan.skips_list = *std::move(skips_list);
  plan.parallel_list = *std::move(parallel_list);
  plan.rows_list = *std::move(rows_list);
  plan.layout_list = *std::move(layout_list);
  plan.clients_list = *std::move(clients_list);
  plan.batch_list = *std::move(batch_list);
  plan.samplers = *std::move(samplers);
  ASSIGN_OR_RETURN(plan.arrival_rates, ParseArrivalRates(absl::GetFlag(FLAGS_arrival_rates)));
  ASSIGN_OR_RETURN(plan.warm_frames, ParseIntList("warm_frames", absl::GetFlag(FLAGS_warm_frames), 1, true));
  if (!plan.arrival_rates.empty() &&
      (absl::GetFlag(FLAGS_arrival_walks) < 1 || absl::GetFlag(FLAGS_arrival_walks) > 100000))
    return absl::InvalidArgumentError(
        absl::StrCat("--arrival_walks: must be in [1, 100000], got ", absl::GetFlag(FLAGS_arrival_walks)));
  if (!plan.arrival_rates.empty() &&
      (absl::GetFlag(FLAGS_arrival_senders) < 1 || absl::GetFlag(FLAGS_arrival_senders) > 1024))
    return absl::InvalidArgumentError(
        absl::StrCat("--arrival_senders: must be in [1, 1024], got ", absl::GetFlag(FLAGS_arrival_senders)));
  plan.threads = absl::GetFlag(FLAGS_threads);
  ASSIGN_OR_RETURN(plan.precision, ParseConvPrecision(absl::GetFlag(FLAGS_precision), "--precision"));
  return plan;
}

bool NumberFlagsValid() {
  if (absl::GetFlag(FLAGS_shape_mix_passes) < 0 || absl::GetFlag(FLAGS_shape_mix_passes) > 100000) return false;
  const double seconds_max = absl::GetFlag(FLAGS_seconds_max);
  if (!(seconds_max == 0 || (seconds_max >= absl::GetFlag(FLAGS_seconds) && seconds_max <= 3600))) return false;
  return !(absl::GetFlag(FLAGS_seconds) <= 0 || absl::GetFlag(FLAGS_max_seconds_per_config) <= 0 ||
           absl::GetFlag(FLAGS_preview_every) < 0 || absl::GetFlag(FLAGS_threads) < 0);
}

// Prints `what` as walkgen-bench's error line and returns `code`, the exit status.
int Fail(int code, const std::string& what) {
  std::fprintf(stderr, "walkgen-bench: %s\n", what.c_str());
  return code;
}

void PrintMachineHeader(const BenchPlan& plan, double load_before) {
  std::printf("## walkgen-bench\n\n- machine: %u hardware threads, %s, load average %.2f at start\n- mode: %s\n"
              "- torch threads: %d\n- malloc: %s\n\n",
              std::thread::hardware_concurrency(), CpuModel().c_str(), load_before,
              plan.in_process ? "in-process server(s) on 127.0.0.1" : absl::StrCat("target ", plan.target).c_str(),
              plan.threads, MallocName());
  std::fflush(stdout);
}

// The load rows of the run so far, and the next walk's seed.
struct LoadRun {
  explicit LoadRun(const BenchPlan& p) : plan(p) {}
  const BenchPlan& plan;
  std::vector<Row> rows;
  uint64_t next_seed = absl::GetFlag(FLAGS_seed);
};

// One untimed short request, so the first timed row does not pay for the server's warm-up.
absl::Status WarmUp(WalkGenClient& client, const v1::Catalog& catalog) {
  v1::SynthesizeRequest w;
  w.set_content(catalog.contents(0).name());
  w.set_style(catalog.styles(0).name());
  w.set_seconds(static_cast<float>(absl::GetFlag(FLAGS_seconds)));
  w.set_sampler(v1::SAMPLER_DDIM);
  w.set_steps(2);
  return client.Synthesize(w).status();
}

// Every (sampler, clients) configuration against the server at `address`; `max_batch_label`
// 0 takes the server's own max_batch from its catalog. Returns the exit status.
int RunAgainst(LoadRun* run, const std::string& address, int max_batch_label, const Scheduling& scheduling,
               const CounterSource& counters) {
  WalkGenClient::Options co;
  co.target = address;
  co.timeout = absl::Seconds(absl::GetFlag(FLAGS_max_seconds_per_config)) + absl::Seconds(60);
  absl::StatusOr<std::unique_ptr<WalkGenClient>> client = WalkGenClient::Create(co);
  if (!client.ok()) return Fail(1, client.status().ToString());
  absl::StatusOr<v1::Catalog> catalog = (*client)->GetCatalog();
  if (!catalog.ok()) return Fail(1, absl::StrCat("catalog: ", catalog.status().ToString()));
  if (catalog->contents_size() == 0 || catalog->styles_size() == 0)
    return Fail(1, "the server's catalog has no contents or styles");
  const int max_batch = max_batch_label > 0 ? max_batch_label : static_cast<int>(catalog->limits().max_batch());
  if (absl::GetFlag(FLAGS_warmup)) {
    if (absl::Status s = WarmUp(**client, *catalog); !s.ok())
      return Fail(1, absl::StrCat("warm-up request: ", s.ToString()));
  }
  for (const SamplerChoice& s : run->plan.samplers) {
    for (int c : run->plan.clients_list) {
      std::fprintf(stderr, "running max_batch=%d clients=%d sampler=%s ...\n", max_batch, c,
                   SamplerLabel(s, *catalog).c_str());
      if (absl::GetFlag(FLAGS_warm_rows)) {
        uint64_t seed = run->next_seed;  // the timed row draws the same seeds as without it
        const Row warm = RunConfig(**client, *catalog, max_batch, scheduling, c, s, nullptr, &seed, 1);
        if (!warm.first_error.empty()) std::fprintf(stderr, "  warm round, first error: %s\n", warm.first_error.c_str());
      }
      Row row = RunConfig(**client, *catalog, max_batch, scheduling, c, s, counters, &run->next_seed);
      if (!row.first_error.empty()) std::fprintf(stderr, "  first error: %s\n", row.first_error.c_str());
      std::fprintf(stderr, "  %s\n", TableRow(row).c_str());
      run->rows.push_back(std::move(row));
    }
    for (double rate : run->plan.arrival_rates) {
      std::fprintf(stderr, "running max_batch=%d arrivals=%g/s sampler=%s ...\n", max_batch, rate,
                   SamplerLabel(s, *catalog).c_str());
      Row row = RunOpenLoop(**client, *catalog, max_batch, scheduling, rate, s, counters, &run->next_seed);
      if (!row.first_error.empty()) std::fprintf(stderr, "  first error: %s\n", row.first_error.c_str());
      std::fprintf(stderr, "  %s\n", TableRow(row).c_str());
      run->rows.push_back(std::move(row));
    }
  }
  return 0;
}

// One fresh in-process server per entry of --max_batch_list, --finals_thread_list,
// --network_skips_list and --parallel_decode_list, its pass counters from the scheduler's
// on_pass hook. Returns the exit status.
int RunInProcess(LoadRun* run, const std::shared_ptr<MotionModel>& model) {
  std::vector<Scheduling> schedulings;
  for (int finals_thread : run->plan.finals_list)
    for (int skips : run->plan.skips_list)
      for (int parallel : run->plan.parallel_list)
        for (int rows : run->plan.rows_list)
          for (int layout : run->plan.layout_list)
            for (int lanes : run->plan.lanes_list)
              schedulings.push_back(Scheduling{finals_thread, skips, parallel, rows, layout, lanes});
  for (int max_batch : run->plan.batch_list) for (const Scheduling& scheduling : schedulings) {
    auto tally = std::make_shared<PassTally>();
    ServerOptions so;
    so.listen = "127.0.0.1:0";
    so.model = model;
    so.threads = run->plan.threads;
    so.precision = run->plan.precision;
    so.batching.max_batch = max_batch;
    so.batching.max_queue = absl::GetFlag(FLAGS_max_queue);
    so.batching.max_wait = absl::Milliseconds(absl::GetFlag(FLAGS_max_wait_ms));
    so.batching.finals_thread = scheduling.finals_thread == 1;
    so.batching.max_network_skips = scheduling.network_skips;
    so.batching.lanes = scheduling.lanes;
    so.parallel_decode = scheduling.parallel_decode == 1;
    SetRowsPerThread(scheduling.rows_per_thread != 0);  // process-wide switches: one server runs at a time
    SetChannelsLast(scheduling.channels_last != 0);
    so.batching.on_pass = [tally](const PassStats& p) { tally->Add(p); };
    so.batching.on_callbacks = [tally](absl::Duration d) { tally->AddCallbacks(d); };
    so.grace = absl::Seconds(1);
    // A served replica makes these passes before it reports SERVING; without them a row's
    // first walk of each network paid oneDNN's kernel set-up (fast 3 alone: p99 81-85 ms
    // against a p50 of 9-10).
    if (absl::GetFlag(FLAGS_warmup)) so.warm_frames = run->plan.warm_frames;
    absl::StatusOr<std::unique_ptr<WalkGenServer>> server = WalkGenServer::Start(std::move(so));
    if (!server.ok()) return Fail(1, absl::StrCat("server: ", server.status().ToString()));
    const int rc = RunAgainst(run, absl::StrCat("127.0.0.1:", (*server)->port()), max_batch, scheduling,
                              [tally]() -> absl::StatusOr<PassCounters> { return tally->Snapshot(); });
    (*server)->Shutdown();
    if (rc != 0) return rc;
  }
  SetRowsPerThread(true);  // the defaults again, for --peak
  SetChannelsLast(true);
  return 0;
}

// Against --target, its pass counters scraped from --metrics when given.
int RunAgainstTarget(LoadRun* run) {
  const std::string metrics = absl::GetFlag(FLAGS_metrics);
  CounterSource counters;
  if (!metrics.empty()) {
    counters = [metrics]() -> absl::StatusOr<PassCounters> {
      ASSIGN_OR_RETURN(std::string text, FetchMetrics(metrics));
      return ReadPassCounters(text);
    };
    if (absl::StatusOr<PassCounters> probe = counters(); !probe.ok())
      std::fprintf(stderr, "walkgen-bench: %s (the batch column stays empty)\n", probe.status().ToString().c_str());
  }
  return RunAgainst(run, run->plan.target, 0, Scheduling{}, counters);
}

void PrintLoadTable(const std::vector<Row>& rows, int frames) {
  const std::string lengths =
      absl::GetFlag(FLAGS_seconds_max) > absl::GetFlag(FLAGS_seconds)
          ? absl::StrFormat("walks of %.1f to %.1f s, drawn by seed", absl::GetFlag(FLAGS_seconds),
                            absl::GetFlag(FLAGS_seconds_max))
          : absl::StrFormat("%.1f s walks = %d frames", absl::GetFlag(FLAGS_seconds), frames);
  std::printf("### Load (%s, preview every %d steps, max_wait %d ms, budget %.0f s per row%s)\n\n%s\n",
              lengths.c_str(), absl::GetFlag(FLAGS_preview_every), absl::GetFlag(FLAGS_max_wait_ms),
              absl::GetFlag(FLAGS_max_seconds_per_config),
              absl::GetFlag(FLAGS_warm_rows) ? ", each row after an untimed round of one walk per client" : "",
              TableHeader().c_str());
  for (const Row& r : rows) std::printf("%s\n", TableRow(r).c_str());
}

// Whether `b` can stand as `a`'s baseline: the same sampler and clients, both with walks done.
bool Comparable(const Row& a, const Row& b) {
  return a.clients == b.clients && a.arrival_rate == b.arrival_rate && a.sampler == b.sampler && a.completed > 0 &&
         b.completed > 0;
}

// ", rows not shared out" where a row ran with SetRowsPerThread(false), ", plain layout" with
// SetChannelsLast(false), ", N lane(s)" with other lanes than a server's default; nothing by
// default, so the lines of the runs before the switches read as they did (the table's lanes
// column says how many).
std::string DenoiserLabel(const Scheduling& s) {
  const int lanes = ServerOptions{}.batching.lanes;
  return absl::StrCat(s.rows_per_thread == 0 ? ", rows not shared out" : "", s.channels_last == 0 ? ", plain layout" : "",
                      s.lanes > 0 && s.lanes != lanes ? absl::StrCat(", ", s.lanes, s.lanes == 1 ? " lane" : " lanes") : "");
}

// Batching speed-up: each (sampler, clients) row against the same row at the smallest max_batch.
void PrintBatchingSpeedup(const std::vector<Row>& rows, const std::vector<int>& batch_list) {
  const int base = *std::min_element(batch_list.begin(), batch_list.end());
  std::printf("\n### Throughput vs max_batch=%d\n\n", base);
  for (const Row& r : rows) {
    if (r.max_batch == base) continue;
    for (const Row& b : rows) {
      if (b.max_batch == base && b.scheduling.finals_thread == r.scheduling.finals_thread &&
          b.scheduling.SameBesidesFinals(r.scheduling) && Comparable(r, b)) {
        // An open-loop row's walks/s is its arrival rate unless the server falls behind: its
        // latency is what batching changes.
        const std::string versus =
            r.arrival_rate > 0 ? absl::StrFormat("latency p50 %.2fx, p95 %.2fx", Percentile(r.latency_s, 50) / Percentile(b.latency_s, 50),
                                                 Percentile(r.latency_s, 95) / Percentile(b.latency_s, 95))
                               : absl::StrFormat("%.2fx walks/s", (r.completed / r.wall_s) / (b.completed / b.wall_s));
        std::printf("- max_batch=%d, finals thread %s, network skips %d, parallel decode %s%s, %s, %s: %s%s\n",
                    r.max_batch, r.scheduling.finals_thread ? "on" : "off", r.scheduling.network_skips,
                    r.scheduling.parallel_decode ? "on" : "off", DenoiserLabel(r.scheduling).c_str(),
                    LoadLabel(r).c_str(), r.sampler.c_str(), versus.c_str(),
                    r.partial() || b.partial() ? " (a partial row is involved)" : "");
      }
    }
  }
}

// The finals thread: each row with it against the same row without.
void PrintFinalsThreadSpeedup(const std::vector<Row>& rows) {
  std::printf("\n### Throughput with the finals thread vs without\n\n");
  for (const Row& r : rows) {
    if (r.scheduling.finals_thread != 1) continue;
    for (const Row& b : rows) {
      if (b.scheduling.finals_thread == 0 && b.scheduling.SameBesidesFinals(r.scheduling) &&
          b.max_batch == r.max_batch && Comparable(r, b)) {
        std::printf("- max_batch=%d, %s, %s: %.2fx walks/s, latency p50 %.2fx%s\n", r.max_batch, LoadLabel(r).c_str(),
                    r.sampler.c_str(), (r.completed / r.wall_s) / (b.completed / b.wall_s),
                    Percentile(r.latency_s, 50) / Percentile(b.latency_s, 50),
                    r.partial() || b.partial() ? " (a partial row is involved)" : "");
      }
    }
  }
}

// The scheduler's levers: each row against the same row with the first entries of
// --network_skips_list and --parallel_decode_list.
void PrintSchedulingSpeedup(const std::vector<Row>& rows, const Scheduling& base) {
  std::printf("\n### Throughput against network skips %d, parallel decode %s%s\n\n", base.network_skips,
              base.parallel_decode ? "on" : "off", DenoiserLabel(base).c_str());
  for (const Row& r : rows) {
    if (r.scheduling.SameBesidesFinals(base)) continue;
    for (const Row& b : rows) {
      if (b.scheduling.SameBesidesFinals(base) && b.scheduling.finals_thread == r.scheduling.finals_thread &&
          b.max_batch == r.max_batch && Comparable(r, b)) {
        std::printf("- network skips %d, parallel decode %s%s; max_batch=%d, %s, %s: %.2fx walks/s, "
                    "latency p50 %.2fx, mean batch %.2f against %.2f%s\n",
                    r.scheduling.network_skips, r.scheduling.parallel_decode ? "on" : "off",
                    DenoiserLabel(r.scheduling).c_str(), r.max_batch, LoadLabel(r).c_str(),
                    r.sampler.c_str(), (r.completed / r.wall_s) / (b.completed / b.wall_s),
                    Percentile(r.latency_s, 50) / Percentile(b.latency_s, 50), r.mean_batch, b.mean_batch,
                    r.partial() || b.partial() ? " (a partial row is involved)" : "");
      }
    }
  }
}

// Whether the machine was ours: a process that got much less than its cores' worth of
// CPU while it had work for them shared the machine, and its numbers are low.
void PrintMachineShare(absl::Time run_start, double load_before) {
  const double wall = absl::ToDoubleSeconds(absl::Now() - run_start);
  std::printf("\n### Machine share\n\n- this process: %.1f CPU s over %.1f s wall (%.2f cores of %u); "
              "load average %.2f at start, %.2f at end\n",
              CpuSeconds(), wall, CpuSeconds() / wall, std::thread::hardware_concurrency(), load_before, LoadAverage());
}

int Run() {
  absl::StatusOr<BenchPlan> plan = ParsePlan();
  if (!plan.ok()) return Fail(2, plan.status().ToString());
  if (!NumberFlagsValid())
    return Fail(2,
                "--seconds and --max_seconds_per_config must be > 0, --preview_every and --threads >= 0, "
                "--seconds_max 0 or in [--seconds, 3600], --shape_mix_passes in [0, 100000]");
  const double load_before = LoadAverage();
  const absl::Time run_start = absl::Now();
  PrintMachineHeader(*plan, load_before);

  std::shared_ptr<MotionModel> model;
  if (plan->in_process || absl::GetFlag(FLAGS_peak)) {
    absl::StatusOr<std::shared_ptr<MotionModel>> m = GetModel();
    if (!m.ok()) return Fail(1, m.status().ToString());
    model = *m;
    SetComputeThreads(plan->threads);
    absl::StatusOr<ConvPrecision> precision = SetConvPrecision(plan->precision, "--precision");
    if (!precision.ok()) return Fail(2, precision.status().ToString());
    plan->precision = *precision;
    std::printf("- convolutions: %s\n\n", std::string(ConvPrecisionName(*precision)).c_str());
  }
  const int frames = static_cast<int>(std::lround(absl::GetFlag(FLAGS_seconds) * (model ? model->info().fps : 30.0)));

  LoadRun run(*plan);
  const int rc = plan->in_process ? RunInProcess(&run, model) : RunAgainstTarget(&run);
  if (rc != 0) return rc;
  PrintLoadTable(run.rows, frames);
  if (plan->in_process && plan->batch_list.size() > 1) PrintBatchingSpeedup(run.rows, plan->batch_list);
  if (plan->in_process && plan->finals_list.size() > 1) PrintFinalsThreadSpeedup(run.rows);
  if (plan->in_process &&
      plan->skips_list.size() * plan->parallel_list.size() * plan->rows_list.size() * plan->layout_list.size() *
              plan->lanes_list.size() > 1)
    PrintSchedulingSpeedup(run.rows, Scheduling{-1, plan->skips_list[0], plan->parallel_list[0], plan->rows_list[0],
                                                plan->layout_list[0], plan->lanes_list[0]});
  if (absl::GetFlag(FLAGS_peak)) {
    // After the in-process servers have stopped, so nothing else competes for the cores, and
    // so that the peak measurement's BLAS threads cannot disturb the load rows.
    absl::StatusOr<std::string> r = PeakReport(*model, frames);
    if (!r.ok()) return Fail(1, absl::StrCat("--peak: ", r.status().ToString()));
    std::printf("\n%s", r->c_str());
    absl::StatusOr<std::string> mix = ShapeMixReport(*model);
    if (!mix.ok()) return Fail(1, absl::StrCat("--shape_mix_passes: ", mix.status().ToString()));
    std::printf("%s", mix->c_str());
  }
  PrintMachineShare(run_start, load_before);
  int failed = 0;
  for (const Row& r : run.rows) failed += r.failed;
  return failed > 0 ? 1 : 0;
}

}  // namespace
}  // namespace walkgen

int main(int argc, char** argv) {
  walkgen::InitFlagsUsage("walkgen-bench: load generator for the walkgen service (see bench/README.md)");
  absl::ParseCommandLine(argc, argv);
  // The in-process servers log every request at info; that would bury the table.
  if (!absl::GetFlag(FLAGS_server_logs)) spdlog::set_level(spdlog::level::warn);
  return walkgen::Run();
}
