// The walkgen-data tool, run as a subprocess the way a user runs it.
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <string>

#include "gtest/gtest.h"
#include "motion/bvh.h"
#include "tests/testing/motions.h"
#include "tests/testing/skeletons.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

namespace fs = std::filesystem;

const char kTool[] = WALKGEN_BINARY_DIR "/tools/walkgen-data";

struct ToolRun {
  int exit_code = -1;
  std::string output;  // stdout and stderr together
};

ToolRun RunTool(const std::string& args) {
  ToolRun r;
  r.exit_code = walkgen::testing::RunCommand(std::string("'") + kTool + "' " + args, &r.output);
  return r;
}

class DataTool : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(fs::exists(kTool)) << kTool << " is not built (build the walkgen-data target)";
    dir_ = ::testing::TempDir() + "/walkgen_data_tool_" + std::to_string(::getpid());
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string WriteFile(const std::string& name, const std::string& text) {
    const std::string path = dir_ + "/" + name;
    std::FILE* f = std::fopen(path.c_str(), "wb");
    EXPECT_NE(f, nullptr);
    if (f) {
      std::fwrite(text.data(), 1, text.size(), f);
      std::fclose(f);
    }
    return path;
  }
  std::string dir_;
};

// A CMU-style file: other joint names, ZYX order, 3-channel joints, 120 fps.
constexpr char kCmuLike[] =
    "HIERARCHY\r\nROOT Hips\r\n{\r\n\tOFFSET 0 0 0\r\n"
    "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\r\n"
    "\tJOINT LeftUpLeg\r\n\t{\r\n\t\tOFFSET 3.9 -3.4 0\r\n\t\tCHANNELS 3 Zrotation Yrotation Xrotation\r\n"
    "\t\tEnd Site\r\n\t\t{\r\n\t\t\tOFFSET 0 -40 0\r\n\t\t}\r\n\t}\r\n"
    "\tJOINT Spine\r\n\t{\r\n\t\tOFFSET 0 5 0\r\n\t\tCHANNELS 3 Zrotation Yrotation Xrotation\r\n"
    "\t\tEnd Site\r\n\t\t{\r\n\t\t\tOFFSET 0 30 0\r\n\t\t}\r\n\t}\r\n}\r\n"
    "MOTION\r\nFrames: 240\r\nFrame Time: 0.00833333\r\n";

std::string CmuLikeFile() {
  std::string s = kCmuLike;
  for (int f = 0; f < 240; ++f) s += "0 90 0 0 0 0 1 2 3 4 5 6\r\n";
  return s;
}

