// The `walkgen` binary end to end: an in-process WalkGenServer with a small random model,
// the CLI run as a subprocess against its port (on pipes, and on a pseudo-terminal for the
// progress bar).
#include <cairo.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <pty.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <csignal>
#include <filesystem>
#include <fstream>
#include <functional>
#include <sstream>
#include <string>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "client/client.h"
#include "client/pose_io.h"
#include "diffusion/motion_model.h"
#include "gtest/gtest.h"
#include "tests/testing/foreign_skeletons.h"
#include "motion/bvh.h"
#include "base/status_macros.h"
#include "server/server.h"
#include "tests/testing/grpc_test_server.h"
#include "tests/testing/json_check.h"
#include "tests/testing/random_model.h"
#include "tests/testing/test_catalog.h"
#include "tests/testing/test_server.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

const char kCli[] = WALKGEN_BINARY_DIR "/client/walkgen";

struct CliRun {
  int exit_code = -1;
  std::string out, err;  // for pty runs, `out` holds the terminal's combined output
};

std::string ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

std::vector<char*> Argv(const std::vector<std::string>& args) {
  std::vector<char*> argv;
  argv.push_back(const_cast<char*>(kCli));
  for (const std::string& a : args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  return argv;
}

int WaitExit(pid_t pid) {
  int status = 0;
  while (waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
}

// stdout and stderr go to files (not terminals), as in a script or CI. `while_running`, if
// given, gets the CLI's pid before the wait (to signal it).
CliRun RunCli(const std::vector<std::string>& args, const std::string& scratch,
              const std::function<void(pid_t)>& while_running = nullptr) {
  const std::string out_path = scratch + "/stdout", err_path = scratch + "/stderr";
  std::vector<char*> argv = Argv(args);
  const pid_t pid = fork();
  if (pid == 0) {
    const int o = open(out_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    const int e = open(err_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    dup2(o, 1);
    dup2(e, 2);
    execv(kCli, argv.data());
    _exit(127);
  }
  CliRun r;
  if (while_running && pid > 0) while_running(pid);
  r.exit_code = WaitExit(pid);
  r.out = ReadFile(out_path);
  r.err = ReadFile(err_path);
  return r;
}

// The CLI's stdin, stdout and stderr on a pseudo-terminal.
CliRun RunCliOnPty(const std::vector<std::string>& args) {
  std::vector<char*> argv = Argv(args);
  int master = -1;
  const pid_t pid = forkpty(&master, nullptr, nullptr, nullptr);
  if (pid == 0) {
    execv(kCli, argv.data());
    _exit(127);
  }
  CliRun r;
  if (pid < 0) return r;
  char buf[4096];
  while (true) {
    const ssize_t n = read(master, buf, sizeof(buf));
    if (n > 0) {
      r.out.append(buf, n);
    } else if (n < 0 && errno == EINTR) {
      continue;
    } else {
      break;  // EIO once the child has exited and closed the terminal
    }
  }
  close(master);
  r.exit_code = WaitExit(pid);
  return r;
}

std::string Describe(const CliRun& r) { return absl::StrCat("exit ", r.exit_code, "\nstdout:\n", r.out, "\nstderr:\n", r.err); }

using ::walkgen::testing::ClosedPort;

struct PngSize {
  bool ok = false;
  int width = 0, height = 0;
};
PngSize ReadPngSize(const std::string& path) {
  PngSize s;
  cairo_surface_t* surface = cairo_image_surface_create_from_png(path.c_str());
  if (cairo_surface_status(surface) == CAIRO_STATUS_SUCCESS) {
    s.ok = true;
    s.width = cairo_image_surface_get_width(surface);
    s.height = cairo_image_surface_get_height(surface);
  }
  cairo_surface_destroy(surface);
  return s;
}

// A small random model on the catalog's skeleton (fast enough for a CLI run per test).
absl::StatusOr<std::shared_ptr<MotionModel>> CliTestModel() {
  const v1::Catalog cat = testing::TestCatalog();
  ASSIGN_OR_RETURN(Skeleton sk, SkeletonFromCatalog(cat));
  ASSIGN_OR_RETURN(FeatureSpec spec, FeatureSpec::ForSkeleton(sk));
  NormStats stats = testing::UnitStats(spec.Dim());
  stats.mean[0] = 90;  // root height, so the figures stand on the floor
  // Contacts around the planted threshold, so foot locking has steps to lock.
  for (int c = 0; c < 4; ++c) stats.mean[spec.ContactOffset() + c] = 0.55f;
  ModelConfig config = testing::TinyConfig();
  config.diffusion_steps = 10;
  ASSIGN_OR_RETURN(std::unique_ptr<MotionModel> model, MotionModel::CreateRandom(config, sk, stats, 1));
  return std::shared_ptr<MotionModel>(std::move(model));
}

ServerOptions CliServerOptions(std::shared_ptr<MotionModel> model) {
  ServerOptions options = testing::InProcessServerOptions(std::move(model));
  options.grace = absl::Seconds(2);
  return options;
}

class CliTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    absl::StatusOr<std::shared_ptr<MotionModel>> model = CliTestModel();
    ASSERT_OK(model);
    absl::StatusOr<std::unique_ptr<WalkGenServer>> server = WalkGenServer::Start(CliServerOptions(*model));
    ASSERT_OK(server);
    server_ = server->release();
  }
  static void TearDownTestSuite() {
    delete server_;
    server_ = nullptr;
  }
  void SetUp() override {
    ASSERT_NE(server_, nullptr) << "server did not start";
    char tmpl[] = "/tmp/walkgen_cli_XXXXXX";
    dir_ = mkdtemp(tmpl);
  }
  void TearDown() override { std::filesystem::remove_all(dir_); }

  std::string Server() const { return absl::StrCat("127.0.0.1:", server_->port()); }
  const std::string& Content() const { return server_->model().info().contents[0]; }
  const std::string& Style() const { return server_->model().info().styles[1]; }
  std::string Path(const std::string& name) const { return dir_ + "/" + name; }

  CliRun Cli(std::vector<std::string> args) {
    args.insert(args.begin(), {"--server", Server()});
    return RunCli(args, dir_);
  }
  std::vector<std::string> Synth(const std::string& out, int frames, int seed) {
    return {"synth", "--content", Content(), "--style", Style(), "--frames", std::to_string(frames),
            "--seed", std::to_string(seed), "-o", out};
  }

  static WalkGenServer* server_;
  std::string dir_;
};
WalkGenServer* CliTest::server_ = nullptr;

TEST_F(CliTest, CatalogPrintsContentsStylesAndLimits) {
  const CliRun r = Cli({"catalog"});
  ASSERT_EQ(r.exit_code, 0) << Describe(r);
  EXPECT_TRUE(absl::StrContains(r.out, "CONTENTS")) << r.out;
  EXPECT_TRUE(absl::StrContains(r.out, "STYLES")) << r.out;
  EXPECT_TRUE(absl::StrContains(r.out, "walk-turn-left")) << r.out;
  EXPECT_TRUE(absl::StrContains(r.out, Style())) << r.out;
  EXPECT_TRUE(absl::StrContains(r.out, "12 joints")) << r.out;
  // T = 10 here, so DDIM's default 20 steps run every step down to 0.
  EXPECT_TRUE(absl::StrContains(r.out, "steps     10 (DDPM runs all; DDIM 1..10, default 10, down to step 0)")) << r.out;
  EXPECT_TRUE(absl::StrContains(r.out, "ddim eta  0..1, default 1")) << r.out;
  // No few-step student on this server: DDIM is every kind of request's default.
  EXPECT_TRUE(absl::StrContains(r.out, "sampler   ddim unless a request names one (continued walks ddim, "
                                       "transfers at strength 1 ddim, below it ddim)"))
      << r.out;
  EXPECT_TRUE(absl::StrContains(r.out, "temperature 0.01..1, default ")) << r.out;
  EXPECT_TRUE(absl::StrContains(r.out, CpuHasNativeBf16() ? ", bf16 convolutions\n" : ", fp32 convolutions\n")) << r.out;
}

TEST_F(CliTest, HealthReportsServing) {
  const CliRun r = Cli({"health"});
  ASSERT_EQ(r.exit_code, 0) << Describe(r);
  EXPECT_TRUE(absl::StrContains(r.out, "SERVING")) << r.out;
}

TEST_F(CliTest, SynthWritesABvhWithTheRequestedFrames) {
  const CliRun r = Cli(Synth(Path("walk.bvh"), 40, 3));
  ASSERT_EQ(r.exit_code, 0) << Describe(r);
  EXPECT_TRUE(absl::StrContains(r.out, "wrote " + Path("walk.bvh"))) << r.out;
  EXPECT_TRUE(absl::StrContains(r.out, "seed 3")) << r.out;
  absl::StatusOr<BvhClip> clip = ReadBvhFile(Path("walk.bvh"));
  ASSERT_OK(clip);
  EXPECT_EQ(clip->motion.num_frames, 40);
  EXPECT_EQ(clip->skeleton.NumJoints(), 12);
  EXPECT_NEAR(clip->motion.frame_time, 1.0 / 30, 1e-6);
  EXPECT_EQ(r.err.find("ETA"), std::string::npos) << "progress on a non-terminal: " << r.err;

  // --seconds at the catalog's 30 fps.
  const CliRun s = Cli({"synth", "--content", Content(), "--style", Style(), "--seconds", "1.5", "--sampler", "ddim",
                     "--steps", "4", "--guidance", "2", "--eta", "0.5", "-o", Path("s.bvh"), "--quiet"});
  ASSERT_EQ(s.exit_code, 0) << Describe(s);
  EXPECT_TRUE(s.out.empty()) << "--quiet printed: " << s.out;
  clip = ReadBvhFile(Path("s.bvh"));
  ASSERT_OK(clip);
  EXPECT_EQ(clip->motion.num_frames, 45);

  // --raw-feet: the same walk without foot locking, so the legs differ and the root does not.
  std::vector<std::string> raw = Synth(Path("raw.bvh"), 40, 3);
  raw.push_back("--raw-feet");
  const CliRun rr = Cli(raw);
  ASSERT_EQ(rr.exit_code, 0) << Describe(rr);
  absl::StatusOr<BvhClip> locked = ReadBvhFile(Path("walk.bvh"));
  absl::StatusOr<BvhClip> unlocked = ReadBvhFile(Path("raw.bvh"));
  ASSERT_OK(locked);
  ASSERT_OK(unlocked);
  double root = 0, legs = 0;
  for (int f = 0; f < 40; ++f) {
    root = std::max(root, (locked->motion.T(f, 1) - unlocked->motion.T(f, 1)).Norm());
    for (int j = 0; j < locked->skeleton.NumJoints(); ++j) {
      const Quat& a = locked->motion.R(f, j);
      const Quat& b = unlocked->motion.R(f, j);
      legs = std::max(legs, 1.0 - std::abs(a.w * b.w + a.x * b.x + a.y * b.y + a.z * b.z));
    }
  }
  EXPECT_LT(root, 1e-3) << "cm: the same request, so the same root path";
  EXPECT_GT(legs, 1e-6) << "foot locking changed no joint rotation";
}

TEST_F(CliTest, SynthJsonIsValidAndComplete) {
  const CliRun r = Cli(Synth(Path("walk.json"), 32, 11));
  ASSERT_EQ(r.exit_code, 0) << Describe(r);
  testing::JsonValue doc;
  testing::JsonParser parser;
  ASSERT_TRUE(parser.Parse(ReadFile(Path("walk.json")), &doc)) << parser.error();
  EXPECT_EQ(doc["frames"].number, 32);
  EXPECT_EQ(doc["joints"].number, 12);
  EXPECT_EQ(doc["header"]["seed"].string, "11");
  EXPECT_EQ(doc["header"]["style"].string, Style());
  ASSERT_EQ(doc["skeleton"].array.size(), 12u);
  ASSERT_EQ(doc["frames_data"].array.size(), 32u);
  for (const testing::JsonValue& f : doc["frames_data"].array) {
    ASSERT_EQ(f["positions"].array.size(), 12u);
    ASSERT_EQ(f["rotations"].array.size(), 12u);
    ASSERT_EQ(f["foot_contacts"].array.size(), 4u);
    for (const testing::JsonValue& p : f["positions"].array) {
      ASSERT_EQ(p.array.size(), 3u);
      for (const testing::JsonValue& x : p.array) ASSERT_EQ(x.kind, testing::JsonValue::kNumber);
    }
  }
}

TEST_F(CliTest, SynthCsvByFormatFlag) {
  std::vector<std::string> args = Synth(Path("walk.txt"), 20, 1);
  args.insert(args.end(), {"--format", "csv"});
  const CliRun r = Cli(args);
  ASSERT_EQ(r.exit_code, 0) << Describe(r);
  std::vector<std::string> lines = absl::StrSplit(ReadFile(Path("walk.txt")), '\n', absl::SkipEmpty());
  ASSERT_EQ(lines.size(), 1u + 20 * 12);
  EXPECT_EQ(lines[0], "frame,time,joint,x,y,z");
  // Unknown extension without --format is a usage error.
  const CliRun bad = Cli(Synth(Path("walk.txt"), 20, 1));
  EXPECT_EQ(bad.exit_code, 2) << Describe(bad);
  EXPECT_TRUE(absl::StrContains(bad.err, "--format")) << bad.err;
}

double MaxDiff(const BvhClip& a, const BvhClip& b) {
  const std::vector<Vec3> pa = JointPositions(a.skeleton, a.motion), pb = JointPositions(b.skeleton, b.motion);
  double worst = 0;
  for (size_t i = 0; i < std::min(pa.size(), pb.size()); ++i) worst = std::max(worst, (pa[i] - pb[i]).Norm());
  return worst;
}

TEST_F(CliTest, CountWritesDistinctVariationsWithConsecutiveSeeds) {
  std::vector<std::string> args = Synth(Path("v.bvh"), 24, 5);
  args.insert(args.end(), {"--count", "3", "--sampler", "ddim", "--steps", "5"});
  const CliRun r = Cli(args);
  ASSERT_EQ(r.exit_code, 0) << Describe(r);
  std::vector<BvhClip> clips;
  for (int i = 0; i < 3; ++i) {
    const std::string p = Path(absl::StrCat("v_00", i, ".bvh"));
    absl::StatusOr<BvhClip> c = ReadBvhFile(p);
    ASSERT_OK(c);
    EXPECT_EQ(c->motion.num_frames, 24);
    clips.push_back(*std::move(c));
    EXPECT_TRUE(absl::StrContains(r.out, absl::StrCat("wrote ", p, ": ")) && absl::StrContains(r.out, absl::StrCat("seed ", 5 + i)))
        << r.out;
  }
  EXPECT_FALSE(std::filesystem::exists(Path("v.bvh")));
  EXPECT_GT(MaxDiff(clips[0], clips[1]), 1.0);
  EXPECT_GT(MaxDiff(clips[1], clips[2]), 1.0);
  EXPECT_GT(MaxDiff(clips[0], clips[2]), 1.0);
  // The second variation is seed 6: asking for seed 6 alone reproduces it (batch mates
  // change results only by float rounding).
  std::vector<std::string> one = Synth(Path("six.bvh"), 24, 6);
  one.insert(one.end(), {"--sampler", "ddim", "--steps", "5"});
  ASSERT_EQ(Cli(one).exit_code, 0);
  absl::StatusOr<BvhClip> six = ReadBvhFile(Path("six.bvh"));
  ASSERT_OK(six);
  EXPECT_LT(MaxDiff(*six, clips[1]), 0.1);
}

TEST_F(CliTest, UnreachableServerExitsThreeWithTheAddress) {
  const std::string target = absl::StrCat("127.0.0.1:", ClosedPort());
  const CliRun r = RunCli({"--server", target, "--timeout", "5", "synth", "--content", "walk", "--style", "normal",
                        "-o", Path("x.bvh")},
                       dir_);
  EXPECT_EQ(r.exit_code, 3) << Describe(r);
  EXPECT_TRUE(absl::StrContains(r.err, "server unreachable at " + target)) << r.err;
  EXPECT_FALSE(std::filesystem::exists(Path("x.bvh")));
  const CliRun h = RunCli({"health", "--server", target}, dir_);
  EXPECT_EQ(h.exit_code, 3) << Describe(h);
  EXPECT_TRUE(absl::StrContains(h.err, "server unreachable at " + target)) << h.err;
}

TEST_F(CliTest, ServerRejectionsPassThroughWithExitTwo) {
  const CliRun r = Cli({"synth", "--content", Content(), "--style", "grumpy", "--frames", "30", "-o", Path("x.bvh")});
  EXPECT_EQ(r.exit_code, 2) << Describe(r);
  EXPECT_TRUE(absl::StrContains(r.err, "the server rejected the request: ")) << r.err;
  EXPECT_TRUE(absl::StrContains(r.err, "style")) << r.err;
  EXPECT_TRUE(absl::StrContains(r.err, "grumpy")) << r.err;
  EXPECT_FALSE(std::filesystem::exists(Path("x.bvh")));

  const CliRun frames = Cli(Synth(Path("x.bvh"), 100000, 1));
  EXPECT_EQ(frames.exit_code, 2) << Describe(frames);
  EXPECT_TRUE(absl::StrContains(frames.err, "frames")) << frames.err;

  // eta's range and sampler are the server's to check, named in the message.
  std::vector<std::string> eta = Synth(Path("x.bvh"), 40, 1);
  for (const char* a : {"--sampler", "ddim", "--eta", "2"}) eta.push_back(a);
  const CliRun high = Cli(eta);
  EXPECT_EQ(high.exit_code, 2) << Describe(high);
  EXPECT_TRUE(absl::StrContains(high.err, "eta: must be in [0, 1], got 2")) << high.err;
  // So is the temperature's.
  std::vector<std::string> hot = Synth(Path("x.bvh"), 40, 1);
  for (const char* a : {"--temperature", "1.5"}) hot.push_back(a);
  const CliRun too_hot = Cli(hot);
  EXPECT_EQ(too_hot.exit_code, 2) << Describe(too_hot);
  EXPECT_TRUE(absl::StrContains(too_hot.err, "temperature: must be in [0.01, 1], got 1.5")) << too_hot.err;
  hot.back() = "warm";
  const CliRun word = Cli(hot);
  EXPECT_NE(word.exit_code, 0) << Describe(word);
  EXPECT_TRUE(absl::StrContains(word.err, "temperature")) << word.err;
  EXPECT_FALSE(std::filesystem::exists(Path("x.bvh")));
  eta = Synth(Path("x.bvh"), 40, 1);
  for (const char* a : {"--sampler", "ddpm", "--eta", "0.5"}) eta.push_back(a);
  const CliRun ddpm = Cli(eta);
  EXPECT_EQ(ddpm.exit_code, 2) << Describe(ddpm);
  EXPECT_TRUE(absl::StrContains(ddpm.err, "eta: only the DDIM sampler")) << ddpm.err;
  EXPECT_FALSE(std::filesystem::exists(Path("x.bvh")));
}

TEST_F(CliTest, BadCommandLinesExitTwo) {
  for (const std::vector<std::string>& args : std::vector<std::vector<std::string>>{
           {"synth", "--style", "x", "-o", Path("a.bvh")},                                      // no --content
           {"synth", "--content", "walk", "--style", "x", "--sampler", "euler", "-o", Path("a.bvh")},
           {"synth", "--content", "walk", "--style", "x", "--frames", "3", "--seconds", "1", "-o", Path("a.bvh")},
           {"synth", "--content", "walk", "--style", "x", "--frames", "ten", "-o", Path("a.bvh")},
           {"synth", "--content", "walk", "--style", "x", "--bogus", "-o", Path("a.bvh")},
           {"synth", "--content", "walk", "--style", "x", "--raw-feet=yes", "-o", Path("a.bvh")},  // a flag
           {"catalog", "--raw-feet"},  // only synth and transfer decode poses
           {"frobnicate"},
           {"preview"},
       }) {
    const CliRun r = Cli(args);
    EXPECT_EQ(r.exit_code, 2) << absl::StrJoin(args, " ") << "\n" << Describe(r);
    EXPECT_TRUE(absl::StrContains(r.err, "walkgen: error: ")) << r.err;
  }
  const CliRun help = Cli({"--help"});
  EXPECT_EQ(help.exit_code, 0);
  EXPECT_TRUE(absl::StrContains(help.out, "exit codes:")) << help.out;
}

TEST_F(CliTest, UnreadableInputsExitOne) {
  const CliRun missing = Cli({"transfer", "--input", Path("nope.bvh"), "--style", Style(), "-o", Path("t.bvh")});
  EXPECT_EQ(missing.exit_code, 1) << Describe(missing);
  EXPECT_TRUE(absl::StrContains(missing.err, "cannot read " + Path("nope.bvh"))) << missing.err;
  std::ofstream(Path("junk.bvh")) << "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n";
  const CliRun junk = Cli({"transfer", "--input", Path("junk.bvh"), "--style", Style(), "-o", Path("t.bvh")});
  EXPECT_EQ(junk.exit_code, 1) << Describe(junk);
  EXPECT_TRUE(absl::StrContains(junk.err, "junk.bvh")) << junk.err;
  EXPECT_TRUE(absl::StrContains(junk.err, "line")) << junk.err;
  const CliRun preview = Cli({"preview", Path("nope.bvh"), "-o", Path("p.png")});
  EXPECT_EQ(preview.exit_code, 1) << Describe(preview);
  EXPECT_TRUE(absl::StrContains(preview.err, Path("nope.bvh"))) << preview.err;
  const CliRun preview_junk = Cli({"preview", Path("junk.bvh"), "-o", Path("p.png")});
  EXPECT_EQ(preview_junk.exit_code, 1) << Describe(preview_junk);
}

TEST_F(CliTest, UnwritableOutputExitsOneBeforeAnyRequest) {
  // Against an unreachable server: the output check must come first.
  const CliRun r = RunCli({"--server", absl::StrCat("127.0.0.1:", ClosedPort()), "synth", "--content", "walk", "--style",
                        "normal", "-o", Path("missing/walk.bvh")},
                       dir_);
  EXPECT_EQ(r.exit_code, 1) << Describe(r);
  EXPECT_TRUE(absl::StrContains(r.err, "cannot write " + Path("missing/walk.bvh"))) << r.err;
  const CliRun preview = Cli({"synth", "--content", Content(), "--style", Style(), "--frames", "20", "-o",
                           Path("ok.bvh"), "--preview", Path("missing/p.png")});
  EXPECT_EQ(preview.exit_code, 1) << Describe(preview);
  EXPECT_TRUE(absl::StrContains(preview.err, "missing/p.png")) << preview.err;
  std::filesystem::create_directory(Path("d.bvh"));
  const CliRun folder = Cli(Synth(Path("d.bvh"), 20, 1));
  EXPECT_EQ(folder.exit_code, 1) << Describe(folder);
  EXPECT_TRUE(absl::StrContains(folder.err, "is a folder")) << folder.err;
}

// Issue 11 from the shell: placement, paths, continuing a file, mixtures, chains, and the
// usage errors of each flag.
TEST_F(CliTest, SteeringFlagsAndChain) {
  const std::string& other = server_->model().info().styles[2];
  const CliRun a = Cli({"synth", "--content", Content(), "--style", Style(), "--seconds", "2", "--seed", "4",
                        "--sampler", "ddim", "--steps", "4", "--start", "100,50,90", "--path", "100,250 300,250",
                        "-o", Path("a.bvh"), "--quiet"});
  ASSERT_EQ(a.exit_code, 0) << Describe(a);
  absl::StatusOr<BvhClip> first = ReadBvhFile(Path("a.bvh"));
  ASSERT_OK(first);
  ASSERT_EQ(first->motion.num_frames, 60);
  const std::vector<Vec3> pa = JointPositions(first->skeleton, first->motion);
  const int hips = first->skeleton.Find("Hips"), J = first->skeleton.NumJoints();
  ASSERT_GE(hips, 0);
  EXPECT_LT(std::hypot(pa[hips].x - 100, pa[hips].z - 50), 0.5) << "the walk starts at --start";

  // Continue it: the next file's first frame is a step on from this one's last.
  const CliRun b = Cli({"synth", "--content", Content(), "--style", absl::StrCat(Style(), "=0.5,", other, "=0.5"),
                        "--seconds", "1", "--seed", "5", "--sampler", "ddim", "--steps", "4", "--after", Path("a.bvh"),
                        "-o", Path("b.bvh"), "--quiet"});
  ASSERT_EQ(b.exit_code, 0) << Describe(b);
  absl::StatusOr<BvhClip> second = ReadBvhFile(Path("b.bvh"));
  ASSERT_OK(second);
  const std::vector<Vec3> pb = JointPositions(second->skeleton, second->motion);
  const Vec3& last = pa[static_cast<size_t>(59) * J + hips];
  EXPECT_LT(std::hypot(pb[hips].x - last.x, pb[hips].z - last.z), 10.0) << "cm from the end of a.bvh";

  const CliRun c = Cli({"chain", "--content", Content(), "--styles", absl::StrCat(Style(), ",", other), "--segments", "3",
                        "--seconds", "1", "--seed", "6", "--sampler", "ddim", "--steps", "4", "-o", Path("c.bvh")});
  ASSERT_EQ(c.exit_code, 0) << Describe(c);
  EXPECT_TRUE(absl::StrContains(c.out, "3 segments, 90 frames")) << c.out;
  absl::StatusOr<BvhClip> chained = ReadBvhFile(Path("c.bvh"));
  ASSERT_OK(chained);
  EXPECT_EQ(chained->motion.num_frames, 90);

  struct Bad {
    std::vector<std::string> args;
    int exit_code;
    const char* message;
  };
  const std::vector<std::string> synth = {"synth", "--content", Content(), "--style", Style(), "-o", Path("x.bvh")};
  auto with = [&](std::vector<std::string> extra) {
    std::vector<std::string> v = synth;
    v.insert(v.end(), extra.begin(), extra.end());
    return v;
  };
  const std::vector<Bad> bad = {
      {with({"--path", "1,2,3"}), 2, "--path: '1,2,3' is not X,Z[@FRAME]"},
      {with({"--path", "1,nan"}), 2, "is not X,Z[@FRAME]"},
      {with({"--start", "1,2"}), 2, "--start: '1,2' is not X,Z,YAW"},
      {with({"--start", "0,0,0", "--after", Path("a.bvh")}), 2, "give --start or --after, not both"},
      {with({"--final-yaw", "90"}), 2, "--final-yaw needs --path"},
      {{"synth", "--content", Content(), "--style", "x=oops", "-o", Path("x.bvh")}, 2, "is not NAME=WEIGHT"},
      {with({"--after", Path("missing.bvh")}), 1, "cannot read"},
      {with({"--path", "0,1e9"}), 2, "path.waypoints[0]: x and z must be finite and at most 1e8 cm"},
      {{"chain", "--content", Content(), "-o", Path("y.bvh")}, 2, "--styles is required"},
  };
  for (const Bad& x : bad) {
    const CliRun r = Cli(x.args);
    EXPECT_EQ(r.exit_code, x.exit_code) << Describe(r);
    EXPECT_TRUE(absl::StrContains(r.err, x.message)) << x.message << "\n" << Describe(r);
  }
}

TEST_F(CliTest, TransferRestylesASynthOutput) {
  ASSERT_EQ(Cli(Synth(Path("in.bvh"), 36, 2)).exit_code, 0);
  const CliRun r = Cli({"transfer", "--input", Path("in.bvh"), "--style", server_->model().info().styles[2], "--strength",
                     "0.6", "--seed", "4", "-o", Path("out.bvh"), "--preview", Path("out.png")});
  ASSERT_EQ(r.exit_code, 0) << Describe(r);
  absl::StatusOr<BvhClip> out = ReadBvhFile(Path("out.bvh"));
  ASSERT_OK(out);
  // By default the whole path at the new style's pace: half to twice the input's length.
  EXPECT_GE(out->motion.num_frames, 18);
  EXPECT_LE(out->motion.num_frames, 72);
  const PngSize png = ReadPngSize(Path("out.png"));
  EXPECT_TRUE(png.ok);
  const CliRun bad = Cli({"transfer", "--input", Path("in.bvh"), "--style", Style(), "--strength", "7", "-o",
                       Path("out2.bvh")});
  EXPECT_EQ(bad.exit_code, 2) << Describe(bad);
  EXPECT_TRUE(absl::StrContains(bad.err, "strength")) << bad.err;
  // Without --strength the server's default applies (free path: 0.7), and the header reports it.
  const CliRun dflt =
      Cli({"transfer", "--input", Path("in.bvh"), "--style", Style(), "--path", "free", "-o", Path("out.json")});
  ASSERT_EQ(dflt.exit_code, 0) << Describe(dflt);
  std::ifstream json(Path("out.json"));
  const std::string text((std::istreambuf_iterator<char>(json)), std::istreambuf_iterator<char>());
  EXPECT_TRUE(absl::StrContains(text, "\"strength\": 0.7")) << text.substr(0, 400);
}

TEST_F(CliTest, TransferAlongTheInputsPath) {
  ASSERT_EQ(Cli(Synth(Path("in.bvh"), 36, 2)).exit_code, 0);
  const auto transfer = [&](const char* path, const std::string& out) {
    return Cli({"transfer", "--input", Path("in.bvh"), "--style", Style(), "--path", path, "--seed", "4", "-o",
                Path(out)});
  };
  const CliRun r = transfer("follow", "followed.json");
  ASSERT_EQ(r.exit_code, 0) << Describe(r);
  std::ifstream json(Path("followed.json"));
  const std::string text((std::istreambuf_iterator<char>(json)), std::istreambuf_iterator<char>());
  EXPECT_TRUE(absl::StrContains(text, "\"strength\": 1")) << text.substr(0, 400);  // following: strength 1
  ASSERT_EQ(transfer("timed", "followed.bvh").exit_code, 0);
  absl::StatusOr<BvhClip> out = ReadBvhFile(Path("followed.bvh"));
  ASSERT_OK(out);
  EXPECT_EQ(out->motion.num_frames, 36);
  const CliRun bad = transfer("sideways", "never.bvh");
  EXPECT_EQ(bad.exit_code, 2) << Describe(bad);
  EXPECT_TRUE(absl::StrContains(bad.err, "--path: 'sideways' is not free, follow, timed or to-end")) << bad.err;
  ASSERT_EQ(transfer("to-end", "to_end.bvh").exit_code, 0);
  absl::StatusOr<BvhClip> to_end = ReadBvhFile(Path("to_end.bvh"));
  ASSERT_OK(to_end);
  EXPECT_GE(to_end->motion.num_frames, 18);  // half to twice the input's 36 frames
  EXPECT_LE(to_end->motion.num_frames, 72);
}

// Issue 16: `walkgen transfer` on a file of another skeleton (Mixamo names, inches, an A-pose
// rest, fingers, 60 fps, built from a synth output) writes the result on that skeleton.
TEST_F(CliTest, TransferOnAnotherSkeletonWritesThatSkeleton) {
  // The suite's model has a reduced skeleton; retargeting needs the dataset's 22 joints.
  std::shared_ptr<MotionModel> model = testing::SharedTestModel(10, 3);
  ASSERT_NE(model, nullptr);
  absl::StatusOr<std::unique_ptr<WalkGenServer>> server = WalkGenServer::Start(CliServerOptions(model));
  ASSERT_OK(server);
  const std::string target = absl::StrCat("127.0.0.1:", (*server)->port());
  const auto Cli = [&](std::vector<std::string> args) {
    args.insert(args.begin(), {"--server", target});
    return RunCli(args, dir_);
  };
  const std::string style = model->info().styles[2];
  ASSERT_EQ(Cli({"synth", "--content", "walk", "--style", "normal", "--frames", "40", "--seed", "2", "-o",
                 Path("in.bvh")}).exit_code, 0);
  testing::ForeignRig rig;
  rig.units_per_cm = 1 / 2.54;
  rig.a_pose = rig.fingers = true;
  rig.fps = 60;
  const BvhClip theirs = testing::MakeForeignClip(ReadBvhFile(Path("in.bvh")).value(), rig);
  ASSERT_OK(WriteBvhFile(Path("their.bvh"), theirs));
  const CliRun r = Cli({"transfer", "--input", Path("their.bvh"), "--style", style, "--seed", "3", "--path", "follow",
                        "-o", Path("out.bvh"), "--preview", Path("out.png")});
  ASSERT_EQ(r.exit_code, 0) << Describe(r);
  EXPECT_TRUE(absl::StrContains(r.out, "on the input's skeleton (33 joints, 21 mapped")) << r.out;
  absl::StatusOr<BvhClip> out = ReadBvhFile(Path("out.bvh"));
  ASSERT_OK(out);
  ASSERT_EQ(out->skeleton.NumJoints(), theirs.skeleton.NumJoints());
  for (int j = 0; j < theirs.skeleton.NumJoints(); ++j) {
    EXPECT_EQ(out->skeleton.joints[j].name, theirs.skeleton.joints[j].name);
    EXPECT_EQ(out->skeleton.joints[j].channels, theirs.skeleton.joints[j].channels);
  }
  EXPECT_EQ(out->motion.num_frames, 80);
  EXPECT_NEAR(out->motion.frame_time, 1.0 / 60, 1e-6);
  EXPECT_TRUE(ReadPngSize(Path("out.png")).ok);
  // To the path's end at the style's pace: as long as the server generated (the JSON's
  // frames at 30 fps), at the rig's 60 fps, still on the rig's joints.
  ASSERT_EQ(Cli({"transfer", "--input", Path("their.bvh"), "--style", style, "--seed", "3", "--path", "to-end", "-o",
                 Path("to_end.json")}).exit_code, 0);
  ASSERT_EQ(Cli({"transfer", "--input", Path("their.bvh"), "--style", style, "--seed", "3", "--path", "to-end", "-o",
                 Path("to_end.bvh")}).exit_code, 0);
  absl::StatusOr<BvhClip> to_end = ReadBvhFile(Path("to_end.bvh"));
  ASSERT_OK(to_end);
  ASSERT_EQ(to_end->skeleton.NumJoints(), theirs.skeleton.NumJoints());
  std::ifstream to_end_json(Path("to_end.json"));
  const std::string json_text((std::istreambuf_iterator<char>(to_end_json)), std::istreambuf_iterator<char>());
  const size_t at = json_text.find("\"frames\": ");
  ASSERT_NE(at, std::string::npos) << json_text.substr(0, 300);
  const int model_frames = std::atoi(json_text.c_str() + at + 10);
  EXPECT_GE(model_frames, 20);
  EXPECT_LE(model_frames, 80);
  EXPECT_NEAR(to_end->motion.num_frames, 2 * model_frames, 1) << model_frames << " model frames";
  // Without --path the server's default: the same walk to the path's end.
  ASSERT_EQ(Cli({"transfer", "--input", Path("their.bvh"), "--style", style, "--seed", "3", "-o",
                 Path("default.bvh")}).exit_code, 0);
  std::ifstream a(Path("default.bvh")), b(Path("to_end.bvh"));
  EXPECT_EQ(std::string((std::istreambuf_iterator<char>(a)), std::istreambuf_iterator<char>()),
            std::string((std::istreambuf_iterator<char>(b)), std::istreambuf_iterator<char>()));
  // Other formats carry the model skeleton's poses, as the catalog describes them.
  const CliRun json = Cli({"transfer", "--input", Path("their.bvh"), "--style", style, "-o", Path("out.json")});
  ASSERT_EQ(json.exit_code, 0) << Describe(json);
  // A file the server cannot map: the server's field error, exit 2 (invalid argument).
  BvhClip legless = theirs;
  for (Joint& j : legless.skeleton.joints)
    if (absl::StrContains(j.name, "Leg")) j.name = absl::StrCat("x", &j - &legless.skeleton.joints[0]);
  for (Joint& j : legless.skeleton.joints) j.offset = j.offset * 0.0 + Vec3{0, 1, 0} * (j.parent < 0 ? 0 : 3);
  ASSERT_OK(WriteBvhFile(Path("bad.bvh"), legless));
  const CliRun bad = Cli({"transfer", "--input", Path("bad.bvh"), "--style", style, "-o", Path("bad_out.bvh")});
  EXPECT_NE(bad.exit_code, 0) << Describe(bad);
  EXPECT_TRUE(absl::StrContains(bad.err, "bvh: cannot map the skeleton")) << Describe(bad);
}

// glTF by extension, the viewer page from the outputs (no server), their errors, and the
// few-step sampler refused by a server without a student.
TEST_F(CliTest, GlbOutputViewPageAndFastSamplerRefusal) {
  const CliRun glb = Cli(Synth(Path("walk.glb"), 40, 3));
  ASSERT_EQ(glb.exit_code, 0) << Describe(glb);
  const std::string bytes = ReadFile(Path("walk.glb"));
  ASSERT_GE(bytes.size(), 20u);
  EXPECT_EQ(bytes.substr(0, 4), "glTF");
  const CliRun json = Cli(Synth(Path("walk.json"), 40, 4));
  ASSERT_EQ(json.exit_code, 0) << Describe(json);
  const CliRun bvh = Cli(Synth(Path("walk.bvh"), 40, 5));
  ASSERT_EQ(bvh.exit_code, 0) << Describe(bvh);

  const CliRun view = RunCli({"view", Path("walk.json"), Path("walk.bvh"), "-o", Path("walks.html")}, dir_);
  ASSERT_EQ(view.exit_code, 0) << Describe(view);
  const std::string html = ReadFile(Path("walks.html"));
  EXPECT_TRUE(absl::StrContains(html, "<canvas") || absl::StrContains(html, "THREE")) << html.substr(0, 200);
  EXPECT_TRUE(absl::StrContains(html, "walk.json")) << "the walks are labelled by file";
  const CliRun missing = RunCli({"view", Path("nope.bvh"), "-o", Path("v.html")}, dir_);
  EXPECT_EQ(missing.exit_code, 1) << Describe(missing);
  EXPECT_TRUE(absl::StrContains(missing.err, Path("nope.bvh"))) << missing.err;
  EXPECT_FALSE(std::filesystem::exists(Path("v.html"))) << "no page for a failed view";

  std::vector<std::string> fast = Synth(Path("fast.bvh"), 40, 3);
  fast.insert(fast.end(), {"--sampler", "fast"});
  const CliRun refused = Cli(fast);
  EXPECT_EQ(refused.exit_code, 2) << Describe(refused);
  EXPECT_TRUE(absl::StrContains(refused.err, "SAMPLER_FAST")) << refused.err;
}

TEST_F(CliTest, PreviewPngsHaveTheDocumentedSize) {
  std::vector<std::string> args = Synth(Path("walk.bvh"), 48, 9);
  args.insert(args.end(), {"--preview", Path("synth.png")});
  const CliRun r = Cli(args);
  ASSERT_EQ(r.exit_code, 0) << Describe(r);
  PngSize png = ReadPngSize(Path("synth.png"));
  ASSERT_TRUE(png.ok);
  EXPECT_EQ(png.width, 1200);
  EXPECT_EQ(png.height, 400);
  const CliRun p = Cli({"preview", Path("walk.bvh"), "-o", Path("walk.png"), "--figures", "5"});
  ASSERT_EQ(p.exit_code, 0) << Describe(p);
  png = ReadPngSize(Path("walk.png"));
  ASSERT_TRUE(png.ok);
  EXPECT_EQ(png.width, 1200);
  EXPECT_EQ(png.height, 400);
}

TEST_F(CliTest, ProgressAppearsOnATerminalOnly) {
  std::vector<std::string> args = Synth(Path("tty.bvh"), 30, 1);
  args.insert(args.begin(), {"--server", Server()});
  const CliRun tty = RunCliOnPty(args);
  ASSERT_EQ(tty.exit_code, 0) << Describe(tty);
  EXPECT_TRUE(absl::StrContains(tty.out, "10/10 steps")) << tty.out;
  EXPECT_TRUE(absl::StrContains(tty.out, "ETA")) << tty.out;
  EXPECT_TRUE(absl::StrContains(tty.out, "elapsed")) << tty.out;
  EXPECT_TRUE(absl::StrContains(tty.out, "\r")) << tty.out;

  std::vector<std::string> quiet = args;
  quiet.push_back("--quiet");
  const CliRun q = RunCliOnPty(quiet);
  ASSERT_EQ(q.exit_code, 0) << Describe(q);
  EXPECT_FALSE(absl::StrContains(q.out, "ETA")) << q.out;

  const CliRun pipe = RunCli(args, dir_);
  ASSERT_EQ(pipe.exit_code, 0) << Describe(pipe);
  EXPECT_FALSE(absl::StrContains(pipe.err, "ETA")) << pipe.err;
  EXPECT_FALSE(absl::StrContains(pipe.err, "steps")) << pipe.err;
  EXPECT_FALSE(absl::StrContains(pipe.out, "\r")) << pipe.out;
}

// A server started with --tls_cert/--tls_key answers the CLI over TLS when the CLI trusts
// its certificate (tests/client/testdata: self-signed for localhost and 127.0.0.1), and
// refuses plaintext and untrusted clients with a clear "unreachable" exit.
TEST_F(CliTest, TlsServerAnswersClientsThatTrustItsCertificate) {
  const std::string data = WALKGEN_SOURCE_DIR "/tests/client/testdata/";
  absl::StatusOr<std::shared_ptr<MotionModel>> model = CliTestModel();
  ASSERT_OK(model);
  ServerOptions options = CliServerOptions(*model);
  options.tls_cert_path = data + "tls-test.crt";
  options.tls_key_path = data + "tls-test.key";
  absl::StatusOr<std::unique_ptr<WalkGenServer>> tls = WalkGenServer::Start(options);
  ASSERT_OK(tls);
  const std::string target = absl::StrCat("127.0.0.1:", (*tls)->port());

  const CliRun catalog = RunCli({"--server", target, "--tls-roots", options.tls_cert_path, "catalog"}, dir_);
  ASSERT_EQ(catalog.exit_code, 0) << Describe(catalog);
  EXPECT_TRUE(absl::StrContains(catalog.out, Content())) << catalog.out;
  const CliRun synth = RunCli({"--server", target, "--tls-roots", options.tls_cert_path, "synth", "--content",
                               Content(), "--style", Style(), "--frames", "24", "--seed", "3", "-o", Path("tls.bvh")},
                              dir_);
  ASSERT_EQ(synth.exit_code, 0) << Describe(synth);
  absl::StatusOr<BvhClip> clip = ReadBvhFile(Path("tls.bvh"));
  ASSERT_OK(clip);
  EXPECT_EQ(clip->motion.num_frames, 24);

  const CliRun plain = RunCli({"--server", target, "--timeout", "3", "catalog"}, dir_);
  EXPECT_EQ(plain.exit_code, 3) << Describe(plain);
  EXPECT_TRUE(absl::StrContains(plain.err, target)) << plain.err;
  // Another self-signed certificate (the system roots here) does not vouch for this one.
  const CliRun untrusted = RunCli({"--server", target, "--timeout", "3", "--tls", "catalog"}, dir_);
  EXPECT_EQ(untrusted.exit_code, 3) << Describe(untrusted);
  const CliRun no_roots = RunCli({"--server", target, "--tls-roots", Path("none.pem"), "catalog"}, dir_);
  EXPECT_NE(no_roots.exit_code, 0) << Describe(no_roots);
  EXPECT_TRUE(absl::StrContains(no_roots.err, "none.pem")) << no_roots.err;

  // A broken key, or the files swapped, fail the start with a message that names them.
  const std::string cert = options.tls_cert_path, key = options.tls_key_path;
  options.tls_key_path = Path("other.key");
  std::ofstream(options.tls_key_path) << "-----BEGIN PRIVATE KEY-----\nAAAA\n-----END PRIVATE KEY-----\n";
  EXPECT_STATUS(WalkGenServer::Start(options), absl::StatusCode::kUnavailable,
                absl::StrCat("with TLS: is the address free, and does the key ", Path("other.key")));
  options.tls_cert_path = key;
  options.tls_key_path = cert;
  EXPECT_STATUS(WalkGenServer::Start(options), absl::StatusCode::kInvalidArgument,
                absl::StrCat("tls certificate: ", key, " has no PEM certificate"));
}

// A server that cancels every catalog call, as gRPC's does to calls that arrive while it
// shuts down, and holds every Synthesize until the client gives up on it.
class CancellingWalkGen final : public v1::WalkGen::Service {
 public:
  std::atomic<int> calls{0};
  std::atomic<bool> answer_catalog{false};
  grpc::Status GetCatalog(grpc::ServerContext*, const v1::GetCatalogRequest*, v1::Catalog* out) override {
    ++calls;
    if (!answer_catalog.load()) return grpc::Status(grpc::StatusCode::CANCELLED, "Server Shutdown");
    *out = testing::TestCatalog();
    return grpc::Status::OK;
  }
  grpc::Status Synthesize(grpc::ServerContext* ctx, const v1::SynthesizeRequest*,
                          grpc::ServerWriter<v1::SynthesizeResponse>*) override {
    ++calls;
    while (!ctx->IsCancelled()) absl::SleepFor(absl::Milliseconds(5));
    return grpc::Status(grpc::StatusCode::CANCELLED, "cancelled by the client");
  }
};

// Not Ctrl-C, so not "interrupted" (130): retried, then exit 3 with the server's side of it.
TEST_F(CliTest, AServerSideCancelIsRetriedThenReportedAsUnavailable) {
  CancellingWalkGen fake;
  int port = 0;
  std::unique_ptr<grpc::Server> server = testing::StartFakeServer(&fake, &port);
  ASSERT_NE(server, nullptr);
  const CliRun r = RunCli({"--server", absl::StrCat("127.0.0.1:", port), "catalog"}, dir_);
  EXPECT_EQ(r.exit_code, 3) << Describe(r);
  EXPECT_TRUE(absl::StrContains(r.err, "cancelled the call before answering (it was shutting down)")) << r.err;
  EXPECT_FALSE(absl::StrContains(r.err, "interrupted")) << r.err;
  EXPECT_EQ(fake.calls.load(), 4);  // WalkGenClient's default max_attempts

  // Ctrl-C while a walk is being made: 130, "interrupted", and no retry.
  fake.calls = 0;
  fake.answer_catalog = true;
  const CliRun ctrl_c = RunCli({"--server", absl::StrCat("127.0.0.1:", port), "synth", "--content", Content(),
                                "--style", Style(), "--frames", "30", "-o", Path("never.bvh")},
                               dir_, [&](pid_t pid) {
                                 for (int i = 0; i < 1000 && fake.calls.load() < 2; ++i)
                                   absl::SleepFor(absl::Milliseconds(5));
                                 kill(pid, SIGINT);
                               });
  EXPECT_EQ(ctrl_c.exit_code, 130) << Describe(ctrl_c);
  EXPECT_TRUE(absl::StrContains(ctrl_c.err, "interrupted")) << ctrl_c.err;
  EXPECT_EQ(fake.calls.load(), 2);  // the catalog, then one Synthesize
  server->Shutdown(absl::ToChronoTime(absl::Now() + absl::Seconds(1)));
}

// The "Use it from a game server" example from README.md, verbatim except for the
// target, compiled and run against the test server.
namespace usage_example {
std::string g_usage_target;

// One per process, shared by all threads.
absl::StatusOr<std::unique_ptr<walkgen::WalkGenClient>> ConnectWalkgen() {
  walkgen::WalkGenClient::Options options;
  options.target = g_usage_target;
  options.timeout = absl::Seconds(20);  // per call, retries included
  return walkgen::WalkGenClient::Create(options);
}

// A 6-second elderly walk that turns left, as poses on the model's skeleton.
absl::StatusOr<walkgen::ClientMotion> NpcWalk(walkgen::WalkGenClient& client, uint64_t seed,
                                              walkgen::CancelToken* cancel) {
  ASSIGN_OR_RETURN(walkgen::v1::Catalog catalog, client.GetCatalog(cancel));  // cache it
  ASSIGN_OR_RETURN(walkgen::Skeleton skeleton, walkgen::SkeletonFromCatalog(catalog));
  walkgen::v1::SynthesizeRequest request;
  request.set_content("walk-turn-left");
  request.set_style("elderly");
  request.set_seconds(6);
  request.set_seed(seed);
  // No sampler named: the server's default for a fresh walk (Catalog.limits.default_sampler).
  // On error: the server's status, e.g. INVALID_ARGUMENT "style: unknown style 'grumpy'".
  ASSIGN_OR_RETURN(walkgen::SynthesisResult result, client.Synthesize(request, cancel));
  return walkgen::MotionFromPoses(skeleton, result.final.poses(), result.header.fps());
}
}  // namespace usage_example

TEST_F(CliTest, TheUsageDocExampleWorks) {
  usage_example::g_usage_target = Server();
  absl::StatusOr<std::unique_ptr<WalkGenClient>> client = usage_example::ConnectWalkgen();
  ASSERT_OK(client);
  // The doc's content and style names exist in a model with the dataset vocabulary.
  absl::StatusOr<ClientMotion> motion = usage_example::NpcWalk(**client, 42, nullptr);
  ASSERT_OK(motion);
  EXPECT_EQ(motion->clip.motion.num_frames, 180);
  CancelToken cancelled;
  cancelled.Cancel();
  EXPECT_STATUS(usage_example::NpcWalk(**client, 42, &cancelled), absl::StatusCode::kCancelled, "cancelled");
}

}  // namespace
}  // namespace walkgen
