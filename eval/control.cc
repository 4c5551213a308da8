#include "eval/control.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <set>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/time/clock.h"
#include "base/status_macros.h"
#include "eval/metrics.h"
#include "motion/bvh.h"
#include "motion/dataset.h"
#include "motion/steering.h"

namespace walkgen::eval {
namespace {

using Points = std::vector<std::pair<double, double>>;

struct NamedPath {
  std::string name;
  Points points;  // from the start (0, 0), facing +Z
};

// Appends a straight stretch or an arc (radius, degrees; positive turns towards +X) to a
// path, continuing from its end and heading.
struct PathBuilder {
  Points points = {{0, 0}};
  double heading = 0;
  PathBuilder& Straight(double length) {
    points.emplace_back(points.back().first + length * std::sin(heading),
                        points.back().second + length * std::cos(heading));
    return *this;
  }
  PathBuilder& Arc(double radius, double degrees) {
    const int steps = std::max(2, static_cast<int>(std::abs(degrees) / 10));
    const double d = degrees * M_PI / 180 / steps;
    for (int i = 0; i < steps; ++i) {
      const double chord = 2 * radius * std::sin(std::abs(d) / 2);
      heading += d / 2;
      points.emplace_back(points.back().first + chord * std::sin(heading), points.back().second + chord * std::cos(heading));
      heading += d / 2;
    }
    return *this;
  }
  PathBuilder& Turn(double degrees) {
    heading += degrees * M_PI / 180;
    return *this;
  }
};

std::vector<NamedPath> TestPaths() {
  return {
      {"straight, 4 m", PathBuilder().Straight(400).points},
      {"arc, r = 150 cm, 180 deg", PathBuilder().Arc(150, 180).points},
      {"arc, r = 300 cm, 90 deg", PathBuilder().Arc(300, 90).points},
      {"arc, r = 600 cm, 45 deg", PathBuilder().Arc(600, 45).points},
      {"S-bend, 2 x 60 deg at r = 200 cm", PathBuilder().Arc(200, 60).Arc(200, -60).points},
      {"right angle, 3 m + 3 m", PathBuilder().Straight(300).Turn(90).Straight(300).points},
  };
}

// Runs jobs to completion, `batch` per denoising pass, and decodes each.
absl::StatusOr<std::vector<GeneratedMotion>> Generate(MotionModel* model, std::vector<std::unique_ptr<DenoiseJob>> jobs,
                                                      int batch, const MotionModel::DecodeOptions& decode) {
  std::vector<GeneratedMotion> out(jobs.size());
  for (size_t b = 0; b < jobs.size(); b += batch) {
    std::vector<DenoiseJob*> group;
    for (size_t i = b; i < std::min(jobs.size(), b + batch); ++i) group.push_back(jobs[i].get());
    while (!group.empty()) {
      RETURN_IF_ERROR(model->Step(absl::MakeSpan(group)));
      group.erase(std::remove_if(group.begin(), group.end(), [](DenoiseJob* j) { return j->done(); }), group.end());
    }
    for (size_t i = b; i < std::min(jobs.size(), b + batch); ++i) {
      ASSIGN_OR_RETURN(out[i], model->Decode(*jobs[i], decode));
    }
  }
  return out;
}

// The three seam quantities at frame f (needs f - 1 and f + 1).
struct Jumps {
  double root = 0;     // Hips acceleration, cm/s^2
  double angular = 0;  // mean change of the body joints' angular speed, rad/s per frame
  double accel = 0;    // mean body-joint acceleration, cm/s^2
};

double Angle(const Quat& a, const Quat& b) {  // of a^-1 b
  const Quat d = a.Conjugate() * b;
  return 2 * std::acos(std::min(1.0, std::abs(d.w)));
}

Jumps FrameJumps(const FeatureSpec& spec, const Motion& m, const std::vector<Vec3>& pos, int f, double fps) {
  const int J = m.num_joints;
  auto p = [&](int frame, int j) { return pos[static_cast<size_t>(frame) * J + j]; };
  Jumps out;
  out.root = (p(f + 1, spec.root) - p(f, spec.root) * 2 + p(f - 1, spec.root)).Norm() * fps * fps;
  for (int j : spec.body) {
    out.accel += (p(f + 1, j) - p(f, j) * 2 + p(f - 1, j)).Norm() * fps * fps;
    out.angular += std::abs(Angle(m.R(f, j), m.R(f + 1, j)) - Angle(m.R(f - 1, j), m.R(f, j))) * fps;
  }
  out.accel /= spec.body.size();
  out.angular /= spec.body.size();
  return out;
}

double Percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<size_t>(q * (v.size() - 1)))];
}

