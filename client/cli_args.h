// The `walkgen` command line: `walkgen [global options] <command> [options] [arguments]`,
// options as `--name value` or `--name=value`, flags as `--name`, `-o` for `--output` and
// `-h` for `--help`. A small module of its own so that its rules are tested apart from
// the commands (tests/client/cli_args_test.cc); the option table is the CLI's data.
#pragma once

#include <cmath>
#include <map>
#include <set>
#include <string>
#include <type_traits>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"

namespace walkgen {

// Which options exist: global ones anywhere on the line, and per command.
struct CliSpec {
  std::set<std::string> global_flags;   // take no value
  std::set<std::string> global_values;  // take a value
  std::set<std::string> command_flags;  // take no value (each also listed under its commands)
  std::map<std::string, std::set<std::string>> commands;  // command -> its options
};

struct Args {
  std::string command;
  std::vector<std::string> positional;
  std::map<std::string, std::string> values;  // option -> value ("" for flags)
  bool Has(const std::string& k) const { return values.count(k) > 0; }
  std::string Get(const std::string& k, const std::string& def = "") const {
    auto it = values.find(k);
    return it == values.end() ? def : it->second;
  }
};

// Parses argv[1..argc). Returns an error message (naming the option), or "" on success.
std::string ParseArgs(const CliSpec& spec, int argc, const char* const* argv, Args* args);

// Reads typed option values; the first problem is kept and reported as a usage error.
class Options {
 public:
  explicit Options(const Args& args) : args_(args) {}
  bool Has(const std::string& k) const { return args_.Has(k); }
  std::string Get(const std::string& k, const std::string& def = "") const { return args_.Get(k, def); }

  // The value of --key in [lo, hi], or `def` when absent; out of range or not a number is
  // an error naming the option.
  template <typename T>
  T Number(const std::string& key, T lo, T hi, T def) {
    if (!args_.Has(key)) return def;
    const std::string s = args_.Get(key);
    bool ok;
    T v{};
    if constexpr (std::is_floating_point<T>::value) {
      double d;
      ok = absl::SimpleAtod(s, &d) && std::isfinite(d);
      v = static_cast<T>(d);
    } else {
      ok = absl::SimpleAtoi(s, &v);
    }
    if (!ok || v < lo || v > hi) {
      Error(absl::StrCat("--", key, " must be a number in [", lo, ", ", hi, "]; was '", s, "'"));
      return def;
    }
    return v;
  }
  void Require(const std::string& key, absl::string_view why = "") {
    if (!args_.Has(key)) Error(absl::StrCat("--", key, " is required", why));
  }
  void Error(absl::string_view message) {
    if (error_.empty()) error_ = std::string(message);
  }
  bool ok() const { return error_.empty(); }
  const std::string& error() const { return error_; }

 private:
  const Args& args_;
  std::string error_;
};

}  // namespace walkgen
