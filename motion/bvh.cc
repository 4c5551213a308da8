#include "motion/bvh.h"

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/match.h"
#include "absl/strings/str_format.h"
#include "base/status_macros.h"
#include "base/text.h"

namespace walkgen {
namespace {

struct Token {
  absl::string_view text;
  int line;
};

// Splits the text into whitespace-separated tokens with their 1-based line numbers.
// Lines are kept too, because frame data is line-oriented.
class Lexer {
 public:
  explicit Lexer(absl::string_view text) : text_(text) {}

  bool Next(Token* tok) {
    SkipSpace();
    if (pos_ >= text_.size()) return false;
    const size_t start = pos_;
    while (pos_ < text_.size() && !IsSpace(text_[pos_])) ++pos_;
    *tok = {text_.substr(start, pos_ - start), line_};
    return true;
  }
  // The current line; at the end of the file, the last line (not the empty one after a
  // final line break), so "file ends" errors name a line the file has.
  int line() const {
    if (pos_ >= text_.size() && line_ > 1 && !text_.empty() && text_.back() == '\n') return line_ - 1;
    return line_;
  }
  // Returns the rest of the current line (without the line break) and moves past it.
  bool NextLine(absl::string_view* out, int* line_no) {
    if (pos_ >= text_.size()) return false;
    const size_t start = pos_;
    while (pos_ < text_.size() && text_[pos_] != '\n') ++pos_;
    size_t end = pos_;
    if (end > start && text_[end - 1] == '\r') --end;
    *out = text_.substr(start, end - start);
    *line_no = line_;
    if (pos_ < text_.size()) {
      ++pos_;
      ++line_;
    }
    return true;
  }
  // A joint name: the rest of the line, so names with spaces (3ds Max's "Bip01 L Thigh")
  // stay whole, up to an opening brace on the same line. A name on the next line (not seen
  // in files, but the reader always took it) is still read as one token.
  bool NextName(Token* tok) {
    while (pos_ < text_.size() && (text_[pos_] == ' ' || text_[pos_] == '\t')) ++pos_;
    if (pos_ >= text_.size() || text_[pos_] == '\n' || text_[pos_] == '\r') return Next(tok);
    const size_t start = pos_;
    size_t end = start;
    while (end < text_.size() && text_[end] != '\n' && text_[end] != '{') ++end;
    pos_ = end;  // the brace, if any, is the next token
    while (end > start && IsSpace(text_[end - 1])) --end;
    *tok = {text_.substr(start, end - start), line_};
    return end > start || Next(tok);
  }
  // Skips to the start of the next line if only whitespace remains on this one.
  void FinishLine() {
    while (pos_ < text_.size() && text_[pos_] != '\n' && IsSpace(text_[pos_])) ++pos_;
    if (pos_ < text_.size() && text_[pos_] == '\n') {
      ++pos_;
      ++line_;
    }
  }

