// walkgen: command-line client for the walkgen server (see client/README.md).
#include <signal.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstring>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <map>
#include <random>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/strings/match.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "client/cli_args.h"
#include "client/client.h"
#include "client/pose_io.h"
#include "client/preview.h"
#include "client/steer.h"
#include "formats/viewer.h"

namespace walkgen {
namespace {

// Exit codes (documented in --help and client/README.md).
constexpr int kExitOk = 0;
constexpr int kExitFile = 1;         // a local file could not be read or written
constexpr int kExitUsage = 2;        // bad arguments, or the server rejected the request
constexpr int kExitUnreachable = 3;  // server unreachable/unavailable, or timed out
constexpr int kExitBusy = 4;         // server queue full
constexpr int kExitServer = 5;       // any other server error
constexpr int kExitInterrupted = 130;

constexpr char kHelp[] = R"(walkgen: styled walking motion from a walkgen server

usage: walkgen [global options] <command> [options]

commands:
  catalog                 contents, styles, skeleton and limits of the server
  health                  check that the server is serving
  synth                   synthesize walks and write them as BVH, JSON or CSV
  chain                   one long walk from continued segments (styles may change)
  transfer                restyle a BVH clip
  preview FILE.bvh        render a PNG filmstrip of a BVH file (no server needed)
  view FILE... -o F.html  a 3D viewer page playing BVH or JSON walks side by side (no server)
  help [command]          this text, or a command's options

global options (anywhere on the line):
  --server HOST:PORT      server address (default $WALKGEN_SERVER or localhost:50051)
  --timeout SECONDS       deadline per request, retries included (default 120)
  --tls                   connect with TLS (system root certificates)
  --tls-roots FILE.pem    root certificates for TLS (implies --tls)
  --quiet                 no progress bar and no summary lines
  -h, --help              help

exit codes:
  0    success
  1    a local file could not be read or written (missing, unparseable, no permission)
  2    invalid arguments: a bad command line, or the server rejected the request
       (the server's message is shown, e.g. an unknown style)
  3    server unreachable or unavailable (also: it cancelled the call while shutting
       down, after retries), or no answer within --timeout
  4    server busy (its queue is full; retry later)
  5    any other server error
  130  interrupted (Ctrl-C); the server drops the request
)";

constexpr char kSynthHelp[] = R"(usage: walkgen synth --content C --style S [options] -o OUT

