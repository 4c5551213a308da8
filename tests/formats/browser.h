// Headless Chromium for the viewer tests: Chromium's own --screenshot and --dump-dom modes,
// no driver and no downloaded browser. WebGL runs on SwiftShader (software), so the tests
// need no GPU.
#pragma once

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>

#include "absl/strings/str_cat.h"

namespace walkgen::testing {

// $WALKGEN_CHROMIUM, else the first of chromium, chromium-browser, google-chrome on PATH;
// "" when there is none.
inline std::string FindChromium() {
  if (const char* env = std::getenv("WALKGEN_CHROMIUM"); env != nullptr && *env) return env;
  const char* path = std::getenv("PATH");
  std::string dirs = path ? path : "/usr/bin:/bin";
  for (const char* name : {"chromium", "chromium-browser", "google-chrome"}) {
    size_t start = 0;
    while (start <= dirs.size()) {
      const size_t end = std::min(dirs.find(':', start), dirs.size());
      const std::filesystem::path p = std::filesystem::path(dirs.substr(start, end - start)) / name;
      std::error_code ec;
      if (std::filesystem::is_regular_file(p, ec)) return p.string();
      start = end + 1;
    }
  }
  return "";
}

struct BrowserRun {
  int status = -1;
  std::string out;  // stdout (the DOM for --dump-dom)
};

// Runs headless Chromium on `url` with `mode` ("--dump-dom" or "--screenshot=FILE") after
// `budget_ms` of virtual time (animation frames run; the page is given that long).
inline BrowserRun RunChromium(const std::string& chromium, const std::string& mode, const std::string& url,
                              const std::string& profile_dir, int budget_ms = 1500) {
  const std::string cmd = absl::StrCat(
      "timeout 90 '", chromium, "' --headless --no-sandbox --no-first-run --disable-extensions ",
      "--use-angle=swiftshader --enable-unsafe-swiftshader --hide-scrollbars --window-size=800,600 ",
      "--user-data-dir='", profile_dir, "' --virtual-time-budget=", budget_ms, " ", mode, " '", url, "' 2>/dev/null");
  BrowserRun run;
  FILE* pipe = popen(cmd.c_str(), "r");
  if (pipe == nullptr) return run;
  char buf[4096];
  size_t n;
  while ((n = fread(buf, 1, sizeof(buf), pipe)) > 0) run.out.append(buf, n);
  run.status = pclose(pipe);
  return run;
}

}  // namespace walkgen::testing
