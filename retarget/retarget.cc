#include "retarget/retarget.h"

#include <algorithm>
#include <cmath>
#include <utility>

#include "absl/strings/str_cat.h"
#include "base/text.h"

namespace walkgen::retarget {
namespace {

Vec3 Normalized(const Vec3& v) {
  const double n = v.Norm();
  return n > 0 ? v * (1.0 / n) : Vec3{};
}

// The rotation whose columns are `primary`, `secondary` made orthogonal to it, and their
// cross product. `fallback` replaces a secondary parallel to the primary.
Quat Frame(const Vec3& primary, const Vec3& secondary, const Vec3& fallback) {
  const Vec3 x = Normalized(primary);
  Vec3 y = secondary - x * secondary.Dot(x);
  if (y.Norm() < 1e-6) y = fallback - x * fallback.Dot(x);
  if (y.Norm() < 1e-6) y = Vec3{x.y, -x.x, 0}.Norm() > 1e-6 ? Vec3{x.y, -x.x, 0} : Vec3{0, x.z, -x.y};
  y = Normalized(y);
  const Vec3 z = x.Cross(y);
  Mat3 m;
  for (int r = 0; r < 3; ++r) {
    const double xr[3] = {x.x, x.y, x.z}, yr[3] = {y.x, y.y, y.z}, zr[3] = {z.x, z.y, z.z};
    m[r] = {xr[r], yr[r], zr[r]};
  }
  return FromMatrix(m).Normalized();
}

// The smallest rotation taking unit `a` onto unit `b` (a half turn about any perpendicular
// axis when they are opposite).
Quat FromTo(const Vec3& a, const Vec3& b) {
  const double d = a.Dot(b);
  if (d < -1 + 1e-12) {
    Vec3 axis = a.Cross(Vec3{1, 0, 0});
    if (axis.Norm() < 1e-6) axis = a.Cross(Vec3{0, 0, 1});
    return Quat::AxisAngle(Normalized(axis), M_PI);
  }
  const Vec3 c = a.Cross(b);
  return Quat{1 + d, c.x, c.y, c.z}.Normalized();
}

bool SameJoints(const Skeleton& a, const Skeleton& b) {
  if (a.NumJoints() != b.NumJoints()) return false;
  for (int j = 0; j < a.NumJoints(); ++j)
    if (a.joints[j].name != b.joints[j].name || a.joints[j].parent != b.joints[j].parent) return false;
  return true;
}

enum class Axis { kLeft, kForward };

// Per model joint: the next joint along its bone, the rig's local axes (bones along +-X;
// the body's left is -Y in the Hips, +Z along the spine, +Y in the legs; forward is +Z in
// the left arm and -Z in the right, as the walk data's poses show to within ~20 degrees),
// and the T-pose direction of the bone.
struct Role {
  int joint;
  int next;  // -1: a leaf of the model
  Axis axis;
  Vec3 model_axis;  // the body axis in the joint's local frame
  Vec3 leaf_dir;    // the bone's local direction for a leaf
  Vec3 tpose_dir;   // the bone in the model's T-pose (world: left +X, up +Y, forward +Z)
};

std::vector<Role> ModelRoles(const ModelJoints& m, const Skeleton& model) {
  const Vec3 kUp{0, 1, 0}, kFwd{0, 0, 1};
  std::vector<Role> roles = {
      // The Hips' left is its legs' axis, exactly.
      {m.hips, m.spine, Axis::kLeft,
       Normalized(model.joints[m.upper_leg[0]].offset - model.joints[m.upper_leg[1]].offset), {}, kUp},
      {m.spine, m.chest, Axis::kLeft, {0, 0, 1}, {}, kUp},
      {m.chest, m.neck, Axis::kLeft, {0, 0, 1}, {}, kUp},
      {m.neck, m.head, Axis::kLeft, {0, 0, 1}, {}, kUp},
      {m.head, -1, Axis::kLeft, {0, 0, 1}, {1, 0, 0}, kUp},
  };
  for (int s = 0; s < 2; ++s) {
    const double x = s == 0 ? 1 : -1;
    const Vec3 arm_fwd{0, 0, x}, out{x, 0, 0};
    roles.push_back({m.shoulder[s], m.upper_arm[s], Axis::kForward, arm_fwd, {}, out});
    roles.push_back({m.upper_arm[s], m.lower_arm[s], Axis::kForward, arm_fwd, {}, out});
    roles.push_back({m.lower_arm[s], m.hand[s], Axis::kForward, arm_fwd, {}, out});
    roles.push_back({m.hand[s], -1, Axis::kForward, arm_fwd, {x, 0, 0}, out});
    roles.push_back({m.upper_leg[s], m.lower_leg[s], Axis::kLeft, {0, 1, 0}, {}, {0, -1, 0}});
    roles.push_back({m.lower_leg[s], m.foot[s], Axis::kLeft, {0, 1, 0}, {}, {0, -1, 0}});
    // A standing foot dips about 20 degrees from ankle to ball; the toes lie flat.
    roles.push_back({m.foot[s], m.toes[s], Axis::kLeft, {0, 1, 0}, {}, Normalized(Vec3{0, -0.36, 1})});
    roles.push_back({m.toes[s], -1, Axis::kLeft, {0, 1, 0}, {x, 0, 0}, kFwd});
  }
  return roles;
}

// The joint's anatomical frame in its own local axes.
Quat ModelFrame(const Role& role, const Skeleton& model) {
  const Vec3 bone = role.next >= 0 ? Normalized(model.joints[role.next].offset) : role.leaf_dir;
  return Frame(bone, role.model_axis, role.axis == Axis::kLeft ? Vec3{0, 0, 1} : Vec3{0, 1, 0});
}

// The joint's global rotation in the model's T-pose: its anatomical frame on the world axes.
Quat TPoseOf(const Role& role, const Skeleton& model) {
  const Vec3 axis = role.axis == Axis::kLeft ? Vec3{1, 0, 0} : Vec3{0, 0, 1};
  return (Frame(role.tpose_dir, axis, Vec3{0, 1, 0}) * ModelFrame(role, model).Conjugate()).Normalized();
}

}  // namespace

absl::StatusOr<std::vector<Quat>> ModelTPose(const Skeleton& model) {
  absl::StatusOr<ModelJoints> mj = FindModelJoints(model);
  if (!mj.ok()) return mj.status();
  std::vector<Quat> out(model.joints.size());
  for (const Role& role : ModelRoles(*mj, model)) out[role.joint] = TPoseOf(role, model);
  return out;
}

Quat Slerp(const Quat& a, const Quat& b0, double t) {
  Quat b = b0;
  double d = a.w * b.w + a.x * b.x + a.y * b.y + a.z * b.z;
  if (d < 0) {
    b = {-b.w, -b.x, -b.y, -b.z};
    d = -d;
  }
  if (d > 0.9995) {  // nearly equal: lerp, which is as exact and never divides by ~0
    return Quat{a.w + (b.w - a.w) * t, a.x + (b.x - a.x) * t, a.y + (b.y - a.y) * t, a.z + (b.z - a.z) * t}
        .Normalized();
  }
  const double th = std::acos(std::min(1.0, d));
  const double s = std::sin(th);
  const double wa = std::sin((1 - t) * th) / s, wb = std::sin(t * th) / s;
  return Quat{wa * a.w + wb * b.w, wa * a.x + wb * b.x, wa * a.y + wb * b.y, wa * a.z + wb * b.z}.Normalized();
}

int ResampledFrames(int frames, double frame_time, double fps) {
  if (frames <= 0) return 0;
  const double n = frames * frame_time * fps;
  if (!(n < 1e9)) return 1000000000;
  return std::max(1, static_cast<int>(std::llround(n)));
}

Motion Resample(const Motion& in, int frames, double frame_time) {
  Motion out;
  if (frames == in.num_frames && frame_time == in.frame_time) return in;
  if (frames == in.num_frames && std::abs(frame_time - in.frame_time) < 1e-4 * in.frame_time) {
    out = in;
    out.frame_time = frame_time;
    return out;
  }
  out.frame_time = frame_time;
  out.Resize(frames, in.num_joints);
  if (in.num_frames == 0) return out;
  double step = frame_time / in.frame_time;
  // BVH files round frame times (1/30 s is written 0.0333333): a ratio within 0.01% of a
  // whole number, or of its inverse, is taken as exact, so 120 fps to 30 copies every fourth
  // frame instead of drifting off them.
  if (std::abs(step - std::round(step)) < 1e-4 * step && std::round(step) >= 1) {
    step = std::round(step);
  } else if (step < 1 && std::abs(1 / step - std::round(1 / step)) < 1e-4 / step) {
    step = 1 / std::round(1 / step);
  }
  for (int k = 0; k < frames; ++k) {
    // Past the input's last frame (a span that rounding lengthened), hold it.
    const double u = std::min(k * step, static_cast<double>(in.num_frames - 1));
    const int i = static_cast<int>(u);
    const int i1 = std::min(i + 1, in.num_frames - 1);
    const double a = u - i;
    for (int j = 0; j < in.num_joints; ++j) {
      out.T(k, j) = a == 0 ? in.T(i, j) : in.T(i, j) * (1 - a) + in.T(i1, j) * a;
      out.R(k, j) = a == 0 ? in.R(i, j) : Slerp(in.R(i, j), in.R(i1, j), a);
    }
  }
  return out;
}

absl::StatusOr<Retargeter> Retargeter::Create(const Skeleton& source, const Skeleton& model) {
  Retargeter r;
  r.source_ = source;
  r.model_ = model;
  absl::StatusOr<ModelJoints> mj = FindModelJoints(model);
  if (!mj.ok()) return mj.status();
  r.mj_ = *mj;
  const int MJ = model.NumJoints();
  r.correct_.assign(MJ, Quat{});
  r.tpose_.assign(MJ, Quat{});
  if (SameJoints(source, model)) {
    r.identity_ = true;
    r.map_.source_of.resize(MJ);
    r.map_.model_of.resize(MJ);
    for (int j = 0; j < MJ; ++j) r.map_.source_of[j] = r.map_.model_of[j] = j;
    return r;
  }
  absl::StatusOr<SkeletonMap> map = MapSkeleton(source, model);
  if (!map.ok()) return map.status();
  r.map_ = *std::move(map);
  const ModelJoints& m = r.mj_;
  const std::vector<int>& src = r.map_.source_of;
  const auto name = [&](int model_joint) { return Quote(source.joints[src[model_joint]].name); };

  const int hips = src[m.hips];
  for (int j = hips; j >= 0 && r.carrier_ < 0; j = source.joints[j].parent)
    if (source.joints[j].HasPosition()) r.carrier_ = j;
  if (r.carrier_ < 0)
    return absl::InvalidArgumentError(absl::StrCat("no joint at or above the hips ", name(m.hips),
                                                   " has position channels, so the motion has no path to restyle"));

  // The source's rest pose: every rotation zero, so its local frames are the world's.
  const std::vector<Vec3> rest = RestPositions(source);
  double extent = 0;
  for (const Vec3& p : rest) extent = std::max(extent, (p - rest[hips]).Norm());
  const double tiny = 1e-6 * std::max(extent, 1e-300);
  const Vec3 spine_vec = rest[src[m.chest]] - rest[hips];
  if (spine_vec.Norm() <= tiny)
    return absl::InvalidArgumentError(absl::StrCat("the chest ", name(m.chest), " and the hips ", name(m.hips),
                                                   " are at the same point in the rest pose"));
  const Vec3 up = Normalized(spine_vec);
  double source_leg = 0;
  for (int s = 0; s < 2; ++s) {
    const Vec3 thigh = rest[src[m.lower_leg[s]]] - rest[src[m.upper_leg[s]]];
    const Vec3 shin = rest[src[m.foot[s]]] - rest[src[m.lower_leg[s]]];
    const Vec3 leg = rest[src[m.foot[s]]] - rest[src[m.upper_leg[s]]];
    source_leg += thigh.Norm() + shin.Norm();
    if (!(leg.Dot(up) < -0.5 * leg.Norm()))
      return absl::InvalidArgumentError(absl::StrCat(
          "the rest pose (every rotation zero) must stand upright, but the ", s == 0 ? "left" : "right", " leg ",
          name(m.upper_leg[s]), " to ", name(m.foot[s]), " does not point down, away from the chest ",
          name(m.chest)));
  }
  if (!(source_leg > 2 * tiny))
    return absl::InvalidArgumentError("the legs have no length in the rest pose");
  Vec3 left = (rest[src[m.upper_leg[0]]] - rest[src[m.upper_leg[1]]]) +
              (rest[src[m.upper_arm[0]]] - rest[src[m.upper_arm[1]]]);
  left = left - up * left.Dot(up);
  if (left.Norm() <= tiny)
    return absl::InvalidArgumentError("the left and right limbs are at the same place in the rest pose");
  left = Normalized(left);
  const Vec3 forward = left.Cross(up);
  r.world_ = FromTo(up, Vec3{0, 1, 0});

  const std::vector<Vec3> model_rest = RestPositions(model);
  double model_leg = 0;
  for (int s = 0; s < 2; ++s)
    model_leg += (model_rest[m.lower_leg[s]] - model_rest[m.upper_leg[s]]).Norm() +
                 (model_rest[m.foot[s]] - model_rest[m.lower_leg[s]]).Norm();
  r.scale_ = model_leg / source_leg;
  r.model_hip_mid_ = (model.joints[m.upper_leg[0]].offset + model.joints[m.upper_leg[1]].offset) * 0.5;

  const std::vector<Role> roles = ModelRoles(m, model);
  const auto next_of = [&](int joint) {
    for (const Role& role : roles)
      if (role.joint == joint) return role.next;
    return -1;
  };

  for (const Role& role : roles) {
    const Quat model_frame = ModelFrame(role, model);
    r.tpose_[role.joint] = TPoseOf(role, model);
    const int s = src[role.joint];
    if (s < 0) continue;
    // The source bone: towards the next mapped joint of the model's chain; for a leaf, its
    // own children or End Site; failing those, the direction the bone has in a T-pose.
    Vec3 bone;
    for (int n = role.next; n >= 0 && bone.Norm() <= tiny; n = next_of(n))
      if (src[n] >= 0) bone = rest[src[n]] - rest[s];
    if (bone.Norm() <= tiny) {
      for (int c = 0; c < source.NumJoints(); ++c)
        if (source.joints[c].parent == s) bone = bone + source.joints[c].offset;
      if (source.joints[s].has_end_site) bone = bone + source.joints[s].end_site;
    }
    if (bone.Norm() <= tiny) {
      const Vec3 d = role.tpose_dir;  // in the source's own body axes
      bone = left * d.x + up * d.y + forward * d.z;
    }
    const Vec3 axis = role.axis == Axis::kLeft ? left : forward;
    const Quat source_frame = Frame(bone, axis, role.axis == Axis::kLeft ? forward : up);
    r.correct_[role.joint] = (source_frame * model_frame.Conjugate()).Normalized();
  }
  return r;
}

Motion Retargeter::ToModel(const Motion& source_motion, int frames, double frame_time) const {
  Motion src = Resample(source_motion, frames, frame_time);
  if (identity_) return src;
  const ModelJoints& m = mj_;
  const int MJ = model_.NumJoints();
  Motion out;
  out.frame_time = frame_time;
  out.Resize(frames, MJ);
  GlobalPose sp;
  std::vector<Quat> g(MJ), delta(MJ);
  std::vector<bool> done(MJ);
  for (int f = 0; f < frames; ++f) {
    ForwardKinematics(source_, src, f, &sp);
    std::fill(done.begin(), done.end(), false);
    for (int j = 0; j < MJ; ++j) {
      const int s = map_.source_of[j];
      if (s < 0) continue;
      g[j] = (world_ * sp.rotations[s] * correct_[j]).Normalized();
      delta[j] = g[j] * tpose_[j].Conjugate();
      done[j] = true;
    }
    const auto fill = [&](int j, const Quat& d) {
      if (done[j]) return;
      delta[j] = d.Normalized();
      g[j] = (delta[j] * tpose_[j]).Normalized();
      done[j] = true;
    };
    fill(m.spine, Slerp(delta[m.hips], delta[m.chest], 0.5));
    if (done[m.head]) fill(m.neck, Slerp(delta[m.chest], delta[m.head], 0.5));
    fill(m.neck, delta[m.chest]);
    fill(m.head, delta[m.neck]);
    for (int s = 0; s < 2; ++s) {
      fill(m.shoulder[s], delta[m.chest]);
      fill(m.hand[s], delta[m.lower_arm[s]]);
      fill(m.toes[s], delta[m.foot[s]]);
    }
    g[m.root] = Quat{};
    for (int j = 0; j < MJ; ++j) {
      const int p = model_.joints[j].parent;
      out.R(f, j) = j == m.root ? Quat{} : (p < 0 ? g[j] : (g[p].Conjugate() * g[j]).Normalized());
      out.T(f, j) = model_.joints[j].offset;
    }
    // joint_Root stays at the origin with no rotation; the Hips carry the path, placed so
    // that the model's hip joints land on the source's (scaled into model centimetres).
    const int ul = map_.source_of[m.upper_leg[0]], ur = map_.source_of[m.upper_leg[1]];
    const Vec3 mid = world_.Rotate((sp.positions[ul] + sp.positions[ur]) * 0.5) * scale_;
    out.T(f, m.root) = Vec3{};
    out.T(f, m.hips) = mid - g[m.hips].Rotate(model_hip_mid_);
  }
  return out;
}

Motion Retargeter::ToSource(const Motion& model_motion, const Motion& like_input) const {
  // A transfer at the new style's own pace lasts longer or shorter than its input; the
  // caller's own joints (fingers) then play at that pace too. Within a model frame the
  // durations count as equal: resampling onto the model's rate rounds to whole frames.
  const double duration = model_motion.num_frames * model_motion.frame_time;
  const double like_duration = like_input.num_frames * like_input.frame_time;
  Motion retimed;
  if (std::abs(duration - like_duration) > model_motion.frame_time) {
    retimed = like_input;
    retimed.frame_time = like_input.frame_time * duration / like_duration;
    retimed = Resample(retimed, ResampledFrames(like_input.num_frames, retimed.frame_time, 1.0 / like_input.frame_time),
                       like_input.frame_time);
  }
  const Motion& like = retimed.num_frames > 0 ? retimed : like_input;
  Motion mdl = Resample(model_motion, like.num_frames, like.frame_time);
  if (identity_) return mdl;
  const ModelJoints& m = mj_;
  const int SJ = source_.NumJoints();
  Motion out = like;
  GlobalPose mp, sp;
  std::vector<Quat> g(SJ);
  const Quat unworld = world_.Conjugate();
  const int ul = map_.source_of[m.upper_leg[0]], ur = map_.source_of[m.upper_leg[1]];
  for (int f = 0; f < like.num_frames; ++f) {
    ForwardKinematics(model_, mdl, f, &mp);
    for (int j = 0; j < SJ; ++j) {
      const int p = source_.joints[j].parent;
      const int mj = map_.model_of[j];
      if (mj >= 0) {
        g[j] = (unworld * mp.rotations[mj] * correct_[mj].Conjugate()).Normalized();
        out.R(f, j) = p < 0 ? g[j] : (g[p].Conjugate() * g[j]).Normalized();
      } else {
        g[j] = p < 0 ? like.R(f, j) : (g[p] * like.R(f, j)).Normalized();
      }
    }
    // Move the path's carrier so that the source's hip joints land on the model's.
    ForwardKinematics(source_, out, f, &sp);
    const Vec3 want =
        unworld.Rotate((mp.positions[m.upper_leg[0]] + mp.positions[m.upper_leg[1]]) * 0.5) * (1.0 / scale_);
    const Vec3 have = (sp.positions[ul] + sp.positions[ur]) * 0.5;
    const int p = source_.joints[carrier_].parent;
    const Vec3 shift = want - have;
    out.T(f, carrier_) = out.T(f, carrier_) + (p < 0 ? shift : g[p].Conjugate().Rotate(shift));
  }
  return out;
}

}  // namespace walkgen::retarget
