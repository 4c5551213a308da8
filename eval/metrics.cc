#include "eval/metrics.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <random>
#include <utility>

#include "absl/strings/str_cat.h"

namespace walkgen::eval {

absl::StatusOr<Gaussian> FitGaussian(const FeatureRows& rows) {
  if (rows.size() < 2)
    return absl::InvalidArgumentError(absl::StrCat("a Gaussian fit needs at least 2 feature vectors, got ", rows.size()));
  const size_t d = rows[0].size();
  if (d == 0) return absl::InvalidArgumentError("feature vectors are empty");
  for (const auto& r : rows)
    if (r.size() != d)
      return absl::InvalidArgumentError(absl::StrCat("feature vectors differ in size (", r.size(), " vs ", d, ")"));
  Gaussian g;
  g.mean.assign(d, 0.0);
  for (const auto& r : rows)
    for (size_t k = 0; k < d; ++k) g.mean[k] += r[k];
  for (double& m : g.mean) m /= static_cast<double>(rows.size());
  g.cov.assign(d * d, 0.0);
  std::vector<double> c(d);
  for (const auto& r : rows) {
    for (size_t k = 0; k < d; ++k) c[k] = r[k] - g.mean[k];
    for (size_t i = 0; i < d; ++i)
      for (size_t j = i; j < d; ++j) g.cov[i * d + j] += c[i] * c[j];
  }
  const double denom = static_cast<double>(rows.size() - 1);
  for (size_t i = 0; i < d; ++i)
    for (size_t j = i; j < d; ++j) {
      g.cov[i * d + j] /= denom;
      g.cov[j * d + i] = g.cov[i * d + j];
    }
  return g;
}

void SymmetricEigen(const std::vector<double>& matrix, int n, std::vector<double>* values,
                    std::vector<double>* vectors) {
  std::vector<double> a = matrix;
  std::vector<double>& v = *vectors;
  v.assign(static_cast<size_t>(n) * n, 0.0);
  for (int i = 0; i < n; ++i) v[i * n + i] = 1.0;
  auto A = [&](int i, int j) -> double& { return a[static_cast<size_t>(i) * n + j]; };
  double total = 0;
  for (double x : a) total += x * x;
  for (int sweep = 0; sweep < 100; ++sweep) {
    double off = 0;
    for (int i = 0; i < n; ++i)
      for (int j = i + 1; j < n; ++j) off += A(i, j) * A(i, j);
    // Converged when the off-diagonal mass is negligible against the whole matrix.
    if (off <= 1e-30 * std::max(total, 1e-300)) break;
    for (int p = 0; p < n; ++p) {
      for (int q = p + 1; q < n; ++q) {
        const double apq = A(p, q);
        if (apq == 0.0) continue;
        // Rotation that zeroes A(p, q) (Golub & Van Loan, symmetric Schur decomposition).
        const double theta = (A(q, q) - A(p, p)) / (2.0 * apq);
        const double t = (theta >= 0 ? 1.0 : -1.0) / (std::abs(theta) + std::sqrt(theta * theta + 1.0));
        const double c = 1.0 / std::sqrt(t * t + 1.0), s = t * c;
        for (int k = 0; k < n; ++k) {
          const double akp = A(k, p), akq = A(k, q);
          A(k, p) = c * akp - s * akq;
          A(k, q) = s * akp + c * akq;
        }
        for (int k = 0; k < n; ++k) {
          const double apk = A(p, k), aqk = A(q, k);
          A(p, k) = c * apk - s * aqk;
          A(q, k) = s * apk + c * aqk;
        }
        for (int k = 0; k < n; ++k) {
          const double vkp = v[k * n + p], vkq = v[k * n + q];
          v[k * n + p] = c * vkp - s * vkq;
          v[k * n + q] = s * vkp + c * vkq;
        }
      }
    }
  }
  values->resize(n);
  for (int i = 0; i < n; ++i) (*values)[i] = A(i, i);
}

namespace {

// Square root of a symmetric positive semi-definite matrix.
std::vector<double> SqrtPsd(const std::vector<double>& m, int n) {
  std::vector<double> w, v;
  SymmetricEigen(m, n, &w, &v);
  std::vector<double> out(static_cast<size_t>(n) * n, 0.0);
  for (int k = 0; k < n; ++k) {
    const double s = std::sqrt(std::max(w[k], 0.0));
    if (s == 0) continue;
    for (int i = 0; i < n; ++i) {
      const double vi = v[i * n + k] * s;
      for (int j = 0; j < n; ++j) out[i * n + j] += vi * v[j * n + k];
    }
  }
  return out;
}

std::vector<double> MatMul(const std::vector<double>& a, const std::vector<double>& b, int n) {
  std::vector<double> out(static_cast<size_t>(n) * n, 0.0);
  for (int i = 0; i < n; ++i)
    for (int k = 0; k < n; ++k) {
      const double aik = a[i * n + k];
      for (int j = 0; j < n; ++j) out[i * n + j] += aik * b[k * n + j];
    }
  return out;
}

double Distance(const std::vector<double>& a, const std::vector<double>& b) {
  double s = 0;
  for (size_t k = 0; k < a.size(); ++k) s += (a[k] - b[k]) * (a[k] - b[k]);
  return std::sqrt(s);
}

// Mean distance over up to `pairs` pairs of distinct members of `idx`: every pair when
// there are few enough, else random pairs of distinct members.
double MeanPairDistance(const FeatureRows& rows, const std::vector<int>& idx, int pairs, std::mt19937_64* rng) {
  const int64_t n = static_cast<int64_t>(idx.size());
  if (n < 2 || pairs <= 0) return 0.0;
  double sum = 0;
  int64_t count = 0;
  if (n * (n - 1) / 2 <= pairs) {
    for (int64_t i = 0; i < n; ++i)
      for (int64_t j = i + 1; j < n; ++j, ++count) sum += Distance(rows[idx[i]], rows[idx[j]]);
  } else {
    std::uniform_int_distribution<int64_t> pick(0, n - 1);
    for (int k = 0; k < pairs; ++k, ++count) {
      const int64_t i = pick(*rng);
      int64_t j = pick(*rng);
      while (j == i) j = pick(*rng);
      sum += Distance(rows[idx[i]], rows[idx[j]]);
    }
  }
  return sum / count;
}

}  // namespace

absl::StatusOr<double> FrechetDistance(const Gaussian& a, const Gaussian& b) {
  const int n = a.dim();
  if (n == 0 || b.dim() != n || a.cov.size() != static_cast<size_t>(n) * n || b.cov.size() != a.cov.size())
    return absl::InvalidArgumentError(absl::StrCat("Fréchet distance of Gaussians of dimension ", a.dim(), " and ", b.dim()));
  double mean_term = 0;
  for (int k = 0; k < n; ++k) mean_term += (a.mean[k] - b.mean[k]) * (a.mean[k] - b.mean[k]);
  double trace = 0;
  for (int k = 0; k < n; ++k) trace += a.cov[k * n + k] + b.cov[k * n + k];
  // tr((S1 S2)^1/2) = tr((S1^1/2 S2 S1^1/2)^1/2); the latter is symmetric PSD, so its
  // square root's trace is the sum of the square roots of its eigenvalues.
  const std::vector<double> s1h = SqrtPsd(a.cov, n);
  std::vector<double> m = MatMul(MatMul(s1h, b.cov, n), s1h, n);
  for (int i = 0; i < n; ++i)
    for (int j = i + 1; j < n; ++j) m[i * n + j] = m[j * n + i] = 0.5 * (m[i * n + j] + m[j * n + i]);
  std::vector<double> w, v;
  SymmetricEigen(m, n, &w, &v);
  double cross = 0;
  for (double x : w) cross += std::sqrt(std::max(x, 0.0));
  return std::max(0.0, mean_term + trace - 2.0 * cross);
}

double Diversity(const FeatureRows& rows, int pairs, uint64_t seed) {
  std::vector<int> idx(rows.size());
  for (size_t i = 0; i < rows.size(); ++i) idx[i] = static_cast<int>(i);
  std::mt19937_64 rng(seed);
  return MeanPairDistance(rows, idx, pairs, &rng);
}

double Multimodality(const FeatureRows& rows, const std::vector<int>& labels, int pairs_per_condition,
                     uint64_t seed, int* conditions_used) {
  std::map<int, std::vector<int>> by_label;
  for (size_t i = 0; i < rows.size() && i < labels.size(); ++i) by_label[labels[i]].push_back(static_cast<int>(i));
  std::mt19937_64 rng(seed);
  double sum = 0;
  int used = 0;
  for (const auto& [label, idx] : by_label) {
    if (idx.size() < 2) continue;
    sum += MeanPairDistance(rows, idx, pairs_per_condition, &rng);
    ++used;
  }
  if (conditions_used) *conditions_used = used;
  return used ? sum / used : 0.0;
}

void FootSkating::Add(const FeatureSpec& spec, int num_joints, const std::vector<Vec3>& p, int frames, double fps) {
  for (int c = 0; c < 4; ++c) {
    const int j = spec.contact_joints[c];
    const double hmax = (c % 2 == 0) ? spec.contact.heel_height : spec.contact.toe_height;
    for (int f = 0; f + 1 < frames; ++f) {
      ++joint_frames;
      const Vec3& p0 = p[static_cast<size_t>(f) * num_joints + j];
      if (p0.y >= hmax) continue;
      const Vec3& p1 = p[static_cast<size_t>(f + 1) * num_joints + j];
      const double speed = std::hypot(p1.x - p0.x, p1.z - p0.z) * fps;
      speed_sum += speed;
      ++contact_frames;
      if (speed > kSlidingSpeed) ++sliding_frames;
    }
  }
}

void Jitter::Add(const FeatureSpec& spec, int num_joints, const std::vector<Vec3>& p, int frames, double fps) {
  const double scale = fps * fps * fps;
  for (int f = 0; f + 3 < frames; ++f) {
    for (int j : spec.body) {
      auto at = [&](int k) { return p[static_cast<size_t>(f + k) * num_joints + j]; };
      const Vec3 d3 = at(3) - at(2) * 3.0 + at(1) * 3.0 - at(0);
      sum += d3.Norm() * scale;
      ++count;
    }
  }
}

void KneeFlexion::Add(const FeatureSpec& spec, const Skeleton& skeleton, const std::vector<Vec3>& p, int frames) {
  const int J = skeleton.NumJoints();
  for (int side = 0; side < 2; ++side) {
    const int ankle = spec.contact_joints[2 * side];
    const int knee = skeleton.joints[ankle].parent;
    const int hip = knee >= 0 ? skeleton.joints[knee].parent : -1;
    if (hip < 0 || frames < 1) continue;
    double lo = 1e9, hi = -1e9;
    for (int f = 0; f < frames; ++f) {
      auto at = [&](int j) { return p[static_cast<size_t>(f) * J + j]; };
      const Vec3 thigh = at(knee) - at(hip), shin = at(ankle) - at(knee);
      const double c = thigh.Dot(shin) / std::max(1e-9, thigh.Norm() * shin.Norm());
      const double deg = std::acos(std::clamp(c, -1.0, 1.0)) * 180.0 / M_PI;
      lo = std::min(lo, deg);
      hi = std::max(hi, deg);
    }
    range_sum += hi - lo;
    ++count;
  }
}

double RootTrajectoryDeviation(const FeatureSpec& spec, const Skeleton& skeleton, const Motion& a, const Motion& b) {
  const std::vector<Vec3> pa = JointPositions(skeleton, a), pb = JointPositions(skeleton, b);
  const int frames = std::min(a.num_frames, b.num_frames);
  const int J = skeleton.NumJoints();
  if (frames <= 0) return 0.0;
  double sum = 0;
  for (int f = 0; f < frames; ++f) {
    const Vec3& x = pa[static_cast<size_t>(f) * J + spec.root];
    const Vec3& y = pb[static_cast<size_t>(f) * J + spec.root];
    sum += std::hypot(x.x - y.x, x.z - y.z);
  }
  return sum / frames;
}

std::vector<double> PoseStatistics(const FeatureSpec& spec, const Skeleton& skeleton, const std::vector<Vec3>& p,
                                   int frames) {
  const int J = skeleton.NumJoints();
  std::vector<int> joints;
  for (int j : spec.body)
    if (j != spec.root) joints.push_back(j);
  std::vector<double> sum(joints.size() * 3, 0.0), sq(joints.size() * 3, 0.0);
  double height = 0, speed = 0;
  for (int f = 0; f < frames; ++f) {
    const Vec3* row = p.data() + static_cast<size_t>(f) * J;
    const Vec3& hips = row[spec.root];
    const double yaw = HeadingYaw(row[spec.left_hip], row[spec.right_hip]);
    const double c = std::cos(yaw), s = std::sin(yaw);
    for (size_t k = 0; k < joints.size(); ++k) {
      const Vec3 d = row[joints[k]] - hips;
      // Into the heading frame: x to the character's left, z forward.
      const double v[3] = {d.x * c - d.z * s, d.y, d.x * s + d.z * c};
      for (int a = 0; a < 3; ++a) {
        sum[k * 3 + a] += v[a];
        sq[k * 3 + a] += v[a] * v[a];
      }
    }
    height += hips.y;
    if (f + 1 < frames) {
      const Vec3& next = p[static_cast<size_t>(f + 1) * J + spec.root];
      speed += std::hypot(next.x - hips.x, next.z - hips.z);
    }
  }
  std::vector<double> out;
  const double n = std::max(frames, 1);
  for (size_t i = 0; i < sum.size(); ++i) out.push_back(sum[i] / n);
  for (size_t i = 0; i < sum.size(); ++i) out.push_back(std::sqrt(std::max(0.0, sq[i] / n - (sum[i] / n) * (sum[i] / n))));
  out.push_back(height / n);
  out.push_back(speed / std::max(frames - 1, 1));
  return out;
}

std::vector<double> GaitStatistics(const FeatureSpec& spec, const std::vector<Vec3>& p, int J, int frames,
                                   double fps) {
  if (frames < 8 || fps <= 0 || p.size() < static_cast<size_t>(frames) * J) return {0.0, 0.0, 0.0};
  auto at = [&](int f, int j) -> const Vec3& { return p[static_cast<size_t>(f) * J + j]; };
  auto yaw = [&](int f) { return HeadingYaw(at(f, spec.left_hip), at(f, spec.right_hip)); };
  const int quarter = frames / 4;
  auto mean_heading = [&](int from) {
    double c = 0, s = 0;
    for (int f = from; f < from + quarter; ++f) {
      c += std::cos(yaw(f));
      s += std::sin(yaw(f));
    }
    return std::atan2(s, c);
  };
  double turn = mean_heading(frames - quarter) - mean_heading(0);
  turn = std::remainder(turn, 2 * M_PI);
  const double turn_seconds = static_cast<double>(frames - quarter) / fps;
  // HeadingYaw is about +Y with 0 facing +Z, so a positive change turns towards +X: the
  // character's left (see PoseStatistics' heading frame).
  const double turn_rate = turn * 180.0 / M_PI / turn_seconds;
  double distance = 0;
  for (int f = 0; f + 1 < frames; ++f)
    distance += std::hypot(at(f + 1, spec.root).x - at(f, spec.root).x, at(f + 1, spec.root).z - at(f, spec.root).z);
  const double speed = distance * fps / (frames - 1);
  constexpr double kHysteresis = 2.0;  // cm
  const int left = spec.contact_joints[0], right = spec.contact_joints[2];
  int ahead = 0, steps = 0, first = -1, last = -1;  // ahead: +1 left foot ahead, -1 right, 0 not yet known
  for (int f = 0; f < frames; ++f) {
    const double y = yaw(f);
    const Vec3 d = at(f, left) - at(f, right);
    const double forward = d.x * std::sin(y) + d.z * std::cos(y);
    const int now = forward > kHysteresis ? 1 : forward < -kHysteresis ? -1 : ahead;
    if (ahead != 0 && now != ahead) {
      ++steps;
      if (first < 0) first = f;
      last = f;
    }
    ahead = now;
  }
  // Steps between the first and the last change, over the time between them: a count over
  // the window alone would move in quarter steps a second on 4-s windows.
  const double cadence = steps >= 3 ? (steps - 1) * fps / (last - first) : steps * fps / frames;
  return {turn_rate, speed, cadence};
}

std::vector<double> WithinConditionSd(const FeatureRows& rows, const std::vector<int>& labels) {
  for (const auto& r : rows)
    if (r.size() != rows[0].size()) return {};
  std::map<int, std::vector<size_t>> by;
  for (size_t i = 0; i < rows.size() && i < labels.size(); ++i) by[labels[i]].push_back(i);
  std::vector<double> var;
  int used = 0;
  for (const auto& [label, idx] : by) {
    if (idx.size() < 2) continue;
    const size_t D = rows[idx[0]].size();
    if (var.empty()) var.assign(D, 0.0);
    for (size_t d = 0; d < D && d < var.size(); ++d) {
      double m = 0, q = 0;
      for (size_t i : idx) m += rows[i][d] / idx.size();
      for (size_t i : idx) q += (rows[i][d] - m) * (rows[i][d] - m) / idx.size();
      var[d] += q;
    }
    ++used;
  }
  for (double& v : var) v = std::sqrt(v / used);
  return var;
}

FeatureRows Standardized(const FeatureRows& rows, const FeatureRows& reference) {
  if (reference.empty()) return rows;
  const size_t D = reference[0].size();
  std::vector<double> mean(D, 0.0), sd(D, 0.0);
  for (const auto& r : reference)
    for (size_t d = 0; d < D; ++d) mean[d] += r[d] / reference.size();
  for (const auto& r : reference)
    for (size_t d = 0; d < D; ++d) sd[d] += (r[d] - mean[d]) * (r[d] - mean[d]) / reference.size();
  FeatureRows out = rows;
  for (auto& r : out)
    for (size_t d = 0; d < D && d < r.size(); ++d)
      if (sd[d] > 1e-12) r[d] /= std::sqrt(sd[d]);
  return out;
}

double RootPathDeviation(const FeatureSpec& spec, const Skeleton& skeleton, const Motion& a, const Motion& b) {
  if (a.num_frames <= 0 || b.num_frames <= 0) return 0.0;
  const std::vector<Vec3> pa = JointPositions(skeleton, a), pb = JointPositions(skeleton, b);
  const int J = skeleton.NumJoints();
  auto root = [&](const std::vector<Vec3>& p, int f) -> const Vec3& { return p[static_cast<size_t>(f) * J + spec.root]; };
  double sum = 0;
  for (int f = 0; f < b.num_frames; ++f) {
    const double u = b.num_frames == 1 ? 0.0 : static_cast<double>(f) * (a.num_frames - 1) / (b.num_frames - 1);
    const int i = std::min(static_cast<int>(u), a.num_frames - 1), j = std::min(i + 1, a.num_frames - 1);
    const double w = u - i;
    const Vec3& x = root(pa, i);
    const Vec3& x1 = root(pa, j);
    const Vec3& y = root(pb, f);
    sum += std::hypot(x.x + (x1.x - x.x) * w - y.x, x.z + (x1.z - x.z) * w - y.z);
  }
  return sum / b.num_frames;
}

}  // namespace walkgen::eval