  --content NAME|ID       what the walk does, e.g. walk-turn-left (see `walkgen catalog`)
  --style NAME|ID         how it looks, e.g. elderly
  --seconds S | --frames N  length (default 4 seconds), within the catalog limits
  --seed N                random seed (default: the server picks; with --count a random base)
  --sampler ddpm|ddim|fast  ddpm runs all T steps; ddim --steps (default 20); fast is the
                          few-step sampler (a distilled student's pass, then the model's own
                          DDIM steps; default 3 passes); unset: the server's default
  --steps N               denoising steps (ddim and fast; 0 = the sampler's default)
  --guidance G            classifier-free guidance scale in [0, 10] (default 1)
  --eta E                 ddim only, in [0, 1]: 0 deterministic, 1 stochastic DDIM
                          (default: the server's, `walkgen catalog` shows it)
  --temperature T         in [0.01, 1]: lower keeps the walks of a content and style closer to
                          their typical manner, 1 is the model's full variety (default: the
                          server's, `walkgen catalog` shows it)
  --count N               N variations with seeds seed..seed+N-1, written to OUT_000.ext ...
  --raw-feet              no foot locking: the network's poses as sampled (for your own foot IK)
  -o, --output FILE       .bvh, .json (poses and joint positions), .csv (joint positions),
                          .glb or .gltf (+ .bin): glTF 2.0 for game engines, in metres, +Y up
  --format bvh|json|csv|glb|gltf  override the format the extension implies
  --preview FILE.png      also render a preview filmstrip (1200x400 PNG)

steering (README "Steer an NPC"):
  --style A=W,B=W         a mixture of styles, e.g. elderly=0.6,proud=0.4
  --start X,Z,YAW         start at (X, Z) cm on the ground, facing YAW degrees (0 = +Z, 90 = +X)
  --after FILE.bvh        continue the walk in FILE (on the server's skeleton) from its last
                          frames (--after-frames N, default 30): position, heading and gait carry on
  --path "X,Z[@F] ..."    follow these waypoints (cm, world frame); @F: reach it at frame F.
                          Without --seconds/--frames the walk lasts as long as the path takes
  --final-yaw DEG         turn to this heading at the end of the path
)";

constexpr char kChainHelp[] = R"(usage: walkgen chain --content C --styles S1,S2,... [options] -o OUT

  Writes one long walk made of segments, each requested as a continuation of the one
  before (the server gets the previous segment's last frames as history), so there is
  no pop at the seams. Segment i uses the i-th style (and content) of the lists, cycling.

  --content C1,C2,...     contents per segment (one name for all)
  --styles S1,S2,...      styles per segment; A=W+B=W for a mixture in one segment
  --segments N            number of segments (default: the longest list)
  --seconds S             length of each segment (default 2)
  --history-frames N      frames of the previous segment sent as history (default 30)
  --start X,Z,YAW         where the first segment starts
  --seed N  --sampler ddpm|ddim|fast  --steps N  --guidance G  --eta E  --temperature T
  --raw-feet  -o, --output FILE  --format bvh|json|csv  --preview FILE.png   as for synth
)";

constexpr char kTransferHelp[] = R"(usage: walkgen transfer --input CLIP.bvh --style S [options] -o OUT

  --input FILE.bvh        a humanoid motion: on the model skeleton (a synth output, a dataset clip)
                          or on another skeleton (Mixamo, CMU, Biped, Blender, ...) at 10-240 fps;
                          a .bvh output is then on the input's own skeleton, units and fps
                          (.json/.csv/.glb outputs are on the model skeleton)
  --style NAME|ID         target style
  --path follow|timed|to-end|free
                          the result's ground path: the input's at the new style's pace, as
                          long as the input; with the input's timing; the whole path to its
                          end, as long as the new style takes (default); or free (the input
                          partly noised, as before 2026-12-16; models/EVAL.md, Transfer realism)
  --strength X            (0, 1], how far the input is noised; higher keeps less of its motion
                          (default: the server's, 1 when following the path, 0.7 when free)
  --eta E                 ddim only, in [0, 1], as for synth
  --guidance G            classifier-free guidance in [0, 10] (default: the server's, 2 when
                          following the path, 3 when free)
  --content NAME|ID       content; default infers it from the input's root path
  --style A=W,B=W         a mixture of target styles
  --start X,Z,YAW         where the restyled motion starts (cm, cm, degrees)
  --seed N  --sampler ddpm|ddim|fast  --raw-feet
  -o, --output FILE  --format bvh|json|csv  --preview FILE.png   as for synth
)";

constexpr char kViewHelp[] = R"(usage: walkgen view FILE... -o walks.html [--title TEXT]

  Writes one self-contained HTML page (three.js embedded: it works from file:// with no
  network) that plays the walks side by side in 3D: orbit camera, ground grid, play/pause,
  speed, frame scrubber, each root path drawn on the ground, feet marked orange while in
  contact. FILE is a .bvh (contacts estimated from the feet) or a .json from synth/chain/
  transfer (the server's predicted contacts). Needs no server.
)";

constexpr char kPreviewHelp[] = R"(usage: walkgen preview FILE.bvh -o FILE.png [--figures N]

  Renders N (default 8) evenly spaced stick-figure poses seen from the side (left limbs
  blue, right limbs red, feet in contact orange) and the root path seen from above, as a
  1200x400 PNG. Needs no server.
)";

// ---------------------------------------------------------------------------------------
// Command line (the parser: client/cli_args.h)

const CliSpec& Spec() {
  static const auto* spec = new CliSpec{
      /*global_flags=*/{"tls", "quiet", "help"},
      /*global_values=*/{"server", "timeout", "tls-roots"},
      // Options without a value that only some commands take (listed under them too).
      /*command_flags=*/{"raw-feet"},
      /*commands=*/{
      {"catalog", {}},
      {"health", {}},
      {"help", {}},
      {"synth",
       {"content", "style", "seconds", "frames", "seed", "sampler", "steps", "guidance", "eta", "temperature", "count",
        "output", "format",
        "preview", "raw-feet", "start", "after", "after-frames", "path", "final-yaw"}},
      {"chain",
       {"content", "styles", "segments", "seconds", "history-frames", "start", "seed", "sampler", "steps", "guidance",
        "eta", "temperature", "output", "format", "preview", "raw-feet"}},
      {"transfer",
       {"input", "style", "strength", "content", "seed", "sampler", "guidance", "eta", "output", "format", "preview",
        "raw-feet", "start", "path"}},
      {"preview", {"output", "figures"}},
      {"view", {"output", "title"}},
      }};
  return *spec;
}

// ---------------------------------------------------------------------------------------
// Errors and exits

std::atomic<bool> g_interrupted{false};
extern "C" void OnSigint(int) { g_interrupted.store(true); }

int ExitCodeFor(const absl::Status& st) {
  switch (st.code()) {
    case absl::StatusCode::kInvalidArgument:
    case absl::StatusCode::kNotFound:
    case absl::StatusCode::kOutOfRange:
    case absl::StatusCode::kFailedPrecondition:
      return kExitUsage;
    case absl::StatusCode::kUnavailable:
    case absl::StatusCode::kDeadlineExceeded:
      return kExitUnreachable;
    case absl::StatusCode::kResourceExhausted:
      return kExitBusy;
    case absl::StatusCode::kCancelled:
      // Ours only after Ctrl-C; otherwise the server cancelled (it was shutting down).
      return g_interrupted.load() ? kExitInterrupted : kExitUnreachable;
    default:
      return kExitServer;
  }
}

int Fail(int code, absl::string_view message) {
  std::cerr << "walkgen: error: " << message << "\n";
  return code;
}

int FailUsage(const Args& args, absl::string_view message) {
  return Fail(kExitUsage, absl::StrCat(message, " (see walkgen help ", args.command, ")"));
}

// A server status: its code picks the exit; the message is shown as the server sent it.
int FailServer(const absl::Status& st) {
  const int code = ExitCodeFor(st);
  if (code == kExitInterrupted) return Fail(code, "interrupted");
  if (code == kExitUsage) return Fail(code, absl::StrCat("the server rejected the request: ", st.message()));
  if (code == kExitBusy) return Fail(code, absl::StrCat("the server is busy, retry later: ", st.message()));
  // gRPC's own refusals can come without a message; never print a bare "error: ".
  if (st.message().empty()) return Fail(code, absl::StrCat(absl::StatusCodeToString(st.code()), " (no message from the server)"));
  return Fail(code, st.message());
}


// Forwards Ctrl-C to a cancel token (a signal handler may not take the token's mutex).
class InterruptWatcher {
 public:
  explicit InterruptWatcher(CancelToken* token) : token_(token) {
    struct sigaction sa {};
    sa.sa_handler = &OnSigint;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGINT, &sa, nullptr);
    sigaction(SIGTERM, &sa, nullptr);
    thread_ = std::thread([this] {
      while (!stop_.load()) {
        if (g_interrupted.load()) {
          token_->Cancel();
          return;
        }
        std::this_thread::sleep_for(std::chrono::milliseconds(50));
      }
    });
  }
  ~InterruptWatcher() {
    stop_.store(true);
    thread_.join();
  }

 private:
  CancelToken* token_;
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

// ---------------------------------------------------------------------------------------
// Progress bar (stderr, terminals only)

class Progress {
 public:
  Progress(bool enabled, int jobs, int estimated_steps, std::string label)
      : enabled_(enabled), done_(jobs, 0), total_(jobs, estimated_steps), label_(std::move(label)),
        start_(absl::Now()) {}

  void Update(int job, int done, int total) {
    if (!enabled_) return;
    absl::MutexLock lock(&mu_);
    if (total > 0) total_[job] = total;
    done_[job] = std::max(done_[job], std::min(done, total_[job]));
    const absl::Time now = absl::Now();
    if (now - last_draw_ < absl::Milliseconds(100) && done < total) return;
    last_draw_ = now;
    Draw(now);
  }
  void Finish() {
    if (!enabled_) return;
    absl::MutexLock lock(&mu_);
    if (drawn_) std::fputs("\n", stderr);
  }

 private:
  void Draw(absl::Time now) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    long done = 0, total = 0;
    for (size_t i = 0; i < done_.size(); ++i) {
      done += done_[i];
      total += total_[i];
    }
    constexpr int kWidth = 30;
    const int fill = total > 0 ? static_cast<int>(kWidth * done / total) : 0;
    const double elapsed = absl::ToDoubleSeconds(now - start_);
    std::string eta = "--:--";
    if (done > 0 && total > done) eta = Clock(elapsed * (total - done) / done);
    if (total > 0 && done >= total) eta = "00:00";
    std::fprintf(stderr, "\r\x1b[K%s [%s%s] %ld/%ld steps  %s elapsed  ETA %s", label_.c_str(),
                 std::string(fill, '#').c_str(), std::string(kWidth - fill, '.').c_str(), done, total,
                 Clock(elapsed).c_str(), eta.c_str());
    std::fflush(stderr);
    drawn_ = true;
  }
  static std::string Clock(double s) {
    const long t = static_cast<long>(s + 0.5);
    return absl::StrFormat("%02ld:%02ld", t / 60, t % 60);
  }

  const bool enabled_;
  absl::Mutex mu_;
  std::vector<int> done_ ABSL_GUARDED_BY(mu_);
  std::vector<int> total_ ABSL_GUARDED_BY(mu_);
  const std::string label_;
  const absl::Time start_;
  absl::Time last_draw_ ABSL_GUARDED_BY(mu_) = absl::InfinitePast();
  bool drawn_ ABSL_GUARDED_BY(mu_) = false;
};

// ---------------------------------------------------------------------------------------
// Commands

struct Context {
  const Args& args;
  bool quiet = false;
  std::unique_ptr<WalkGenClient> client;
};

WalkGenClient::Options ClientOptions(Options& opt) {
  WalkGenClient::Options o;
  const char* env = std::getenv("WALKGEN_SERVER");
  o.target = opt.Get("server", env != nullptr && *env ? env : "localhost:50051");
  o.timeout = absl::Seconds(opt.Number<double>("timeout", 0.001, 86400.0, 120.0));
  o.tls = opt.Has("tls") || opt.Has("tls-roots");
  o.tls_root_certs_path = opt.Get("tls-roots");
  return o;
}

// Creates the client (no connection yet: the first call makes it).
int Connect(Context& ctx, const WalkGenClient::Options& options) {
  absl::StatusOr<std::unique_ptr<WalkGenClient>> client = WalkGenClient::Create(options);
  if (!client.ok())
    return Fail(client.status().code() == absl::StatusCode::kNotFound ? kExitFile : kExitUsage,
                client.status().message());
  ctx.client = *std::move(client);
  return kExitOk;
}

std::string Pad(absl::string_view s, size_t w) {
  std::string out(s);
  if (out.size() < w) out.append(w - out.size(), ' ');
  return out;
}

const char* SamplerLabel(v1::Sampler s) {
  switch (s) {
    case v1::SAMPLER_DDIM:
      return "ddim";
    case v1::SAMPLER_FAST:
      return "fast";
    default:
      return "ddpm";
  }
}

int RunCatalog(Context& ctx) {
  absl::StatusOr<v1::Catalog> cat = ctx.client->GetCatalog();
  if (!cat.ok()) return FailServer(cat.status());
  const v1::Limits& l = cat->limits();
  const double fps = cat->fps() > 0 ? cat->fps() : 30;
  std::cout << "server    " << ctx.client->options().target << "\n"
            << "model     " << cat->model_version()
            << (cat->convolution_precision().empty() ? "" : absl::StrCat(", ", cat->convolution_precision(), " convolutions"))
            << "\n"
            << "fps       " << cat->fps() << "\n"
            << "skeleton  " << cat->skeleton_size() << " joints\n"
            << absl::StrFormat("frames    %u..%u (%.1f..%.1f s)\n", l.min_frames(), l.max_frames(),
                               l.min_frames() / fps, l.max_frames() / fps)
            << "steps     " << l.max_steps() << " (DDPM runs all; DDIM 1.." << l.max_steps() << ", default "
            << l.default_ddim_steps() << ", down to step " << l.ddim_last_step() << ")\n"
            << (cat->fast_sampler().empty()
                    ? std::string("fast      none (this server has no few-step student)\n")
                    : absl::StrFormat("fast      %s: 1..%u steps, default %u, the model's own from step %u\n",
                                      cat->fast_sampler(), l.max_fast_steps(), l.default_fast_steps(),
                                      l.fast_refine_step()))
            << "sampler   " << SamplerLabel(l.default_sampler()) << " unless a request names one (continued walks "
            << SamplerLabel(l.default_continuation_sampler()) << ", transfers at strength 1 "
            << SamplerLabel(l.default_transfer_sampler()) << ", below it "
            << SamplerLabel(l.default_partial_transfer_sampler()) << ")\n"
            << "guidance  0.." << l.max_guidance() << "\n"
            << "ddim eta  0..1, default " << l.default_ddim_eta() << "\n"
            << "temperature 0.01..1, default " << l.default_temperature() << " (fast " << l.fast_default_temperature()
            << ")\n"
            << "batch     " << l.max_batch() << " requests per denoising pass\n"
            << "bvh input " << l.max_bvh_bytes() << " bytes at most\n";
  const size_t rows = std::max(cat->contents_size(), cat->styles_size());
  size_t w = 8;
  for (const v1::Label& c : cat->contents()) w = std::max(w, c.name().size() + 6);
  std::cout << "\n" << Pad("CONTENTS", w) << "  STYLES\n";
  for (size_t i = 0; i < rows; ++i) {
    std::string left, right;
    if (i < static_cast<size_t>(cat->contents_size()))
      left = absl::StrFormat("%3u  %s", cat->contents(i).id(), cat->contents(i).name());
    if (i < static_cast<size_t>(cat->styles_size()))
      right = absl::StrFormat("%3u  %s", cat->styles(i).id(), cat->styles(i).name());
    std::cout << Pad(left, w) << "  " << right << "\n";
  }
  return kExitOk;
}

int RunHealth(Context& ctx) {
  absl::Status st = ctx.client->CheckHealth();
  if (!st.ok()) return FailServer(st);
  if (!ctx.quiet) std::cout << "SERVING (" << ctx.client->options().target << ")\n";
  return kExitOk;
}

// out.bvh -> out_007.bvh
std::string IndexedPath(const std::string& path, int i, int count) {
  if (count == 1) return path;
  const size_t slash = path.find_last_of('/');
  const size_t dot = path.find_last_of('.');
  const std::string suffix = absl::StrFormat("_%03d", i);
  if (dot == std::string::npos || (slash != std::string::npos && dot < slash)) return path + suffix;
  return path.substr(0, dot) + suffix + path.substr(dot);
}

// Without --sampler the request leaves it unset, so the server's default applies.
v1::Sampler ParseSampler(Options& opt) {
  const std::string s = opt.Get("sampler", "");
  if (s.empty()) return v1::SAMPLER_UNSPECIFIED;
  if (s == "ddpm") return v1::SAMPLER_DDPM;
  if (s == "ddim") return v1::SAMPLER_DDIM;
  if (s == "fast") return v1::SAMPLER_FAST;
  opt.Error(absl::StrCat("--sampler must be ddpm, ddim or fast; was '", s, "'"));
  return v1::SAMPLER_UNSPECIFIED;
}

struct Job {
  std::string output, preview;
  // A transfer writing BVH: when the server retargeted the input, its Final.bvh (on the
  // input's own skeleton) is the output, not the model-skeleton poses.
  bool bvh_on_input_skeleton = false;
  std::function<absl::Status(const StreamCallbacks&, CancelToken*)> run;
  SynthesisResult result;
  absl::Status status;
  double seconds = 0;
};

// Writes a received motion to the job's output (and preview) files.
int WriteOutputs(const absl::StatusOr<ClientMotion>& motion, const Job& job, const v1::Header& header,
                 OutputFormat format) {
  if (!motion.ok()) return Fail(kExitServer, absl::StrCat("server sent bad poses: ", motion.status().message()));
  MotionMetadata meta{&header};
  if (absl::Status st = WriteMotionFile(job.output, format, *motion, meta); !st.ok()) return Fail(kExitFile, st.message());
  if (!job.preview.empty())
    if (absl::Status st = RenderPreviewPng(*motion, job.preview); !st.ok()) return Fail(kExitFile, st.message());
  return kExitOk;
}

// Runs the jobs (a few at a time, so the server can batch them), writes the outputs.
int RunJobs(Context& ctx, const v1::Catalog& catalog, std::vector<Job>& jobs, OutputFormat format,
            int estimated_steps, const std::string& label) {
  absl::StatusOr<Skeleton> skeleton = SkeletonFromCatalog(catalog);
  if (!skeleton.ok()) return Fail(kExitServer, absl::StrCat("server catalog: ", skeleton.status().message()));
  const bool show = !ctx.quiet && isatty(2);
  Progress progress(show, static_cast<int>(jobs.size()), estimated_steps, label);
  CancelToken cancel;
  InterruptWatcher watcher(&cancel);
  std::atomic<size_t> next{0};
  absl::Mutex mu;
  absl::Status first_error;
  auto worker = [&] {
    for (size_t i = next++; i < jobs.size(); i = next++) {
      Job& job = jobs[i];
      StreamCallbacks cb;
      cb.on_header = [&, i](const v1::Header& h) {
        jobs[i].result.header = h;
        progress.Update(static_cast<int>(i), 0, static_cast<int>(h.steps()));
      };
      cb.on_preview = [&, i](const v1::Preview& p) {
        progress.Update(static_cast<int>(i), static_cast<int>(p.step()), static_cast<int>(p.total_steps()));
      };
      cb.on_final = [&, i](const v1::Final& f) {
        jobs[i].result.final = f;
        progress.Update(static_cast<int>(i), static_cast<int>(f.total_steps()), static_cast<int>(f.total_steps()));
      };
      const absl::Time t0 = absl::Now();
      job.status = job.run(cb, &cancel);
      job.seconds = absl::ToDoubleSeconds(absl::Now() - t0);
      if (!job.status.ok()) {
        absl::MutexLock lock(&mu);
        if (first_error.ok() && !(job.status.code() == absl::StatusCode::kCancelled && !g_interrupted.load()))
          first_error = job.status;
        cancel.Cancel();  // one failure fails the command; stop the others early
      }
    }
  };
  const int parallel = static_cast<int>(std::min<size_t>(jobs.size(), 8));
  std::vector<std::thread> threads;
  for (int t = 0; t < parallel; ++t) threads.emplace_back(worker);
  for (std::thread& t : threads) t.join();
  progress.Finish();
  if (g_interrupted.load()) return Fail(kExitInterrupted, "interrupted");
  if (!first_error.ok()) return FailServer(first_error);

  for (Job& job : jobs) {
    const double fps = job.result.header.fps() > 0 ? job.result.header.fps() : catalog.fps();
    absl::StatusOr<ClientMotion> motion = MotionFromPoses(*skeleton, job.result.final.poses(), fps);
    const v1::Header& header = job.result.header;
    if (job.bvh_on_input_skeleton && header.has_retarget() && format == OutputFormat::kBvh) {
      if (!motion.ok()) return Fail(kExitServer, absl::StrCat("server sent bad poses: ", motion.status().message()));
      const std::string& text = job.result.final.bvh();
      if (absl::StatusOr<BvhClip> check = ParseBvh(text); !check.ok())
        return Fail(kExitServer, absl::StrCat("server sent a bad BVH: ", check.status().message()));
      std::ofstream out(job.output, std::ios::binary | std::ios::trunc);
      out << text;
      out.close();
      if (!out) return Fail(kExitFile, absl::StrCat("cannot write ", job.output, ": ", std::strerror(errno)));
      if (!job.preview.empty())
        if (absl::Status st = RenderPreviewPng(*motion, job.preview); !st.ok()) return Fail(kExitFile, st.message());
      if (!ctx.quiet) {
        const v1::Retarget& rt = header.retarget();
        std::cout << absl::StrFormat("wrote %s: %s / %s, seed %u, on the input's skeleton (%u joints, %u mapped to the "
                                     "model's, scale %.4g cm per unit) at %.4g fps, %u frames, %s %u steps, %.1f s\n",
                                     job.output, header.content(), header.style(), header.seed(), rt.source_joints(),
                                     rt.mapped_joints(), rt.scale(), rt.source_fps(), rt.source_frames(),
                                     SamplerLabel(header.sampler()), header.steps(), job.seconds);
        if (!job.preview.empty()) std::cout << "wrote " << job.preview << "\n";
      }
      continue;
    }
    if (int rc = WriteOutputs(motion, job, job.result.header, format); rc != kExitOk) return rc;
    if (!ctx.quiet) {
      const v1::Header& h = job.result.header;
      std::cout << absl::StrFormat("wrote %s: %s / %s, seed %u, %d frames (%.1f s), %s %u steps, %.1f s\n",
                                   job.output, h.content(), h.style(), h.seed(), motion->clip.motion.num_frames,
                                   motion->clip.motion.num_frames / fps,
                                   SamplerLabel(h.sampler()), h.steps(), job.seconds);
      if (!job.preview.empty()) std::cout << "wrote " << job.preview << "\n";
    }
  }
  return kExitOk;
}

// Output paths and format; checks every file can be written before any work starts.
// Returns kExitOk, or the exit code after reporting.
int PrepareOutputs(const Args& args, Options& opt, int count, std::vector<Job>* jobs, OutputFormat* format) {
  opt.Require("output");
  const std::string out = opt.Get("output");
  const std::string preview = opt.Get("preview");
  if (opt.Has("preview") && preview.empty()) opt.Error("--preview needs a file name");
  if (opt.ok()) {
    absl::StatusOr<OutputFormat> f = opt.Has("format") ? ParseOutputFormat(opt.Get("format")) : FormatFromPath(out);
    if (f.ok()) {
      *format = *f;
    } else {
      opt.Error(f.status().message());
    }
  }
  if (!opt.ok()) return FailUsage(args, opt.error());
  jobs->resize(count);
  for (int i = 0; i < count; ++i) {
    (*jobs)[i].output = IndexedPath(out, i, count);
    if (!preview.empty()) (*jobs)[i].preview = IndexedPath(preview, i, count);
    for (const std::string& p : {(*jobs)[i].output, (*jobs)[i].preview}) {
      if (p.empty()) continue;
      if (absl::Status st = CheckWritable(p); !st.ok()) return Fail(kExitFile, st.message());
    }
  }
  return kExitOk;
}

int PreviewEvery(bool show, int estimated_steps) {
  // ~25 updates per run bound the traffic (each preview carries the whole clip's poses).
  return show ? std::max(1, estimated_steps / 25) : 0;
}

// --style NAME, or NAME=W,NAME=W for a mixture; `plus` also separates mixture entries
// (chain's comma-separated style lists use "a=0.5+b=0.5").
template <typename Request>
void SetStyle(Options& opt, const std::string& text, Request* r) {
  std::string spec = text;
  std::replace(spec.begin(), spec.end(), '+', ',');
  absl::StatusOr<std::vector<v1::StyleWeight>> mix = ParseStyleMix(spec);
  if (!mix.ok()) return opt.Error(mix.status().message());
  if (mix->empty()) {
    r->set_style(text);
  } else {
    for (const v1::StyleWeight& w : *mix) *r->add_style_mix() = w;
  }
}

template <typename Request>
void SetStart(Options& opt, Request* r) {
  if (!opt.Has("start")) return;
  absl::StatusOr<v1::Placement> start = ParseStart(opt.Get("start"));
  if (!start.ok()) return opt.Error(absl::StrCat("--", start.status().message()));
  *r->mutable_start() = *start;
}

// --after FILE.bvh: the history of a continued walk, checked against the server's skeleton.
int SetHistoryFromFile(Options& opt, const v1::Catalog& catalog, v1::SynthesizeRequest* r) {
  const std::string path = opt.Get("after");
  absl::StatusOr<BvhClip> clip = ReadBvhFile(path);
  if (!clip.ok()) return Fail(kExitFile, absl::StrCat("cannot read ", clip.status().message()));
  absl::StatusOr<Skeleton> skeleton = SkeletonFromCatalog(catalog);
  if (!skeleton.ok()) return Fail(kExitServer, absl::StrCat("server catalog: ", skeleton.status().message()));
  ClientMotion motion;
  motion.clip = *std::move(clip);
  const int frames = opt.Number<int>("after-frames", 2, 100000, 30);
  if (!opt.ok()) return Fail(kExitUsage, opt.error());
  if (absl::Status st = HistoryFromMotion(motion, *skeleton, frames, r); !st.ok())
    return Fail(kExitFile, absl::StrCat(path, ": ", st.message()));
  return kExitOk;
}

int RunSynth(Context& ctx) {
  const Args& a = ctx.args;
  Options opt(a);
  if (!a.positional.empty()) opt.Error(absl::StrCat("unexpected argument '", a.positional[0], "'"));
  opt.Require("content");
  opt.Require("style");
  if (a.Has("seconds") && a.Has("frames")) opt.Error("give --seconds or --frames, not both");
  if (a.Has("start") && a.Has("after")) opt.Error("give --start or --after, not both: a continued walk starts where its history ends");
  if (a.Has("final-yaw") && !a.Has("path")) opt.Error("--final-yaw needs --path");
  const int count = opt.Number<int>("count", 1, 1000, 1);
  v1::SynthesizeRequest base;
  base.set_content(a.Get("content"));
  SetStyle(opt, a.Get("style"), &base);
  SetStart(opt, &base);
  if (a.Has("path")) {
    absl::StatusOr<v1::Path> path = ParsePath(a.Get("path"));
    if (!path.ok()) opt.Error(absl::StrCat("--", path.status().message()));
    else *base.mutable_path() = *path;
    if (a.Has("final-yaw"))
      base.mutable_path()->set_final_yaw(static_cast<float>(opt.Number<double>("final-yaw", -1e6, 1e6, 0) * M_PI / 180));
  }
  if (a.Has("frames")) {
    base.set_frames(opt.Number<uint32_t>("frames", 1, 1000000, 0));
  } else if (a.Has("seconds") || !a.Has("path")) {  // a path alone: as long as it takes to walk
    base.set_seconds(opt.Number<float>("seconds", 0.001f, 100000.0f, 4.0f));
  }
  base.set_sampler(ParseSampler(opt));
  base.set_steps(opt.Number<uint32_t>("steps", 0, 1000000, 0));
  // Range checks on guidance (and strength below) are the server's, so its limits apply.
  if (a.Has("guidance")) base.set_guidance(opt.Number<float>("guidance", -1e6f, 1e6f, 1.0f));
  if (a.Has("eta")) base.set_eta(opt.Number<float>("eta", -1e6f, 1e6f, 0.0f));
  if (a.Has("temperature")) base.set_temperature(opt.Number<float>("temperature", -1e6f, 1e6f, 1.0f));
  base.mutable_format()->set_raw_feet(a.Has("raw-feet"));
  // With --count and no --seed the base is random but printed, so any variation can be
  // regenerated alone.
  const bool has_seed = a.Has("seed") || count > 1;
  const uint64_t seed = opt.Number<uint64_t>("seed", 0, UINT64_MAX, std::random_device{}() % 1000000);
  const WalkGenClient::Options copts = ClientOptions(opt);
  std::vector<Job> jobs;
  OutputFormat format = OutputFormat::kBvh;
  if (int rc = PrepareOutputs(a, opt, count, &jobs, &format); rc != kExitOk) return rc;
  if (int rc = Connect(ctx, copts); rc != kExitOk) return rc;

  absl::StatusOr<v1::Catalog> catalog = ctx.client->GetCatalog();
  if (!catalog.ok()) return FailServer(catalog.status());
  if (a.Has("after"))
    if (int rc = SetHistoryFromFile(opt, *catalog, &base); rc != kExitOk) return rc;
  const v1::Limits& limits = catalog->limits();
  // Without --sampler the server's default runs (an older server leaves it unset: DDPM's T).
  const v1::Sampler sampler = base.sampler() != v1::SAMPLER_UNSPECIFIED ? base.sampler() : limits.default_sampler();
  int estimated = static_cast<int>(limits.max_steps());
  if (sampler == v1::SAMPLER_DDIM) estimated = static_cast<int>(base.steps() ? base.steps() : limits.default_ddim_steps());
  if (sampler == v1::SAMPLER_FAST) estimated = static_cast<int>(base.steps() ? base.steps() : limits.default_fast_steps());
  const bool show = !ctx.quiet && isatty(2);
  base.set_preview_every(PreviewEvery(show, estimated));
  for (int i = 0; i < count; ++i) {
    v1::SynthesizeRequest r = base;
    if (has_seed) r.set_seed(seed + i);
    WalkGenClient* client = ctx.client.get();
    jobs[i].run = [client, r](const StreamCallbacks& cb, CancelToken* cancel) {
      return client->SynthesizeStream(r, cb, cancel);
    };
  }
  return RunJobs(ctx, *catalog, jobs, format, estimated, count > 1 ? absl::StrCat("synth x", count) : "synth");
}

int RunTransfer(Context& ctx) {
  const Args& a = ctx.args;
  Options opt(a);
  if (!a.positional.empty()) opt.Error(absl::StrCat("unexpected argument '", a.positional[0], "'"));
  opt.Require("input");
  opt.Require("style");
  v1::TransferRequest r;
  SetStyle(opt, a.Get("style"), &r);
  SetStart(opt, &r);
  if (a.Has("path")) {
    const std::string p = a.Get("path");
    if (p == "free") r.set_path(v1::TRANSFER_PATH_FREE);
    else if (p == "follow") r.set_path(v1::TRANSFER_PATH_FOLLOW);
    else if (p == "timed") r.set_path(v1::TRANSFER_PATH_FOLLOW_TIMED);
    else if (p == "to-end") r.set_path(v1::TRANSFER_PATH_FOLLOW_TO_END);
    else opt.Error(absl::StrCat("--path: '", p, "' is not free, follow, timed or to-end"));
  }
  // Unset: the server's default, 1 when following the path (the default), 0.7 when free.
  const float kServerDefaultStrength = r.path() == v1::TRANSFER_PATH_FREE ? 0.7f : 1.0f;
  if (a.Has("strength")) r.set_strength(opt.Number<float>("strength", -1e6f, 1e6f, kServerDefaultStrength));
  if (a.Has("content")) r.set_content(a.Get("content"));
  if (a.Has("seed")) r.set_seed(opt.Number<uint64_t>("seed", 0, UINT64_MAX, 0));
  r.set_sampler(ParseSampler(opt));
  if (a.Has("guidance")) r.set_guidance(opt.Number<float>("guidance", -1e6f, 1e6f, 1.0f));
  if (a.Has("eta")) r.set_eta(opt.Number<float>("eta", -1e6f, 1e6f, 0.0f));
  r.mutable_format()->set_raw_feet(a.Has("raw-feet"));
  const WalkGenClient::Options copts = ClientOptions(opt);
  std::vector<Job> jobs;
  OutputFormat format = OutputFormat::kBvh;
  if (int rc = PrepareOutputs(a, opt, 1, &jobs, &format); rc != kExitOk) return rc;
  if (format == OutputFormat::kBvh) {
    r.mutable_format()->set_include_bvh(true);
    jobs[0].bvh_on_input_skeleton = true;
  }

  const std::string input = a.Get("input");
  std::ifstream in(input, std::ios::binary);
  if (!in) return Fail(kExitFile, absl::StrCat("cannot read ", input, ": ", std::strerror(errno)));
  std::ostringstream text;
  text << in.rdbuf();
  if (in.bad()) return Fail(kExitFile, absl::StrCat("cannot read ", input, ": read error"));
  // Parse locally first: a broken file gets the reader's line-numbered message.
  if (absl::StatusOr<BvhClip> clip = ParseBvh(text.str()); !clip.ok())
    return Fail(kExitFile, absl::StrCat("cannot read ", input, ": ", clip.status().message()));
  r.set_bvh(text.str());
  if (int rc = Connect(ctx, copts); rc != kExitOk) return rc;

  absl::StatusOr<v1::Catalog> catalog = ctx.client->GetCatalog();
  if (!catalog.ok()) return FailServer(catalog.status());
  const int estimated = std::max(1, static_cast<int>(std::lround(catalog->limits().max_steps() *
                                                                 std::clamp(r.has_strength() ? r.strength() : kServerDefaultStrength, 0.0f, 1.0f))));
  const bool show = !ctx.quiet && isatty(2);
  r.set_preview_every(PreviewEvery(show, estimated));
  WalkGenClient* client = ctx.client.get();
  jobs[0].run = [client, r](const StreamCallbacks& cb, CancelToken* cancel) {
    return client->TransferStream(r, cb, cancel);
  };
  return RunJobs(ctx, *catalog, jobs, format, estimated, "transfer");
}

int RunChain(Context& ctx) {
  const Args& a = ctx.args;
  Options opt(a);
  if (!a.positional.empty()) opt.Error(absl::StrCat("unexpected argument '", a.positional[0], "'"));
  opt.Require("content");
  opt.Require("styles");
  const std::vector<std::string> contents = absl::StrSplit(a.Get("content"), ',', absl::SkipWhitespace());
  const std::vector<std::string> styles = absl::StrSplit(a.Get("styles"), ',', absl::SkipWhitespace());
  if (opt.ok() && (contents.empty() || styles.empty())) opt.Error("--content and --styles need at least one name");
  const int segments = opt.Number<int>(
      "segments", 1, 1000, static_cast<int>(std::max<size_t>(1, std::max(contents.size(), styles.size()))));
  const float seconds = opt.Number<float>("seconds", 0.001f, 100000.0f, 2.0f);
  const int history = opt.Number<int>("history-frames", 2, 100000, 30);
  const bool has_seed = a.Has("seed");
  const uint64_t seed = opt.Number<uint64_t>("seed", 0, UINT64_MAX, 0);
  v1::SynthesizeRequest base;
  base.set_seconds(seconds);
  base.set_sampler(ParseSampler(opt));
  base.set_steps(opt.Number<uint32_t>("steps", 0, 1000000, 0));
  if (a.Has("guidance")) base.set_guidance(opt.Number<float>("guidance", -1e6f, 1e6f, 1.0f));
  if (a.Has("eta")) base.set_eta(opt.Number<float>("eta", -1e6f, 1e6f, 0.0f));
  if (a.Has("temperature")) base.set_temperature(opt.Number<float>("temperature", -1e6f, 1e6f, 1.0f));
  base.mutable_format()->set_raw_feet(a.Has("raw-feet"));
  SetStart(opt, &base);
  std::vector<v1::SynthesizeRequest> requests(segments, base);
  for (int i = 0; i < segments && opt.ok(); ++i) {
    requests[i].set_content(contents[i % contents.size()]);
    SetStyle(opt, styles[i % styles.size()], &requests[i]);
    if (has_seed) requests[i].set_seed(seed + i);
    if (i > 0) requests[i].clear_start();
  }
  const WalkGenClient::Options copts = ClientOptions(opt);
  std::vector<Job> out;
  OutputFormat format = OutputFormat::kBvh;
  if (int rc = PrepareOutputs(a, opt, 1, &out, &format); rc != kExitOk) return rc;
  if (int rc = Connect(ctx, copts); rc != kExitOk) return rc;
  absl::StatusOr<v1::Catalog> catalog = ctx.client->GetCatalog();
  if (!catalog.ok()) return FailServer(catalog.status());
  absl::StatusOr<Skeleton> skeleton = SkeletonFromCatalog(*catalog);
  if (!skeleton.ok()) return Fail(kExitServer, absl::StrCat("server catalog: ", skeleton.status().message()));

  CancelToken cancel;
  InterruptWatcher watcher(&cancel);
  google::protobuf::RepeatedPtrField<v1::Pose> walk;
  v1::Header first;
  const absl::Time t0 = absl::Now();
  for (int i = 0; i < segments; ++i) {
    // Each segment continues what the previous ones produced, so the seams carry position,
    // heading, gait phase and velocity.
    if (i > 0) ContinueFrom(walk, history, &requests[i]);
    absl::StatusOr<SynthesisResult> seg = ctx.client->Synthesize(requests[i], &cancel);
    if (g_interrupted.load()) return Fail(kExitInterrupted, "interrupted");
    if (!seg.ok()) {
      return FailServer(absl::Status(seg.status().code(),
                                     absl::StrCat("segment ", i + 1, " of ", segments, ": ", seg.status().message())));
    }
    if (i == 0) first = seg->header;
    for (const v1::Pose& p : seg->final.poses()) *walk.Add() = p;
    if (!ctx.quiet && isatty(2)) std::cerr << absl::StrFormat("\rchain: %d/%d segments", i + 1, segments) << std::flush;
  }
  if (!ctx.quiet && isatty(2)) std::cerr << "\n";
  const double fps = first.fps() > 0 ? first.fps() : catalog->fps();
  absl::StatusOr<ClientMotion> motion = MotionFromPoses(*skeleton, walk, fps);
  if (int rc = WriteOutputs(motion, out[0], first, format); rc != kExitOk) return rc;
  if (!ctx.quiet)
    std::cout << absl::StrFormat("wrote %s: %d segments, %d frames (%.1f s), %.1f s\n", out[0].output, segments,
                                 motion->clip.motion.num_frames, motion->clip.motion.num_frames / fps,
                                 absl::ToDoubleSeconds(absl::Now() - t0));
  return kExitOk;
}

int RunPreview(Context& ctx) {
  const Args& a = ctx.args;
  Options opt(a);
  if (a.positional.size() != 1) opt.Error("preview takes one BVH file (walkgen preview FILE.bvh -o FILE.png)");
  opt.Require("output");
  PreviewOptions options;
  options.figures = opt.Number<int>("figures", 1, 64, options.figures);
  if (!opt.ok()) return FailUsage(a, opt.error());
  const std::string out = a.Get("output");
  if (absl::Status st = CheckWritable(out); !st.ok()) return Fail(kExitFile, st.message());
  absl::StatusOr<BvhClip> clip = ReadBvhFile(a.positional[0]);
  if (!clip.ok()) return Fail(kExitFile, absl::StrCat("cannot read ", clip.status().message()));
  absl::StatusOr<ClientMotion> motion = ClientMotionFromBvh(*std::move(clip));
  if (!motion.ok()) return Fail(kExitFile, motion.status().message());
  if (absl::Status st = RenderPreviewPng(*motion, out, options); !st.ok()) {
    return Fail(kExitFile, st.message());
  }
  if (!ctx.quiet) std::cout << "wrote " << out << " (" << options.width << "x" << options.height << ")\n";
  return kExitOk;
}

int RunView(Context& ctx) {
  const Args& a = ctx.args;
  Options opt(a);
  if (a.positional.empty()) opt.Error("view takes one or more motion files (walkgen view A.bvh B.json -o walks.html)");
  opt.Require("output");
  if (!opt.ok()) return FailUsage(a, opt.error());
  const std::string out = a.Get("output");
  if (absl::Status st = CheckWritable(out); !st.ok()) return Fail(kExitFile, st.message());
  std::vector<formats::ViewerWalk> walks;
  for (const std::string& path : a.positional) {
    absl::StatusOr<ClientMotion> motion = ReadMotionFile(path);
    if (!motion.ok()) return Fail(kExitFile, absl::StrCat("cannot read ", motion.status().message()));
    formats::ViewerWalk walk;
    walk.name = path.substr(path.find_last_of('/') + 1);
    walk.clip = std::move(motion->clip);
    walk.contacts = std::move(motion->contacts);
    walks.push_back(std::move(walk));
  }
  formats::ViewerOptions options;
  options.title = a.Get("title", walks.size() == 1 ? walks[0].name : absl::StrCat(walks.size(), " walks"));
  absl::StatusOr<std::string> html = formats::ViewerHtml(walks, options);
  if (!html.ok()) return Fail(kExitFile, html.status().message());
  if (absl::Status st = WriteTextFile(out, *html); !st.ok()) return Fail(kExitFile, st.message());
  if (!ctx.quiet) std::cout << "wrote " << out << " (" << walks.size() << (walks.size() == 1 ? " walk" : " walks") << ")\n";
  return kExitOk;
}

int RunSimple(Context& ctx, int (*run)(Context&)) {
  Options opt(ctx.args);
  if (!ctx.args.positional.empty()) opt.Error(absl::StrCat("unexpected argument '", ctx.args.positional[0], "'"));
  const WalkGenClient::Options copts = ClientOptions(opt);
  if (!opt.ok()) return FailUsage(ctx.args, opt.error());
  if (int rc = Connect(ctx, copts); rc != kExitOk) return rc;
  return run(ctx);
}

int Main(int argc, char** argv) {
  Args args;
  if (std::string err = ParseArgs(Spec(), argc, argv, &args); !err.empty()) return Fail(kExitUsage, err);
  if (args.command.empty() || args.command == "help" || args.Has("help")) {
    const std::string topic = args.command == "help" ? (args.positional.empty() ? "" : args.positional[0])
                                                     : args.command;
    if (topic == "synth") {
      std::cout << kSynthHelp;
    } else if (topic == "transfer") {
      std::cout << kTransferHelp;
    } else if (topic == "chain") {
      std::cout << kChainHelp;
    } else if (topic == "preview") {
      std::cout << kPreviewHelp;
    } else if (topic == "view") {
      std::cout << kViewHelp;
    } else {
      std::cout << kHelp;
    }
    // A bare `walkgen` is a usage error (scripts that forget the command should notice).
    return args.command.empty() && !args.Has("help") ? kExitUsage : kExitOk;
  }
  Context ctx{args, false, nullptr};
  ctx.quiet = args.Has("quiet");
  if (args.command == "preview") return RunPreview(ctx);
  if (args.command == "view") return RunView(ctx);
  if (args.command == "catalog") return RunSimple(ctx, &RunCatalog);
  if (args.command == "health") return RunSimple(ctx, &RunHealth);
  if (args.command == "synth") return RunSynth(ctx);
  if (args.command == "chain") return RunChain(ctx);
  if (args.command == "transfer") return RunTransfer(ctx);
  return Fail(kExitUsage, absl::StrCat("unknown command '", args.command, "'"));
}

}  // namespace
}  // namespace walkgen

int main(int argc, char** argv) { return walkgen::Main(argc, argv); }
