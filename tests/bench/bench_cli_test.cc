// walkgen-bench end to end on a tiny random model: rows for every configuration, the peak
// report, the time budget marking rows partial, and flag errors.
#include <sys/wait.h>

#include <cstdio>
#include <cstdlib>
#include <set>
#include <string>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "diffusion/precision.h"
#include "gtest/gtest.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

struct Result {
  int exit_code = -1;
  std::string output;  // stdout and stderr
};

Result RunBench(const std::string& args) {
  Result r;
  r.exit_code = walkgen::testing::RunCommand(
      absl::StrCat(WALKGEN_BINARY_DIR, "/bench/walkgen-bench --model=/nonexistent.pt ", args), &r.output);
  return r;
}

// walkgen-bench with `args` exits 2 (a flag error) and its output contains `message`.
void ExpectFlagError(const std::string& args, const std::string& message) {
  SCOPED_TRACE(args);
  const Result r = RunBench(args);
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find(message), std::string::npos) << message << "\n" << r.output;
}

TEST(BenchCliTest, TinyRunPrintsEveryRowAndThePeak) {
  Result r = RunBench(
      "--tiny --threads=1 --max_batch_list=1,4 --finals_thread_list=0,1 --clients_list=1,4 --samplers=ddim:3 "
      "--requests_per_client=2 "
      "--seconds=1 --preview_every=1 --peak --peak_batches=1,2 --peak_steps=2");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("falling back to --random_model"), std::string::npos) << r.output;
#ifdef WALKGEN_EXPECT_TCMALLOC
  EXPECT_NE(r.output.find("- malloc: tcmalloc\n"), std::string::npos) << r.output;
#else
  EXPECT_NE(r.output.find("- malloc: glibc\n"), std::string::npos) << r.output;
#endif
  for (const char* finals : {"off", "on"})
    for (const char* rest : {"1 | ddim/3 | 2/2 |", "4 | ddim/3 | 8/8 |"})
      for (const char* max_batch : {"1", "4"}) {
        const std::string row = absl::StrCat("| ", max_batch, " | ", finals, " | ", rest);
        EXPECT_NE(r.output.find(row), std::string::npos) << row << "\n" << r.output;
      }
  // The batching ratios of both finals-thread settings, the finals thread against none row by
  // row, the peaks, the steps, the levers of a batch of several rows at every batch above 1
  // (the activations' layout and SiLU apart among them, at batch 1 too), and the denoiser's own kernels' peak
  // in both layouts.
  for (const char* line : {"max_batch=4, finals thread on, network skips 2, parallel decode on, 4 clients, ddim/3:",
                           "max_batch=4, finals thread off, network skips 2, parallel decode on, 4 clients, ddim/3:",
                           "### Throughput with the finals thread vs without", "- max_batch=1, 4 clients, ddim/3: ",
                           "fp32 matmul 1024x1024", "MotionModel::Step, batch 2 x 30 frames",
                           "- MotionModel::Step, batch 2, every layer over the whole batch on all threads (rows not "
                           "shared out): ",
                           "- MotionModel::Step, batch 2, the jobs' rows gathered and their noise drawn on one thread: ",
                           "- MotionModel::Step, batch 1, activations in the plain layout (not channels-last; other "
                           "bits): ",
                           "- MotionModel::Step, batch 2, activations in the plain layout (not channels-last; other "
                           "bits): ",
                           "- MotionModel::Step, batch 1, SiLU and the bf16 narrowing in passes of their own (not in "
                           "the group norm's; other bits): ",
                           "- MotionModel::Step, batch 2, SiLU and the bf16 narrowing in passes of their own (not in "
                           "the group norm's; other bits): ",
                           "- fp32 1x1 convolution (oneDNN), 1024 channels x 4096 frames, plain layout",
                           "- fp32 1x1 convolution (oneDNN), 1024 channels x 4096 frames, channels-last layout"})
    EXPECT_NE(r.output.find(line), std::string::npos) << line << "\n" << r.output;
  EXPECT_EQ(r.output.find("batch 1, every layer over the whole batch"), std::string::npos) << r.output;
  // The bf16 peak where the CPU has it, and each step against its precision's peak.
  EXPECT_EQ(r.output.find("- bf16 1x1 convolution (oneDNN)") != std::string::npos, CpuHasNativeBf16()) << r.output;
  EXPECT_NE(r.output.find(CpuHasNativeBf16() ? "of the bf16 peak (" : "of the fp32 peak ("), std::string::npos)
      << r.output;
  // Both precisions in one run where the CPU has bf16, the run's own (auto) in the header.
  EXPECT_NE(r.output.find(CpuHasNativeBf16() ? "- convolutions: bf16" : "- convolutions: fp32"), std::string::npos)
      << r.output;
  if (CpuHasNativeBf16()) {
    EXPECT_NE(r.output.find("MotionModel::Step, batch 2, convolutions in fp32: "), std::string::npos) << r.output;
  }
  EXPECT_EQ(r.output.find("partial"), std::string::npos) << r.output;
}

