#include "client/cli_args.h"

#include <vector>

#include "gtest/gtest.h"

namespace walkgen {
namespace {

const CliSpec& Spec() {
  static const CliSpec spec{{"quiet", "help"}, {"server"}, {"raw-feet"},
                            {{"synth", {"style", "seconds", "output", "raw-feet"}}, {"health", {}}}};
  return spec;
}

std::string Parse(std::vector<const char*> argv, Args* args) {
  argv.insert(argv.begin(), "walkgen");
  return ParseArgs(Spec(), static_cast<int>(argv.size()), argv.data(), args);
}

TEST(CliArgs, ParsesCommandOptionsFlagsAndPositionals) {
  Args a;
  ASSERT_EQ(Parse({"--server", "h:1", "synth", "--style=elderly", "-o", "out.bvh", "--raw-feet", "extra", "--quiet"}, &a),
            "");
  EXPECT_EQ(a.command, "synth");
  EXPECT_EQ(a.Get("server"), "h:1");
  EXPECT_EQ(a.Get("style"), "elderly");
  EXPECT_EQ(a.Get("output"), "out.bvh");
  EXPECT_TRUE(a.Has("raw-feet"));
  EXPECT_TRUE(a.Has("quiet"));
  EXPECT_EQ(a.positional, std::vector<std::string>{"extra"});
  Args h;
  ASSERT_EQ(Parse({"-h"}, &h), "");
  EXPECT_TRUE(h.Has("help"));
}

TEST(CliArgs, ErrorsNameTheOption) {
  Args a;
  EXPECT_EQ(Parse({"--style", "x"}, &a), "unknown option --style before the command (see walkgen --help)");
  a = Args();
  EXPECT_EQ(Parse({"health", "--style", "x"}, &a), "unknown option --style for 'health' (see walkgen help health)");
  a = Args();
  EXPECT_EQ(Parse({"synth", "--style"}, &a), "--style needs a value");
  a = Args();
  EXPECT_EQ(Parse({"synth", "--raw-feet=1"}, &a), "--raw-feet takes no value");
  a = Args();
  EXPECT_EQ(Parse({"synth", "--style", "a", "--style", "b"}, &a), "--style given twice");
  a = Args();
  EXPECT_EQ(Parse({"jog"}, &a), "unknown command 'jog' (see walkgen --help)");
}

TEST(CliArgs, NumbersAreRangeCheckedAndRequiredOptionsReported) {
  Args a;
  ASSERT_EQ(Parse({"synth", "--seconds", "4.5"}, &a), "");
  Options o(a);
  EXPECT_FLOAT_EQ(o.Number<float>("seconds", 0.1f, 10.0f, 1.0f), 4.5f);
  EXPECT_TRUE(o.ok());
  EXPECT_EQ(o.Number<int>("count", 1, 9, 3), 3);  // absent: the default
  EXPECT_FLOAT_EQ(o.Number<float>("seconds", 5.0f, 10.0f, 1.0f), 1.0f);
  EXPECT_EQ(o.error(), "--seconds must be a number in [5, 10]; was '4.5'");
  Args b;
  ASSERT_EQ(Parse({"synth", "--seconds", "nan"}, &b), "");
  Options p(b);
  p.Require("style", " (e.g. --style elderly)");
  p.Number<double>("seconds", 0, 10, 1);
  EXPECT_EQ(p.error(), "--style is required (e.g. --style elderly)") << "the first problem is kept";
}

}  // namespace
}  // namespace walkgen
