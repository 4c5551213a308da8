// BVH reader and writer: varied valid files, every malformed case with its line number,
// resource limits, and the write-then-read round trip.
#include "motion/bvh.h"

#include <atomic>
#include <chrono>
#include <climits>
#include <cstdlib>
#include <filesystem>
#include <new>
#include <random>
#include <string>
#include <vector>

#include <unistd.h>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_replace.h"
#include "absl/strings/str_split.h"
#include "gtest/gtest.h"
#include "motion/features.h"
#include "tests/testing/motions.h"
#include "tests/testing/skeletons.h"
#include "tests/testing/test_util.h"

// Records the largest single allocation so the tests can show that a header's frame count
// never turns into an allocation of that size. (GCC cannot see that these replacements pair
// malloc with free, hence the pragma.)
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
namespace {
std::atomic<size_t> g_largest_alloc{0};
}  // namespace

void* operator new(std::size_t n) {
  size_t cur = g_largest_alloc.load(std::memory_order_relaxed);
  while (n > cur && !g_largest_alloc.compare_exchange_weak(cur, n, std::memory_order_relaxed)) {
  }
  if (void* p = std::malloc(n ? n : 1)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }

namespace walkgen {
namespace {

using ::walkgen::testing::Rad;

// Line numbers matter to the malformed-input tests below; keep this text's layout.
constexpr char kSmall[] =
    "HIERARCHY\n"                                                               // 1
    "ROOT Hips\n"                                                               // 2
    "{\n"                                                                       // 3
    "  OFFSET 0 0 0\n"                                                          // 4
    "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"  // 5
    "  JOINT Chest\n"                                                           // 6
    "  {\n"                                                                     // 7
    "    OFFSET 0 10 0\n"                                                       // 8
    "    CHANNELS 3 Zrotation Xrotation Yrotation\n"                            // 9
    "    End Site\n"                                                            // 10
    "    {\n"                                                                   // 11
    "      OFFSET 0 5 0\n"                                                      // 12
    "    }\n"                                                                   // 13
    "  }\n"                                                                     // 14
    "}\n"                                                                       // 15
    "MOTION\n"                                                                  // 16
    "Frames: 2\n"                                                               // 17
    "Frame Time: 0.0333333\n"                                                   // 18
    "0 90 0 0 0 0 10 20 30\n"                                                   // 19
    "1 90 0 0 0 0 10 20 30\n";                                                  // 20

std::vector<std::string> Lines(const std::string& text) {
  std::vector<std::string> lines = absl::StrSplit(text, '\n');
  if (!lines.empty() && lines.back().empty()) lines.pop_back();
  return lines;
}
std::string Join(const std::vector<std::string>& lines) { return absl::StrJoin(lines, "\n") + "\n"; }

// kSmall with 1-based line `n` replaced (or removed when `text` is null).
std::string ReplaceLine(int n, const char* text) {
  std::vector<std::string> lines = Lines(kSmall);
  if (text) {
    lines[n - 1] = text;
  } else {
    lines.erase(lines.begin() + n - 1);
  }
  return Join(lines);
}
std::string InsertAfter(int n, const std::string& text) {
  std::vector<std::string> lines = Lines(kSmall);
  lines.insert(lines.begin() + n, text);
  return Join(lines);
}
// The first `n` lines of kSmall.
std::string FirstLines(int n, bool trailing_newline = true) {
  std::vector<std::string> lines = Lines(kSmall);
  lines.resize(n);
  std::string s = Join(lines);
  if (!trailing_newline) s.pop_back();
  return s;
}

bool SameRotation(const Quat& a, const Quat& b, double tol = 1e-9) {
  return std::abs(std::abs(a.w * b.w + a.x * b.x + a.y * b.y + a.z * b.z) - 1.0) < tol;
}

void ExpectNear(const Vec3& a, const Vec3& b, double tol, const std::string& what = "") {
  EXPECT_NEAR(a.x, b.x, tol) << what;
  EXPECT_NEAR(a.y, b.y, tol) << what;
  EXPECT_NEAR(a.z, b.z, tol) << what;
}

TEST(BvhParse, SmallFile) {
  absl::StatusOr<BvhClip> clip = ParseBvh(kSmall);
  ASSERT_OK(clip);
  const Skeleton& sk = clip->skeleton;
  ASSERT_EQ(sk.NumJoints(), 2);
  EXPECT_EQ(sk.joints[0].name, "Hips");
  EXPECT_EQ(sk.joints[0].parent, -1);
  EXPECT_EQ(sk.joints[1].name, "Chest");
  EXPECT_EQ(sk.joints[1].parent, 0);
  EXPECT_EQ(sk.NumChannels(), 9);
  EXPECT_TRUE(sk.joints[0].HasPosition());
  EXPECT_FALSE(sk.joints[1].HasPosition());
  EXPECT_FALSE(sk.joints[0].has_end_site);
  EXPECT_TRUE(sk.joints[1].has_end_site);
  ExpectNear(sk.joints[1].end_site, {0, 5, 0}, 0);
  ExpectNear(sk.joints[1].offset, {0, 10, 0}, 0);
  EXPECT_EQ(clip->motion.num_frames, 2);
  EXPECT_EQ(clip->motion.num_joints, 2);
  EXPECT_NEAR(clip->motion.frame_time, 0.0333333, 1e-12);
  ExpectNear(clip->motion.T(1, 0), {1, 90, 0}, 0);
  // Joints without position channels keep their offset as translation.
  ExpectNear(clip->motion.T(1, 1), {0, 10, 0}, 0);
}

// A skeleton unlike the dataset's: CMU-style names, ZYX root, 3-channel joints in other
// Euler orders, a 1-channel joint, a 0-channel joint, a non-root joint with position
// channels, End Sites, tabs, and 120 fps.
constexpr char kOther[] =
    "HIERARCHY\n"
    "ROOT Hips\n"
    "{\n"
    "\tOFFSET 0.00 0.00 0.00\n"
    "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n"
    "\tJOINT LeftUpLeg\n"
    "\t{\n"
    "\t\tOFFSET 3.91 -3.40 0.00\n"
    "\t\tCHANNELS 3 Xrotation Yrotation Zrotation\n"
    "\t\tJOINT LeftLeg\n"
    "\t\t{\n"
    "\t\t\tOFFSET 0 -40 0\n"
    "\t\t\tCHANNELS 1 Yrotation\n"
    "\t\t\tEnd Site\n"
    "\t\t\t{\n"
    "\t\t\t\tOFFSET 0 -38 0\n"
    "\t\t\t}\n"
    "\t\t}\n"
    "\t}\n"
    "\tJOINT Spine\n"
    "\t{\n"
    "\t\tOFFSET 0 5 0\n"
    "\t\tCHANNELS 3 Yrotation Xrotation Zrotation\n"
    "\t\tJOINT Neck\n"
    "\t\t{\n"
    "\t\t\tOFFSET 0 20 0\n"
    "\t\t\tCHANNELS 0\n"
    "\t\t\tJOINT Head\n"
    "\t\t\t{\n"
    "\t\t\t\tOFFSET 0 8 1\n"
    "\t\t\t\tCHANNELS 6 Zrotation Xposition Yrotation Yposition Xrotation Zposition\n"
    "\t\t\t\tEnd Site\n"
    "\t\t\t\t{\n"
    "\t\t\t\t\tOFFSET 0 10 0\n"
    "\t\t\t\t}\n"
    "\t\t\t}\n"
    "\t\t}\n"
    "\t}\n"
    "}\n"
    "MOTION\n"
    "Frames:\t3\n"
    "Frame Time:\t0.008333\n"
    "1.5 85 -2 10 20 30 1 2 3 45 5 6 7 11 0.5 12 9.5 13 0.25\n"
    "0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0\n"
    "-1 84\t3 -170 80 179.5   -5 -6 -7 -45 -5 -6 -7 -11 -0.5 -12 -9.5 -13 -0.25\n";

Quat Axis(int axis, double deg) {
  const Vec3 a = axis == 0 ? Vec3{1, 0, 0} : axis == 1 ? Vec3{0, 1, 0} : Vec3{0, 0, 1};
  return Quat::AxisAngle(a, Rad(deg));
}

TEST(BvhParse, OtherSkeletonOrdersAndChannelSubsets) {
  absl::StatusOr<BvhClip> clip = ParseBvh(kOther);
  ASSERT_OK(clip);
  const Skeleton& sk = clip->skeleton;
  const Motion& m = clip->motion;
  ASSERT_EQ(sk.NumJoints(), 6);
  const char* names[] = {"Hips", "LeftUpLeg", "LeftLeg", "Spine", "Neck", "Head"};
  const int parents[] = {-1, 0, 1, 0, 3, 4};
  for (int j = 0; j < 6; ++j) {
    EXPECT_EQ(sk.joints[j].name, names[j]);
    EXPECT_EQ(sk.joints[j].parent, parents[j]) << names[j];
    EXPECT_EQ(sk.Find(names[j]), j);
  }
  EXPECT_EQ(sk.Find("Tail"), -1);
  EXPECT_EQ(sk.NumChannels(), 19);
  EXPECT_EQ(sk.joints[2].channels.size(), 1u);
  EXPECT_TRUE(sk.joints[4].channels.empty());
  EXPECT_TRUE(sk.joints[2].has_end_site);
  EXPECT_TRUE(sk.joints[5].has_end_site);
  EXPECT_FALSE(sk.joints[3].has_end_site);
  EXPECT_EQ(sk.joints[0].RotationOrder(), (EulerOrder{2, 1, 0}));
  EXPECT_EQ(sk.joints[1].RotationOrder(), (EulerOrder{0, 1, 2}));
  EXPECT_EQ(sk.joints[2].RotationOrder(), (EulerOrder{1, 0, 2}));  // missing axes appended
  EXPECT_EQ(sk.joints[3].RotationOrder(), (EulerOrder{1, 0, 2}));
  EXPECT_EQ(sk.joints[5].RotationOrder(), (EulerOrder{2, 1, 0}));
  EXPECT_TRUE(sk.IsAncestor(0, 5));
  EXPECT_TRUE(sk.IsAncestor(3, 5));
  EXPECT_FALSE(sk.IsAncestor(1, 5));

  ASSERT_EQ(m.num_frames, 3);
  EXPECT_NEAR(m.frame_time, 0.008333, 1e-12);
  // Frame 0, built axis by axis in channel order: R = R(first) * R(second) * R(third).
  ExpectNear(m.T(0, 0), {1.5, 85, -2}, 1e-12);
  EXPECT_TRUE(SameRotation(m.R(0, 0), Axis(2, 10) * Axis(1, 20) * Axis(0, 30)));
  EXPECT_TRUE(SameRotation(m.R(0, 1), Axis(0, 1) * Axis(1, 2) * Axis(2, 3)));
  EXPECT_TRUE(SameRotation(m.R(0, 2), Axis(1, 45)));
  ExpectNear(m.T(0, 2), {0, -40, 0}, 0);
  EXPECT_TRUE(SameRotation(m.R(0, 3), Axis(1, 5) * Axis(0, 6) * Axis(2, 7)));
  EXPECT_TRUE(SameRotation(m.R(0, 4), Quat{}));
  ExpectNear(m.T(0, 4), {0, 20, 0}, 0);
  // Interleaved channels: Zrot=11 Xpos=0.5 Yrot=12 Ypos=9.5 Xrot=13 Zpos=0.25; the
  // position channels replace the OFFSET.
  ExpectNear(m.T(0, 5), {0.5, 9.5, 0.25}, 1e-12);
  EXPECT_TRUE(SameRotation(m.R(0, 5), Axis(2, 11) * Axis(1, 12) * Axis(0, 13)));
  // Frame 1 is all zeros: identity everywhere, root at the origin.
  for (int j = 0; j < 6; ++j) EXPECT_TRUE(SameRotation(m.R(1, j), Quat{})) << j;
  ExpectNear(m.T(1, 0), {0, 0, 0}, 0);
  // Frame 2 (tabs and runs of spaces inside the line).
  ExpectNear(m.T(2, 0), {-1, 84, 3}, 1e-12);
  EXPECT_TRUE(SameRotation(m.R(2, 0), Axis(2, -170) * Axis(1, 80) * Axis(0, 179.5)));
}

TEST(BvhParse, RootWithOnlyPositionChannels) {
  const std::string text =
      "HIERARCHY\nROOT Pelvis\n{\n OFFSET 1 2 3\n CHANNELS 3 Xposition Yposition Zposition\n"
      " JOINT Torso\n {\n  OFFSET 0 10 0\n  CHANNELS 3 Xrotation Zrotation Yrotation\n"
      "  End Site\n  {\n   OFFSET 0 4 0\n  }\n }\n}\n"
      "MOTION\nFrames: 2\nFrame Time: 0.04\n5 6 7 0 90 0\n-5 -6 -7 90 0 0\n";
  absl::StatusOr<BvhClip> clip = ParseBvh(text);
  ASSERT_OK(clip);
  const Motion& m = clip->motion;
  EXPECT_EQ(clip->skeleton.joints[0].channels.size(), 3u);
  EXPECT_TRUE(SameRotation(m.R(0, 0), Quat{}));
  ExpectNear(m.T(0, 0), {5, 6, 7}, 0);
  ExpectNear(m.T(1, 0), {-5, -6, -7}, 0);
  EXPECT_EQ(clip->skeleton.joints[1].RotationOrder(), (EulerOrder{0, 2, 1}));
  EXPECT_TRUE(SameRotation(m.R(0, 1), Axis(2, 90)));
  EXPECT_TRUE(SameRotation(m.R(1, 1), Axis(0, 90)));
  EXPECT_NEAR(m.frame_time, 0.04, 1e-15);
}

// Every one of the six orders, spelled as a 3-channel joint, maps values the same way.
TEST(BvhParse, AllSixEulerOrders) {
  const char* axes = "XYZ";
  const EulerOrder orders[] = {{0, 1, 2}, {0, 2, 1}, {1, 0, 2}, {1, 2, 0}, {2, 0, 1}, {2, 1, 0}};
  for (const EulerOrder& o : orders) {
    const std::string ch = absl::StrCat(std::string(1, axes[o[0]]), "rotation ", std::string(1, axes[o[1]]),
                                        "rotation ", std::string(1, axes[o[2]]), "rotation");
    const std::string text = absl::StrCat(
        "HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 3 ", ch,
        "\n End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 1\nFrame Time: 0.0333333\n"
        "-33.5 21.25 140\n");
    absl::StatusOr<BvhClip> clip = ParseBvh(text);
    ASSERT_OK(clip);
    EXPECT_EQ(clip->skeleton.joints[0].RotationOrder(), o) << ch;
    EXPECT_TRUE(SameRotation(clip->motion.R(0, 0), Axis(o[0], -33.5) * Axis(o[1], 21.25) * Axis(o[2], 140)))
        << ch;
  }
}

std::string ToCrlf(const std::string& s) { return absl::StrReplaceAll(s, {{"\n", "\r\n"}}); }

void ExpectSameClip(const BvhClip& a, const BvhClip& b) {
  ASSERT_EQ(a.skeleton.NumJoints(), b.skeleton.NumJoints());
  for (int j = 0; j < a.skeleton.NumJoints(); ++j) {
    const Joint& ja = a.skeleton.joints[j];
    const Joint& jb = b.skeleton.joints[j];
    EXPECT_EQ(ja.name, jb.name);
    EXPECT_EQ(ja.parent, jb.parent);
    EXPECT_EQ(ja.channels, jb.channels) << ja.name;
    EXPECT_EQ(ja.has_end_site, jb.has_end_site) << ja.name;
    ExpectNear(ja.offset, jb.offset, 0, ja.name);
    ExpectNear(ja.end_site, jb.end_site, 0, ja.name);
  }
  ASSERT_EQ(a.motion.num_frames, b.motion.num_frames);
  EXPECT_EQ(a.motion.frame_time, b.motion.frame_time);
  for (size_t i = 0; i < a.motion.translations.size(); ++i) {
    ExpectNear(a.motion.translations[i], b.motion.translations[i], 0);
    EXPECT_TRUE(SameRotation(a.motion.rotations[i], b.motion.rotations[i], 1e-15)) << i;
  }
}

TEST(BvhParse, CrlfTabsSpacesAndNoFinalNewline) {
  absl::StatusOr<BvhClip> lf = ParseBvh(kOther);
  ASSERT_OK(lf);
  std::string crlf = ToCrlf(kOther);
  absl::StatusOr<BvhClip> a = ParseBvh(crlf);
  ASSERT_OK(a);
  ExpectSameClip(*lf, *a);
  // Spaces instead of tabs, extra blank lines at the end, and no final newline.
  const std::string spaces = absl::StrReplaceAll(kOther, {{"\t", "   "}});
  absl::StatusOr<BvhClip> b = ParseBvh(spaces + "\n\n  \n");
  ASSERT_OK(b);
  ExpectSameClip(*lf, *b);
  std::string no_newline = ToCrlf(kOther);
  no_newline.resize(no_newline.size() - 2);
  absl::StatusOr<BvhClip> c = ParseBvh(no_newline);
  ASSERT_OK(c);
  ExpectSameClip(*lf, *c);
  // Line numbers in errors count CRLF lines the same way as LF lines.
  EXPECT_STATUS(ParseBvh(ToCrlf(ReplaceLine(9, "    CHANNELS 3 Zrotation Xrotaton Yrotation"))),
                absl::StatusCode::kInvalidArgument, "line 9:");
}

// 3ds Max Biped and other exporters name joints with spaces ("Bip01 L Thigh"); the name is
// the rest of the line, up to a brace on the same line, and writing it back keeps it.
TEST(BvhParse, JointNamesWithSpaces) {
  const std::string text =
      "HIERARCHY\nROOT Bip01 Pelvis\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation "
      "Xrotation Yrotation\n  JOINT Bip01 L Thigh  \r\n  {\n    OFFSET 10 0 0\n    CHANNELS 3 Zrotation Xrotation "
      "Yrotation\n    JOINT Bip01 L Calf {\n      OFFSET 0 -40 0\n      CHANNELS 3 Zrotation Xrotation Yrotation\n"
      "      End Site\n      {\n        OFFSET 0 -40 0\n      }\n    }\n  }\n}\nMOTION\nFrames: 1\n"
      "Frame Time: 0.0333333\n0 90 0 0 0 0 10 0 0 20 0 0\n";
  absl::StatusOr<BvhClip> clip = ParseBvh(text);
  ASSERT_OK(clip);
  ASSERT_EQ(clip->skeleton.NumJoints(), 3);
  EXPECT_EQ(clip->skeleton.joints[0].name, "Bip01 Pelvis");
  EXPECT_EQ(clip->skeleton.joints[1].name, "Bip01 L Thigh");
  EXPECT_EQ(clip->skeleton.joints[2].name, "Bip01 L Calf");
  EXPECT_EQ(clip->skeleton.joints[2].parent, 1);
  EXPECT_NEAR(clip->skeleton.joints[2].offset.y, -40, 1e-9);
  absl::StatusOr<BvhClip> again = ParseBvh(WriteBvh(*clip));
  ASSERT_OK(again);
  ExpectSameClip(*clip, *again);
  // A name of spaces only is no name.
  EXPECT_STATUS(ParseBvh("HIERARCHY\nROOT   \n"), absl::StatusCode::kInvalidArgument, "file ends after ROOT");
}

TEST(BvhParse, ZeroFrames) {
  absl::StatusOr<BvhClip> clip = ParseBvh(FirstLines(16) + "Frames: 0\nFrame Time: 0.0333333\n");
  ASSERT_OK(clip);
  EXPECT_EQ(clip->motion.num_frames, 0);
  EXPECT_EQ(clip->skeleton.NumJoints(), 2);
}

struct BadCase {
  const char* name;
  std::string text;
  int line;
  const char* reason;
};

TEST(BvhParse, MalformedInputNamesLineAndReason) {
  const std::vector<BadCase> cases = {
      {"empty", "", 1, "empty file"},
      {"no hierarchy", "ROOT Hips\n", 1, "expected 'HIERARCHY'"},
      {"missing closing brace", ReplaceLine(14, nullptr), 15, "unbalanced braces"},
      {"extra closing brace", InsertAfter(15, "}"), 16, "unbalanced braces"},
      {"extra opening brace", InsertAfter(8, "    {"), 9, "unbalanced braces"},
      {"missing opening brace", ReplaceLine(7, ""), 8, "expected '{'"},
      {"unknown channel", ReplaceLine(9, "    CHANNELS 3 Zrotation Xrotaton Yrotation"), 9,
       "unknown channel name 'Xrotaton'"},
      {"channel listed twice", ReplaceLine(9, "    CHANNELS 3 Zrotation Xrotation Zrotation"), 9,
       "listed twice"},
      {"too many channels", ReplaceLine(9, "    CHANNELS 7 Zrotation Xrotation Yrotation"), 9,
       "channel count must be 0 to 6"},
      {"channel count not a number", ReplaceLine(9, "    CHANNELS three Zrotation"), 9, "channel count"},
      {"offset not a number", ReplaceLine(8, "    OFFSET 0 ten 0"), 8, "'ten'"},
      {"offset nan", ReplaceLine(8, "    OFFSET 0 nan 0"), 8, "finite number"},
      {"no offset", ReplaceLine(8, ""), 14, "has no OFFSET"},
      {"duplicate joint", ReplaceLine(6, "  JOINT Hips"), 6, "duplicate joint name 'Hips'"},
      {"unknown keyword", InsertAfter(8, "    SCALE 2"), 9, "unexpected 'SCALE'"},
      {"two roots", InsertAfter(15, "ROOT Other"), 16, "more than one ROOT"},
      {"end site not closed", ReplaceLine(13, "    OFFSET 1 1 1"), 13, "End Site opened on line 10"},
      {"too few values", ReplaceLine(20, "1 90 0 0 0 0 10 20"), 20, "frame 1 has 8 values; the hierarchy declares 9"},
      {"too many values", ReplaceLine(19, "0 90 0 0 0 0 10 20 30 40"), 19, "more than the 9 values"},
      {"non-numeric value", ReplaceLine(19, "0 90 abc 0 0 0 10 20 30"), 19, "not a finite number: 'abc'"},
      {"trailing garbage in a number", ReplaceLine(20, "1 90 0 0 0 0 10 20 30x"), 20, "'30x'"},
      {"comma decimal", ReplaceLine(20, "1 90 0 0 0 0 10 20 3,5"), 20, "'3,5'"},
      {"nan value", ReplaceLine(19, "0 90 0 nan 0 0 10 20 30"), 19, "not a finite number: 'nan'"},
      {"NaN value", ReplaceLine(20, "1 90 0 0 0 0 NaN 20 30"), 20, "not a finite number: 'NaN'"},
      {"inf value", ReplaceLine(20, "1 90 0 0 0 0 10 inf 30"), 20, "not a finite number: 'inf'"},
      {"-inf value", ReplaceLine(19, "-inf 90 0 0 0 0 10 20 30"), 19, "not a finite number: '-inf'"},
      {"overflowing value", ReplaceLine(19, "0 1e999 0 0 0 0 10 20 30"), 19, "'1e999' is out of range"},
      {"truncated in the hierarchy", FirstLines(8), 8, "file ends inside joint 'Chest'"},
      {"truncated in the hierarchy, no final newline", FirstLines(9, false), 9, "file ends inside joint 'Chest'"},
      {"truncated in an End Site", FirstLines(11), 11, "file ends"},
      {"truncated before MOTION", FirstLines(15), 15, "truncated file"},
      {"truncated after Frames", FirstLines(17), 17, "file ends where 'Frame' was expected"},
      {"truncated in the frames", FirstLines(19), 19, "'Frames: 2' but the file holds 1 frame lines"},
      {"truncated in a frame line", FirstLines(19) + "1 90 0", 20, "frame 1 has 3 values"},
      {"no frames at all", FirstLines(18), 17, "'Frames: 2' but the file holds 0 frame lines"},
      {"frame count too high", ReplaceLine(17, "Frames: 3"), 20, "'Frames: 3' but the file holds 2 frame lines"},
      {"frame count too low", ReplaceLine(17, "Frames: 1"), 20, "more frame lines than the 1 declared"},
      {"negative frame count", ReplaceLine(17, "Frames: -2"), 17, "non-negative integer"},
      {"fractional frame count", ReplaceLine(17, "Frames: 2.5"), 17, "non-negative integer"},
      {"frame count not a number", ReplaceLine(17, "Frames: many"), 17, "'many'"},
      {"missing Frames", ReplaceLine(17, "Frame Count: 2"), 17, "expected 'Frames:'"},
      {"zero frame time", ReplaceLine(18, "Frame Time: 0"), 18, "Frame Time must be in (0, 10]"},
      {"negative frame time", ReplaceLine(18, "Frame Time: -0.03"), 18, "Frame Time must be in (0, 10]"},
      {"inf frame time", ReplaceLine(18, "Frame Time: inf"), 18, "finite number"},
      {"huge frame count", ReplaceLine(17, "Frames: 999999999"), 17, "exceeds the limit of 100000"},
  };
  for (const BadCase& c : cases) {
    SCOPED_TRACE(c.name);
    absl::StatusOr<BvhClip> clip = ParseBvh(c.text);
    ASSERT_FALSE(clip.ok());
    EXPECT_EQ(clip.status().code(), absl::StatusCode::kInvalidArgument) << clip.status();
    const std::string msg(clip.status().message());
    EXPECT_NE(msg.find(absl::StrCat("line ", c.line, ":")), std::string::npos) << msg;
    EXPECT_NE(msg.find(c.reason), std::string::npos) << msg;
  }
}

// `Frames: 999999999` followed by two frame lines: an error at once, not a gigabyte.
TEST(BvhParse, HugeFrameClaimFailsFastWithoutAllocating) {
  const std::string text = ReplaceLine(17, "Frames: 999999999");
  for (int max_frames : {BvhLimits{}.max_frames, INT_MAX}) {
    SCOPED_TRACE(max_frames);
    BvhLimits limits;
    limits.max_frames = max_frames;
    g_largest_alloc = 0;
    const auto t0 = std::chrono::steady_clock::now();
    absl::StatusOr<BvhClip> clip = ParseBvh(text, limits);
    const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    const size_t largest = g_largest_alloc.load();
    ASSERT_FALSE(clip.ok());
    EXPECT_EQ(clip.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_LT(ms, 100.0);
    EXPECT_GT(largest, 0u);  // the counting operator new is live
    EXPECT_LT(largest, 4096u) << "largest single allocation while parsing " << text.size() << " bytes";
    if (max_frames == INT_MAX) {
      EXPECT_NE(clip.status().message().find("line 20: 'Frames: 999999999' but the file holds 2 frame lines"),
                absl::string_view::npos)
          << clip.status();
    } else {
      EXPECT_NE(clip.status().message().find("line 17"), absl::string_view::npos) << clip.status();
    }
  }
}

TEST(BvhParse, Limits) {
  BvhLimits frames;
  frames.max_frames = 1;
  EXPECT_STATUS(ParseBvh(kSmall, frames), absl::StatusCode::kInvalidArgument, "line 17: Frames: 2 exceeds the limit of 1");
  frames.max_frames = 2;
  EXPECT_OK(ParseBvh(kSmall, frames));

  BvhLimits joints;
  joints.max_joints = 1;
  EXPECT_STATUS(ParseBvh(kSmall, joints), absl::StatusCode::kInvalidArgument, "line 6: more than 1 joints");
  joints.max_joints = 2;
  EXPECT_OK(ParseBvh(kSmall, joints));

  BvhLimits bytes;
  bytes.max_bytes = 100;
  EXPECT_STATUS(ParseBvh(kSmall, bytes), absl::StatusCode::kInvalidArgument, "the limit is 100");

  // Deep nesting is refused before it can exhaust the stack.
  std::string deep = "HIERARCHY\nROOT J0\n{\nOFFSET 0 0 0\n";
  for (int i = 1; i < 400; ++i) absl::StrAppend(&deep, "JOINT J", i, "\n{\nOFFSET 0 1 0\n");
  EXPECT_STATUS(ParseBvh(deep), absl::StatusCode::kInvalidArgument, "more than 256 joints");
}

TEST(BvhFile, ReadAndWriteFiles) {
  const std::string dir = ::testing::TempDir() + "/walkgen_bvh_file_test_" + std::to_string(::getpid());
  std::filesystem::create_directories(dir);
  EXPECT_STATUS(ReadBvhFile(dir + "/missing.bvh"), absl::StatusCode::kNotFound, "missing.bvh: cannot open");
  absl::StatusOr<BvhClip> clip = ParseBvh(kOther);
  ASSERT_OK(clip);
  const std::string path = dir + "/other.bvh";
  ASSERT_OK(WriteBvhFile(path, *clip));
  absl::StatusOr<BvhClip> back = ReadBvhFile(path);
  ASSERT_OK(back);
  EXPECT_EQ(back->motion.num_frames, 3);
  // Errors from a file carry its path before the line.
  {
    std::FILE* f = std::fopen((dir + "/bad.bvh").c_str(), "wb");
    ASSERT_NE(f, nullptr);
    const std::string bad = ReplaceLine(19, "0 90 abc 0 0 0 10 20 30");
    std::fwrite(bad.data(), 1, bad.size(), f);
    std::fclose(f);
  }
  EXPECT_STATUS(ReadBvhFile(dir + "/bad.bvh"), absl::StatusCode::kInvalidArgument, "bad.bvh: BVH line 19:");
  BvhLimits small;
  small.max_bytes = 50;
  EXPECT_STATUS(ReadBvhFile(path, small), absl::StatusCode::kInvalidArgument, "exceeds the BVH limit of 50");
  EXPECT_FALSE(WriteBvhFile(dir + "/no/such/dir/x.bvh", *clip).ok());
  std::filesystem::remove_all(dir);
}

// Random channel values for every frame of a skeleton, as BVH text after the header.
BvhClip RandomClip(const Skeleton& sk, int frames, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> angle(-179, 179), pos(-50, 50);
  std::string text = WriteBvhHierarchy(sk);
  absl::StrAppend(&text, "MOTION\nFrames: ", frames, "\nFrame Time: 0.0166667\n");
  for (int f = 0; f < frames; ++f) {
    for (const Joint& j : sk.joints)
      for (Channel c : j.channels) {
        const bool is_pos = c == Channel::kXposition || c == Channel::kYposition || c == Channel::kZposition;
        absl::StrAppend(&text, is_pos ? pos(rng) : angle(rng), " ");
      }
    text += "\n";
  }
  absl::StatusOr<BvhClip> clip = ParseBvh(text);
  EXPECT_TRUE(clip.ok()) << clip.status();
  return clip.ok() ? *clip : BvhClip{};
}

void ExpectRoundTrip(const BvhClip& clip) {
  const std::string text = WriteBvh(clip);
  absl::StatusOr<BvhClip> back = ParseBvh(text);
  ASSERT_OK(back);
  const Skeleton& a = clip.skeleton;
  const Skeleton& b = back->skeleton;
  ASSERT_EQ(a.NumJoints(), b.NumJoints());
  for (int j = 0; j < a.NumJoints(); ++j) {
    EXPECT_EQ(a.joints[j].name, b.joints[j].name);
    EXPECT_EQ(a.joints[j].parent, b.joints[j].parent);
    EXPECT_EQ(a.joints[j].channels, b.joints[j].channels) << a.joints[j].name;
    EXPECT_EQ(a.joints[j].has_end_site, b.joints[j].has_end_site);
    ExpectNear(a.joints[j].offset, b.joints[j].offset, 1e-6, a.joints[j].name);
    ExpectNear(a.joints[j].end_site, b.joints[j].end_site, 1e-6, a.joints[j].name);
  }
  ASSERT_EQ(back->motion.num_frames, clip.motion.num_frames);
  EXPECT_NEAR(back->motion.frame_time, clip.motion.frame_time, 1e-7);
  const std::vector<Vec3> pa = JointPositions(a, clip.motion);
  const std::vector<Vec3> pb = JointPositions(b, back->motion);
  double worst = 0;
  for (size_t i = 0; i < pa.size(); ++i) worst = std::max(worst, (pa[i] - pb[i]).Norm());
  EXPECT_LT(worst, 1e-3) << "cm";
}

TEST(BvhWrite, RoundTripOtherSkeleton) {
  absl::StatusOr<BvhClip> clip = ParseBvh(kOther);
  ASSERT_OK(clip);
  ExpectRoundTrip(*clip);
  ExpectRoundTrip(RandomClip(clip->skeleton, 50, 7));
}

TEST(BvhWrite, RoundTripDatasetLikeSkeleton) {
  BvhClip clip;
  clip.skeleton = testing::BandaiLikeSkeleton();
  clip.motion = testing::CurvedWalk(clip.skeleton, 90);
  ExpectRoundTrip(clip);
  ExpectRoundTrip(RandomClip(clip.skeleton, 40, 11));
}

// Exact gimbal lock (middle angle +/-90) still writes angles that reproduce the rotation.
TEST(BvhWrite, RoundTripAtGimbalLock) {
  absl::StatusOr<BvhClip> clip = ParseBvh(
      "HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
      " JOINT B\n {\n  OFFSET 0 0 30\n  CHANNELS 3 Yrotation Zrotation Xrotation\n"
      "  End Site\n  {\n   OFFSET 10 10 10\n  }\n }\n}\n"
      "MOTION\nFrames: 3\nFrame Time: 0.0333333\n"
      "0 0 0 30 90 40 10 90 20\n0 0 0 -30 -90 40 10 -90 20\n0 0 0 170 89.9999 -170 -10 -89.99999 35\n");
  ASSERT_OK(clip);
  ExpectRoundTrip(*clip);
}

TEST(BvhWrite, WritesDecimalsAndLayout) {
  absl::StatusOr<BvhClip> clip = ParseBvh(kSmall);
  ASSERT_OK(clip);
  const std::string text = WriteBvh(*clip);
  EXPECT_NE(text.find("ROOT Hips\n"), std::string::npos) << text;
  EXPECT_NE(text.find("JOINT Chest\n"), std::string::npos) << text;
  EXPECT_NE(text.find("CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"), std::string::npos);
  EXPECT_NE(text.find("End Site"), std::string::npos);
  EXPECT_NE(text.find("MOTION\nFrames: 2\nFrame Time: 0.0333333\n"), std::string::npos) << text;
  EXPECT_NE(text.find("\n1.000000 90.000000 0.000000 0.000000 0.000000 0.000000 10.000000 20.000000 30.000000\n"),
            std::string::npos)
      << text;
  EXPECT_EQ(text.find("-0.000000"), std::string::npos) << text;
  EXPECT_EQ(WriteBvhHierarchy(clip->skeleton), text.substr(0, text.find("MOTION")));
}

TEST(BvhWrite, RoundTripRealClips) {
  SKIP_WITHOUT_DATA();
  const std::string dir = walkgen::testing::DataDir();
  for (const char* name : {"dataset-1/data/dataset-1_walk_normal_002.bvh",
                           "dataset-2/data/dataset-2_walk-turn-left_active_001.bvh"}) {
    SCOPED_TRACE(name);
    absl::StatusOr<BvhClip> clip = ReadBvhFile(dir + "/" + name);
    ASSERT_OK(clip);
    ExpectRoundTrip(*clip);
  }
}

// Issue 10: numbers a double holds but a float does not (1e308) once became infinite
// features; every value is bounded and the message names frame, joint and channel.
TEST(BvhParse, ValuesOutOfRangeNameFrameJointAndChannel) {
  for (const char* big : {"1e308", "-1e100", "1e200", "3e8"}) {
    SCOPED_TRACE(big);
    absl::StatusOr<BvhClip> clip = ParseBvh(ReplaceLine(20, absl::StrCat("1 90 0 0 0 0 10 ", big, " 30").c_str()));
    ASSERT_FALSE(clip.ok());
    EXPECT_EQ(clip.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_EQ(clip.status().message(),
              absl::StrCat("BVH line 20: frame 1, value 8 ('Chest' Xrotation) '", big,
                           "' is out of range (the limit is +-1e+08)"));
  }
  absl::StatusOr<BvhClip> offset = ParseBvh(ReplaceLine(8, "    OFFSET 0 1e308 0"));
  ASSERT_FALSE(offset.ok());
  EXPECT_NE(offset.status().message().find("line 8: OFFSET y '1e308' is out of range"), std::string::npos)
      << offset.status();
  // The bound is an option: a caller with other units may widen it.
  BvhLimits wide;
  wide.max_abs_value = 1e30;
  ASSERT_OK(ParseBvh(ReplaceLine(20, "1 90 0 0 0 0 10 1e20 30"), wide));
}

TEST(BvhParse, TinyAndLongNumbersAreNumbers) {
  // 1e-320 underflows to a denormal (strtod says ERANGE): it is as good as zero.
  absl::StatusOr<BvhClip> tiny = ParseBvh(ReplaceLine(20, "1e-320 90 0 0 0 0 10 20 30"));
  ASSERT_OK(tiny);
  EXPECT_NEAR(tiny->motion.T(1, 0).x, 0.0, 1e-300);
  // Exporters that print every digit write long numbers.
  const std::string digits = "1." + std::string(300, '5');
  absl::StatusOr<BvhClip> longer = ParseBvh(ReplaceLine(20, ("1 90 0 0 0 0 " + digits + " 20 30").c_str()));
  ASSERT_OK(longer);
  const std::string huge = "1." + std::string(600, '0');
  absl::StatusOr<BvhClip> too_long = ParseBvh(ReplaceLine(20, ("1 90 0 0 0 0 " + huge + " 20 30").c_str()));
  ASSERT_FALSE(too_long.ok());
  EXPECT_NE(too_long.status().message().find("is a number of 602 characters (at most 512)"), std::string::npos)
      << too_long.status();
}

TEST(BvhParse, SkipsAUtf8ByteOrderMark) {
  absl::StatusOr<BvhClip> clip = ParseBvh(std::string("\xEF\xBB\xBF") + kSmall);
  ASSERT_OK(clip);
  EXPECT_EQ(clip->motion.num_frames, 2);
  // Anywhere else the three bytes are visible in the message, not an invisible difference.
  absl::StatusOr<BvhClip> twice = ParseBvh(std::string("\xEF\xBB\xBF\xEF\xBB\xBF") + kSmall);
  ASSERT_FALSE(twice.ok());
  EXPECT_NE(twice.status().message().find(R"(got '\xef\xbb\xbfHIERARCHY')"), std::string::npos) << twice.status();
}

TEST(BvhParse, Latin1NamesParseAndControlBytesAreEscapedInMessages) {
  absl::StatusOr<BvhClip> latin1 = ParseBvh(ReplaceLine(6, "  JOINT Ch\xe9st"));
  ASSERT_OK(latin1);
  EXPECT_EQ(latin1->skeleton.joints[1].name, "Ch\xe9st");
  // A keyword made of terminal escapes comes back as printable text.
  absl::StatusOr<BvhClip> esc = ParseBvh(InsertAfter(8, "    \x1b[2J\x1b]0;pwned\x07"));
  ASSERT_FALSE(esc.ok());
  const std::string msg(esc.status().message());
  EXPECT_EQ(msg.find('\x1b'), std::string::npos) << msg;
  EXPECT_EQ(msg.find('\x07'), std::string::npos) << msg;
  EXPECT_NE(msg.find(R"(unexpected '\x1b[2J\x1b]0;pwned\x07' in joint 'Chest')"), std::string::npos) << msg;
  for (char c : msg) EXPECT_TRUE(c >= 0x20 && c < 0x7f) << "byte " << static_cast<int>(c) << " in " << msg;
}

}  // namespace
}  // namespace walkgen
