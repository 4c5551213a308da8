#include "motion/steering.h"

#include <algorithm>
#include <array>
#include <cmath>

#include "absl/strings/str_cat.h"

namespace walkgen {
namespace {

// Within-cycle detail (pelvis sway, twist, speed modulation) lives below about a second;
// the path decides everything slower.
constexpr double kResidualSigma = 8.0;   // frames
constexpr double kTravelSigma = 15.0;    // the model's direction of travel in its own frame
constexpr double kCornerCut = 30.0;      // cm: how far from a corner the rounding starts
constexpr double kPositionSigma = 2.0;   // frames
constexpr double kHeadingSigma = 4.0;    // frames
constexpr double kStartBlend = 10.0;     // frames over which the sway fades in after the start
constexpr double kFinalTurnFrames = 20;  // turning towards a final facing

double SmoothStep(double x) {
  x = std::clamp(x, 0.0, 1.0);
  return x * x * (3 - 2 * x);
}

// Unwraps `a` in place so consecutive values differ by at most pi.
void Unwrap(double* a, int n) {
  for (int i = 1; i < n; ++i) a[i] = a[i - 1] + WrapAngle(a[i] - a[i - 1]);
}

// Rounds every interior corner: the corner point becomes two points up to `cut` cm back
// along either segment, three times with half the cut each time, which approaches an arc.
// A 90-degree corner ends up about 10 cm inside the corner point (people cut corners too).
std::vector<std::pair<double, double>> RoundCorners(std::vector<std::pair<double, double>> in, double cut) {
  for (int round = 0; round < 3; ++round, cut /= 2) {
    // Without repeated points (a corner is only a corner between two real segments).
    std::vector<std::pair<double, double>> p;
    for (const auto& q : in)
      if (p.empty() || std::hypot(q.first - p.back().first, q.second - p.back().second) > 1e-6) p.push_back(q);
    if (p.size() < 3) return p;
    std::vector<std::pair<double, double>> out = {p.front()};
    for (size_t i = 1; i + 1 < p.size(); ++i) {
      const double ax = p[i].first - p[i - 1].first, az = p[i].second - p[i - 1].second;
      const double bx = p[i + 1].first - p[i].first, bz = p[i + 1].second - p[i].second;
      const double la = std::hypot(ax, az), lb = std::hypot(bx, bz);
      // A third of a segment at most from each end, so the cuts of its two corners never
      // meet: finely sampled curves (arcs as many short chords) keep their shape.
      const double ca = std::min(cut, la / 3), cb = std::min(cut, lb / 3);
      out.emplace_back(p[i].first - ax / la * ca, p[i].second - az / la * ca);
      out.emplace_back(p[i].first + bx / lb * cb, p[i].second + bz / lb * cb);
    }
    out.push_back(p.back());
    in = std::move(out);
  }
  return in;
}

// Arc length on `path` of the point nearest to (x, z).
double NearestArcLength(const Polyline& path, double x, double z) {
  double best = INFINITY, best_s = 0;
  for (int i = 0; i + 1 < path.size(); ++i) {
    const double s0 = path.ArcLengthAt(i), s1 = path.ArcLengthAt(i + 1);
    const auto a = path.At(s0), b = path.At(s1);
    const double dx = b.first - a.first, dz = b.second - a.second;
    const double u = std::clamp(((x - a.first) * dx + (z - a.second) * dz) / (dx * dx + dz * dz), 0.0, 1.0);
    const double d = std::hypot(x - (a.first + u * dx), z - (a.second + u * dz));
    if (d < best) {
      best = d;
      best_s = s0 + u * (s1 - s0);
    }
  }
  return best_s;
}

}  // namespace

Polyline::Polyline(std::vector<std::pair<double, double>> points) {
  for (const auto& p : points) {
    if (!points_.empty() && std::hypot(p.first - points_.back().first, p.second - points_.back().second) < 1e-6)
      continue;
    points_.push_back(p);
  }
  cumulative_.assign(points_.size(), 0.0);
  for (size_t i = 1; i < points_.size(); ++i)
    cumulative_[i] = cumulative_[i - 1] + std::hypot(points_[i].first - points_[i - 1].first,
                                                     points_[i].second - points_[i - 1].second);
}

int Polyline::Segment(double s) const {
  const int n = static_cast<int>(points_.size());
  if (n < 2) return 0;
  const auto it = std::upper_bound(cumulative_.begin(), cumulative_.end(), s);
  const int i = static_cast<int>(it - cumulative_.begin()) - 1;
  return std::clamp(i, 0, n - 2);
}

std::pair<double, double> Polyline::At(double s) const {
  if (points_.empty()) return {0, 0};
  if (points_.size() == 1) return points_[0];
  const int i = Segment(s);
  const auto& a = points_[i];
  const auto& b = points_[i + 1];
  const double len = cumulative_[i + 1] - cumulative_[i];
  const double u = (s - cumulative_[i]) / len;  // < 0 or > 1 off the ends: straight extension
  return {a.first + (b.first - a.first) * u, a.second + (b.second - a.second) * u};
}

double Polyline::DirectionYaw(double s) const {
  if (points_.size() < 2) return 0;
  const int i = Segment(s);
  return std::atan2(points_[i + 1].first - points_[i].first, points_[i + 1].second - points_[i].second);
}

double Polyline::Distance(double x, double z) const {
  if (points_.empty()) return INFINITY;
  double best = std::hypot(x - points_[0].first, z - points_[0].second);
  for (size_t i = 0; i + 1 < points_.size(); ++i) {
    const double ax = points_[i].first, az = points_[i].second;
    const double dx = points_[i + 1].first - ax, dz = points_[i + 1].second - az;
    const double len2 = dx * dx + dz * dz;
    const double u = std::clamp(((x - ax) * dx + (z - az) * dz) / len2, 0.0, 1.0);
    best = std::min(best, std::hypot(x - (ax + u * dx), z - (az + u * dz)));
  }
  return best;
}

absl::StatusOr<SteeringPlan> MakeSteeringPlan(double start_x, double start_z, const std::vector<Waypoint>& waypoints,
                                              std::optional<double> final_yaw, int frames, bool reach_end) {
  if (waypoints.empty()) return absl::InvalidArgumentError("path: needs at least one waypoint");
  if (final_yaw && !std::isfinite(*final_yaw)) return absl::InvalidArgumentError("path.final_yaw: not finite");
  std::vector<std::pair<double, double>> points = {{start_x, start_z}};
  int last_frame = 0;
  for (size_t i = 0; i < waypoints.size(); ++i) {
    const Waypoint& w = waypoints[i];
    if (!std::isfinite(w.x) || !std::isfinite(w.z))
      return absl::InvalidArgumentError(absl::StrCat("path.waypoints[", i, "]: not a finite position"));
    if (w.frame >= 0) {
      if (w.frame <= last_frame || w.frame > frames)
        return absl::InvalidArgumentError(absl::StrCat("path.waypoints[", i, "].frame: ", w.frame,
                                                       " must be after the previous timed waypoint (frame ",
                                                       last_frame, ") and at most the walk's ", frames, " frames"));
      last_frame = w.frame;
    }
    points.emplace_back(w.x, w.z);
  }
  SteeringPlan plan;
  plan.path = Polyline(RoundCorners(points, kCornerCut));
  plan.final_yaw = final_yaw;
  plan.knots.emplace_back(0, 0.0);
  for (size_t i = 0; i < waypoints.size(); ++i)
    if (waypoints[i].frame >= 0)
      plan.knots.emplace_back(waypoints[i].frame, NearestArcLength(plan.path, waypoints[i].x, waypoints[i].z));
  if (reach_end && plan.knots.back().first < frames) {
    plan.knots.emplace_back(frames, plan.path.length());
    plan.derived_end = true;
  }
  return plan;
}

void SteeringScratch::Reserve(int frames) {
  for (std::vector<double>* v : {&px, &pz, &yaw, &speed, &travel, &s, &tmp, &tmp2, &qx, &qz, &psi, &sway})
    v->assign(static_cast<size_t>(frames) + 1, 0.0);
}

void GaussianSmooth(const double* in, int n, double sigma, double* out) {
  if (n <= 0) return;
  const int r = std::max(1, static_cast<int>(std::ceil(3 * sigma)));
  // Past either end the signal continues by point reflection (2 x[edge] - x[mirror]), which
  // keeps a linear trend unbiased: a walk's smoothed position must not lag at its last frame.
  auto at = [&](int k) {
    if (k < 0) return 2 * in[0] - in[std::min(-k, n - 1)];
    if (k >= n) return 2 * in[n - 1] - in[std::max(2 * (n - 1) - k, 0)];
    return in[k];
  };
  // The weights depend only on the offset, so they are computed once per call, on the
  // stack (decoding and every steered pass call this; the exp per tap was most of its cost).
  // Every tap counts at every frame (the ends reflect), so their sum is the same everywhere.
  constexpr int kMaxRadius = 64;
  auto gauss = [&](int j) {
    const double d = j / sigma;
    return std::exp(-0.5 * d * d);
  };
  double wsum = 0;
  if (r > kMaxRadius) {  // sigma > 21 frames: no caller smooths that wide; taps computed on the fly
    for (int j = -r; j <= r; ++j) wsum += gauss(j);
    for (int i = 0; i < n; ++i) {
      double sum = 0;
      for (int k = i - r; k <= i + r; ++k) sum += gauss(k - i) * at(k);
      out[i] = sum / wsum;
    }
    return;
  }
  std::array<double, 2 * kMaxRadius + 1> kernel;
  for (int j = 0; j <= 2 * r; ++j) {
    kernel[j] = gauss(j - r);
    wsum += kernel[j];
  }
  // Only the frames within r of an end reach past it; the rest read `in` directly, with no
  // reflection test per tap (a decode smooths ~150 channels, and this loop was a fifth of
  // it). The taps are summed in the same order either way, so the results are the same.
  auto edge = [&](int i) {
    double sum = 0;
    for (int j = 0; j <= 2 * r; ++j) sum += kernel[j] * at(i - r + j);
    out[i] = sum / wsum;
  };
  const int lo = std::min(r, n), hi = std::max(lo, n - r);
  for (int i = 0; i < lo; ++i) edge(i);
  for (int i = lo; i < hi; ++i) {
    const double* x = in + (i - r);
    double sum = 0;
    for (int j = 0; j <= 2 * r; ++j) sum += kernel[j] * x[j];
    out[i] = sum / wsum;
  }
  for (int i = hi; i < n; ++i) edge(i);
}

void SteerRoot(const SteeringPlan& plan, const RootStart& start, int frames, float* lateral, float* forward,
               float* turn, int stride, SteeringScratch* sc) {
  const int F = frames;
  if (F < 1 || plan.path.size() < 2) return;
  if (static_cast<int>(sc->px.size()) < F + 1) sc->Reserve(F);
  auto lat = [&](int f) -> float& { return lateral[static_cast<size_t>(f) * stride]; };
  auto fwd = [&](int f) -> float& { return forward[static_cast<size_t>(f) * stride]; };
  auto trn = [&](int f) -> float& { return turn[static_cast<size_t>(f) * stride]; };
  double *px = sc->px.data(), *pz = sc->pz.data(), *yaw = sc->yaw.data(), *speed = sc->speed.data();
  double *travel = sc->travel.data(), *s = sc->s.data(), *tmp = sc->tmp.data(), *tmp2 = sc->tmp2.data();
  double *qx = sc->qx.data(), *qz = sc->qz.data(), *psi = sc->psi.data(), *sway = sc->sway.data();

  // 1. The model's trajectory, integrated as Decode does (F + 1 positions and headings).
  px[0] = start.position.x;
  pz[0] = start.position.z;
  yaw[0] = start.yaw;
  for (int f = 0; f < F; ++f) {
    const double c = std::cos(yaw[f]), sn = std::sin(yaw[f]);
    px[f + 1] = px[f] + lat(f) * c + fwd(f) * sn;
    pz[f + 1] = pz[f] - lat(f) * sn + fwd(f) * c;
    yaw[f + 1] = yaw[f] + trn(f);
    speed[f] = std::hypot(lat(f), fwd(f));
  }
  speed[F] = speed[F - 1];

  // The model's own direction of travel in its heading frame (0 forward, pi backward), slow
  // part only, weighted by speed so standing frames do not decide it.
  for (int f = 0; f <= F; ++f) {
    const int g = std::min(f, F - 1);
    tmp[f] = lat(g);
    tmp2[f] = fwd(g);
  }
  GaussianSmooth(tmp, F + 1, kTravelSigma, travel);
  GaussianSmooth(tmp2, F + 1, kTravelSigma, tmp);
  for (int f = 0; f <= F; ++f) travel[f] = (std::abs(travel[f]) + std::abs(tmp[f]) > 1e-9) ? std::atan2(travel[f], tmp[f]) : 0.0;

  // 2. Arc length along the path per frame: the model's speed profile, rescaled between knots.
  s[0] = 0;
  double scale = 1.0;
  size_t k = 0;
  for (int f = 0; f < F; ++f) {
    while (k + 1 < plan.knots.size() && f >= plan.knots[k + 1].first) ++k;
    if (k + 1 < plan.knots.size() && f == plan.knots[k].first) {
      const auto [fa, sa] = plan.knots[k];
      const auto [fb, sb] = plan.knots[k + 1];
      double sum = 0;
      for (int g = fa; g < fb; ++g) sum += speed[g];
      // A model that stands still in this stretch: walk it evenly. Timed waypoints are met
      // exactly (their speeds were checked when the request was validated); a derived end
      // only within bounds, so the style's pace survives a poor length estimate.
      const bool derived = plan.derived_end && k + 2 == plan.knots.size();
      scale = sum <= 1e-6 ? -1.0
              : derived   ? std::clamp((sb - sa) / sum, plan.speed_scale_min, plan.speed_scale_max)
                          : (sb - sa) / sum;
    }
    const double step = scale >= 0 ? speed[f] * scale
                                   : (plan.knots[k + 1].second - plan.knots[k].second) /
                                         std::max(1, plan.knots[k + 1].first - plan.knots[k].first);
    s[f + 1] = s[f] + step;
  }

  // 3. Positions on the path (its corners were rounded when the plan was made), smoothed
  // over a couple of frames: the rounded path is still a polyline, and its vertices would
  // otherwise reach every joint as a jerk.
  for (int f = 0; f <= F; ++f) {
    const auto [x, z] = plan.path.At(s[f]);
    tmp[f] = x;
    tmp2[f] = z;
  }
  GaussianSmooth(tmp, F + 1, kPositionSigma, qx);
  GaussianSmooth(tmp2, F + 1, kPositionSigma, qz);
  const double ox = start.position.x - qx[0], oz = start.position.z - qz[0];
  for (int f = 0; f <= F; ++f) {
    const double w = std::exp(-f / kStartBlend);
    qx[f] += ox * w;
    qz[f] += oz * w;
  }

  // The model's sway across its own smoothed direction of travel, carried over to the path.
  GaussianSmooth(px, F + 1, kResidualSigma, tmp);
  GaussianSmooth(pz, F + 1, kResidualSigma, tmp2);
  for (int f = 0; f <= F; ++f) {
    const int a = std::min(f, F - 1);
    const double dir = std::atan2(tmp[a + 1] - tmp[a], tmp2[a + 1] - tmp2[a]);
    sway[f] = (px[f] - tmp[f]) * std::cos(dir) - (pz[f] - tmp2[f]) * std::sin(dir);
  }
  // Path direction per frame, from the rounded positions (the path's own where standing),
  // smoothed like the heading of a walker who looks a few frames ahead.
  for (int f = 0; f <= F; ++f) {
    const int a = std::min(f, F - 1);
    const double dx = qx[a + 1] - qx[a], dz = qz[a + 1] - qz[a];
    tmp2[f] = std::hypot(dx, dz) > 0.05 ? std::atan2(dx, dz) : plan.path.DirectionYaw(s[f]);
  }
  Unwrap(tmp2, F + 1);
  GaussianSmooth(tmp2, F + 1, kHeadingSigma, psi);
  for (int f = 1; f <= F; ++f) {  // the sway, across the path direction; not at frame 0 (the start)
    qx[f] += sway[f] * std::cos(psi[f]) * (1 - std::exp(-f / kStartBlend));
    qz[f] -= sway[f] * std::sin(psi[f]) * (1 - std::exp(-f / kStartBlend));
  }

  // 4. Heading: path direction minus the model's travel direction, plus its twist residual;
  // turning in from the start heading, and towards the final facing.
  Unwrap(yaw, F + 1);
  GaussianSmooth(yaw, F + 1, kResidualSigma, tmp2);
  Unwrap(travel, F + 1);
  for (int f = 0; f <= F; ++f) psi[f] = psi[f] - travel[f] + (yaw[f] - tmp2[f]);
  Unwrap(psi, F + 1);
  const double turn_in = WrapAngle(start.yaw - psi[0]);
  const double in_frames = std::clamp(std::abs(turn_in) / (M_PI / 2) * 20.0, 1.0, 30.0);
  for (int f = 0; f <= F; ++f) psi[f] += turn_in * (1 - SmoothStep(f / in_frames));
  if (plan.final_yaw) {
    const double end_turn = WrapAngle(*plan.final_yaw - psi[F]);
    const double from = F - kFinalTurnFrames;
    for (int f = 0; f <= F; ++f) psi[f] += end_turn * SmoothStep((f - from) / kFinalTurnFrames);
  }

  // 5. Back to velocities in the heading frame and heading changes.
  for (int f = 0; f < F; ++f) {
    const double dx = qx[f + 1] - qx[f], dz = qz[f + 1] - qz[f];
    const double c = std::cos(psi[f]), sn = std::sin(psi[f]);
    lat(f) = static_cast<float>(dx * c - dz * sn);
    fwd(f) = static_cast<float>(dx * sn + dz * c);
    trn(f) = static_cast<float>(psi[f + 1] - psi[f]);
  }
}

}  // namespace walkgen
