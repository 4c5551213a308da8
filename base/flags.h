// Command-line set-up shared by the Abseil-flags binaries.
#pragma once

#include "absl/flags/usage.h"
#include "absl/flags/usage_config.h"
#include "absl/strings/match.h"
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

}  // namespace walkgen
