#include "client/steer.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "base/text.h"

namespace walkgen {
namespace {

bool ParseFloats(absl::string_view text, std::vector<float>* out) {
  out->clear();
  for (absl::string_view part : absl::StrSplit(text, ',')) {
    double v;
    if (!absl::SimpleAtod(absl::StripAsciiWhitespace(part), &v) || !std::isfinite(v)) return false;
    out->push_back(static_cast<float>(v));
  }
  return true;
}

}  // namespace

void ContinueFrom(const google::protobuf::RepeatedPtrField<v1::Pose>& played, int frames,
                  v1::SynthesizeRequest* request) {
  request->clear_history();
  const int n = std::min(frames, played.size());
  for (int f = played.size() - n; f < played.size(); ++f) {
    v1::Pose* p = request->add_history();
    *p->mutable_root_position() = played[f].root_position();
    *p->mutable_local_rotations() = played[f].local_rotations();
  }
}

absl::Status HistoryFromMotion(const ClientMotion& motion, const Skeleton& catalog_skeleton, int frames,
                               v1::SynthesizeRequest* request) {
  const Skeleton& sk = motion.clip.skeleton;
  const Motion& m = motion.clip.motion;
  if (sk.NumJoints() != catalog_skeleton.NumJoints())
    return absl::InvalidArgumentError(absl::StrCat("the motion has ", sk.NumJoints(),
                                                   " joints; the server's skeleton has ", catalog_skeleton.NumJoints()));
  for (int j = 0; j < sk.NumJoints(); ++j)
    if (sk.joints[j].name != catalog_skeleton.joints[j].name)
      return absl::InvalidArgumentError(absl::StrCat("joint ", j, " is ", Quote(sk.joints[j].name),
                                                     "; the server's skeleton has '", catalog_skeleton.joints[j].name,
                                                     "' there"));
  if (m.num_frames < 2) return absl::InvalidArgumentError("the motion needs at least 2 frames to continue");
  request->clear_history();
  const int root = RootJoint(sk);
  const int n = std::min(frames, m.num_frames);
  GlobalPose pose;
  for (int f = m.num_frames - n; f < m.num_frames; ++f) {
    ForwardKinematics(sk, m, f, &pose);
    v1::Pose* p = request->add_history();
    p->mutable_root_position()->set_x(static_cast<float>(pose.positions[root].x));
    p->mutable_root_position()->set_y(static_cast<float>(pose.positions[root].y));
    p->mutable_root_position()->set_z(static_cast<float>(pose.positions[root].z));
    for (int j = 0; j < sk.NumJoints(); ++j) {
      const Quat& q = m.R(f, j);
      v1::Quaternion* r = p->add_local_rotations();
      r->set_w(static_cast<float>(q.w));
      r->set_x(static_cast<float>(q.x));
      r->set_y(static_cast<float>(q.y));
      r->set_z(static_cast<float>(q.z));
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<v1::Path> ParsePath(absl::string_view text) {
  v1::Path path;
  std::vector<float> xz;
  for (absl::string_view point : absl::StrSplit(text, absl::ByAnyChar(" ;"), absl::SkipWhitespace())) {
    absl::string_view coords = point;
    int frame = -1;
    if (const size_t at = point.find('@'); at != absl::string_view::npos) {
      coords = point.substr(0, at);
      if (!absl::SimpleAtoi(point.substr(at + 1), &frame) || frame < 0)
        return absl::InvalidArgumentError(absl::StrCat("path: ", Quote(point), ": the frame after @ must be >= 0"));
    }
    if (!ParseFloats(coords, &xz) || xz.size() != 2)
      return absl::InvalidArgumentError(absl::StrCat("path: ", Quote(point), " is not X,Z[@FRAME]"));
    v1::Waypoint* w = path.add_waypoints();
    w->set_x(xz[0]);
    w->set_z(xz[1]);
    if (frame >= 0) w->set_frame(static_cast<uint32_t>(frame));
  }
  if (path.waypoints().empty()) return absl::InvalidArgumentError("path: no waypoints (e.g. \"0,300 200,500\")");
  return path;
}

absl::StatusOr<v1::Placement> ParseStart(absl::string_view text) {
  std::vector<float> v;
  if (!ParseFloats(text, &v) || v.size() != 3)
    return absl::InvalidArgumentError(absl::StrCat("start: ", Quote(text), " is not X,Z,YAW (cm, cm, degrees)"));
  v1::Placement p;
  p.set_x(v[0]);
  p.set_z(v[1]);
  p.set_yaw(static_cast<float>(v[2] * M_PI / 180.0));
  return p;
}

absl::StatusOr<std::vector<v1::StyleWeight>> ParseStyleMix(absl::string_view text) {
  std::vector<v1::StyleWeight> mix;
  if (text.find('=') == absl::string_view::npos) return mix;
  for (absl::string_view part : absl::StrSplit(text, ',', absl::SkipWhitespace())) {
    const std::pair<absl::string_view, absl::string_view> kv = absl::StrSplit(part, absl::MaxSplits('=', 1));
    double w;
    if (kv.first.empty() || !absl::SimpleAtod(kv.second, &w) || !std::isfinite(w))
      return absl::InvalidArgumentError(absl::StrCat("style: ", Quote(part), " is not NAME=WEIGHT"));
    v1::StyleWeight sw;
    sw.set_style(std::string(absl::StripAsciiWhitespace(kv.first)));
    sw.set_weight(static_cast<float>(w));
    mix.push_back(sw);
  }
  return mix;
}

}  // namespace walkgen
