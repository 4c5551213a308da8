#include "eval/evaluator.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <map>
#include <memory>
#include <set>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "eval/metrics.h"
#include "motion/dataset.h"
#include "base/status_macros.h"

namespace walkgen::eval {

namespace {

using Clock = std::chrono::steady_clock;

double Seconds(Clock::time_point since) { return std::chrono::duration<double>(Clock::now() - since).count(); }

struct Condition {
  int content = 0, style = 0;  // dataset (= catalogue) ids
  bool operator<(const Condition& o) const { return std::tie(content, style) < std::tie(o.content, o.style); }
  bool operator==(const Condition& o) const { return content == o.content && style == o.style; }
  int Key() const { return content * 1000 + style; }
};

// One set of motions measured the same way, real or generated.
struct MotionSet {
  std::vector<Features> features;  // unnormalised, as the classifier takes them
  std::vector<Condition> labels;
  std::vector<Motion> motions;     // kept only where needed (transfer inputs)
  std::vector<FootSkating> skate;  // per motion, so any subset can be summed
  std::vector<Jitter> jitter;
  std::vector<Classification> classes;

  void Resize(size_t n) {
    features.resize(n);
    skate.resize(n);
    jitter.resize(n);
  }
  void MeasurePoses(size_t i, const FeatureSpec& spec, const Skeleton& skeleton, const Motion& m, double fps) {
    const std::vector<Vec3> p = JointPositions(skeleton, m);
    skate[i].Add(spec, skeleton.NumJoints(), p, m.num_frames, fps);
    jitter[i].Add(spec, skeleton.NumJoints(), p, m.num_frames, fps);
  }
  int size() const { return static_cast<int>(features.size()); }
};

struct SetMetrics {
  int count = 0;
  double style_acc = 0, content_acc = 0;
  double diversity = 0, multimodality = 0;
  int mm_conditions = 0;
  double skate_speed = 0, skate_share = 0, contact_share = 0, jitter = 0;
  double frechet = -1;  // against real validation; -1 when not computed
};

Features SliceFeatures(const Features& f, int start, int length) {
  Features out;
  out.dim = f.dim;
  out.num_frames = length;
  out.data.assign(f.data.begin() + static_cast<size_t>(start) * f.dim,
                  f.data.begin() + static_cast<size_t>(start + length) * f.dim);
  return out;
}

// The middle `frames` frames of a clip (all of it when shorter).
Features CenterWindow(const Features& f, int frames) {
  const int len = std::min(frames, f.num_frames);
  return SliceFeatures(f, (f.num_frames - len) / 2, len);
}

// Decodes features back to poses, starting at the origin facing +Z; the height comes from
// the features, so foot heights are the real ones.
Motion ToMotion(const FeatureSpec& spec, const Skeleton& skeleton, const Features& f, double fps) {
  return Decode(spec, skeleton, f, RootStart{}, 1.0 / fps);
}

FeatureRows Embeddings(const MotionSet& s, const std::vector<int>& idx) {
  FeatureRows rows;
  for (int i : idx) rows.push_back(s.classes[i].embedding);
  return rows;
}

std::vector<int> AllIndices(const MotionSet& s) {
  std::vector<int> idx(s.size());
  for (int i = 0; i < s.size(); ++i) idx[i] = i;
  return idx;
}

SetMetrics Measure(const MotionSet& s, const std::vector<int>& idx, const EvalOptions& o, uint64_t seed) {
  SetMetrics m;
  m.count = static_cast<int>(idx.size());
  if (idx.empty()) return m;
  int style_ok = 0, content_ok = 0;
  std::vector<int> cond;
  for (int i : idx) {
    style_ok += s.classes[i].style == s.labels[i].style;
    content_ok += s.classes[i].content == s.labels[i].content;
    cond.push_back(s.labels[i].Key());
  }
  m.style_acc = 100.0 * style_ok / idx.size();
  m.content_acc = 100.0 * content_ok / idx.size();
  const FeatureRows rows = Embeddings(s, idx);
  m.diversity = Diversity(rows, o.diversity_pairs, seed);
  m.multimodality = Multimodality(rows, cond, o.multimodality_pairs, seed + 1, &m.mm_conditions);
  FootSkating skate;
  Jitter jitter;
  for (int i : idx) {
    skate.speed_sum += s.skate[i].speed_sum;
    skate.contact_frames += s.skate[i].contact_frames;
    skate.sliding_frames += s.skate[i].sliding_frames;
    skate.joint_frames += s.skate[i].joint_frames;
    jitter.sum += s.jitter[i].sum;
    jitter.count += s.jitter[i].count;
  }
  m.skate_speed = skate.MeanSpeed();
  m.skate_share = 100.0 * skate.SlidingShare();
  m.contact_share = 100.0 * skate.ContactShare();
  m.jitter = jitter.Mean();
  return m;
}

absl::StatusOr<double> Frechet(const MotionSet& a, const std::vector<int>& ia, const MotionSet& b,
                               const std::vector<int>& ib) {
  ASSIGN_OR_RETURN(Gaussian ga, FitGaussian(Embeddings(a, ia)));
  ASSIGN_OR_RETURN(Gaussian gb, FitGaussian(Embeddings(b, ib)));
  return FrechetDistance(ga, gb);
}

absl::Status ClassifySet(const MotionClassifier& clf, MotionSet* s) {
  std::vector<const Features*> ptrs;
  for (const Features& f : s->features) ptrs.push_back(&f);
  ASSIGN_OR_RETURN(s->classes, clf.Classify(ptrs));
  return absl::OkStatus();
}

// Runs jobs to completion, at most `batch` per denoising pass; a finished job is decoded
// (as the server decodes it unless the options say otherwise),
// handed to `on_done` with its index and freed, and its slot refilled.
absl::Status RunJobs(MotionModel* model, std::vector<std::unique_ptr<DenoiseJob>> jobs, int batch,
                     const MotionModel::DecodeOptions& decode,
                     const std::function<absl::Status(size_t, const GeneratedMotion&)>& on_done,
                     const std::function<void(size_t, size_t)>& progress) {
  std::vector<size_t> active;
  size_t next = 0, finished = 0;
  while (finished < jobs.size()) {
    while (static_cast<int>(active.size()) < batch && next < jobs.size()) active.push_back(next++);
    std::vector<DenoiseJob*> ptrs;
    for (size_t i : active) ptrs.push_back(jobs[i].get());
    RETURN_IF_ERROR(model->Step(absl::MakeSpan(ptrs)));
    std::vector<size_t> still;
    for (size_t i : active) {
      if (!jobs[i]->done()) {
        still.push_back(i);
        continue;
      }
      ASSIGN_OR_RETURN(GeneratedMotion g, model->Decode(*jobs[i], decode));
      RETURN_IF_ERROR(on_done(i, g));
      jobs[i].reset();
      ++finished;
      if (progress) progress(finished, jobs.size());
    }
    active = std::move(still);
  }
  return absl::OkStatus();
}

// Logs at most every few seconds, and always the last line.
class Progress {
 public:
  Progress(const EvalOptions& o, std::string what) : o_(o), what_(std::move(what)), start_(Clock::now()) {}
  void operator()(size_t done, size_t total) {
    if (!o_.log) return;
    const double t = Seconds(start_);
    if (done != total && t - last_ < 5.0) return;
    last_ = t;
    const double rate = done / std::max(t, 1e-9);
    o_.log(absl::StrFormat("%s: %d/%d (%.2f/s, %.0f s elapsed, ETA %.0f s)", what_, done, total, rate, t,
                           (total - done) / std::max(rate, 1e-9)));
  }