// The scheduler's levers as rows of one run, each against the first entries' row.
TEST(BenchCliTest, SchedulingListsAreRowsComparedWithTheFirstEntries) {
  Result r = RunBench(
      "--tiny --threads=1 --max_batch_list=4 --network_skips_list=1,0 --parallel_decode_list=1,0 --clients_list=4 "
      "--samplers=ddim:2 --requests_per_client=1 --seconds=1 --preview_every=0");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  for (const char* columns : {"| 1 | on | on |", "| 1 | off | on |", "| 0 | on | on |", "| 0 | off | on |"})
    EXPECT_NE(r.output.find(columns), std::string::npos) << columns << "\n" << r.output;
  EXPECT_NE(r.output.find("### Throughput against network skips 1, parallel decode on"), std::string::npos) << r.output;
  for (const char* line : {"- network skips 0, parallel decode off; max_batch=4, 4 clients, ddim/2: ",
                           "- network skips 1, parallel decode off; max_batch=4, 4 clients, ddim/2: ",
                           "- network skips 0, parallel decode on; max_batch=4, 4 clients, ddim/2: "})
    EXPECT_NE(r.output.find(line), std::string::npos) << line << "\n" << r.output;
  EXPECT_EQ(r.output.find("- network skips 1, parallel decode on;"), std::string::npos) << "the base against itself";

  // The denoiser's switches (the rows' share-out, the activations' layout) are lists of their
  // own, their rows compared with the first entries'.
  struct Switch {
    const char *flag, *row, *label;
  };
  for (const Switch& sw : {Switch{"rows_per_thread_list", "| 2 | on | off | on |", "rows not shared out"},
                           Switch{"channels_last_list", "| 2 | on | on | off |", "plain layout"}}) {
    SCOPED_TRACE(sw.flag);
    r = RunBench(absl::StrCat("--tiny --threads=2 --max_batch_list=4 --", sw.flag,
                              "=1,0 --clients_list=4 --samplers=ddim:2 --requests_per_client=1 --seconds=1 "
                              "--preview_every=0"));
    ASSERT_EQ(r.exit_code, 0) << r.output;
    EXPECT_NE(r.output.find(sw.row), std::string::npos) << r.output;
    const std::string line =
        absl::StrCat("- network skips 2, parallel decode on, ", sw.label, "; max_batch=4, 4 clients, ddim/2: ");
    EXPECT_NE(r.output.find(line), std::string::npos) << line << "\n" << r.output;
    ExpectFlagError(absl::StrCat("--tiny --", sw.flag, "=2"), sw.flag);
  }

  // The scheduler's lanes: a server per entry, the lanes column, and rows against the first
  // entry's (the default, 2, is not named in the lines).
  r = RunBench("--tiny --threads=2 --max_batch_list=4 --lanes_list=2,1 --clients_list=4 --samplers=ddim:2 "
               "--requests_per_client=1 --seconds=1 --preview_every=0");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  for (const char* row : {"| on | on | 2 |", "| on | on | 1 |"})
    EXPECT_NE(r.output.find(row), std::string::npos) << row << "\n" << r.output;
  EXPECT_NE(r.output.find("- network skips 2, parallel decode on, 1 lane; max_batch=4, 4 clients, ddim/2: "),
            std::string::npos)
      << r.output;
  ExpectFlagError("--tiny --lanes_list=0", "lanes_list");
  ExpectFlagError("--tiny --lanes_list=17", "--lanes_list: each entry is at most 16, got 17");
}

