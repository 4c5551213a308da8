#include "motion/features.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"
#include "base/text.h"

namespace walkgen {

absl::StatusOr<FeatureSpec> FeatureSpec::ForSkeleton(const Skeleton& sk) {
  FeatureSpec s;
  auto need = [&](const char* name, int* out) -> absl::Status {
    *out = sk.Find(name);
    if (*out < 0)
      return absl::InvalidArgumentError(
          absl::StrCat("skeleton has no joint '", name, "' (the model uses the Bandai-Namco skeleton)"));
    return absl::OkStatus();
  };
  absl::Status st;
  if (!(st = need("Hips", &s.root)).ok()) return st;
  if (!(st = need("UpperLeg_L", &s.left_hip)).ok()) return st;
  if (!(st = need("UpperLeg_R", &s.right_hip)).ok()) return st;
  const char* feet[4] = {"Foot_L", "Toes_L", "Foot_R", "Toes_R"};
  for (int i = 0; i < 4; ++i)
    if (!(st = need(feet[i], &s.contact_joints[i])).ok()) return st;
  for (int j = 0; j < sk.NumJoints(); ++j)
    if (sk.IsAncestor(s.root, j)) s.body.push_back(j);
  return s;
}

double HeadingYaw(const Vec3& l, const Vec3& r) {
  const Vec3 across = l - r;
  const Vec3 fwd = across.Cross({0, 1, 0});
  return std::atan2(fwd.x, fwd.z);
}

namespace {

// Global root position and heading for every frame.
void RootTrack(const FeatureSpec& spec, const Skeleton& sk, const Motion& m, std::vector<Vec3>* pos,
               std::vector<double>* yaw, std::vector<Quat>* root_rot) {
  GlobalPose pose;
  pos->resize(m.num_frames);
  yaw->resize(m.num_frames);
  root_rot->resize(m.num_frames);
  for (int f = 0; f < m.num_frames; ++f) {
    ForwardKinematics(sk, m, f, &pose);
    (*pos)[f] = pose.positions[spec.root];
    (*root_rot)[f] = pose.rotations[spec.root];
    (*yaw)[f] = HeadingYaw(pose.positions[spec.left_hip], pose.positions[spec.right_hip]);
  }
}

}  // namespace

Features Retimed(const Features& in, int frames) {
  Features out;
  out.num_frames = frames;
  out.dim = in.dim;
  out.data.assign(static_cast<size_t>(frames) * in.dim, 0.0f);
  if (in.num_frames <= 0 || frames <= 0) return out;
  // Input frames per output frame: each output frame covers `r` input frames of motion.
  const double r = static_cast<double>(in.num_frames) / frames;
  for (int f = 0; f < frames; ++f) {
    // Frame centres map onto frame centres, so the whole clip maps onto the whole clip.
    const double u = std::clamp((f + 0.5) * r - 0.5, 0.0, static_cast<double>(in.num_frames - 1));
    const int i = std::min(static_cast<int>(u), in.num_frames - 1);
    const int j = std::min(i + 1, in.num_frames - 1);
    const float w = static_cast<float>(u - i);
    const float* a = in.Row(i);
    const float* b = in.Row(j);
    float* o = out.Row(f);
    for (int d = 0; d < in.dim; ++d) o[d] = a[d] + (b[d] - a[d]) * w;
    for (int d = 1; d <= 3; ++d) o[d] = static_cast<float>(o[d] * r);  // per-frame root motion
  }
  return out;
}

RootStart InitialRoot(const FeatureSpec& spec, const Skeleton& sk, const Motion& m) {
  GlobalPose pose;
  ForwardKinematics(sk, m, 0, &pose);
  return {pose.positions[spec.root], HeadingYaw(pose.positions[spec.left_hip], pose.positions[spec.right_hip])};
}

std::vector<float> ContactLabels(const FeatureSpec& spec, const Skeleton& sk, const Motion& m) {
  const int n = m.num_frames;
  std::vector<float> out(static_cast<size_t>(n) * 4, 0.f);
  if (n < 2) return out;
  const std::vector<Vec3> p = JointPositions(sk, m);
  const int J = sk.NumJoints();
  for (int f = 0; f < n; ++f) {
    const int a = f + 1 < n ? f : f - 1;  // forward difference, backward at the end
    for (int c = 0; c < 4; ++c) {
      const int j = spec.contact_joints[c];
      const Vec3& p0 = p[static_cast<size_t>(a) * J + j];
      const Vec3& p1 = p[static_cast<size_t>(a + 1) * J + j];
      const double speed = std::hypot(p1.x - p0.x, p1.z - p0.z);
      const double h = p[static_cast<size_t>(f) * J + j].y;
      const double hmax = (c % 2 == 0) ? spec.contact.heel_height : spec.contact.toe_height;
      out[static_cast<size_t>(f) * 4 + c] = (h < hmax && speed < spec.contact.max_speed) ? 1.f : 0.f;
    }
  }
  return out;
}

absl::StatusOr<Features> Encode(const FeatureSpec& spec, const Skeleton& sk, const Motion& m) {
  if (m.num_frames < 2) return absl::InvalidArgumentError("a motion needs at least 2 frames to encode");
  if (m.num_joints != sk.NumJoints())
    return absl::InvalidArgumentError(absl::StrCat("motion has ", m.num_joints, " joints, skeleton ", sk.NumJoints()));
  const int n = m.num_frames;
  std::vector<Vec3> pos;
  std::vector<double> yaw;
  std::vector<Quat> root_rot;
  RootTrack(spec, sk, m, &pos, &yaw, &root_rot);
  const std::vector<float> contacts = ContactLabels(spec, sk, m);

  Features out;
  out.num_frames = n;
  out.dim = spec.Dim();
  out.data.assign(static_cast<size_t>(n) * out.dim, 0.f);
  for (int f = 0; f < n; ++f) {
    float* row = out.Row(f);
    const int a = f + 1 < n ? f : f - 1;
    const Quat inv_heading = YawQuat(yaw[a]).Conjugate();
    const Vec3 v = inv_heading.Rotate(pos[a + 1] - pos[a]);
    row[0] = static_cast<float>(pos[f].y);
    row[1] = static_cast<float>(v.x);
    row[2] = static_cast<float>(v.z);
    row[3] = static_cast<float>(WrapAngle(yaw[a + 1] - yaw[a]));
    float* rot = row + spec.RotationOffset();
    for (size_t b = 0; b < spec.body.size(); ++b) {
      const int j = spec.body[b];
      const Quat q = (j == spec.root) ? YawQuat(yaw[f]).Conjugate() * root_rot[f] : m.R(f, j);
      const std::array<double, 6> six = ToSixD(q);
      for (int k = 0; k < 6; ++k) rot[6 * b + k] = static_cast<float>(six[k]);
    }
    std::copy_n(&contacts[static_cast<size_t>(f) * 4], 4, row + spec.ContactOffset());
  }
  // Finite doubles can still overflow a float, or produce inf - inf on the way; nothing
  // non-finite may reach the model (issue 10), so name the first such feature.
  for (size_t i = 0; i < out.data.size(); ++i)
    if (!std::isfinite(out.data[i]))
      return absl::InvalidArgumentError(absl::StrCat("frame ", i / out.dim, ": feature ", i % out.dim, " (",
                                                     FeatureName(spec, sk, static_cast<int>(i % out.dim)),
                                                     ") is not a finite 32-bit number; are the input's values in range?"));
  return out;
}

std::string FeatureName(const FeatureSpec& spec, const Skeleton& sk, int index) {
  if (index == 0) return "root height";
  if (index == 1 || index == 2) return "root velocity";
  if (index == 3) return "heading change";
  if (index >= spec.RotationOffset() && index < spec.ContactOffset()) {
    const int b = (index - spec.RotationOffset()) / 6;
    return absl::StrCat("rotation of ", Quote(sk.joints[spec.body[b]].name));
  }
  if (index >= spec.ContactOffset() && index < spec.Dim()) return "foot contact";
  return "out of range";
}

absl::Status CheckFinite(const Skeleton& sk, const Motion& m) {
  for (int f = 0; f < m.num_frames; ++f)
    for (int j = 0; j < m.num_joints; ++j) {
      const Vec3& t = m.T(f, j);
      const Quat& r = m.R(f, j);
      const bool ok = std::isfinite(t.x) && std::isfinite(t.y) && std::isfinite(t.z) && std::isfinite(r.w) &&
                      std::isfinite(r.x) && std::isfinite(r.y) && std::isfinite(r.z);
      if (!ok)
        return absl::InvalidArgumentError(absl::StrCat("frame ", f, ", joint ",
                                                       Quote(j < sk.NumJoints() ? sk.joints[j].name : "?"),
                                                       ": non-finite translation or rotation"));
    }
  return absl::OkStatus();
}

Motion Decode(const FeatureSpec& spec, const Skeleton& sk, const Features& feat, const RootStart& start,
              double frame_time) {
  Motion m;
  m.frame_time = frame_time;
  m.Resize(feat.num_frames, sk.NumJoints());
  // Translation of the root's parent chain, which is static (identity rotations).
  Vec3 above;
  for (int j = sk.joints[spec.root].parent; j >= 0; j = sk.joints[j].parent) above = above + sk.joints[j].offset;

  Vec3 p = start.position;
  double yaw = start.yaw;
  double six[6];
  for (int f = 0; f < feat.num_frames; ++f) {
    const float* row = feat.Row(f);
    for (int j = 0; j < sk.NumJoints(); ++j) m.T(f, j) = sk.joints[j].offset;
    m.T(f, spec.root) = Vec3{p.x, static_cast<double>(row[0]), p.z} - above;
    const float* rot = row + spec.RotationOffset();
    for (size_t b = 0; b < spec.body.size(); ++b) {
      for (int k = 0; k < 6; ++k) six[k] = rot[6 * b + k];
      const Quat q = FromSixD(six);
      const int j = spec.body[b];
      m.R(f, j) = (j == spec.root) ? YawQuat(yaw) * q : q;
    }
    const Vec3 v = YawQuat(yaw).Rotate({row[1], 0.0, row[2]});
    p = p + v;
    yaw = WrapAngle(yaw + row[3]);
  }
  return m;
}

double MaxBodyJointError(const FeatureSpec& spec, const Skeleton& sk, const Motion& a, const Motion& b) {
  const std::vector<Vec3> pa = JointPositions(sk, a);
  const std::vector<Vec3> pb = JointPositions(sk, b);
  const int J = sk.NumJoints();
  const int frames = std::min(a.num_frames, b.num_frames);
  double worst = 0;
  for (int f = 0; f < frames; ++f)
    for (int j : spec.body)
      worst = std::max(worst, (pa[static_cast<size_t>(f) * J + j] - pb[static_cast<size_t>(f) * J + j]).Norm());
  return worst;
}

NormStats NormStats::Compute(const std::vector<const Features*>& clips) {
  NormStats s;
  if (clips.empty()) return s;
  const int d = clips[0]->dim;
  std::vector<double> sum(d, 0.0), sq(d, 0.0);
  double count = 0;
  for (const Features* c : clips) {
    for (int f = 0; f < c->num_frames; ++f) {
      const float* row = c->Row(f);
      for (int k = 0; k < d; ++k) {
        sum[k] += row[k];
        sq[k] += static_cast<double>(row[k]) * row[k];
      }
    }
    count += c->num_frames;
  }
  s.mean.resize(d);
  s.std.resize(d);
  for (int k = 0; k < d; ++k) {
    const double mu = sum[k] / count;
    const double var = std::max(0.0, sq[k] / count - mu * mu);
    s.mean[k] = static_cast<float>(mu);
    // A floor keeps constant features (e.g. a locked joint axis) from exploding.
    s.std[k] = static_cast<float>(std::max(std::sqrt(var), 1e-2));
  }
  return s;
}

void NormStats::Normalize(Features* f) const {
  for (int i = 0; i < f->num_frames; ++i) {
    float* row = f->Row(i);
    for (int k = 0; k < f->dim; ++k) row[k] = (row[k] - mean[k]) / std[k];
  }
}

void NormStats::Denormalize(Features* f) const {
  for (int i = 0; i < f->num_frames; ++i) {
    float* row = f->Row(i);
    for (int k = 0; k < f->dim; ++k) row[k] = row[k] * std[k] + mean[k];
  }
}

}  // namespace walkgen