TEST_F(DataTool, InspectOtherSkeleton) {
  const ToolRun r = RunTool("inspect '" + WriteFile("cmu.bvh", CmuLikeFile()) + "'");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("joints: 3, channels: 12"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("frames: 240"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("120.00 fps"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("duration: 2.00 s"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("LeftUpLeg [Zrot Yrot Xrot] +end site"), std::string::npos) << r.output;
  // Not the dataset's skeleton: said so, but not an error.
  EXPECT_NE(r.output.find("no joint 'UpperLeg_L'"), std::string::npos) << r.output;
}

TEST_F(DataTool, InspectDatasetLikeSkeleton) {
  BvhClip clip;
  clip.skeleton = testing::BandaiLikeSkeleton();
  clip.motion = testing::CurvedWalk(clip.skeleton, 45);
  const std::string path = dir_ + "/bandai.bvh";
  ASSERT_OK(WriteBvhFile(path, clip));
  const ToolRun r = RunTool("inspect '" + path + "'");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("joints: 11"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("frames: 45"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("walkgen skeleton: yes"), std::string::npos) << r.output;
}

TEST_F(DataTool, InspectMalformedFileNamesTheLine) {
  std::string bad = CmuLikeFile();
  // Line 30 is the third frame line; give it a value that is not a number.
  const size_t at = bad.find("0 90 0 0 0 0 1 2 3 4 5 6\r\n", bad.find("Frame Time"));
  ASSERT_NE(at, std::string::npos);
  const size_t third = at + 2 * std::string("0 90 0 0 0 0 1 2 3 4 5 6\r\n").size();
  bad.replace(third, 4, "0 x9");
  const ToolRun r = RunTool("inspect '" + WriteFile("bad.bvh", bad) + "'");
  EXPECT_NE(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("bad.bvh: BVH line 30:"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("'x9'"), std::string::npos) << r.output;

  // Cut after line 14, inside the root joint.
  const std::string cut = std::string(kCmuLike).substr(0, std::string(kCmuLike).find("\tJOINT Spine"));
  const ToolRun trunc = RunTool("inspect '" + WriteFile("trunc.bvh", cut) + "'");
  EXPECT_NE(trunc.exit_code, 0) << trunc.output;
  EXPECT_NE(trunc.output.find("line 14: file ends inside joint 'Hips'"), std::string::npos) << trunc.output;

  const ToolRun missing = RunTool("inspect '" + dir_ + "/none.bvh'");
  EXPECT_NE(missing.exit_code, 0);
  EXPECT_NE(missing.output.find("cannot open"), std::string::npos) << missing.output;
}

// Joint names are the file's bytes; the tool prints them escaped, never raw to a terminal.
TEST_F(DataTool, InspectEscapesControlBytesInNames) {
  std::string file = CmuLikeFile();
  file.replace(file.find("JOINT Spine"), 11, "JOINT \x1b[2JSp\xe9ne");
  const ToolRun r = RunTool("inspect '" + WriteFile("esc.bvh", file) + "'");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(r.output.find('\x1b'), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("\\x1b[2JSp\\xe9ne [Zrot Yrot Xrot]"), std::string::npos) << r.output;
}

TEST_F(DataTool, UsageErrors) {
  ToolRun r = RunTool("");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("usage:"), std::string::npos) << r.output;
  r = RunTool("frobnicate");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("unknown command 'frobnicate'"), std::string::npos) << r.output;
  r = RunTool("catalog --bogus");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("unknown argument '--bogus'"), std::string::npos) << r.output;
  r = RunTool("inspect");
  EXPECT_EQ(r.exit_code, 2);
}

TEST_F(DataTool, CatalogMissingFolder) {
  const ToolRun r = RunTool("catalog --data '" + dir_ + "/no-such-folder'");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("does not exist"), std::string::npos) << r.output;
  const ToolRun empty = RunTool("catalog --data='" + dir_ + "'");
  EXPECT_NE(empty.exit_code, 0);
  EXPECT_NE(empty.output.find("holds no"), std::string::npos) << empty.output;
}

TEST_F(DataTool, CatalogReportsFailures) {
  fs::create_directories(dir_ + "/dataset-2/data");
  BvhClip clip;
  clip.skeleton = testing::BandaiLikeSkeleton();
  clip.motion = testing::CurvedWalk(clip.skeleton, 60);
  ASSERT_OK(WriteBvhFile(dir_ + "/dataset-2/data/dataset-2_walk_normal_001.bvh", clip));
  ToolRun r = RunTool("catalog --data '" + dir_ + "'");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("1 clips (0 validation), 60 frames"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("0 failures"), std::string::npos) << r.output;
  // A broken clip is a failure and a non-zero exit.
  WriteFile("dataset-2/data/dataset-2_walk_normal_002.bvh", "HIERARCHY\nROOT Hips\n{\nOFFSET 0 0\n");
  r = RunTool("catalog --data '" + dir_ + "'");
  EXPECT_EQ(r.exit_code, 1) << r.output;
  EXPECT_NE(r.output.find("FAIL dataset-2_walk_normal_002"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("line 4"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("1 failures"), std::string::npos) << r.output;
}

TEST_F(DataTool, CatalogRealData) {
  SKIP_WITHOUT_DATA();
  const ToolRun r = RunTool("catalog --data '" + walkgen::testing::DataDir() + "'");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("662 clips (62 validation)"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("; 0 failures;"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("walk-turn-left"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("chimpira"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace walkgen