 private:
  const EvalOptions& o_;
  std::string what_;
  Clock::time_point start_;
  double last_ = -1e9;
};

std::string Pct(double x) { return absl::StrFormat("%.1f%%", x); }
std::string Num(double x) { return absl::StrFormat("%.3g", x); }
std::string Verdict(bool ok) { return ok ? "PASS" : "MISS"; }

absl::Status CheckOptions(const EvalOptions& o) {
  if (o.samples_per_condition < 1) return absl::InvalidArgumentError("n: need at least 1 sample per condition");
  if (o.samplers.empty()) return absl::InvalidArgumentError("sampler: none given");
  if (o.batch < 1) return absl::InvalidArgumentError("batch: must be at least 1");
  if (o.diversity_pairs < 1 || o.multimodality_pairs < 1)
    return absl::InvalidArgumentError("diversity_pairs and multimodality_pairs must be positive");
  if (o.transfer && o.transfer_clips < 1) return absl::InvalidArgumentError("transfer_clips: must be at least 1");
  if (o.transfer && (o.transfer_seeds < 1 || o.transfer_seeds > 16))
    return absl::InvalidArgumentError("transfer_seeds: must be in [1, 16]");
  for (float s : o.strengths)
    if (!(s > 0 && s <= 1)) return absl::InvalidArgumentError(absl::StrCat("strengths: ", s, " is not in (0, 1]"));
  // Before minutes of data loading and sampling, not at the first decode.
  if (o.decode.lock_feet) return ValidateFootLockOptions(o.decode.foot_lock);
  return absl::OkStatus();
}

// Index of `name` in `names`, or -1.
int Find(const std::vector<std::string>& names, const std::string& name) {
  for (size_t i = 0; i < names.size(); ++i)
    if (names[i] == name) return static_cast<int>(i);
  return -1;
}

}  // namespace

std::string SamplerLabel(const SamplerSetting& s, int diffusion_steps) {
  if (s.sampler == SamplerKind::kDdpm) return absl::StrCat("ddpm-", diffusion_steps);
  return absl::StrCat("ddim-", s.steps > 0 ? s.steps : 20);
}

absl::StatusOr<std::string> RunEvaluation(const EvalOptions& o) {
  RETURN_IF_ERROR(CheckOptions(o));
  const auto t0 = Clock::now();
  auto log = [&](const std::string& s) {
    if (o.log) o.log(s);
  };

  // --- Model first: a bad model path should fail before minutes of data loading.
  ASSIGN_OR_RETURN(std::unique_ptr<MotionModel> model, MotionModel::Load(o.model_path));
  const ModelInfo& info = model->info();
  const double fps = info.fps;
  if (o.frames < info.min_frames || o.frames > info.max_frames)
    return absl::InvalidArgumentError(
        absl::StrCat("frames: ", o.frames, " out of the model's range [", info.min_frames, ", ", info.max_frames, "]"));
  for (const SamplerSetting& s : o.samplers) {
    if (s.sampler == SamplerKind::kDdpm && s.steps != 0 && s.steps != info.diffusion_steps)
      return absl::InvalidArgumentError(
          absl::StrCat("steps: DDPM runs all ", info.diffusion_steps, " steps; got ", s.steps, " (use DDIM for fewer)"));
    if (s.sampler == SamplerKind::kDdim && (s.steps < 0 || s.steps > info.diffusion_steps))
      return absl::InvalidArgumentError(absl::StrCat("steps: DDIM needs 1 to ", info.diffusion_steps, ", got ", s.steps));
  }

  // --- Real clips.
  ASSIGN_OR_RETURN(std::vector<ClipInfo> index, IndexDataset(o.data_dir));
  log(absl::StrCat("loading ", index.size(), " clips from ", o.data_dir));
  ASSIGN_OR_RETURN(LoadedDataset ds, LoadDataset(index));
  if (ds.skeleton.NumJoints() != info.skeleton.NumJoints())
    return absl::InvalidArgumentError(absl::StrCat("model skeleton has ", info.skeleton.NumJoints(),
                                                   " joints; the data's has ", ds.skeleton.NumJoints()));
  for (int j = 0; j < ds.skeleton.NumJoints(); ++j)
    if (ds.skeleton.joints[j].name != info.skeleton.joints[j].name)
      return absl::InvalidArgumentError(absl::StrCat("model skeleton joint ", j, " is '", info.skeleton.joints[j].name,
                                                     "'; the data's is '", ds.skeleton.joints[j].name, "'"));
  const FeatureSpec& spec = ds.spec;
  const Skeleton& skeleton = ds.skeleton;
  std::vector<int> train_pool, val_pool;
  for (size_t i = 0; i < ds.clips.size(); ++i)
    (ds.clips[i].info.split == Split::kTrain ? train_pool : val_pool).push_back(static_cast<int>(i));
  if (train_pool.empty() || val_pool.empty())
    return absl::InvalidArgumentError(absl::StrCat("data folder '", o.data_dir, "' has ", train_pool.size(),
                                                   " training and ", val_pool.size(), " validation clips; need both"));
  log(absl::StrFormat("%d training, %d validation clips (%.0f s)", train_pool.size(), val_pool.size(), Seconds(t0)));

  // Catalogue ids (dataset) -> model ids, by name.
  const int num_contents = static_cast<int>(ContentNames().size());
  const int num_styles = static_cast<int>(StyleNames().size());
  std::vector<int> model_content(num_contents), model_style(num_styles);
  for (int c = 0; c < num_contents; ++c) model_content[c] = Find(info.contents, ContentNames()[c]);
  for (int s = 0; s < num_styles; ++s) model_style[s] = Find(info.styles, StyleNames()[s]);

  // --- Classifier.
  std::unique_ptr<MotionClassifier> clf;
  if (!o.retrain_classifier) {
    absl::StatusOr<std::unique_ptr<MotionClassifier>> loaded = MotionClassifier::Load(o.classifier_path);
    if (loaded.ok() && (*loaded)->feature_dim() == spec.Dim() && (*loaded)->num_contents() == num_contents &&
        (*loaded)->num_styles() == num_styles) {
      clf = std::move(*loaded);
      log(absl::StrCat("classifier loaded from ", o.classifier_path));
    } else if (loaded.ok()) {
      log(absl::StrCat("classifier ", o.classifier_path, " does not fit this data; retraining"));
    } else if (!absl::IsNotFound(loaded.status())) {
      log(absl::StrCat("classifier not usable (", loaded.status().message(), "); retraining"));
    }
  }
  if (!clf) {
    log(absl::StrCat("training the classifier (", o.classifier.steps, " steps, batch ", o.classifier.batch, ")"));
    const auto tc = Clock::now();
    ASSIGN_OR_RETURN(clf, MotionClassifier::Train(ds.clips, train_pool, num_contents, num_styles, o.classifier,
                                                  [&](int step, double loss) {
                                                    log(absl::StrFormat("  classifier step %d/%d loss %.4f (%.0f s)", step,
                                                                        o.classifier.steps, loss, Seconds(tc)));
                                                  }));
    RETURN_IF_ERROR(clf->Save(o.classifier_path));
    log(absl::StrCat("classifier saved to ", o.classifier_path));
  }

  // --- Real reference sets: centre windows of the generated length.
  std::set<Condition> val_conditions, train_conditions;
  for (int i : val_pool) val_conditions.insert({ds.clips[i].info.content, ds.clips[i].info.style});
  for (int i : train_pool) train_conditions.insert({ds.clips[i].info.content, ds.clips[i].info.style});
  MotionSet real_val, real_train;
  real_val.Resize(val_pool.size());
  for (size_t k = 0; k < val_pool.size(); ++k) {
    const ClipFeatures& clip = ds.clips[val_pool[k]];
    real_val.features[k] = CenterWindow(clip.features, o.frames);
    real_val.labels.push_back({clip.info.content, clip.info.style});
    real_val.motions.push_back(ToMotion(spec, skeleton, real_val.features[k], fps));
    real_val.MeasurePoses(k, spec, skeleton, real_val.motions.back(), fps);
  }
  // The floor compares like with like: training clips of the validation conditions only.
  for (int i : train_pool) {
    const Condition c{ds.clips[i].info.content, ds.clips[i].info.style};
    if (!val_conditions.count(c)) continue;
    real_train.features.push_back(CenterWindow(ds.clips[i].features, o.frames));
    real_train.labels.push_back(c);
  }
  real_train.Resize(real_train.features.size());  // physical metrics unused for this set
  RETURN_IF_ERROR(ClassifySet(*clf, &real_val));
  RETURN_IF_ERROR(ClassifySet(*clf, &real_train));
  const SetMetrics real = Measure(real_val, AllIndices(real_val), o, o.seed);
  ASSIGN_OR_RETURN(const double floor_fd, Frechet(real_train, AllIndices(real_train), real_val, AllIndices(real_val)));
  const SetMetrics real_train_m = Measure(real_train, AllIndices(real_train), o, o.seed);
  log(absl::StrFormat("classifier on real validation: style %.1f%%, content %.1f%% (%d clips); floor FD %.3f",
                      real.style_acc, real.content_acc, real.count, floor_fd));

  // --- Conditions to generate.
  std::vector<Condition> conditions(val_conditions.begin(), val_conditions.end());
  if (o.all_pairs)
    for (const Condition& c : train_conditions)
      if (!val_conditions.count(c)) conditions.push_back(c);
  if (o.max_conditions > 0 && static_cast<int>(conditions.size()) > o.max_conditions) conditions.resize(o.max_conditions);
  for (const Condition& c : conditions)
    if (model_content[c.content] < 0 || model_style[c.style] < 0)
      return absl::InvalidArgumentError(absl::StrCat("the model has no '", ContentNames()[c.content], "' / '",
                                                     StyleNames()[c.style], "' in its catalogue"));

  // --- Generation, one sample set per sampler setting.
  std::vector<std::string> labels;
  std::vector<MotionSet> gens;
  std::vector<double> gen_seconds;
  for (const SamplerSetting& setting : o.samplers) {
    const std::string label = SamplerLabel(setting, info.diffusion_steps);
    MotionSet gen;
    std::vector<std::unique_ptr<DenoiseJob>> jobs;
    for (const Condition& c : conditions) {
      for (int k = 0; k < o.samples_per_condition; ++k) {
        SampleSpec s;
        s.content = model_content[c.content];
        s.style = model_style[c.style];
        // The seed depends only on (--seed, condition, k): a sample is the same whatever
        // else is evaluated.
        s.seed = (o.seed << 32) ^ (static_cast<uint64_t>(c.content) << 24) ^ (static_cast<uint64_t>(c.style) << 16) ^
                 static_cast<uint64_t>(k);
        s.frames = o.frames;
        s.sampler = setting.sampler;
        s.steps = setting.steps;
        s.guidance = o.guidance;
        ASSIGN_OR_RETURN(std::unique_ptr<DenoiseJob> job, model->NewJob(s));
        jobs.push_back(std::move(job));
        gen.labels.push_back(c);
      }
    }
    gen.Resize(jobs.size());
    log(absl::StrFormat("generating %d samples (%d conditions x %d) with %s, guidance %.2f, %d frames, batch %d",
                        jobs.size(), conditions.size(), o.samples_per_condition, label, o.guidance, o.frames, o.batch));
    const auto tg = Clock::now();
    Progress progress(o, "  " + label);
    RETURN_IF_ERROR(RunJobs(
        model.get(), std::move(jobs), o.batch, o.decode,
        [&](size_t i, const GeneratedMotion& g) -> absl::Status {
          // Re-encode the decoded poses, so generated motion reaches the classifier exactly
          // as real motion does (contacts from the poses, not the model's contact channel).
          ASSIGN_OR_RETURN(gen.features[i], Encode(spec, skeleton, g.motion));
          gen.MeasurePoses(i, spec, skeleton, g.motion, fps);
          return absl::OkStatus();
        },
        std::ref(progress)));
    gen_seconds.push_back(Seconds(tg));
    RETURN_IF_ERROR(ClassifySet(*clf, &gen));
    labels.push_back(label);
    gens.push_back(std::move(gen));
  }

  // --- Metrics on the comparable subset (validation conditions) and, with --all_pairs, the rest.
  std::vector<SetMetrics> comparable, others;
  for (size_t g = 0; g < gens.size(); ++g) {
    std::vector<int> in_val, out_val;
    for (int i = 0; i < gens[g].size(); ++i) (val_conditions.count(gens[g].labels[i]) ? in_val : out_val).push_back(i);
    SetMetrics a = Measure(gens[g], in_val, o, o.seed);
    SetMetrics b = Measure(gens[g], out_val, o, o.seed);
    if (in_val.size() >= 2 && real_val.size() >= 2) {
      ASSIGN_OR_RETURN(a.frechet, Frechet(gens[g], in_val, real_val, AllIndices(real_val)));
    }
    comparable.push_back(a);
    others.push_back(b);
  }

  // --- Report.
  std::string md;
  absl::StrAppend(&md, "# walkgen-eval report\n\n");
  absl::StrAppend(&md, "- model: `", o.model_path, "` (", info.version, ", ", info.parameters, " parameters)\n");
  absl::StrAppend(&md, "- data: ", train_pool.size(), " training / ", val_pool.size(), " validation clips\n");
  absl::StrAppend(&md, absl::StrFormat("- classifier: `%s`, %d steps; on real validation (centre %d-frame windows): "
                                       "style %.1f%%, content %.1f%%; on real training windows of the same conditions: "
                                       "style %.1f%%, content %.1f%%\n",
                                       o.classifier_path, clf->trained_steps(), o.frames, real.style_acc,
                                       real.content_acc, real_train_m.style_acc, real_train_m.content_acc));
  std::vector<std::string> cond_names;
  for (const Condition& c : conditions) cond_names.push_back(absl::StrCat(ContentNames()[c.content], "/", StyleNames()[c.style]));
  absl::StrAppend(&md, "- conditions evaluated (", conditions.size(), "): ", absl::StrJoin(cond_names, ", "), "\n");
  const std::string locking =
      o.decode.lock_feet ? absl::StrFormat("on (threshold %.2f, blend %d frames)", o.decode.foot_lock.threshold,
                                           o.decode.foot_lock.blend_frames)
                         : "off (raw feet)";
  absl::StrAppend(&md, absl::StrFormat("- %d samples per condition, %d frames, guidance %.2f, foot locking %s, seed %d; "
                                       "S_d = %d, S_l = %d\n",
                                       o.samples_per_condition, o.frames, o.guidance, locking, o.seed,
                                       o.diversity_pairs, o.multimodality_pairs));
  for (size_t g = 0; g < gens.size(); ++g)
    absl::StrAppend(&md, absl::StrFormat("- %s: %d samples in %.0f s (%.2f samples/s)\n", labels[g], gens[g].size(),
                                         gen_seconds[g], gens[g].size() / std::max(gen_seconds[g], 1e-9)));
  absl::StrAppend(&md, "\n## Generated vs real validation (validation conditions)\n\n");
  absl::StrAppend(&md, "| Metric | Real validation |");
  for (const std::string& l : labels) absl::StrAppend(&md, " Generated ", l, " |");
  absl::StrAppend(&md, " Target |\n|---|---|");
  for (size_t g = 0; g < labels.size(); ++g) absl::StrAppend(&md, "---|");
  absl::StrAppend(&md, "---|\n");
  auto row = [&](const std::string& name, const std::string& real_cell,
                 const std::function<std::string(const SetMetrics&)>& cell, const std::string& target) {
    absl::StrAppend(&md, "| ", name, " | ", real_cell, " |");
    for (const SetMetrics& m : comparable) absl::StrAppend(&md, " ", cell(m), " |");
    absl::StrAppend(&md, " ", target, " |\n");
  };
  row("Samples", absl::StrCat(real.count, " clips"), [](const SetMetrics& m) { return absl::StrCat(m.count); }, "");
  const double style_target = 0.9 * real.style_acc;
  row("Style accuracy", Pct(real.style_acc),
      [&](const SetMetrics& m) { return absl::StrCat(Pct(m.style_acc), " ", Verdict(m.style_acc >= style_target)); },
      absl::StrFormat(">= 90%% of real (%.1f%%)", style_target));
  row("Content accuracy", Pct(real.content_acc),
      [&](const SetMetrics& m) { return absl::StrCat(Pct(m.content_acc), " ", Verdict(m.content_acc >= 95.0)); },
      ">= 95%");
  row("Fréchet distance (real: train vs val floor)", Num(floor_fd),
      [&](const SetMetrics& m) {
        return m.frechet < 0 ? std::string("n/a") : absl::StrCat(Num(m.frechet), " ", Verdict(m.frechet <= 2 * floor_fd));
      },
      absl::StrFormat("<= 2x floor (%.3g)", 2 * floor_fd));
  row("Diversity", Num(real.diversity), [&](const SetMetrics& m) { return Num(m.diversity); }, "(reported)");
  row("Multimodality", absl::StrCat(Num(real.multimodality), " (", real.mm_conditions, " cond.)"),
      [&](const SetMetrics& m) {
        return absl::StrCat(Num(m.multimodality), " ",
                            Verdict(real.mm_conditions > 0 && std::abs(m.multimodality - real.multimodality) <=
                                                                  0.3 * real.multimodality));
      },
      absl::StrFormat("within 30%% of real (%.3g-%.3g)", 0.7 * real.multimodality, 1.3 * real.multimodality));
  row("Foot contact frames", Pct(real.contact_share), [&](const SetMetrics& m) { return Pct(m.contact_share); },
      "(reported)");
  row("Foot skating: mean contact speed (cm/s)", absl::StrFormat("%.2f", real.skate_speed),
      [&](const SetMetrics& m) { return absl::StrFormat("%.2f", m.skate_speed); }, "(reported)");
  row("Foot skating: contact frames > 10 cm/s", Pct(real.skate_share),
      [&](const SetMetrics& m) { return absl::StrCat(Pct(m.skate_share), " ", Verdict(m.skate_share <= 1.5 * real.skate_share)); },
      absl::StrFormat("<= 1.5x real (%.1f%%)", 1.5 * real.skate_share));
  row("Jitter (cm/s^3)", absl::StrFormat("%.0f", real.jitter),
      [&](const SetMetrics& m) { return absl::StrFormat("%.0f", m.jitter); }, "(reported)");

  // Per-style accuracy on the comparable set: where style recognition fails.
  absl::StrAppend(&md, "\n### Style accuracy by style (validation conditions)\n\n| Style | Real validation |");
  for (const std::string& l : labels) absl::StrAppend(&md, " ", l, " |");
  absl::StrAppend(&md, "\n|---|---|");
  for (size_t g = 0; g < labels.size(); ++g) absl::StrAppend(&md, "---|");
  absl::StrAppend(&md, "\n");
  std::set<int> val_styles;
  for (const Condition& c : val_conditions) val_styles.insert(c.style);
  auto style_acc = [](const MotionSet& s, int style, bool val_only, const std::set<Condition>& vc) {
    int n = 0, ok = 0;
    for (int i = 0; i < s.size(); ++i) {
      if (s.labels[i].style != style || (val_only && !vc.count(s.labels[i]))) continue;
      ++n;
      ok += s.classes[i].style == style;
    }
    return n ? absl::StrFormat("%.0f%% (%d)", 100.0 * ok / n, n) : std::string("-");
  };
  for (int st : val_styles) {
    absl::StrAppend(&md, "| ", StyleNames()[st], " | ", style_acc(real_val, st, false, val_conditions), " |");
    for (const MotionSet& g : gens) absl::StrAppend(&md, " ", style_acc(g, st, true, val_conditions), " |");
    absl::StrAppend(&md, "\n");
  }

  if (o.all_pairs) {
    absl::StrAppend(&md, "\n## Conditions without validation clips (dataset-1 only)\n\n");
    absl::StrAppend(&md, "No real counterpart: the classifier was trained on these very clips (1-2 per cell), so the "
                         "accuracies say whether a sample resembles them.\n\n| Metric |");
    for (const std::string& l : labels) absl::StrAppend(&md, " ", l, " |");
    absl::StrAppend(&md, "\n|---|");
    for (size_t g = 0; g < labels.size(); ++g) absl::StrAppend(&md, "---|");
    absl::StrAppend(&md, "\n| Samples |");
    for (const SetMetrics& m : others) absl::StrAppend(&md, " ", m.count, " |");
    absl::StrAppend(&md, "\n| Style accuracy |");
    for (const SetMetrics& m : others) absl::StrAppend(&md, " ", Pct(m.style_acc), " |");
    absl::StrAppend(&md, "\n| Content accuracy |");
    for (const SetMetrics& m : others) absl::StrAppend(&md, " ", Pct(m.content_acc), " |");
    absl::StrAppend(&md, "\n| Multimodality |");
    for (const SetMetrics& m : others) absl::StrAppend(&md, " ", Num(m.multimodality), " |");
    absl::StrAppend(&md, "\n| Foot skating: contact frames > 10 cm/s |");
    for (const SetMetrics& m : others) absl::StrAppend(&md, " ", Pct(m.skate_share), " |");
    absl::StrAppend(&md, "\n| Jitter (cm/s^3) |");
    for (const SetMetrics& m : others) absl::StrAppend(&md, " ", absl::StrFormat("%.0f", m.jitter), " |");
    absl::StrAppend(&md, "\n");
  }

  // --- Style transfer.
  if (o.transfer) {
    std::vector<int> clips;
    const int n = std::min<int>(o.transfer_clips, static_cast<int>(val_pool.size()));
    for (int k = 0; k < n; ++k) clips.push_back(static_cast<int>(static_cast<int64_t>(k) * val_pool.size() / n));
    struct Cell {
      double deviation = 0;
      int count = 0, target = 0, source = 0, content = 0;
    };
    std::vector<Cell> cells(o.strengths.size() + 1);  // last: the input itself
    std::vector<std::unique_ptr<DenoiseJob>> jobs;
    struct Meta {
      int clip, target, strength;
    };
    std::vector<Meta> meta;
    for (int k : clips) {
      const Motion& input = real_val.motions[k];
      if (input.num_frames < info.min_frames) continue;
      for (int st : val_styles) {
        if (st == real_val.labels[k].style) continue;
        for (size_t si = 0; si < o.strengths.size(); ++si) {
          for (int rep = 0; rep < o.transfer_seeds; ++rep) {
            TransferSpec t;
            t.input = input;
            t.style = model_style[st];
            t.content = model_content[real_val.labels[k].content];
            t.strength = o.strengths[si];
            t.seed = (o.seed << 32) ^ (static_cast<uint64_t>(rep) << 24) ^ (static_cast<uint64_t>(k) << 12) ^
                     (static_cast<uint64_t>(st) << 4) ^ si;
            t.sampler = o.transfer_sampler;
            t.guidance = o.transfer_guidance;
            ASSIGN_OR_RETURN(std::unique_ptr<DenoiseJob> job, model->NewTransferJob(t));
            jobs.push_back(std::move(job));
            meta.push_back({k, st, static_cast<int>(si)});
          }
        }
        // The untouched input, scored against the same target: the chance-level reference.
        Cell& c = cells.back();
        ++c.count;
        c.target += real_val.classes[k].style == st;
        c.source += real_val.classes[k].style == real_val.labels[k].style;
        c.content += real_val.classes[k].content == real_val.labels[k].content;
      }
    }
    log(absl::StrFormat("style transfer: %d jobs (%d clips x other validation styles x %d strengths x %d seeds)",
                        jobs.size(), clips.size(), o.strengths.size(), o.transfer_seeds));
    std::vector<Features> out_features(jobs.size());
    std::vector<double> deviation(jobs.size());
    Progress progress(o, "  transfer");
    RETURN_IF_ERROR(RunJobs(
        model.get(), std::move(jobs), o.batch, o.decode,
        [&](size_t i, const GeneratedMotion& g) -> absl::Status {
          ASSIGN_OR_RETURN(out_features[i], Encode(spec, skeleton, g.motion));
          deviation[i] = RootTrajectoryDeviation(spec, skeleton, real_val.motions[meta[i].clip], g.motion);
          return absl::OkStatus();
        },
        std::ref(progress)));
    std::vector<const Features*> ptrs;
    for (const Features& f : out_features) ptrs.push_back(&f);
    ASSIGN_OR_RETURN(std::vector<Classification> cls, clf->Classify(ptrs));
    for (size_t i = 0; i < cls.size(); ++i) {
      Cell& c = cells[meta[i].strength];
      const Condition& src = real_val.labels[meta[i].clip];
      ++c.count;
      c.deviation += deviation[i];
      c.target += cls[i].style == meta[i].target;
      c.source += cls[i].style == src.style;
      c.content += cls[i].content == src.content;
    }
    // Seed spread per strength: the mean classifier-embedding distance between the seeds of
    // one (clip, target) transfer, i.e. Multimodality with that pair as the condition.
    std::vector<double> spread(o.strengths.size(), 0.0);
    if (o.transfer_seeds > 1) {
      for (size_t si = 0; si < o.strengths.size(); ++si) {
        FeatureRows rows;
        std::vector<int> group;
        for (size_t i = 0; i < cls.size(); ++i) {
          if (meta[i].strength != static_cast<int>(si)) continue;
          rows.push_back(cls[i].embedding);
          group.push_back(meta[i].clip * 1000 + meta[i].target);
        }
        spread[si] = Multimodality(rows, group, o.multimodality_pairs, o.seed + 7);
      }
    }
    absl::StrAppend(&md, "\n## Style transfer (", clips.size(), " validation clips x every other validation style x ",
                    o.transfer_seeds, o.transfer_seeds == 1 ? " seed, " : " seeds, ",
                    o.transfer_sampler == SamplerKind::kDdpm ? "DDPM" : "DDIM",
                    absl::StrFormat(", guidance %.2f)\n\n", o.transfer_guidance));
    if (o.transfer_seeds > 1)
      absl::StrAppend(&md, "Seed spread: mean classifier-embedding distance between the ", o.transfer_seeds,
                      " seeds of one (clip, target style) transfer. A deterministic transfer method gives one "
                      "answer per input and style, a spread of 0; for scale, the spread between real clips of "
                      "one condition (Multimodality above) is ",
                      Num(real.multimodality), ".\n\n");
    absl::StrAppend(&md, "| Strength | Transfers | Root-path deviation (cm) | Target style recognised | "
                         "Source style still recognised | Content recognised | Seed spread |\n"
                         "|---|---|---|---|---|---|---|\n");
    auto pct = [](int a, int n) { return n ? Pct(100.0 * a / n) : std::string("-"); };
    for (size_t si = 0; si <= o.strengths.size(); ++si) {
      const Cell& c = cells[si];
      const std::string name = si < o.strengths.size() ? absl::StrFormat("%.2f", o.strengths[si]) : "input (none)";
      absl::StrAppend(&md, "| ", name, " | ", c.count, " | ",
                      si < o.strengths.size() && c.count ? absl::StrFormat("%.1f", c.deviation / c.count) : "0",
                      " | ", pct(c.target, c.count), " | ", pct(c.source, c.count), " | ", pct(c.content, c.count),
                      " | ", si < o.strengths.size() && o.transfer_seeds > 1 ? Num(spread[si]) : "-", " |\n");
    }
  }
  absl::StrAppend(&md, absl::StrFormat("\nTotal evaluation time: %.0f s.\n", Seconds(t0)));
  return md;
}

}  // namespace walkgen::eval
