#include "formats/motion_json.h"

#include <cmath>
#include <exception>
#include <set>

#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"
#include "base/text.h"

namespace walkgen::formats {
namespace {

using nlohmann::json;

absl::Status Bad(absl::string_view where, absl::string_view what) {
  return absl::InvalidArgumentError(absl::StrCat(where, ": ", what));
}

absl::StatusOr<double> Number(const json& v, absl::string_view where, double max_abs) {
  if (!v.is_number()) return Bad(where, "not a number");
  const double d = v.get<double>();
  if (!std::isfinite(d) || std::abs(d) > max_abs) return Bad(where, absl::StrCat("out of range (|v| <= ", max_abs, ")"));
  return d;
}

absl::StatusOr<Vec3> Vector(const json& v, absl::string_view where, double max_abs) {
  if (!v.is_array() || v.size() != 3) return Bad(where, "expected [x, y, z]");
  Vec3 out;
  double* dst[3] = {&out.x, &out.y, &out.z};
  for (int i = 0; i < 3; ++i) {
    absl::StatusOr<double> d = Number(v[i], where, max_abs);
    if (!d.ok()) return d.status();
    *dst[i] = *d;
  }
  return out;
}

}  // namespace

absl::StatusOr<MotionWithContacts> ParseMotionJson(absl::string_view text, const BvhLimits& limits) {
  if (text.size() > limits.max_bytes) return Bad("json", absl::StrCat(text.size(), " bytes; at most ", limits.max_bytes));
  json doc;
  try {
    doc = json::parse(text.begin(), text.end());
  } catch (const json::parse_error& e) {
    return Bad("json", absl::StrCat("not valid JSON (byte ", e.byte, ")"));
  }
  if (!doc.is_object()) return Bad("json", "not a JSON object");
  if (!doc.contains("format") || doc["format"] != "walkgen.motion.v1")
    return Bad("format", "expected \"walkgen.motion.v1\" (a file written by walkgen synth -o FILE.json)");
  const double max = limits.max_abs_value;
  MotionWithContacts out;
  absl::StatusOr<double> fps = doc.contains("fps") ? Number(doc["fps"], "fps", 1e4) : Bad("fps", "missing");
  if (!fps.ok()) return fps.status();
  if (!(*fps > 0)) return Bad("fps", "must be positive");

  const json& joints = doc.contains("skeleton") ? doc["skeleton"] : json();
  if (!joints.is_array() || joints.empty()) return Bad("skeleton", "missing or empty");
  if (static_cast<int>(joints.size()) > limits.max_joints)
    return Bad("skeleton", absl::StrCat(joints.size(), " joints; at most ", limits.max_joints));
  Skeleton& sk = out.clip.skeleton;
  std::set<std::string> names;
  for (size_t j = 0; j < joints.size(); ++j) {
    const std::string where = absl::StrCat("skeleton[", j, "]");
    const json& in = joints[j];
    if (!in.is_object() || !in.contains("name") || !in["name"].is_string() || !in.contains("parent") ||
        !in["parent"].is_number_integer() || !in.contains("offset"))
      return Bad(where, "expected {\"name\", \"parent\", \"offset\"}");
    Joint joint;
    joint.name = in["name"].get<std::string>();
    if (joint.name.empty() || !names.insert(joint.name).second)
      return Bad(where, absl::StrCat("empty or repeated name ", Quote(joint.name)));
    joint.parent = in["parent"].get<int>();
    if (joint.parent >= static_cast<int>(j) || joint.parent < -1 || (j == 0) != (joint.parent == -1))
      return Bad(where, absl::StrCat("parent ", joint.parent, " (only joint 0 is the root; parents precede children)"));
    absl::StatusOr<Vec3> offset = Vector(in["offset"], absl::StrCat(where, ".offset"), max);
    if (!offset.ok()) return offset.status();
    joint.offset = *offset;
    sk.joints.push_back(std::move(joint));
  }
  SetPoseChannelsAndEndSites(&sk);

  const json& frames = doc.contains("frames_data") ? doc["frames_data"] : json();
  if (!frames.is_array() || frames.empty()) return Bad("frames_data", "missing or empty: the motion has no frames");
  if (static_cast<int>(frames.size()) > limits.max_frames)
    return Bad("frames_data", absl::StrCat(frames.size(), " frames; at most ", limits.max_frames));
  const int n = sk.NumJoints();
  const int hips = sk.Find("Hips");
  const int root = hips >= 0 ? hips : 0;
  // As in client/pose_io.cc: joints above the root stay at identity, so the root's local
  // translation is its global position less their offsets.
  Vec3 above;
  for (int j = sk.joints[root].parent; j >= 0; j = sk.joints[j].parent) above = above + sk.joints[j].offset;
  Motion& m = out.clip.motion;
  m.frame_time = 1.0 / *fps;
  m.Resize(static_cast<int>(frames.size()), n);
  const bool contacts = frames[0].is_object() && frames[0].contains("foot_contacts");
  if (contacts) out.contacts.resize(frames.size() * 4);
  for (int f = 0; f < m.num_frames; ++f) {
    const std::string where = absl::StrCat("frames_data[", f, "]");
    const json& fr = frames[f];
    if (!fr.is_object() || !fr.contains("root_position") || !fr.contains("rotations"))
      return Bad(where, "expected {\"root_position\", \"rotations\", ...}");
    absl::StatusOr<Vec3> rp = Vector(fr["root_position"], absl::StrCat(where, ".root_position"), max);
    if (!rp.ok()) return rp.status();
    const json& rots = fr["rotations"];
    if (!rots.is_array() || static_cast<int>(rots.size()) != n)
      return Bad(absl::StrCat(where, ".rotations"), absl::StrCat("expected ", n, " [w, x, y, z] (one per joint)"));
    for (int j = 0; j < n; ++j) {
      const std::string rwhere = absl::StrCat(where, ".rotations[", j, "]");
      if (!rots[j].is_array() || rots[j].size() != 4) return Bad(rwhere, "expected [w, x, y, z]");
      double q[4];
      for (int k = 0; k < 4; ++k) {
        absl::StatusOr<double> d = Number(rots[j][k], rwhere, 1e3);
        if (!d.ok()) return d.status();
        q[k] = *d;
      }
      const Quat r{q[0], q[1], q[2], q[3]};
      if (std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]) < 1e-6) return Bad(rwhere, "all zero");
      m.R(f, j) = r.Normalized();
      m.T(f, j) = sk.joints[j].offset;
    }
    m.T(f, root) = *rp - above;
    if (contacts) {
      const json& c = fr.contains("foot_contacts") ? fr["foot_contacts"] : json();
      if (!c.is_array() || c.size() != 4)
        return Bad(absl::StrCat(where, ".foot_contacts"), "expected 4 numbers, as in frame 0");
      for (int k = 0; k < 4; ++k) {
        absl::StatusOr<double> d = Number(c[k], absl::StrCat(where, ".foot_contacts"), 1e3);
        if (!d.ok()) return d.status();
        out.contacts[static_cast<size_t>(f) * 4 + k] = static_cast<float>(*d);
      }
    }
  }
  return out;
}

}  // namespace walkgen::formats