// --warm_rows: each row after an untimed round of itself, one walk per client, which the row
// does not count (with the server's pass counters, its mean batch is the timed round's alone).
TEST(BenchCliTest, WarmRowsRunAnUntimedRoundFirst) {
  constexpr char kWarm[] = ", each row after an untimed round of one walk per client";
  const std::string common =
      "--tiny --threads=2 --max_batch_list=4 --clients_list=4 --samplers=ddim:2 --requests_per_client=2 --seconds=1 "
      "--preview_every=0 --server_logs";
  // The server's log line per request: the warm-up's, the warm round's 4, the row's 8.
  auto served = [](const std::string& out) {
    int n = 0;
    for (size_t at = out.find("] Synthesize content="); at != std::string::npos; at = out.find("] Synthesize content=", at + 1))
      ++n;
    return n;
  };
  Result warm = RunBench(common + " --warm_rows");
  ASSERT_EQ(warm.exit_code, 0) << warm.output;
  EXPECT_NE(warm.output.find(kWarm), std::string::npos) << warm.output;
  EXPECT_NE(warm.output.find("| 4 | off | 4 | ddim/2 | 8/8 |"), std::string::npos) << warm.output;
  EXPECT_EQ(served(warm.output), 13) << warm.output;
  Result cold = RunBench(common);
  ASSERT_EQ(cold.exit_code, 0) << cold.output;
  EXPECT_EQ(cold.output.find(kWarm), std::string::npos) << cold.output;
  EXPECT_NE(cold.output.find("| 4 | off | 4 | ddim/2 | 8/8 |"), std::string::npos) << cold.output;
  EXPECT_EQ(served(cold.output), 9) << cold.output;
}

// --seconds_max: every walk's length drawn from the range by its seed (the header says so, and
// the served walks' frames fall inside it); with --peak, --shape_mix_passes times passes of
// new mixes against the same walk counts at the longest length.
TEST(BenchCliTest, MixedLengthsAndShapeMixPasses) {
  Result r = RunBench(
      "--tiny --threads=2 --max_batch_list=4 --clients_list=4 --samplers=ddim:2 --requests_per_client=3 --seconds=1 "
      "--seconds_max=3 --preview_every=0 --peak --peak_batches=1 --peak_steps=2 --shape_mix_passes=6 --server_logs");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("### Load (walks of 1.0 to 3.0 s, drawn by seed"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("| 4 | off | 4 | ddim/2 | 12/12 |"), std::string::npos) << r.output;
  std::set<int> lengths;
  for (size_t at = r.output.find(" frames="); at != std::string::npos; at = r.output.find(" frames=", at + 1))
    lengths.insert(std::atoi(r.output.c_str() + at + 8));
  EXPECT_GE(lengths.size(), 3u) << "the walks' lengths differ\n" << r.output;
  for (int f : lengths) {
    EXPECT_GE(f, 16) << r.output;  // the warm-up's 1 s walk is clamped up to the model's shortest
    EXPECT_LE(f, 90) << r.output;
  }
  EXPECT_NE(r.output.find("- 6 passes of 1 to 16 walks of 30 to 90 frames, a new mix each: mean "), std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("oneDNN primitives cached at the end (at most 4096)"), std::string::npos) << r.output;
  for (const char* bad : {"--seconds_max=0.5", "--seconds_max=-1", "--shape_mix_passes=-1"}) {
    ExpectFlagError(absl::StrCat("--tiny --seconds=1 ", bad),
                    "--seconds_max 0 or in [--seconds, 3600], --shape_mix_passes in [0, 100000]");
  }
}