 private:
  static bool IsSpace(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\n' || c == '\f' || c == '\v'; }
  void SkipSpace() {
    while (pos_ < text_.size() && IsSpace(text_[pos_])) {
      if (text_[pos_] == '\n') ++line_;
      ++pos_;
    }
  }
  absl::string_view text_;
  size_t pos_ = 0;
  int line_ = 1;
};

absl::Status ErrorAt(int line, absl::string_view what) {
  return absl::InvalidArgumentError(absl::StrCat("BVH line ", line, ": ", what));
}

enum class NumberError { kNone, kSyntax, kTooLong, kOutOfRange };

// strtod over the whole token. Underflow (1e-320) is not an error: the value is as close to
// zero as a double gets. Overflow (1e400) and tokens past 512 bytes are.
NumberError ParseDouble(absl::string_view s, double* out) {
  if (s.empty()) return NumberError::kSyntax;
  if (s.size() > 512) return NumberError::kTooLong;
  char buf[513];
  s.copy(buf, s.size());
  buf[s.size()] = '\0';
  char* end = nullptr;
  errno = 0;
  const double v = std::strtod(buf, &end);
  if (end != buf + s.size()) return NumberError::kSyntax;
  // ERANGE: overflow (1e400, HUGE_VAL) or underflow (1e-320, nearly 0); "inf" and "nan" parse
  // without it and are simply not numbers a pose can hold.
  if (errno == ERANGE && std::abs(v) >= 1.0) return NumberError::kOutOfRange;
  if (!std::isfinite(v)) return NumberError::kSyntax;
  *out = v;
  return NumberError::kNone;
}

// Why `token` is not a usable number, for a message; `limit` bounds its magnitude.
std::string NumberProblem(absl::string_view token, NumberError e, double limit) {
  switch (e) {
    case NumberError::kTooLong: return absl::StrCat("is a number of ", token.size(), " characters (at most 512)");
    case NumberError::kOutOfRange:
      return absl::StrCat(Quote(token), " is out of range (the limit is +-", absl::StrFormat("%g", limit), ")");
    default: return absl::StrCat("is not a finite number: ", Quote(token));
  }
}

// Parses a finite number no larger than `limit` in magnitude.
NumberError ParseBounded(absl::string_view s, double limit, double* out) {
  const NumberError e = ParseDouble(s, out);
  if (e != NumberError::kNone) return e;
  return std::abs(*out) <= limit ? NumberError::kNone : NumberError::kOutOfRange;
}

absl::Status ExpectNumber(Lexer* lx, double* out, absl::string_view what, double limit) {
  Token t;
  if (!lx->Next(&t)) return ErrorAt(lx->line(), absl::StrCat("file ends while reading ", what));
  const NumberError e = ParseBounded(t.text, limit, out);
  if (e != NumberError::kNone) return ErrorAt(t.line, absl::StrCat(what, " ", NumberProblem(t.text, e, limit)));
  return absl::OkStatus();
}

absl::Status ExpectWord(Lexer* lx, absl::string_view word) {
  Token t;
  if (!lx->Next(&t)) return ErrorAt(lx->line(), absl::StrCat("file ends where '", word, "' was expected"));
  if (t.text != word) return ErrorAt(t.line, absl::StrCat("expected '", word, "', got ", Quote(t.text)));
  return absl::OkStatus();
}

absl::StatusOr<Channel> ParseChannel(const Token& t) {
  static const std::pair<const char*, Channel> kNames[] = {
      {"Xposition", Channel::kXposition}, {"Yposition", Channel::kYposition},
      {"Zposition", Channel::kZposition}, {"Xrotation", Channel::kXrotation},
      {"Yrotation", Channel::kYrotation}, {"Zrotation", Channel::kZrotation}};
  for (const auto& [name, ch] : kNames)
    if (t.text == name) return ch;
  return ErrorAt(t.line, absl::StrCat("unknown channel name ", Quote(t.text)));
}

const char* ChannelName(Channel c) {
  switch (c) {
    case Channel::kXposition: return "Xposition";
    case Channel::kYposition: return "Yposition";
    case Channel::kZposition: return "Zposition";
    case Channel::kXrotation: return "Xrotation";
    case Channel::kYrotation: return "Yrotation";
    case Channel::kZrotation: return "Zrotation";
  }
  return "?";
}

// Parses "{ OFFSET .. CHANNELS .. (JOINT ..| End Site ..)* }" after a joint's name.
absl::Status ParseJointBody(Lexer* lx, int open_line, Skeleton* sk, int self, int depth,
                            const BvhLimits& limits) {
  if (depth > limits.max_joints) return ErrorAt(open_line, "hierarchy nested too deeply");
  RETURN_IF_ERROR(ExpectWord(lx, "{"));
  bool saw_offset = false, saw_channels = false;
  Token t;
  while (true) {
    if (!lx->Next(&t))
      return ErrorAt(lx->line(), absl::StrCat("file ends inside joint ", Quote(sk->joints[self].name),
                                             " (unbalanced braces: '{' opened on line ", open_line, ")"));
    if (t.text == "}") break;
    if (t.text == "OFFSET") {
      Vec3& o = sk->joints[self].offset;
      RETURN_IF_ERROR(ExpectNumber(lx, &o.x, "OFFSET x", limits.max_abs_value));
      RETURN_IF_ERROR(ExpectNumber(lx, &o.y, "OFFSET y", limits.max_abs_value));
      RETURN_IF_ERROR(ExpectNumber(lx, &o.z, "OFFSET z", limits.max_abs_value));
      saw_offset = true;
    } else if (t.text == "CHANNELS") {
      if (saw_channels) return ErrorAt(t.line, "second CHANNELS line in one joint");
      double n;
      RETURN_IF_ERROR(ExpectNumber(lx, &n, "the channel count", 1e15));
      if (n != std::floor(n) || n < 0 || n > 6)
        return ErrorAt(t.line, absl::StrCat("channel count must be 0 to 6, got ", n));
      for (int i = 0; i < static_cast<int>(n); ++i) {
        Token c;
        if (!lx->Next(&c)) return ErrorAt(lx->line(), "file ends inside CHANNELS");
        ASSIGN_OR_RETURN(Channel ch, ParseChannel(c));
        for (Channel prev : sk->joints[self].channels)
          if (prev == ch) return ErrorAt(c.line, absl::StrCat("channel ", Quote(c.text), " listed twice"));
        sk->joints[self].channels.push_back(ch);
      }
      saw_channels = true;
    } else if (t.text == "JOINT") {
      Token name;
      if (!lx->NextName(&name)) return ErrorAt(lx->line(), "file ends after JOINT");
      if (sk->NumJoints() >= limits.max_joints)
        return ErrorAt(t.line, absl::StrCat("more than ", limits.max_joints, " joints"));
      if (sk->Find(name.text) >= 0)
        return ErrorAt(name.line, absl::StrCat("duplicate joint name ", Quote(name.text)));
      Joint j;
      j.name = std::string(name.text);
      j.parent = self;
      sk->joints.push_back(std::move(j));
      RETURN_IF_ERROR(ParseJointBody(lx, name.line, sk, sk->NumJoints() - 1, depth + 1, limits));
    } else if (t.text == "End") {
      const int line = t.line;
      RETURN_IF_ERROR(ExpectWord(lx, "Site"));
      RETURN_IF_ERROR(ExpectWord(lx, "{"));
      RETURN_IF_ERROR(ExpectWord(lx, "OFFSET"));
      Vec3& e = sk->joints[self].end_site;
      RETURN_IF_ERROR(ExpectNumber(lx, &e.x, "End Site x", limits.max_abs_value));
      RETURN_IF_ERROR(ExpectNumber(lx, &e.y, "End Site y", limits.max_abs_value));
      RETURN_IF_ERROR(ExpectNumber(lx, &e.z, "End Site z", limits.max_abs_value));
      if (!lx->Next(&t) || t.text != "}")
        return ErrorAt(lx->line(), absl::StrCat("End Site opened on line ", line, " is not closed with '}'"));
      if (sk->joints[self].has_end_site) return ErrorAt(line, "second End Site in one joint");
      sk->joints[self].has_end_site = true;
    } else if (t.text == "MOTION") {
      return ErrorAt(t.line, absl::StrCat("'MOTION' inside joint ", Quote(sk->joints[self].name),
                                          " (unbalanced braces: the joint that starts on line ",
                                          open_line, " is not closed)"));
    } else if (t.text == "{") {
      return ErrorAt(t.line, "unexpected '{' (unbalanced braces)");
    } else {
      return ErrorAt(t.line, absl::StrCat("unexpected ", Quote(t.text), " in joint ", Quote(sk->joints[self].name)));
    }
  }
  if (!saw_offset) return ErrorAt(t.line, absl::StrCat("joint ", Quote(sk->joints[self].name), " has no OFFSET"));
  return absl::OkStatus();
}

void SetPose(const Joint& joint, const double* v, Vec3* t, Quat* r) {
  *t = joint.offset;
  const EulerOrder order = joint.RotationOrder();
  double angle[3] = {0, 0, 0};  // by position in `order`
  for (size_t c = 0; c < joint.channels.size(); ++c) {
    switch (joint.channels[c]) {
      case Channel::kXposition: t->x = v[c]; break;
      case Channel::kYposition: t->y = v[c]; break;
      case Channel::kZposition: t->z = v[c]; break;
      default: {
        const int axis = joint.channels[c] == Channel::kXrotation ? 0
                         : joint.channels[c] == Channel::kYrotation ? 1 : 2;
        for (int k = 0; k < 3; ++k)
          if (order[k] == axis) angle[k] = v[c];
      }
    }
  }
  *r = FromEulerDegrees(order, {angle[0], angle[1], angle[2]});
}

}  // namespace

absl::StatusOr<BvhClip> ParseBvh(absl::string_view text, const BvhLimits& limits) {
  if (text.size() > limits.max_bytes)
    return absl::InvalidArgumentError(
        absl::StrCat("BVH is ", text.size(), " bytes; the limit is ", limits.max_bytes));
  // Editors on Windows write a UTF-8 byte order mark; it is no part of the first keyword.
  if (absl::StartsWith(text, "\xEF\xBB\xBF")) text.remove_prefix(3);
  Lexer lx(text);
  BvhClip clip;
  Skeleton& sk = clip.skeleton;
  Token t;
  if (!lx.Next(&t)) return ErrorAt(1, "empty file (expected 'HIERARCHY')");
  if (t.text != "HIERARCHY") return ErrorAt(t.line, absl::StrCat("expected 'HIERARCHY', got ", Quote(t.text)));
  if (!lx.Next(&t) || t.text != "ROOT") return ErrorAt(lx.line(), "expected 'ROOT' after HIERARCHY");
  Token name;
  if (!lx.NextName(&name)) return ErrorAt(lx.line(), "file ends after ROOT");
  Joint root;
  root.name = std::string(name.text);
  sk.joints.push_back(std::move(root));
  RETURN_IF_ERROR(ParseJointBody(&lx, name.line, &sk, 0, 0, limits));

  if (!lx.Next(&t)) return ErrorAt(lx.line(), "file ends before MOTION (truncated file)");
  if (t.text == "}") return ErrorAt(t.line, "unexpected '}' (unbalanced braces)");
  if (t.text == "ROOT") return ErrorAt(t.line, "more than one ROOT is not supported");
  if (t.text != "MOTION") return ErrorAt(t.line, absl::StrCat("expected 'MOTION', got ", Quote(t.text)));
  RETURN_IF_ERROR(ExpectWord(&lx, "Frames:"));
  double frames_claim;
  RETURN_IF_ERROR(ExpectNumber(&lx, &frames_claim, "Frames", 1e15));
  const int frames_line = lx.line();
  if (frames_claim < 0 || frames_claim != std::floor(frames_claim))
    return ErrorAt(frames_line, absl::StrCat("Frames must be a non-negative integer, got ", frames_claim));
  if (frames_claim > limits.max_frames)
    return ErrorAt(frames_line, absl::StrFormat("Frames: %.0f exceeds the limit of %d", frames_claim, limits.max_frames));
  RETURN_IF_ERROR(ExpectWord(&lx, "Frame"));
  RETURN_IF_ERROR(ExpectWord(&lx, "Time:"));
  double frame_time;
  RETURN_IF_ERROR(ExpectNumber(&lx, &frame_time, "Frame Time", 1e15));
  if (!(frame_time > 0) || frame_time > 10)
    return ErrorAt(lx.line(), absl::StrCat("Frame Time must be in (0, 10] seconds, got ", frame_time));
  lx.FinishLine();

  const int expected = static_cast<int>(frames_claim);
  const int nch = sk.NumChannels();
  // Memory grows with the lines actually read, never with the header's frame count.
  std::vector<double> values;
  std::vector<double> row(nch);
  std::vector<std::pair<int, Channel>> channel_of;  // value index -> joint, channel, for messages
  for (int j = 0; j < sk.NumJoints(); ++j)
    for (Channel c : sk.joints[j].channels) channel_of.emplace_back(j, c);
  int frames = 0;
  absl::string_view line;
  int line_no = 0;
  while (lx.NextLine(&line, &line_no)) {
    Lexer fields(line);
    Token f;
    int n = 0;
    bool any = false;
    while (fields.Next(&f)) {
      any = true;
      if (n >= nch)
        return ErrorAt(line_no, absl::StrCat("frame ", frames, " has more than the ", nch, " values the hierarchy declares"));
      double v;
      if (const NumberError e = ParseBounded(f.text, limits.max_abs_value, &v); e != NumberError::kNone) {
        const auto [joint, channel] = channel_of[n];
        return ErrorAt(line_no, absl::StrCat("frame ", frames, ", value ", n + 1, " (", Quote(sk.joints[joint].name),
                                             " ", ChannelName(channel), ") ",
                                             NumberProblem(f.text, e, limits.max_abs_value)));
      }
      row[n++] = v;
    }
    if (!any) continue;  // blank lines (e.g. a trailing newline) are harmless
    if (n != nch)
      return ErrorAt(line_no, absl::StrCat("frame ", frames, " has ", n, " values; the hierarchy declares ", nch));
    if (frames >= expected)
      return ErrorAt(line_no, absl::StrCat("more frame lines than the ", expected, " declared in 'Frames:'"));
    values.insert(values.end(), row.begin(), row.end());
    ++frames;
  }
  if (frames != expected)
    return ErrorAt(line_no > 0 ? line_no : frames_line,
                   absl::StrCat("'Frames: ", expected, "' but the file holds ", frames,
                                " frame lines (truncated file?)"));

  Motion& m = clip.motion;
  m.frame_time = frame_time;
  m.Resize(frames, sk.NumJoints());
  for (int fr = 0; fr < frames; ++fr) {
    const double* v = values.data() + static_cast<size_t>(fr) * nch;
    for (int j = 0; j < sk.NumJoints(); ++j) {
      SetPose(sk.joints[j], v, &m.T(fr, j), &m.R(fr, j));
      v += sk.joints[j].channels.size();
    }
  }
  return clip;
}

absl::StatusOr<BvhClip> ReadBvhFile(const std::string& path, const BvhLimits& limits) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat(path, ": cannot open file"));
  in.seekg(0, std::ios::end);
  const std::streamoff size = in.tellg();
  if (size < 0) return absl::InvalidArgumentError(absl::StrCat(path, ": cannot read file"));
  if (static_cast<size_t>(size) > limits.max_bytes)
    return absl::InvalidArgumentError(
        absl::StrCat(path, ": ", size, " bytes exceeds the BVH limit of ", limits.max_bytes));
  in.seekg(0);
  std::string text(static_cast<size_t>(size), '\0');
  in.read(text.data(), size);
  absl::StatusOr<BvhClip> clip = ParseBvh(text, limits);
  if (!clip.ok()) return absl::Status(clip.status().code(), absl::StrCat(path, ": ", clip.status().message()));
  return clip;
}