Motion Concat(const Motion& a, const Motion& b) {
  if (a.num_frames == 0) return b;
  Motion m = a;
  m.translations.insert(m.translations.end(), b.translations.begin(), b.translations.end());
  m.rotations.insert(m.rotations.end(), b.rotations.begin(), b.rotations.end());
  m.num_frames += b.num_frames;
  return m;
}

// Per-condition accumulation of what the report shows.
struct Tally {
  std::vector<double> mean_dist, max_dist, end_dist;
  int style_hits = 0, content_hits = 0, n = 0;
  FootSkating sliding;
  Jitter jitter;
};

struct Context {
  const ControlEvalOptions& o;
  MotionModel* model;
  const ModelInfo& info;
  const MotionClassifier& clf;
  double fps;

  absl::StatusOr<Classification> Classify(const Motion& m) const {
    ASSIGN_OR_RETURN(Features f, Encode(info.spec, info.skeleton, m));
    ASSIGN_OR_RETURN(std::vector<Classification> c, clf.Classify({&f}));
    return c[0];
  }
  void Physical(const Motion& m, Tally* t) const {
    const std::vector<Vec3> pos = JointPositions(info.skeleton, m);
    t->sliding.Add(info.spec, m.num_joints, pos, m.num_frames, fps);
    t->jitter.Add(info.spec, m.num_joints, pos, m.num_frames, fps);
  }
};

}  // namespace