// --arrival_rates: open-loop rows at each rate for every server, compared across max_batch by
// latency; arrivals beyond the budget are cancelled instead of waited for.
TEST(BenchCliTest, OpenLoopRowsAtEachArrivalRate) {
  Result r = RunBench(
      "--tiny --threads=1 --max_batch_list=1,4 --clients_list=1 --samplers=ddim:2 --requests_per_client=1 "
      "--seconds=1 --preview_every=0 --arrival_rates=40,80.5 --arrival_walks=6 --arrival_senders=3");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  for (const char* row : {"| 1 | off | open 40/s | ddim/2 | 6/6 |", "| 4 | off | open 40/s | ddim/2 | 6/6 |",
                          "| 1 | off | open 80.5/s | ddim/2 | 6/6 |", "| 4 | off | open 80.5/s | ddim/2 | 6/6 |",
                          "| 4 | off | 1 | ddim/2 | 1/1 |",
                          "parallel decode on, arrivals at 40/s, ddim/2: latency p50 ",
                          "parallel decode on, arrivals at 80.5/s, ddim/2: latency p50 ",
                          "parallel decode on, 1 clients, ddim/2: "})
    EXPECT_NE(r.output.find(row), std::string::npos) << row << "\n" << r.output;
  EXPECT_EQ(r.output.find("partial"), std::string::npos) << r.output;

  // One walk every 100 s on average: the budget cancels the rest at once.
  const absl::Time start = absl::Now();
  r = RunBench(
      "--tiny --threads=1 --max_batch_list=4 --clients_list=1 --samplers=ddim:2 --requests_per_client=1 "
      "--seconds=1 --preview_every=0 --arrival_rates=0.01 --arrival_walks=5 --max_seconds_per_config=1");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_LT(absl::Now() - start, absl::Seconds(60)) << r.output;
  EXPECT_NE(r.output.find("| 4 | off | open 0.01/s | ddim/2 | "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("cancelled at the time budget"), std::string::npos) << r.output;

  for (const char* bad : {"--arrival_rates=0", "--arrival_rates=10,-1", "--arrival_rates=fast", "--arrival_rates=1e9",
                          "--arrival_rates=nan"}) {
    ExpectFlagError(absl::StrCat("--tiny ", bad), "--arrival_rates: \"");
  }
  ExpectFlagError("--tiny --arrival_rates=10 --arrival_walks=0", "--arrival_walks: must be in [1, 100000], got 0");
  ExpectFlagError("--tiny --arrival_rates=10 --arrival_senders=2000", "--arrival_senders: must be in [1, 1024], got 2000");
}

// In-process servers make the passes of --warm_frames first, as a served replica does (only
// with --warmup); a bad list exits 2 naming the flag.
TEST(BenchCliTest, InProcessServersWarmTheirPassShapesFirst) {
  const std::string base =
      "--tiny --threads=1 --max_batch_list=4 --clients_list=1 --samplers=ddim:2 --requests_per_client=1 --seconds=1 "
      "--preview_every=0 --server_logs ";
  Result r = RunBench(base + "--warm_frames=30,60");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("warm-up: 8 batches of 2 walk length(s) on 1 network(s)"), std::string::npos) << r.output;
  r = RunBench(base + "--warm_frames=30,60 --warmup=false");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(r.output.find("warm-up: "), std::string::npos) << r.output;
  r = RunBench(base + "--warm_frames=");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(r.output.find("warm-up: "), std::string::npos) << r.output;
  for (const char* bad : {"--warm_frames=30,x", "--warm_frames=0"}) {
    ExpectFlagError(absl::StrCat("--tiny ", bad), "--warm_frames: ");
  }
}

TEST(BenchCliTest, TimeBudgetCancelsAndMarksPartial) {
  // The default-size random model needs seconds per 100-step DDPM walk on this machine;
  // 12 sequential-ish walks cannot finish in half a second.
  Result r = RunBench(
      "--threads=1 --max_batch_list=1 --clients_list=4 --samplers=ddpm --requests_per_client=3 --seconds=4 "
      "--warmup=false --max_seconds_per_config=0.5");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("| 1 | off | 4 | ddpm/100 | "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("/12 |"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("cancelled at the time budget"), std::string::npos) << r.output;
}

TEST(BenchCliTest, BadFlagsExitTwoNamingTheFlag) {
  ExpectFlagError("--tiny --samplers=euler", "--samplers");
  ExpectFlagError("--tiny --clients_list=4,0", "--clients_list");
  ExpectFlagError("--tiny --samplers=ddim:x", "DDIM step count");
  ExpectFlagError("--tiny --finals_thread_list=0,2", "--finals_thread_list");
  ExpectFlagError("--tiny --parallel_decode_list=1,2", "--parallel_decode_list");
  ExpectFlagError("--tiny --network_skips_list=2,17", "--network_skips_list: each entry is at most 16, got 17");
  ExpectFlagError("--tiny --network_skips_list=-1", "--network_skips_list: \"-1\" is not an integer >= 0");
  ExpectFlagError("--tiny --precision=half", "--precision: must be auto, fp32 or bf16");
}

}  // namespace
}  // namespace walkgen
