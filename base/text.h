// Quoting untrusted text (BVH tokens, names from requests) into messages and log lines.
// Input may hold terminal escape sequences, invalid UTF-8 or megabytes of one name; what we
// echo must be printable, bounded and still recognisable.
#pragma once

#include <string>

#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"

namespace walkgen {

// Printable ASCII as it is, a backslash as \\, every other byte as \xNN: a Latin-1 é
// reads \xe9, ESC \x1b, a UTF-8 BOM \xef\xbb\xbf. (absl::CHexEscape would also escape a
// hex digit after an escape, 'H\xe9\x61\x64' for "Héad", which helps a C compiler, not a reader.)
inline std::string EscapeBytes(absl::string_view text) {
  static constexpr char kHex[] = "0123456789abcdef";
  std::string out;
  out.reserve(text.size());
  for (char ch : text) {
    const unsigned char c = static_cast<unsigned char>(ch);
    if (c == '\\') {
      out += "\\\\";
    } else if (c >= 0x20 && c < 0x7f) {
      out.push_back(ch);
    } else {
      out += "\\x";
      out.push_back(kHex[c >> 4]);
      out.push_back(kHex[c & 15]);
    }
  }
  return out;
}

// `text` escaped (EscapeBytes) between single quotes, cut after `max_bytes` input bytes
// with "..." and the total size appended.
inline std::string Quote(absl::string_view text, size_t max_bytes = 64) {
  if (text.size() <= max_bytes) return absl::StrCat("'", EscapeBytes(text), "'");
  return absl::StrCat("'", EscapeBytes(text.substr(0, max_bytes)), "'... (", text.size(), " bytes)");
}

// Whether `text` is well-formed UTF-8 (no overlongs, surrogates or code points past U+10FFFF).
inline bool IsValidUtf8(absl::string_view text) {
  size_t i = 0;
  const size_t n = text.size();
  while (i < n) {
    const unsigned char c = static_cast<unsigned char>(text[i]);
    int len = 0;
    unsigned cp = 0;
    if (c < 0x80) {
      ++i;
      continue;
    } else if ((c & 0xE0) == 0xC0) {
      len = 2;
      cp = c & 0x1F;
    } else if ((c & 0xF0) == 0xE0) {
      len = 3;
      cp = c & 0x0F;
    } else if ((c & 0xF8) == 0xF0) {
      len = 4;
      cp = c & 0x07;
    } else {
      return false;
    }
    if (i + len > n) return false;
    for (int k = 1; k < len; ++k) {
      const unsigned char d = static_cast<unsigned char>(text[i + k]);
      if ((d & 0xC0) != 0x80) return false;
      cp = (cp << 6) | (d & 0x3F);
    }
    static constexpr unsigned kMin[] = {0, 0, 0x80, 0x800, 0x10000};
    if (cp < kMin[len] || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return false;
    i += len;
  }
  return true;
}

}  // namespace walkgen
