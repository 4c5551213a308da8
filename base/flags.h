// Command-line set-up shared by the Abseil-flags binaries.
#pragma once

#include <string>
#include <vector>

#include "absl/flags/usage.h"
#include "absl/flags/usage_config.h"
#include "absl/status/statusor.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/string_view.h"

namespace walkgen {

// Sets the usage line and makes --help list this program's flags. Abseil's default only
// lists flags defined in a file named like the binary (walkgen-server vs main.cc), so every
// binary printed "No flags matched."; ours are all flags outside Abseil itself.
inline void InitFlagsUsage(absl::string_view usage) {
  absl::FlagsUsageConfig config;
  auto ours = [](absl::string_view path) { return !absl::StrContains(path, "absl/"); };
  config.contains_help_flags = ours;
  config.contains_helpshort_flags = ours;
  absl::SetFlagsUsageConfig(config);
  absl::SetProgramUsageMessage(usage);
}

// A comma-separated list of integers >= min given to --flag; InvalidArgument naming the flag
// and the entry at fault. An empty list is an error unless allow_empty.
inline absl::StatusOr<std::vector<int>> ParseIntList(absl::string_view flag, absl::string_view text, int min = 1,
                                                     bool allow_empty = false) {
  std::vector<int> out;
  for (absl::string_view part : absl::StrSplit(text, ',', absl::SkipWhitespace())) {
    int v = 0;
    if (!absl::SimpleAtoi(part, &v) || v < min)
      return absl::InvalidArgumentError(
          absl::StrCat("--", flag, ": \"", part, "\" is not ",
                       min == 1 ? "a positive integer" : absl::StrCat("an integer >= ", min)));
    out.push_back(v);
  }
  if (out.empty() && !allow_empty) return absl::InvalidArgumentError(absl::StrCat("--", flag, ": empty list"));
  return out;
}

}  // namespace walkgen