absl::StatusOr<std::string> RunControlEvaluation(const ControlEvalOptions& o) {
  auto log = [&](const std::string& s) {
    if (o.log) o.log(s);
  };
  const absl::Time t0 = absl::Now();
  ASSIGN_OR_RETURN(std::unique_ptr<MotionModel> model, MotionModel::Load(o.model_path));
  if (!o.student_path.empty()) RETURN_IF_ERROR(model->AttachStudentFile(o.student_path));
  RETURN_IF_ERROR(ApplySamplingOverrides(o.sampling, model.get()));
  RETURN_IF_ERROR(model->CalibrateWalkSpeeds());
  const ModelInfo& info = model->info();
  ASSIGN_OR_RETURN(std::vector<ClipInfo> index, IndexDataset(o.data_dir));
  ASSIGN_OR_RETURN(LoadedDataset ds, LoadDataset(index));
  std::vector<int> train, val;
  for (size_t i = 0; i < ds.clips.size(); ++i) (ds.clips[i].info.split == Split::kTrain ? train : val).push_back(i);
  if (val.empty()) return absl::InvalidArgumentError("control evaluation: no validation clips in the data");

  std::unique_ptr<MotionClassifier> clf;
  if (absl::StatusOr<std::unique_ptr<MotionClassifier>> loaded = MotionClassifier::Load(o.classifier_path);
      loaded.ok() && (*loaded)->feature_dim() == info.spec.Dim()) {
    clf = std::move(loaded).value();
  } else {
    log(absl::StrCat("training the classifier (", o.classifier.steps, " steps)"));
    ASSIGN_OR_RETURN(clf, MotionClassifier::Train(ds.clips, train, static_cast<int>(info.contents.size()),
                                                  static_cast<int>(info.styles.size()), o.classifier));
    RETURN_IF_ERROR(clf->Save(o.classifier_path));
  }
  Context ctx{o, model.get(), info, *clf, info.fps};

  std::set<int> style_set;
  for (int i : val) style_set.insert(ds.clips[i].info.style);
  const std::vector<int> styles(style_set.begin(), style_set.end());
  const int walk = ContentId("walk");

  // Real reference: embeddings of the validation clips, and the frame-to-frame jumps.
  std::vector<Motion> real;
  FeatureRows real_rows;
  std::vector<double> real_root, real_ang, real_acc;
  for (int i : val) {
    Motion m = Decode(info.spec, info.skeleton, ds.clips[i].features, RootStart{}, 1.0 / info.fps);
    ASSIGN_OR_RETURN(Classification c, ctx.Classify(m));
    real_rows.push_back(c.embedding);
    const std::vector<Vec3> pos = JointPositions(info.skeleton, m);
    for (int f = 1; f + 1 < m.num_frames; ++f) {
      const Jumps j = FrameJumps(info.spec, m, pos, f, info.fps);
      real_root.push_back(j.root);
      real_ang.push_back(j.angular);
      real_acc.push_back(j.accel);
    }
    real.push_back(std::move(m));
  }
  const double p95_root = Percentile(real_root, 0.95), p95_ang = Percentile(real_ang, 0.95),
               p95_acc = Percentile(real_acc, 0.95);
  ASSIGN_OR_RETURN(Gaussian real_g, FitGaussian(real_rows));

  // --- Path following, and the same walks without a path ---
  const std::vector<NamedPath> paths = TestPaths();
  std::vector<std::unique_ptr<DenoiseJob>> jobs, free_jobs;
  struct Ask {
    int path, style;
  };
  std::vector<Ask> asks;
  for (size_t p = 0; p < paths.size(); ++p)
    for (int style : styles)
      for (int k = 0; k < o.seeds; ++k) {
        SampleSpec s;
        s.content = walk;
        s.style = style;
        s.seed = o.seed + 1000 * p + 10 * style + k;
        s.sampler = o.sampler;
        s.steps = o.steps;
        s.frames = 0;  // the style's own pace to the end of the path
        for (size_t i = 1; i < paths[p].points.size(); ++i)
          s.steering.path.push_back({paths[p].points[i].first, paths[p].points[i].second});
        ASSIGN_OR_RETURN(std::unique_ptr<DenoiseJob> job, model->NewJob(s));
        SampleSpec free = s;
        free.steering = SteeringSpec{};
        free.frames = model->Shape(*job).frames;
        ASSIGN_OR_RETURN(std::unique_ptr<DenoiseJob> free_job, model->NewJob(free));
        jobs.push_back(std::move(job));
        free_jobs.push_back(std::move(free_job));
        asks.push_back({static_cast<int>(p), style});
      }
  log(absl::StrFormat("path following: %d walks (and as many without a path)", jobs.size()));
  ASSIGN_OR_RETURN(std::vector<GeneratedMotion> steered, Generate(model.get(), std::move(jobs), o.batch, o.decode));
  ASSIGN_OR_RETURN(std::vector<GeneratedMotion> unsteered, Generate(model.get(), std::move(free_jobs), o.batch, o.decode));

  std::vector<Tally> by_path(paths.size());
  Tally steered_all, free_all;
  FeatureRows steered_rows, free_rows;
  for (size_t i = 0; i < asks.size(); ++i) {
    const Polyline line(paths[asks[i].path].points);
    const Motion& m = steered[i].motion;
    const std::vector<Vec3> pos = JointPositions(info.skeleton, m);
    double sum = 0, worst = 0;
    for (int f = 0; f < m.num_frames; ++f) {
      const Vec3& h = pos[static_cast<size_t>(f) * m.num_joints + info.spec.root];
      const double d = line.Distance(h.x, h.z);
      sum += d;
      worst = std::max(worst, d);
    }
    const Vec3& last = pos[static_cast<size_t>(m.num_frames - 1) * m.num_joints + info.spec.root];
    const auto& goal = paths[asks[i].path].points.back();
    Tally& t = by_path[asks[i].path];
    t.mean_dist.push_back(sum / m.num_frames);
    t.max_dist.push_back(worst);
    t.end_dist.push_back(std::hypot(last.x - goal.first, last.z - goal.second));
    ASSIGN_OR_RETURN(Classification c, ctx.Classify(m));
    ASSIGN_OR_RETURN(Classification cf, ctx.Classify(unsteered[i].motion));
    for (Tally* tt : {&t, &steered_all}) {
      tt->n++;
      tt->style_hits += c.style == asks[i].style;
      tt->content_hits += c.content == walk;
      ctx.Physical(m, tt);
    }
    free_all.n++;
    free_all.style_hits += cf.style == asks[i].style;
    free_all.content_hits += cf.content == walk;
    ctx.Physical(unsteered[i].motion, &free_all);
    steered_rows.push_back(c.embedding);
    free_rows.push_back(cf.embedding);
  }
  ASSIGN_OR_RETURN(Gaussian steered_g, FitGaussian(steered_rows));
  ASSIGN_OR_RETURN(Gaussian free_g, FitGaussian(free_rows));
  ASSIGN_OR_RETURN(double fd_steered, FrechetDistance(steered_g, real_g));
  ASSIGN_OR_RETURN(double fd_free, FrechetDistance(free_g, real_g));

  // --- Chains of continued segments with changing styles ---
  log(absl::StrFormat("chains: %d x %d segments of %d frames", o.chains, o.chain_segments, o.segment_frames));
  std::vector<Motion> chains(o.chains);
  for (int seg = 0; seg < o.chain_segments; ++seg) {
    std::vector<std::unique_ptr<DenoiseJob>> segs;
    for (int c = 0; c < o.chains; ++c) {
      SampleSpec s;
      s.content = walk;
      s.style = styles[(seg + 3 * c) % styles.size()];
      s.seed = o.seed + 7919 * c + seg;
      s.sampler = o.sampler;
      s.steps = o.steps;
      s.frames = o.segment_frames;
      if (seg > 0) {
        const int n = chains[c].num_frames;
        s.steering.history = SliceMotion(chains[c], n - std::min(n, o.history_frames), n);
      }
      ASSIGN_OR_RETURN(std::unique_ptr<DenoiseJob> job, model->NewJob(s));
      segs.push_back(std::move(job));
    }
    ASSIGN_OR_RETURN(std::vector<GeneratedMotion> out, Generate(model.get(), std::move(segs), o.batch, o.decode));
    for (int c = 0; c < o.chains; ++c) chains[c] = Concat(chains[c], out[c].motion);
  }
  std::vector<double> seam_root, seam_ang, seam_acc;
  Tally chain_tally;
  auto seam = [&](const Motion& m, const std::vector<Vec3>& pos, int k) {
    Jumps worst;
    for (int f : {k - 1, k}) {
      const Jumps j = FrameJumps(info.spec, m, pos, f, info.fps);
      worst.root = std::max(worst.root, j.root);
      worst.angular = std::max(worst.angular, j.angular);
      worst.accel = std::max(worst.accel, j.accel);
    }
    return worst;
  };
  for (const Motion& m : chains) {
    const std::vector<Vec3> pos = JointPositions(info.skeleton, m);
    for (int seg = 1; seg < o.chain_segments; ++seg) {
      const Jumps j = seam(m, pos, seg * o.segment_frames);
      seam_root.push_back(j.root);
      seam_ang.push_back(j.angular);
      seam_acc.push_back(j.accel);
    }
    ctx.Physical(m, &chain_tally);
  }

  // --- Continuation of real clips: their first second as history ---
  std::vector<std::unique_ptr<DenoiseJob>> cont;
  std::vector<int> cont_clips;
  for (size_t v = 0; v < val.size() && static_cast<int>(cont_clips.size()) < o.continuation_clips; ++v) {
    const Motion& m = real[v];
    if (m.num_frames < o.history_frames + 2) continue;
    SampleSpec s;
    s.content = ds.clips[val[v]].info.content;
    s.style = ds.clips[val[v]].info.style;
    s.seed = o.seed + 31 * v;
    s.sampler = o.sampler;
    s.steps = o.steps;
    s.frames = o.segment_frames;
    s.steering.history = SliceMotion(m, 0, o.history_frames);
    ASSIGN_OR_RETURN(std::unique_ptr<DenoiseJob> job, model->NewJob(s));
    cont.push_back(std::move(job));
    cont_clips.push_back(static_cast<int>(v));
  }
  log(absl::StrFormat("continuation: %d real clips", cont.size()));
  ASSIGN_OR_RETURN(std::vector<GeneratedMotion> continued, Generate(model.get(), std::move(cont), o.batch, o.decode));
  int cont_style = 0;
  std::vector<double> cont_root, cont_ang, cont_acc;
  for (size_t i = 0; i < continued.size(); ++i) {
    const int v = cont_clips[i];
    ASSIGN_OR_RETURN(Classification c, ctx.Classify(continued[i].motion));
    cont_style += c.style == ds.clips[val[v]].info.style;
    const Motion joined = Concat(SliceMotion(real[v], 0, o.history_frames), continued[i].motion);
    const std::vector<Vec3> pos = JointPositions(info.skeleton, joined);
    const Jumps j = seam(joined, pos, o.history_frames);
    cont_root.push_back(j.root);
    cont_ang.push_back(j.angular);
    cont_acc.push_back(j.accel);
  }

  if (!o.bvh_dir.empty()) {
    for (size_t i = 0; i < asks.size(); ++i)
      if (asks[i].path == static_cast<int>(paths.size()) - 1) {
        RETURN_IF_ERROR(WriteBvhFile(absl::StrCat(o.bvh_dir, "/path-right-angle.bvh"), {info.skeleton, steered[i].motion}));
        break;
      }
    RETURN_IF_ERROR(WriteBvhFile(absl::StrCat(o.bvh_dir, "/chain-10-segments.bvh"), {info.skeleton, chains[0]}));
  }

  // --- Report ---
  auto mean = [](const std::vector<double>& v) {
    double s = 0;
    for (double x : v) s += x;
    return v.empty() ? 0.0 : s / v.size();
  };
  auto maxv = [](const std::vector<double>& v) { return v.empty() ? 0.0 : *std::max_element(v.begin(), v.end()); };
  auto pct = [](int hits, int n) { return n ? 100.0 * hits / n : 0.0; };
  std::string r;
  absl::StrAppend(&r, "## Control: paths, continuation, chains (walkgen-eval --control)\n\n");
  absl::StrAppendFormat(&r,
                        "Model `%s` (%s), %s %d steps, foot locking %s; %d styles with validation clips x %d seeds "
                        "per path, content walk, each walked at the style's own pace (no length given) to the "
                        "path's end. %.0f s on this machine.\n\n",
                        o.model_path, info.version, SamplerName(o.sampler), o.steps,
                        o.decode.lock_feet ? "on" : "off", styles.size(), o.seeds, absl::ToDoubleSeconds(absl::Now() - t0));
  absl::StrAppend(&r, "| path | Hips from path, mean (cm) | max (cm) | end from last waypoint, mean / max (cm) | "
                      "style acc. | content walk |\n|---|---|---|---|---|---|\n");
  for (size_t p = 0; p < paths.size(); ++p) {
    const Tally& t = by_path[p];
    absl::StrAppendFormat(&r, "| %s | %.1f | %.1f | %.1f / %.1f | %.0f%% | %.0f%% |\n", paths[p].name,
                          mean(t.mean_dist), maxv(t.max_dist), mean(t.end_dist), maxv(t.end_dist),
                          pct(t.style_hits, t.n), pct(t.content_hits, t.n));
  }
  std::vector<double> all_mean, all_end;
  for (const Tally& t : by_path) {
    all_mean.insert(all_mean.end(), t.mean_dist.begin(), t.mean_dist.end());
    all_end.insert(all_end.end(), t.end_dist.begin(), t.end_dist.end());
  }
  absl::StrAppendFormat(&r, "| **all** | **%.1f** (goal <= 15) | %.1f | **%.1f / %.1f** (goal <= 20) | **%.0f%%** (goal >= 90%%) | %.0f%% |\n\n",
                        mean(all_mean), maxv(all_mean), mean(all_end), maxv(all_end),
                        pct(steered_all.style_hits, steered_all.n), pct(steered_all.content_hits, steered_all.n));
  absl::StrAppend(&r, "| the same walks | FD to real validation | style acc. | sliding contact frames | "
                      "mean contact speed (cm/s) | jitter (cm/s^3) |\n|---|---|---|---|---|---|\n");
  absl::StrAppendFormat(&r, "| with a path | %.1f (%.2fx of without; goal <= 1.25x) | %.0f%% | %.0f%% | %.1f | %.0f |\n",
                        fd_steered, fd_steered / fd_free, pct(steered_all.style_hits, steered_all.n),
                        100 * steered_all.sliding.SlidingShare(), steered_all.sliding.MeanSpeed(),
                        steered_all.jitter.Mean());
  absl::StrAppendFormat(&r, "| without | %.1f | %.0f%% | %.0f%% | %.1f | %.0f |\n\n", fd_free,
                        pct(free_all.style_hits, free_all.n), 100 * free_all.sliding.SlidingShare(),
                        free_all.sliding.MeanSpeed(), free_all.jitter.Mean());
  absl::StrAppendFormat(
      &r,
      "Seams, against the 95th percentile of the same quantity between consecutive frames of the %d real "
      "validation clips (root acceleration %.0f cm/s^2, joint angular-speed change %.2f rad/s per frame, "
      "joint acceleration %.0f cm/s^2):\n\n",
      val.size(), p95_root, p95_ang, p95_acc);
  absl::StrAppend(&r, "| seams | n | root accel., max / real p95 | angular-speed change, max / p95 | "
                      "joint accel., max / p95 | seams above any p95 |\n|---|---|---|---|---|---|\n");
  auto seam_row = [&](const char* name, const std::vector<double>& a, const std::vector<double>& b,
                      const std::vector<double>& c) {
    int above = 0;
    for (size_t i = 0; i < a.size(); ++i) above += a[i] > p95_root || b[i] > p95_ang || c[i] > p95_acc;
    absl::StrAppendFormat(&r, "| %s | %d | %.2f | %.2f | %.2f | %d |\n", name, a.size(), maxv(a) / p95_root,
                          maxv(b) / p95_ang, maxv(c) / p95_acc, above);
  };
  seam_row(absl::StrFormat("chains of %d x %.0f s, styles changing", o.chain_segments, o.segment_frames / info.fps).c_str(),
           seam_root, seam_ang, seam_acc);
  seam_row(absl::StrFormat("continuing %d real clips after %.0f s", continued.size(), o.history_frames / info.fps).c_str(),
           cont_root, cont_ang, cont_acc);
  absl::StrAppendFormat(&r,
                        "\nChained walks: jitter %.0f cm/s^3, sliding contact frames %.0f%%. Continuations of real "
                        "clips recognised as the clip's style: %.0f%% (%d of %d).\n",
                        chain_tally.jitter.Mean(), 100 * chain_tally.sliding.SlidingShare(),
                        pct(cont_style, static_cast<int>(continued.size())), cont_style, continued.size());
  return r;
}

}  // namespace walkgen::eval
