#include "motion/foot_lock.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <vector>

#include "absl/strings/str_cat.h"
#include "motion/steering.h"

namespace walkgen {
namespace {

constexpr double kTiny = 1e-9;

Vec3 Unit(const Vec3& v) {
  const double n = v.Norm();
  return n > kTiny ? v * (1.0 / n) : Vec3{};
}

// The smallest rotation taking direction `from` to direction `to`.
Quat RotationBetween(const Vec3& from, const Vec3& to) {
  const Vec3 a = Unit(from), b = Unit(to);
  const Vec3 axis = a.Cross(b);
  const double s = axis.Norm();
  if (s < kTiny) return Quat{};  // parallel (or a zero vector); antiparallel cannot occur for small corrections
  return Quat::AxisAngle(axis * (1.0 / s), std::atan2(s, a.Dot(b)));
}

// The rotation taking the orthonormal frame (u0, n0, u0 x n0) to (u1, n1, u1 x n1).
Quat FrameRotation(const Vec3& u0, const Vec3& n0, const Vec3& u1, const Vec3& n1) {
  const std::array<Vec3, 3> f0{u0, n0, u0.Cross(n0)}, f1{u1, n1, u1.Cross(n1)};
  auto get = [](const Vec3& v, int i) { return i == 0 ? v.x : i == 1 ? v.y : v.z; };
  Mat3 m{};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      for (int k = 0; k < 3; ++k) m[i][j] += get(f1[k], i) * get(f0[k], j);
  return FromMatrix(m).Normalized();
}

// A unit vector perpendicular to unit `u`: the part of `hint` across u, else of `fallback`.
Vec3 Perpendicular(const Vec3& u, const Vec3& hint, const Vec3& fallback) {
  for (const Vec3& v : {hint, fallback, Vec3{1, 0, 0}, Vec3{0, 0, 1}}) {
    const Vec3 p = v - u * v.Dot(u);
    if (p.Norm() > 1e-6 * std::max(1.0, v.Norm())) return Unit(p);
  }
  return Vec3{0, 1, 0};  // unreachable: two of the axes are never both parallel to u
}

double Smooth(double x) { return x * x * (3 - 2 * x); }

// Per frame, how strongly one contact channel pins its joint (0..1) and where to.
struct Pin {
  std::vector<double> weight;
  std::vector<Vec3> target;
};

// After fixed (played) frames a pin fades in over this many frames, unless its contact runs
// on from them: the played frames' feet are not pinned, so a pin at full weight on the first
// new frame would jump the foot there (measured: joint accelerations at continuation seams up
// to 1.9x the real 95th percentile; without the fade 0.4x).
double FadeAfterFixed(int frame, int fixed, int blend) {
  if (fixed <= 0 || frame < fixed) return 1.0;
  const int fade = blend + 2;
  return Smooth(std::min(1.0, static_cast<double>(frame - fixed + 1) / (fade + 1)));
}

Pin PinsFor(int channel, int joint, int num_joints, const std::vector<Vec3>& positions,
            absl::Span<const float> contacts, int frames, const FootLockOptions& o) {
  Pin pin{std::vector<double>(frames, 0.0), std::vector<Vec3>(frames)};
  // Written as "> threshold" both times so that a NaN (neither <= nor >) counts as not
  // planted; with "<=" in the first test a NaN once left `f` where it was, for ever.
  auto planted = [&](int f) { return contacts[static_cast<size_t>(f) * 4 + channel] > o.threshold; };
  for (int f = 0; f < frames;) {
    if (!planted(f)) {
      ++f;
      continue;
    }
    int end = f;
    while (end < frames && planted(end)) ++end;
    if (end - f >= o.min_contact_frames) {
      Vec3 mean;
      if (f < o.fixed_frames) {
        mean = positions[static_cast<size_t>(std::min(end, o.fixed_frames) - 1) * num_joints + joint];
      } else {
        for (int g = f; g < end; ++g) mean = mean + positions[static_cast<size_t>(g) * num_joints + joint];
        mean = mean * (1.0 / (end - f));
      }
      const int k = o.blend_frames;
      const bool runs_on = f < o.fixed_frames;  // the contact began in the played frames
      for (int g = std::max(0, f - k); g < std::min(frames, end + k); ++g) {
        const int outside = g < f ? f - g : g >= end ? g - end + 1 : 0;
        const double w = Smooth(1.0 - static_cast<double>(outside) / (k + 1)) *
                         (runs_on ? 1.0 : FadeAfterFixed(g, o.fixed_frames, k));
        if (w > pin.weight[g]) {
          pin.weight[g] = w;
          pin.target[g] = mean;
        }
      }
    }
    f = end;
  }
  return pin;
}

}  // namespace

void SolveTwoBoneIk(const GlobalPose& pose, int hip, int knee, int ankle, const Vec3& target, Quat* hip_global,
                    Quat* knee_global, double max_knee_change) {
  const Vec3& a = pose.positions[hip];
  const Vec3& b = pose.positions[knee];
  const Vec3& c = pose.positions[ankle];
  const double thigh = (b - a).Norm(), shin = (c - b).Norm();
  *hip_global = pose.rotations[hip];
  *knee_global = pose.rotations[knee];
  if (thigh < kTiny || shin < kTiny) return;

  // Where the knee and ankle must go: the ankle on the hip-target line at a reachable
  // distance, the knee off that line towards where it points now (the bend plane).
  const Vec3 to_target = target - a;
  const Vec3 dir = to_target.Norm() > kTiny ? Unit(to_target) : Unit(c - a);
  double reach = std::clamp(to_target.Norm(), std::abs(thigh - shin) + 1e-6, thigh + shin - 1e-6);
  if (max_knee_change < M_PI) {
    // The interior knee angle phi (pi = straight) sets the reach: r^2 = t^2 + s^2 - 2 t s cos(phi).
    auto reach_at = [&](double phi) {
      return std::sqrt(std::max(0.0, thigh * thigh + shin * shin - 2 * thigh * shin * std::cos(phi)));
    };
    const double now = (c - a).Norm();
    const double phi0 =
        std::acos(std::clamp((thigh * thigh + shin * shin - now * now) / (2 * thigh * shin), -1.0, 1.0));
    const double lo = reach_at(std::max(0.0, phi0 - max_knee_change));
    const double hi = reach_at(std::min(M_PI, phi0 + max_knee_change));
    reach = std::clamp(reach, std::max(lo, std::abs(thigh - shin) + 1e-6), std::min(hi, thigh + shin - 1e-6));
  }
  const Vec3 leg = Unit(c - a);
  // The knee's current bend direction, across the hip-ankle line; a straight leg bends the
  // way the thigh's own frame calls forward.
  const Vec3 forward = pose.rotations[hip].Rotate(Vec3{0, 0, 1});
  const Vec3 bend = Perpendicular(leg, b - a, forward);
  const Vec3 bend_new = Perpendicular(dir, bend, forward);
  const double along = (thigh * thigh - shin * shin + reach * reach) / (2 * reach);
  const double out = std::sqrt(std::max(0.0, thigh * thigh - along * along));
  const Vec3 knee_new = a + dir * along + bend_new * out;
  const Vec3 ankle_new = a + dir * reach;

  // The hip carries the bend plane along (plane normals bend x leg map onto each other), so
  // the knee only has to rotate about that plane's normal.
  const Vec3 normal = Unit(bend.Cross(leg));
  const Vec3 normal_new = Unit(bend_new.Cross(dir));
  const Vec3 thigh_dir = Unit(b - a), thigh_dir_new = Unit(knee_new - a);
  const Quat r_hip = FrameRotation(thigh_dir, normal, thigh_dir_new, normal_new);
  const Vec3 shin_now = r_hip.Rotate(c - b);
  const Quat r_knee = RotationBetween(shin_now, ankle_new - knee_new);
  *hip_global = (r_hip * pose.rotations[hip]).Normalized();
  *knee_global = (r_knee * r_hip * pose.rotations[knee]).Normalized();
}

absl::Status ValidateFootLockOptions(const FootLockOptions& options) {
  if (!std::isfinite(options.threshold) || options.threshold <= 0 || options.threshold >= 1)
    return absl::InvalidArgumentError(absl::StrCat("foot lock threshold: must be in (0, 1), got ", options.threshold));
  if (!(options.correction_sigma >= 0 && options.correction_sigma <= 10))
    return absl::InvalidArgumentError(
        absl::StrCat("foot lock correction_sigma: must be in [0, 10] frames, got ", options.correction_sigma));
  if (!(options.max_knee_change >= 0 && options.max_knee_change <= 180))
    return absl::InvalidArgumentError(
        absl::StrCat("foot lock max_knee_change: must be in [0, 180] degrees, got ", options.max_knee_change));
  if (options.min_contact_frames < 1 || options.blend_frames < 0 || options.blend_frames > 60 ||
      options.fixed_frames < 0)
    return absl::InvalidArgumentError(
        "foot lock: min_contact_frames must be >= 1, blend_frames in [0, 60], fixed_frames >= 0");
  return absl::OkStatus();
}

absl::Status LockFeet(const FeatureSpec& spec, const Skeleton& skeleton, absl::Span<const float> contacts,
                      const FootLockOptions& options, Motion* motion) {
  if (absl::Status s = ValidateFootLockOptions(options); !s.ok()) return s;
  const int frames = motion->num_frames, n = skeleton.NumJoints();
  if (motion->num_joints != n)
    return absl::InvalidArgumentError(absl::StrCat("foot lock: motion has ", motion->num_joints,
                                                   " joints, the skeleton ", n));
  if (contacts.size() != static_cast<size_t>(frames) * 4)
    return absl::InvalidArgumentError(
        absl::StrCat("foot lock: ", contacts.size(), " contact values for ", frames, " frames (need 4 per frame)"));

  struct Leg {
    int hip, knee, heel, toe;
  };
  std::array<Leg, 2> legs{};
  for (int side = 0; side < 2; ++side) {
    Leg& leg = legs[side];
    leg.heel = spec.contact_joints[2 * side];
    leg.toe = spec.contact_joints[2 * side + 1];
    const bool ok = leg.heel >= 0 && leg.heel < n && leg.toe >= 0 && leg.toe < n &&
                    skeleton.joints[leg.toe].parent == leg.heel && (leg.knee = skeleton.joints[leg.heel].parent) >= 0 &&
                    (leg.hip = skeleton.joints[leg.knee].parent) >= 0 && leg.hip != spec.root &&
                    skeleton.IsAncestor(spec.root, leg.hip);
    if (!ok)
      return absl::InvalidArgumentError(
          absl::StrCat("foot lock: the skeleton has no hip -> knee -> foot -> toe chain below the root for the ",
                       side == 0 ? "left" : "right", " leg"));
  }

  for (size_t i = 0; i < contacts.size(); ++i)
    if (!std::isfinite(contacts[i]))
      return absl::InvalidArgumentError(absl::StrCat("foot lock: contact ", i % 4, " of frame ", i / 4,
                                                     " is not a finite number"));
  const std::vector<Vec3> positions = JointPositions(skeleton, *motion);
  for (size_t i = 0; i < positions.size(); ++i)
    if (!std::isfinite(positions[i].x) || !std::isfinite(positions[i].y) || !std::isfinite(positions[i].z))
      return absl::InvalidArgumentError(absl::StrCat("foot lock: joint ", i % n, " of frame ", i / n,
                                                     " has a non-finite position"));
  std::array<Pin, 4> pins;
  for (int c = 0; c < 4; ++c)
    pins[c] = PinsFor(c, spec.contact_joints[c], n, positions, contacts, frames, options);

  // The legs' joints as given (hip, knee, foot per side, frame-major), for the smoothing.
  std::vector<Quat> before;
  if (options.correction_sigma > 0)
    for (int f = 0; f < frames; ++f)
      for (const Leg& leg : legs)
        for (int j : {leg.hip, leg.knee, leg.heel}) before.push_back(motion->R(f, j));
  std::array<bool, 2> touched{false, false};  // legs the IK changed on some frame
  GlobalPose pose;
  for (int f = std::max(0, options.fixed_frames); f < frames; ++f) {
    bool any = false;
    for (const Pin& p : pins) any = any || p.weight[f] > 0;
    if (!any) continue;
    // The legs are separate chains below the root, so one FK of the unchanged frame serves both.
    ForwardKinematics(skeleton, *motion, f, &pose);
    for (int side = 0; side < 2; ++side) {
      const Leg& leg = legs[side];
      const double wh = pins[2 * side].weight[f], wt = pins[2 * side + 1].weight[f];
      if (wh <= 0 && wt <= 0) continue;
      touched[side] = true;
      const Vec3& heel = pose.positions[leg.heel];
      const Vec3& toe = pose.positions[leg.toe];
      // A planted heel holds the ankle; a planted toe alone (heel-off) drags it along.
      const Vec3 ankle_target = heel + (pins[2 * side].target[f] - heel) * wh +
                                (pins[2 * side + 1].target[f] - toe) * (wt * (1 - wh));
      Quat hip_g, knee_g;
      SolveTwoBoneIk(pose, leg.hip, leg.knee, leg.heel, ankle_target, &hip_g, &knee_g,
                     options.max_knee_change * M_PI / 180.0);
      Quat foot_g = pose.rotations[leg.heel];
      if (wt > 0) {
        const Vec3 ankle = pose.positions[leg.hip] + hip_g.Rotate(motion->T(f, leg.knee)) +
                           knee_g.Rotate(motion->T(f, leg.heel));
        const Vec3 toe_vec = foot_g.Rotate(motion->T(f, leg.toe));
        const Vec3 toe_now = ankle + toe_vec;
        const Vec3 toe_want = toe_now + (pins[2 * side + 1].target[f] - toe_now) * wt;
        foot_g = (RotationBetween(toe_vec, toe_want - ankle) * foot_g).Normalized();
      }
      const Quat& parent_g = pose.rotations[skeleton.joints[leg.hip].parent];
      motion->R(f, leg.hip) = (parent_g.Conjugate() * hip_g).Normalized();
      motion->R(f, leg.knee) = (hip_g.Conjugate() * knee_g).Normalized();
      motion->R(f, leg.heel) = (knee_g.Conjugate() * foot_g).Normalized();
    }
  }
  if (options.correction_sigma > 0) {
    // Played frames stay as they are, so only the new ones are smoothed (and the reflection
    // at the first new frame keeps its correction where it was).
    const int first = std::min(frames, std::max(0, options.fixed_frames));
    const int m = frames - first;
    std::array<std::vector<double>, 4> in, out;
    for (auto& v : in) v.assign(m, 0.0);
    for (auto& v : out) v.assign(m, 0.0);
    for (int side = 0; side < 2; ++side) {
      if (!touched[side]) continue;  // an untouched leg stays bit for bit as it was
      const Leg& leg = legs[side];
      const std::array<int, 3> chain = {leg.hip, leg.knee, leg.heel};
      for (int k = 0; k < 3; ++k) {
        const int j = chain[k];
        auto given = [&](int f) -> const Quat& { return before[static_cast<size_t>(f) * 6 + side * 3 + k]; };
        Quat prev;
        for (int i = 0; i < m; ++i) {
          Quat c = (motion->R(first + i, j) * given(first + i).Conjugate()).Normalized();
          // One hemisphere throughout, so that averaging neighbours cannot cancel.
          if (c.w * prev.w + c.x * prev.x + c.y * prev.y + c.z * prev.z < 0) c = {-c.w, -c.x, -c.y, -c.z};
          prev = c;
          in[0][i] = c.w, in[1][i] = c.x, in[2][i] = c.y, in[3][i] = c.z;
        }
        for (int q = 0; q < 4; ++q) GaussianSmooth(in[q].data(), m, options.correction_sigma, out[q].data());
        for (int i = 0; i < m; ++i) {
          const Quat c = Quat{out[0][i], out[1][i], out[2][i], out[3][i]}.Normalized();
          motion->R(first + i, j) = (c * given(first + i)).Normalized();
        }
      }
    }
  }
  return absl::OkStatus();
}

}  // namespace walkgen
