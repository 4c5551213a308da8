// How the figures read a skeleton's joint names (shared by the glTF figure and the viewer).
#pragma once

#include <algorithm>
#include <string>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"

namespace walkgen::formats::internal {

enum class Side { kCentre = 0, kLeft = 1, kRight = 2 };

// "_L" / ".L" suffixes (the dataset's, Blender's) or "left" anywhere; likewise right.
inline Side SideOf(const std::string& name) {
  const std::string n = absl::AsciiStrToLower(name);
  if (absl::EndsWith(n, "_l") || absl::EndsWith(n, ".l") || absl::StrContains(n, "left")) return Side::kLeft;
  if (absl::EndsWith(n, "_r") || absl::EndsWith(n, ".r") || absl::StrContains(n, "right")) return Side::kRight;
  return Side::kCentre;
}

inline bool IsHead(const std::string& name) { return absl::StrContains(absl::AsciiStrToLower(name), "head"); }

// glTF is JSON, which is UTF-8; BVH joint names are bytes, and older tools write Latin-1.
// Valid UTF-8 passes through; anything else is read as Latin-1, so every name survives.
inline std::string Utf8Name(const std::string& name) {
  bool valid = true;
  for (size_t i = 0; i < name.size() && valid;) {
    const unsigned char c = name[i];
    const int extra = c < 0x80 ? 0 : (c >> 5) == 0x6 ? 1 : (c >> 4) == 0xE ? 2 : (c >> 3) == 0x1E ? 3 : -1;
    valid = c >= 0x20 && extra >= 0 && i + extra < name.size();  // control bytes: no engine wants them
    for (int k = 1; k <= extra && valid; ++k) valid = (static_cast<unsigned char>(name[i + k]) >> 6) == 0x2;
    i += 1 + std::max(extra, 0);
  }
  if (valid) return name;
  std::string out;
  for (unsigned char c : name) {
    if (c < 0x20) {
      out.push_back('_');
    } else if (c < 0x80) {
      out.push_back(static_cast<char>(c));
    } else {
      out.push_back(static_cast<char>(0xC0 | (c >> 6)));
      out.push_back(static_cast<char>(0x80 | (c & 0x3F)));
    }
  }
  return out;
}

}  // namespace walkgen::formats::internal