namespace {
void WriteJoint(const Skeleton& sk, int j, int depth, std::ostringstream* out) {
  const std::string ind(depth, '\t');
  const Joint& joint = sk.joints[j];
  *out << ind << (joint.parent < 0 ? "ROOT " : "JOINT ") << joint.name << "\n" << ind << "{\n";
  *out << absl::StrFormat("%s\tOFFSET %.6f %.6f %.6f\n", ind, joint.offset.x, joint.offset.y, joint.offset.z);
  *out << ind << "\tCHANNELS " << joint.channels.size();
  for (Channel c : joint.channels) *out << " " << ChannelName(c);
  *out << "\n";
  for (int c = j + 1; c < sk.NumJoints(); ++c)
    if (sk.joints[c].parent == j) WriteJoint(sk, c, depth + 1, out);
  if (joint.has_end_site) {
    *out << ind << "\tEnd Site\n" << ind << "\t{\n";
    *out << absl::StrFormat("%s\t\tOFFSET %.6f %.6f %.6f\n", ind, joint.end_site.x, joint.end_site.y,
                            joint.end_site.z);
    *out << ind << "\t}\n";
  }
  *out << ind << "}\n";
}
}  // namespace

std::string WriteBvhHierarchy(const Skeleton& skeleton) {
  std::ostringstream out;
  out << "HIERARCHY\n";
  if (skeleton.NumJoints() > 0) WriteJoint(skeleton, 0, 0, &out);
  return out.str();
}

