// A strict little JSON reader for tests: parses a document (RFC 8259 grammar, no
// extensions) into a tree, so tests can check both validity and content of what the client
// writes without a JSON library on the machine.
#pragma once

#include <cctype>
#include <cmath>
#include <cstdlib>
#include <map>
#include <memory>
#include <string>
#include <vector>

namespace walkgen::testing {

struct JsonValue {
  enum Kind { kNull, kBool, kNumber, kString, kArray, kObject } kind = kNull;
  bool boolean = false;
  double number = 0;
  std::string string;
  std::vector<JsonValue> array;
  std::map<std::string, JsonValue> object;

  bool Has(const std::string& k) const { return kind == kObject && object.count(k) > 0; }
  const JsonValue& operator[](const std::string& k) const { return object.at(k); }
  const JsonValue& operator[](size_t i) const { return array.at(i); }
};

class JsonParser {
 public:
  // Returns false (with a reason in error()) unless `text` is exactly one JSON value.
  bool Parse(const std::string& text, JsonValue* out) {
    s_ = &text;
    i_ = 0;
    error_.clear();
    if (!Value(out, 0)) return false;
    Ws();
    if (i_ != s_->size()) return Fail("trailing characters");
    return true;
  }
  const std::string& error() const { return error_; }

 private:
  bool Fail(const std::string& why) {
    if (error_.empty()) error_ = why + " at offset " + std::to_string(i_);
    return false;
  }
  void Ws() {
    while (i_ < s_->size() && ((*s_)[i_] == ' ' || (*s_)[i_] == '\n' || (*s_)[i_] == '\r' || (*s_)[i_] == '\t')) ++i_;
  }
  bool Lit(const char* word) {
    const std::string w = word;
    if (s_->compare(i_, w.size(), w) != 0) return Fail("bad literal");
    i_ += w.size();
    return true;
  }
  bool Value(JsonValue* v, int depth) {
    if (depth > 64) return Fail("too deep");
    Ws();
    if (i_ >= s_->size()) return Fail("unexpected end");
    const char c = (*s_)[i_];
    if (c == '{') return Object(v, depth);
    if (c == '[') return Array(v, depth);
    if (c == '"') {
      v->kind = JsonValue::kString;
      return String(&v->string);
    }
    if (c == 't') {
      v->kind = JsonValue::kBool;
      v->boolean = true;
      return Lit("true");
    }
    if (c == 'f') {
      v->kind = JsonValue::kBool;
      return Lit("false");
    }
    if (c == 'n') {
      v->kind = JsonValue::kNull;
      return Lit("null");
    }
    return Number(v);
  }
  bool Number(JsonValue* v) {
    const size_t start = i_;
    auto digits = [&] {
      size_t n = 0;
      while (i_ < s_->size() && std::isdigit(static_cast<unsigned char>((*s_)[i_]))) ++i_, ++n;
      return n;
    };
    if (i_ < s_->size() && (*s_)[i_] == '-') ++i_;
    if (i_ < s_->size() && (*s_)[i_] == '0') {
      ++i_;
    } else if (digits() == 0) {
      return Fail("bad number");
    }
    if (i_ < s_->size() && (*s_)[i_] == '.') {
      ++i_;
      if (digits() == 0) return Fail("bad fraction");
    }
    if (i_ < s_->size() && ((*s_)[i_] == 'e' || (*s_)[i_] == 'E')) {
      ++i_;
      if (i_ < s_->size() && ((*s_)[i_] == '+' || (*s_)[i_] == '-')) ++i_;
      if (digits() == 0) return Fail("bad exponent");
    }
    v->kind = JsonValue::kNumber;
    v->number = std::strtod(s_->substr(start, i_ - start).c_str(), nullptr);
    return true;
  }
  bool String(std::string* out) {
    ++i_;  // opening quote
    while (i_ < s_->size()) {
      const unsigned char c = (*s_)[i_++];
      if (c == '"') return true;
      if (c < 0x20) return Fail("control character in string");
      if (c != '\\') {
        out->push_back(static_cast<char>(c));
        continue;
      }
      if (i_ >= s_->size()) break;
      const char e = (*s_)[i_++];
      switch (e) {
        case '"': out->push_back('"'); break;
        case '\\': out->push_back('\\'); break;
        case '/': out->push_back('/'); break;
        case 'b': out->push_back('\b'); break;
        case 'f': out->push_back('\f'); break;
        case 'n': out->push_back('\n'); break;
        case 'r': out->push_back('\r'); break;
        case 't': out->push_back('\t'); break;
        case 'u': {
          if (i_ + 4 > s_->size()) return Fail("short \\u escape");
          const std::string hex = s_->substr(i_, 4);
          for (char h : hex)
            if (!std::isxdigit(static_cast<unsigned char>(h))) return Fail("bad \\u escape");
          const long cp = std::strtol(hex.c_str(), nullptr, 16);
          i_ += 4;
          if (cp < 0x80) {
            out->push_back(static_cast<char>(cp));
          } else {
            out->append("?");  // tests only need ASCII round trips
          }
          break;
        }
        default:
          return Fail("bad escape");
      }
    }
    return Fail("unterminated string");
  }
  bool Array(JsonValue* v, int depth) {
    v->kind = JsonValue::kArray;
    ++i_;
    Ws();
    if (i_ < s_->size() && (*s_)[i_] == ']') return ++i_, true;
    while (true) {
      v->array.emplace_back();
      if (!Value(&v->array.back(), depth + 1)) return false;
      Ws();
      if (i_ >= s_->size()) return Fail("unterminated array");
      if ((*s_)[i_] == ',') {
        ++i_;
        continue;
      }
      if ((*s_)[i_] == ']') return ++i_, true;
      return Fail("expected , or ]");
    }
  }
  bool Object(JsonValue* v, int depth) {
    v->kind = JsonValue::kObject;
    ++i_;
    Ws();
    if (i_ < s_->size() && (*s_)[i_] == '}') return ++i_, true;
    while (true) {
      Ws();
      if (i_ >= s_->size() || (*s_)[i_] != '"') return Fail("expected a key");
      std::string key;
      if (!String(&key)) return false;
      if (v->object.count(key)) return Fail("duplicate key " + key);
      Ws();
      if (i_ >= s_->size() || (*s_)[i_] != ':') return Fail("expected :");
      ++i_;
      if (!Value(&v->object[key], depth + 1)) return false;
      Ws();
      if (i_ >= s_->size()) return Fail("unterminated object");
      if ((*s_)[i_] == ',') {
        ++i_;
        continue;
      }
      if ((*s_)[i_] == '}') return ++i_, true;
      return Fail("expected , or }");
    }
  }

  const std::string* s_ = nullptr;
  size_t i_ = 0;
  std::string error_;
};

}  // namespace walkgen::testing