std::string WriteBvh(const BvhClip& clip) {
  const Skeleton& sk = clip.skeleton;
  const Motion& m = clip.motion;
  std::string text = WriteBvhHierarchy(sk);
  absl::StrAppendFormat(&text, "MOTION\nFrames: %d\nFrame Time: %.7f\n", m.num_frames, m.frame_time);
  std::string line;
  for (int f = 0; f < m.num_frames; ++f) {
    line.clear();
    for (int j = 0; j < sk.NumJoints(); ++j) {
      const Joint& joint = sk.joints[j];
      const EulerOrder order = joint.RotationOrder();
      const Vec3 e = ToEulerDegrees(order, m.R(f, j));
      const double angles[3] = {e.x, e.y, e.z};
      const Vec3& t = m.T(f, j);
      for (Channel c : joint.channels) {
        double v = 0;
        switch (c) {
          case Channel::kXposition: v = t.x; break;
          case Channel::kYposition: v = t.y; break;
          case Channel::kZposition: v = t.z; break;
          default: {
            const int axis = c == Channel::kXrotation ? 0 : c == Channel::kYrotation ? 1 : 2;
            for (int k = 0; k < 3; ++k)
              if (order[k] == axis) v = angles[k];
          }
        }
        if (std::abs(v) < 5e-7) v = 0;  // avoid printing "-0.000000"
        absl::StrAppendFormat(&line, line.empty() ? "%.6f" : " %.6f", v);
      }
    }
    text += line;
    text += '\n';
  }
  return text;
}

absl::Status WriteBvhFile(const std::string& path, const BvhClip& clip) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) return absl::PermissionDeniedError(absl::StrCat(path, ": cannot open for writing"));
  const std::string text = WriteBvh(clip);
  out.write(text.data(), static_cast<std::streamsize>(text.size()));
  out.close();
  if (!out) return absl::DataLossError(absl::StrCat(path, ": write failed"));
  return absl::OkStatus();
}

}  // namespace walkgen
