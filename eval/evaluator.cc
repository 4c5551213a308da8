#include "eval/evaluator.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <map>
#include <memory>
#include <functional>
#include <set>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "eval/jobs.h"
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
  std::vector<KneeFlexion> knees;
  std::vector<Classification> classes;

  void Resize(size_t n) {
    features.resize(n);
    skate.resize(n);
    jitter.resize(n);
    knees.resize(n);
  }
  void MeasurePoses(size_t i, const FeatureSpec& spec, const Skeleton& skeleton, const Motion& m, double fps) {
    const std::vector<Vec3> p = JointPositions(skeleton, m);
    skate[i].Add(spec, skeleton.NumJoints(), p, m.num_frames, fps);
    jitter[i].Add(spec, skeleton.NumJoints(), p, m.num_frames, fps);
    knees[i].Add(spec, skeleton, p, m.num_frames);
  }
  int size() const { return static_cast<int>(features.size()); }
};

struct SetMetrics {
  int count = 0;
  double style_acc = 0, content_acc = 0;
  double diversity = 0, multimodality = 0;
  int mm_conditions = 0;
  double skate_speed = 0, skate_share = 0, contact_share = 0, jitter = 0, knee_range = 0;
  double frechet = -1;  // against real validation; -1 when not computed
  // The same, each sample weighted so the conditions mix as in the real validation clips
  // (which the floor's training clips share, by the split's construction).
  double frechet_mixed = -1;
};

// An --eta flag as a spec's eta: only DDIM takes one, and a negative flag leaves the model's
// default.
std::optional<float> EvalEta(SamplerKind sampler, float flag) {
  if (sampler != SamplerKind::kDdim || flag < 0) return std::nullopt;
  return flag;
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

void MeasurePoses(const MotionSet& s, const std::vector<int>& idx, SetMetrics* m);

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
  MeasurePoses(s, idx, &m);
  return m;
}

// Sliding, jitter and knees of the motions `idx`, summed before dividing, so that a set's
// value weights every frame alike.
void MeasurePoses(const MotionSet& s, const std::vector<int>& idx, SetMetrics* m) {
  FootSkating skate;
  Jitter jitter;
  KneeFlexion knees;
  for (int i : idx) {
    knees.range_sum += s.knees[i].range_sum;
    knees.count += s.knees[i].count;
    skate.speed_sum += s.skate[i].speed_sum;
    skate.contact_frames += s.skate[i].contact_frames;
    skate.sliding_frames += s.skate[i].sliding_frames;
    skate.joint_frames += s.skate[i].joint_frames;
    jitter.sum += s.jitter[i].sum;
    jitter.count += s.jitter[i].count;
  }
  m->skate_speed = skate.MeanSpeed();
  m->skate_share = 100.0 * skate.SlidingShare();
  m->contact_share = 100.0 * skate.ContactShare();
  m->jitter = jitter.Mean();
  m->knee_range = knees.Mean();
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
  if (o.dataset1.enabled || o.dataset1.only) {
    if (o.dataset1.samples < 1) return absl::InvalidArgumentError("dataset1_n: need at least 1 sample per condition");
    if (o.dataset1.folds < 2) return absl::InvalidArgumentError("dataset1_folds: need at least 2 folds");
    if (o.dataset1.max_clips < 0) return absl::InvalidArgumentError("dataset1_max_clips: must not be negative");
  }
  if (o.decode.smooth_sigma) RETURN_IF_ERROR(ValidateSmoothSigma(*o.decode.smooth_sigma, "smooth_sigma"));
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

// One generated set: the samples of every condition with one sampler setting, measured.
struct GeneratedSet {
  std::string label;  // SamplerLabel
  MotionSet set;
  std::vector<uint64_t> seeds;  // per sample: its request's seed (walkgen-sample --seed makes it again)
  double seconds = 0;     // generation time
  SetMetrics comparable;  // on the validation conditions
  SetMetrics others;      // on the rest (--all_pairs)
};

// The real reference sets: centre windows of the generated length.
struct RealSets {
  std::set<Condition> val_conditions, train_conditions;
  MotionSet val;    // every validation clip, with its poses (transfer inputs)
  MotionSet train;  // training clips of the validation conditions: the Fréchet floor
  SetMetrics val_metrics, train_metrics;
  double floor_fd = 0;  // Fréchet distance, train vs validation
  // The same with the training windows weighted so that every condition counts alike, as
  // the generated sets' headline row does: what a model drawing real walks would measure there.
  double floor_fd_alike = 0;
  std::set<int> val_styles;
};

// One style transfer job's input clip (index into RealSets::val), target style and strength.
struct TransferMeta {
  int clip, target, strength;
};

// Transfer results per strength; the last cell is the untouched input, scored against the
// same targets: the chance-level reference.
struct TransferCell {
  double deviation = 0;       // time-aligned (sums)
  double path_deviation = 0;  // at the same fraction of the walk
  double length_ratio = 0;    // output frames / input frames
  int count = 0, target = 0, source = 0, content = 0;
  // Realism of the transfers (issue 16): their centre windows against the real validation
  // clips, measured like the generated sets; -1 / empty for the input row.
  double frechet = -1;
  SetMetrics metrics;
  double matched_plain_fd = -1;  // MatchedPlainFrechet, the same for every strength
  // The same with each plain sample as long as its transfer, measured on its centre window
  // like the transfer: realism lost to length, not to restyling.
  double matched_length_fd = -1;
};

// The pipeline's steps, in the order Run takes them; each reads what the earlier ones left.
class Evaluation {
 public:
  explicit Evaluation(const EvalOptions& o) : o_(o), t0_(Clock::now()) {}
  absl::StatusOr<std::string> Run();

 private:
  void Log(const std::string& s) const {
    if (o_.log) o_.log(s);
  }
  const ModelInfo& info() const { return model_->info(); }
  const FeatureSpec& spec() const { return ds_.spec; }
  const Skeleton& skeleton() const { return ds_.skeleton; }

  absl::Status LoadModel();
  absl::Status LoadRealClips(bool dataset1_only);
  void MapLabels();
  absl::Status GetClassifier();
  absl::Status BuildRealSets();
  absl::Status ChooseConditions();
  absl::StatusOr<GeneratedSet> Generate(const SamplerSetting& setting);
  absl::Status MeasureGenerated(GeneratedSet* g) const;

  std::string ModelLine() const {
    return absl::StrCat("- model: `", o_.model_path, "` (", info().version, ", ", info().parameters, " parameters, ",
                        info().styles.size(), " styles)\n");
  }
  std::string ReportHeader() const;
  std::string ComparisonTable() const;
  std::string StyleTable() const;
  std::string BreakdownTable() const;
  std::string SpreadSection() const;
  std::string FarthestSamples() const;
  std::string OtherPairsTable() const;

  absl::StatusOr<std::string> TransferSection();
  absl::StatusOr<std::vector<std::unique_ptr<DenoiseJob>>> TransferJobs(const std::vector<int>& clips,
                                                                        std::vector<TransferMeta>* meta,
                                                                        std::vector<TransferCell>* cells) const;
  std::vector<double> SeedSpread(const std::vector<Classification>& cls, const std::vector<TransferMeta>& meta) const;
  std::string TransferTable(size_t clips, const std::vector<TransferCell>& cells,
                            const std::vector<double>& spread) const;
  // Fréchet distance, jitter, sliding and knees of each strength's transfers.
  absl::Status MeasureTransferRealism(MotionSet* windows, const std::vector<TransferMeta>& meta,
                                      std::vector<TransferCell>* cells) const;
  // FD of plain samples (no input, no path) of the transfers' own (content, target style)
  // conditions, one per transfer of a strength: the baseline issue 16 names.
  struct MatchedPlain {
    double fd = -1, same_length_fd = -1;
  };
  absl::StatusOr<MatchedPlain> MatchedPlainFrechet(const std::vector<TransferMeta>& meta,
                                                   const std::vector<int>& lengths) const;

  const EvalOptions& o_;
  const Clock::time_point t0_;
  std::unique_ptr<MotionModel> model_;
  LoadedDataset ds_;
  std::vector<int> train_pool_, val_pool_;
  std::vector<int> model_content_, model_style_;  // catalogue (dataset) ids -> model ids, by name
  std::unique_ptr<MotionClassifier> clf_;
  RealSets real_;
  std::vector<Condition> conditions_;
  std::vector<std::string> not_in_model_;  // --all_pairs pairs the model has no name for
  std::vector<GeneratedSet> gens_;
};

// The model first: a bad model path or options it cannot run should fail before minutes of
// data loading.
absl::Status Evaluation::LoadModel() {
  ASSIGN_OR_RETURN(model_, MotionModel::Load(o_.model_path));
  if (!o_.student_path.empty()) RETURN_IF_ERROR(model_->AttachStudentFile(o_.student_path));
  RETURN_IF_ERROR(ApplySamplingOverrides(o_.sampling, model_.get()));
  const ModelInfo& info = model_->info();
  if (o_.frames < info.min_frames || o_.frames > info.max_frames)
    return absl::InvalidArgumentError(
        absl::StrCat("frames: ", o_.frames, " out of the model's range [", info.min_frames, ", ", info.max_frames, "]"));
  for (const SamplerSetting& s : o_.samplers) {
    if (s.sampler == SamplerKind::kDdpm && s.steps != 0 && s.steps != info.diffusion_steps)
      return absl::InvalidArgumentError(
          absl::StrCat("steps: DDPM runs all ", info.diffusion_steps, " steps; got ", s.steps, " (use DDIM for fewer)"));
    if (s.sampler == SamplerKind::kFast && !info.HasFastSampler())
      return absl::InvalidArgumentError("sampler: fast needs a few-step student (--fast_model)");
    if (s.sampler == SamplerKind::kFast && (s.steps < 0 || s.steps > info.sampling.max_fast_steps))
      return absl::InvalidArgumentError(
          absl::StrCat("steps: the few-step sampler needs 1 to ", info.sampling.max_fast_steps, ", got ", s.steps));
    if (s.sampler == SamplerKind::kDdim && (s.steps < 0 || s.steps > info.diffusion_steps))
      return absl::InvalidArgumentError(absl::StrCat("steps: DDIM needs 1 to ", info.diffusion_steps, ", got ", s.steps));
  }
  return absl::OkStatus();
}

// The real clips (with `dataset1_only` dataset-1's alone), on the model's skeleton (same
// joints in the same order), split.
absl::Status Evaluation::LoadRealClips(bool dataset1_only) {
  ASSIGN_OR_RETURN(std::vector<ClipInfo> index, IndexDataset(o_.data_dir));
  if (dataset1_only) {
    index.erase(std::remove_if(index.begin(), index.end(), [](const ClipInfo& c) { return c.dataset != 1; }),
                index.end());
    if (index.empty()) return absl::NotFoundError(absl::StrCat("data folder '", o_.data_dir, "' has no dataset-1 clips"));
  }
  Log(absl::StrCat("loading ", index.size(), " clips from ", o_.data_dir));
  ASSIGN_OR_RETURN(ds_, LoadDataset(index));
  const Skeleton& model_sk = info().skeleton;
  if (ds_.skeleton.NumJoints() != model_sk.NumJoints())
    return absl::InvalidArgumentError(absl::StrCat("model skeleton has ", model_sk.NumJoints(),
                                                   " joints; the data's has ", ds_.skeleton.NumJoints()));
  for (int j = 0; j < ds_.skeleton.NumJoints(); ++j)
    if (ds_.skeleton.joints[j].name != model_sk.joints[j].name)
      return absl::InvalidArgumentError(absl::StrCat("model skeleton joint ", j, " is '", model_sk.joints[j].name,
                                                     "'; the data's is '", ds_.skeleton.joints[j].name, "'"));
  for (size_t i = 0; i < ds_.clips.size(); ++i)
    (ds_.clips[i].info.split == Split::kTrain ? train_pool_ : val_pool_).push_back(static_cast<int>(i));
  if (dataset1_only) return absl::OkStatus();
  if (train_pool_.empty() || val_pool_.empty())
    return absl::InvalidArgumentError(absl::StrCat("data folder '", o_.data_dir, "' has ", train_pool_.size(),
                                                   " training and ", val_pool_.size(), " validation clips; need both"));
  Log(absl::StrFormat("%d training, %d validation clips (%.0f s)", train_pool_.size(), val_pool_.size(), Seconds(t0_)));
  return absl::OkStatus();
}

void Evaluation::MapLabels() {
  const int num_contents = static_cast<int>(ContentNames().size());
  const int num_styles = static_cast<int>(StyleNames().size());
  model_content_.resize(num_contents);
  model_style_.resize(num_styles);
  for (int c = 0; c < num_contents; ++c) model_content_[c] = Find(info().contents, ContentNames()[c]);
  for (int s = 0; s < num_styles; ++s) model_style_[s] = Find(info().styles, StyleNames()[s]);
}

// The cached classifier when it fits the data (and no retraining is asked for), else a
// freshly trained one, saved for the next run.
absl::Status Evaluation::GetClassifier() {
  const int num_contents = static_cast<int>(ContentNames().size());
  const int num_styles = static_cast<int>(StyleNames().size());
  if (!o_.retrain_classifier) {
    absl::StatusOr<std::unique_ptr<MotionClassifier>> loaded = MotionClassifier::Load(o_.classifier_path);
    if (loaded.ok() && (*loaded)->feature_dim() == spec().Dim() && (*loaded)->num_contents() == num_contents &&
        (*loaded)->num_styles() == num_styles) {
      clf_ = std::move(*loaded);
      Log(absl::StrCat("classifier loaded from ", o_.classifier_path));
      return absl::OkStatus();
    }
    if (loaded.ok()) {
      Log(absl::StrCat("classifier ", o_.classifier_path, " does not fit this data; retraining"));
    } else if (!absl::IsNotFound(loaded.status())) {
      Log(absl::StrCat("classifier not usable (", loaded.status().message(), "); retraining"));
    }
  }
  Log(absl::StrCat("training the classifier (", o_.classifier.steps, " steps, batch ", o_.classifier.batch, ")"));
  const auto tc = Clock::now();
  ASSIGN_OR_RETURN(clf_, MotionClassifier::Train(ds_.clips, train_pool_, num_contents, num_styles, o_.classifier,
                                                 [&](int step, double loss) {
                                                   Log(absl::StrFormat("  classifier step %d/%d loss %.4f (%.0f s)",
                                                                       step, o_.classifier.steps, loss, Seconds(tc)));
                                                 }));
  RETURN_IF_ERROR(clf_->Save(o_.classifier_path));
  Log(absl::StrCat("classifier saved to ", o_.classifier_path));
  return absl::OkStatus();
}

absl::Status Evaluation::BuildRealSets() {
  RealSets& r = real_;
  const double fps = info().fps;
  for (int i : val_pool_) r.val_conditions.insert({ds_.clips[i].info.content, ds_.clips[i].info.style});
  for (int i : train_pool_) r.train_conditions.insert({ds_.clips[i].info.content, ds_.clips[i].info.style});
  for (const Condition& c : r.val_conditions) r.val_styles.insert(c.style);
  r.val.Resize(val_pool_.size());
  for (size_t k = 0; k < val_pool_.size(); ++k) {
    const ClipFeatures& clip = ds_.clips[val_pool_[k]];
    r.val.features[k] = CenterWindow(clip.features, o_.frames);
    r.val.labels.push_back({clip.info.content, clip.info.style});
    r.val.motions.push_back(ToMotion(spec(), skeleton(), r.val.features[k], fps));
    r.val.MeasurePoses(k, spec(), skeleton(), r.val.motions.back(), fps);
  }
  // The floor compares like with like: training clips of the validation conditions only.
  for (int i : train_pool_) {
    const Condition c{ds_.clips[i].info.content, ds_.clips[i].info.style};
    if (!r.val_conditions.count(c)) continue;
    r.train.features.push_back(CenterWindow(ds_.clips[i].features, o_.frames));
    r.train.labels.push_back(c);
  }
  r.train.Resize(r.train.features.size());  // physical metrics unused for this set
  RETURN_IF_ERROR(ClassifySet(*clf_, &r.val));
  RETURN_IF_ERROR(ClassifySet(*clf_, &r.train));
  r.val_metrics = Measure(r.val, AllIndices(r.val), o_, o_.seed);
  ASSIGN_OR_RETURN(r.floor_fd, Frechet(r.train, AllIndices(r.train), r.val, AllIndices(r.val)));
  {
    // Every condition's windows taken in turn up to the largest condition's count, so each
    // condition has the same weight (its windows within one repetition of each other).
    std::map<Condition, std::vector<int>> by_condition;
    for (int i = 0; i < r.train.size(); ++i) by_condition[r.train.labels[i]].push_back(i);
    size_t most = 0;
    for (const auto& [c, idx] : by_condition) most = std::max(most, idx.size());
    std::vector<int> alike;
    for (const auto& [c, idx] : by_condition)
      for (size_t k = 0; k < most; ++k) alike.push_back(idx[k % idx.size()]);
    ASSIGN_OR_RETURN(r.floor_fd_alike, Frechet(r.train, alike, r.val, AllIndices(r.val)));
  }
  r.train_metrics = Measure(r.train, AllIndices(r.train), o_, o_.seed);
  Log(absl::StrFormat("classifier on real validation: style %.1f%%, content %.1f%% (%d clips); floor FD %.3f",
                      r.val_metrics.style_acc, r.val_metrics.content_acc, r.val_metrics.count, r.floor_fd));
  return absl::OkStatus();
}

// The validation conditions, with --all_pairs also the training-only ones, capped by
// --max_conditions; each must be in the model's catalogue.
absl::Status Evaluation::ChooseConditions() {
  conditions_.assign(real_.val_conditions.begin(), real_.val_conditions.end());
  // --all_pairs: the training-only pairs the model can be asked for. A data index with styles
  // a model predates (dataset-1's old, tired, masculinity for the 16-style model) leaves
  // those out, named in the report; the dataset-1 section asks for them by their merged names.
  if (o_.all_pairs)
    for (const Condition& c : real_.train_conditions) {
      if (real_.val_conditions.count(c)) continue;
      if (model_content_[c.content] < 0 || model_style_[c.style] < 0) {
        not_in_model_.push_back(absl::StrCat(ContentNames()[c.content], "/", StyleNames()[c.style]));
        continue;
      }
      conditions_.push_back(c);
    }
  if (!not_in_model_.empty())
    Log(absl::StrCat("--all_pairs: not in the model's catalogue, skipped: ", absl::StrJoin(not_in_model_, ", ")));
  if (o_.max_conditions > 0 && static_cast<int>(conditions_.size()) > o_.max_conditions)
    conditions_.resize(o_.max_conditions);
  for (const Condition& c : conditions_)
    if (model_content_[c.content] < 0 || model_style_[c.style] < 0)
      return absl::InvalidArgumentError(absl::StrCat("the model has no '", ContentNames()[c.content], "' / '",
                                                     StyleNames()[c.style], "' in its catalogue"));
  return absl::OkStatus();
}

// --n samples per condition with one sampler setting, decoded, re-encoded and classified.
absl::StatusOr<GeneratedSet> Evaluation::Generate(const SamplerSetting& setting) {
  GeneratedSet out;
  out.label = SamplerLabel(setting, info().diffusion_steps);
  MotionSet& gen = out.set;
  std::vector<std::unique_ptr<DenoiseJob>> jobs;
  for (const Condition& c : conditions_) {
    for (int k = 0; k < o_.samples_per_condition; ++k) {
      // The seed depends only on (--seed, condition, k): a sample is the same whatever
      // else is evaluated.
      SampleSpec s = EvalSample(model_content_[c.content], model_style_[c.style],
                                SampleSeed(o_.seed, c.content, c.style, k), o_.frames, setting.sampler, setting.steps,
                                o_.guidance);
      s.eta = EvalEta(setting.sampler, o_.eta);
      ASSIGN_OR_RETURN(std::unique_ptr<DenoiseJob> job, model_->NewJob(s));
      jobs.push_back(std::move(job));
      gen.labels.push_back(c);
      out.seeds.push_back(s.seed);
    }
  }
  gen.Resize(jobs.size());
  Log(absl::StrFormat("generating %d samples (%d conditions x %d) with %s, guidance %.2f, %d frames, batch %d",
                      jobs.size(), conditions_.size(), o_.samples_per_condition, out.label, o_.guidance, o_.frames,
                      o_.batch));
  const auto tg = Clock::now();
  ProgressLog progress(o_.log, "  " + out.label);
  const double fps = info().fps;
  RETURN_IF_ERROR(RunJobs(
      model_.get(), std::move(jobs), o_.batch, o_.decode,
      [&](size_t i, const GeneratedMotion& g) -> absl::Status {
        // Re-encode the decoded poses, so generated motion reaches the classifier exactly
        // as real motion does (contacts from the poses, not the model's contact channel).
        ASSIGN_OR_RETURN(gen.features[i], Encode(spec(), skeleton(), g.motion));
        gen.MeasurePoses(i, spec(), skeleton(), g.motion, fps);
        return absl::OkStatus();
      },
      std::ref(progress)));
  out.seconds = Seconds(tg);
  RETURN_IF_ERROR(ClassifySet(*clf_, &gen));
  return out;
}

// Metrics on the comparable subset (validation conditions) and, with --all_pairs, the rest.
absl::Status Evaluation::MeasureGenerated(GeneratedSet* g) const {
  std::vector<int> in_val, out_val;
  for (int i = 0; i < g->set.size(); ++i)
    (real_.val_conditions.count(g->set.labels[i]) ? in_val : out_val).push_back(i);
  g->comparable = Measure(g->set, in_val, o_, o_.seed);
  g->others = Measure(g->set, out_val, o_, o_.seed);
  if (in_val.size() >= 2 && real_.val.size() >= 2) {
    ASSIGN_OR_RETURN(g->comparable.frechet, Frechet(g->set, in_val, real_.val, AllIndices(real_.val)));
    // Every condition gets --n samples, but the real clips are spread unevenly (1 to 5 per
    // condition): repeating each sample as often as real has clips of its condition gives
    // the generated set the real set's mix, as the floor's two real sets have.
    std::map<Condition, int> real_count;
    for (const Condition& c : real_.val.labels) ++real_count[c];
    std::vector<int> mixed;
    for (int i : in_val)
      for (int k = 0; k < real_count[g->set.labels[i]]; ++k) mixed.push_back(i);
    ASSIGN_OR_RETURN(g->comparable.frechet_mixed, Frechet(g->set, mixed, real_.val, AllIndices(real_.val)));
  }
  return absl::OkStatus();
}

// What was evaluated, and how: model, data, classifier, conditions, settings, timings.
std::string Evaluation::ReportHeader() const {
  const SetMetrics& real = real_.val_metrics;
  std::string md;
  absl::StrAppend(&md, "# walkgen-eval report\n\n", ModelLine());
  absl::StrAppend(&md, "- data: ", train_pool_.size(), " training / ", val_pool_.size(), " validation clips\n");
  absl::StrAppend(&md, absl::StrFormat("- classifier: `%s`, %d steps; on real validation (centre %d-frame windows): "
                                       "style %.1f%%, content %.1f%%; on real training windows of the same conditions: "
                                       "style %.1f%%, content %.1f%%\n",
                                       o_.classifier_path, clf_->trained_steps(), o_.frames, real.style_acc,
                                       real.content_acc, real_.train_metrics.style_acc,
                                       real_.train_metrics.content_acc));
  std::vector<std::string> cond_names;
  for (const Condition& c : conditions_)
    cond_names.push_back(absl::StrCat(ContentNames()[c.content], "/", StyleNames()[c.style]));
  absl::StrAppend(&md, "- conditions evaluated (", conditions_.size(), "): ", absl::StrJoin(cond_names, ", "), "\n");
  const std::string locking =
      absl::StrCat(o_.decode.lock_feet
                       ? absl::StrFormat("on (threshold %.2f, blend %d frames, knee change <= %g deg, "
                                         "correction smoothing sigma %g frames)",
                                         o_.decode.foot_lock.threshold, o_.decode.foot_lock.blend_frames,
                                         o_.decode.foot_lock.max_knee_change, o_.decode.foot_lock.correction_sigma)
                       : "off (raw feet)",
                   o_.decode.smooth_sigma
                       ? absl::StrFormat(", rotation smoothing sigma %g frames", *o_.decode.smooth_sigma)
                       : absl::StrFormat(", rotation smoothing sigma %g frames (fast: %g)",
                                         info().sampling.smooth_sigma, info().sampling.fast_smooth_sigma));
  absl::StrAppend(&md, absl::StrFormat("- %d samples per condition, %d frames, guidance %.2f, foot locking %s, seed %d; "
                                       "S_d = %d, S_l = %d\n",
                                       o_.samples_per_condition, o_.frames, o_.guidance, locking, o_.seed,
                                       o_.diversity_pairs, o_.multimodality_pairs));
  absl::StrAppend(&md, "- DDIM eta: ",
                  o_.eta >= 0 ? absl::StrFormat("%g", o_.eta)
                              : absl::StrFormat("%g (the model's default)", info().sampling.default_ddim_eta),
                  absl::StrFormat("; temperature %g (fast: %g, transfers: %g)", info().sampling.default_temperature,
                                  info().sampling.fast_default_temperature, info().sampling.transfer_temperature),
                  "; convolutions in ", ConvPrecisionName(CurrentConvPrecision()), "\n");
  if (const std::string changed = o_.sampling.Describe(); !changed.empty())
    absl::StrAppend(&md, "- sampling rules measured instead of the model's: ", changed, "\n");
  for (const GeneratedSet& g : gens_)
    absl::StrAppend(&md, absl::StrFormat("- %s: %d samples in %.0f s (%.2f samples/s)\n", g.label, g.set.size(),
                                         g.seconds, g.set.size() / std::max(g.seconds, 1e-9)));
  return md;
}

// The table header: a first column, `first_cells` further fixed columns, one per
// generated set (`prefix` + its label), and `last` columns.
std::string TableHead(const std::string& first, const std::vector<std::string>& fixed, const std::string& prefix,
                      const std::vector<GeneratedSet>& gens, const std::string& last) {
  std::string md = absl::StrCat("| ", first, " |");
  for (const std::string& f : fixed) absl::StrAppend(&md, " ", f, " |");
  for (const GeneratedSet& g : gens) absl::StrAppend(&md, " ", prefix, g.label, " |");
  if (!last.empty()) absl::StrAppend(&md, " ", last, " |");
  absl::StrAppend(&md, "\n|---|");
  for (size_t i = 0; i < fixed.size(); ++i) absl::StrAppend(&md, "---|");
  for (size_t g = 0; g < gens.size(); ++g) absl::StrAppend(&md, "---|");
  if (!last.empty()) absl::StrAppend(&md, "---|");
  absl::StrAppend(&md, "\n");
  return md;
}

// Generated vs real validation on the validation conditions, with the targets.
std::string Evaluation::ComparisonTable() const {
  const SetMetrics& real = real_.val_metrics;
  const double floor_fd = real_.floor_fd;
  std::string md = "\n## Generated vs real validation (validation conditions)\n\n";
  absl::StrAppend(&md, TableHead("Metric", {"Real validation"}, "Generated ", gens_, "Target"));
  auto row = [&](const std::string& name, const std::string& real_cell,
                 const std::function<std::string(const SetMetrics&)>& cell, const std::string& target) {
    absl::StrAppend(&md, "| ", name, " | ", real_cell, " |");
    for (const GeneratedSet& g : gens_) absl::StrAppend(&md, " ", cell(g.comparable), " |");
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
  row("Fréchet distance, the real clips' condition mix", Num(floor_fd),
      [&](const SetMetrics& m) {
        return m.frechet_mixed < 0 ? std::string("n/a")
                                   : absl::StrCat(Num(m.frechet_mixed), " ", Verdict(m.frechet_mixed <= 2 * floor_fd));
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
  row("Knee flexion range (deg)", absl::StrFormat("%.1f", real.knee_range),
      [&](const SetMetrics& m) { return absl::StrFormat("%.1f", m.knee_range); }, "(reported)");
  absl::StrAppend(&md, absl::StrFormat(
                           "\nThe floor (%s) compares two real sets with the same condition mix. With every "
                           "condition weighted alike, as the first Fréchet row weights the generated samples, the "
                           "real training windows themselves measure %s against the validation clips.\n",
                           Num(floor_fd), Num(real_.floor_fd_alike)));
  return md;
}

// Style accuracy of `s`'s samples labelled `style` (with `val_only`, only those of the
// validation conditions `vc`): "93% (14)", or "-" when there are none.
std::string StyleAccuracy(const MotionSet& s, int style, bool val_only, const std::set<Condition>& vc) {
  int n = 0, ok = 0;
  for (int i = 0; i < s.size(); ++i) {
    if (s.labels[i].style != style || (val_only && !vc.count(s.labels[i]))) continue;
    ++n;
    ok += s.classes[i].style == style;
  }
  return n ? absl::StrFormat("%.0f%% (%d)", 100.0 * ok / n, n) : std::string("-");
}

// Per-style accuracy on the comparable set: where style recognition fails.
// Issue 13: walkgen-eval's multimodality (classifier embeddings) put the generated walks'
// within-condition spread 30% above real, an independent measure on joint positions 30%
// below. The same sets are measured here both ways, with all samples and with as many per
// condition as the real validation set has, and over two window lengths, so that the
// disagreement can be traced to the feature space, the sample count or the window.
std::string Evaluation::SpreadSection() const {
  const MotionSet& real = real_.val;
  std::map<int, int> real_count;  // condition key -> validation clips
  for (const Condition& c : real.labels) ++real_count[c.Key()];
  const double fps = info().fps;
  constexpr int kAllPairs = 1 << 20;  // every pair of a condition
  struct View {
    FeatureRows embedding, pose, pose_short, gait;
    std::vector<int> cond;
  };
  // Only conditions with two or more real clips have a real spread to compare with.
  auto view = [&](const MotionSet& set, const std::vector<int>& idx) {
    View v;
    for (int i : idx) {
      const int key = set.labels[i].Key();
      const auto rc = real_count.find(key);
      if (rc == real_count.end() || rc->second < 2) continue;
      const Features& f = set.features[i];
      const std::vector<Vec3> p = JointPositions(skeleton(), ToMotion(spec(), skeleton(), f, fps));
      const int J = skeleton().NumJoints(), n = f.num_frames, half = n / 2, from = (n - half) / 2;
      const std::vector<Vec3> centre(p.begin() + static_cast<size_t>(from) * J,
                                     p.begin() + static_cast<size_t>(from + half) * J);
      v.embedding.push_back(set.classes[i].embedding);
      v.pose.push_back(PoseStatistics(spec(), skeleton(), p, n));
      v.pose_short.push_back(PoseStatistics(spec(), skeleton(), centre, half));
      v.gait.push_back(GaitStatistics(spec(), p, J, n, fps));
      v.cond.push_back(key);
    }
    return v;
  };
  // The first windows of each condition, as many as the real validation set has.
  auto as_many_as_real = [&](const View& all) {
    View v;
    std::map<int, int> taken;
    for (size_t i = 0; i < all.cond.size(); ++i) {
      if (taken[all.cond[i]]++ >= real_count[all.cond[i]]) continue;
      v.embedding.push_back(all.embedding[i]);
      v.pose.push_back(all.pose[i]);
      v.pose_short.push_back(all.pose_short[i]);
      v.gait.push_back(all.gait[i]);
      v.cond.push_back(all.cond[i]);
    }
    return v;
  };
  const View real_view = view(real, AllIndices(real));
  auto spread = [&](const View& v, FeatureRows View::*rows, bool standardize) {
    const FeatureRows r = standardize ? Standardized(v.*rows, real_view.*rows) : v.*rows;
    return Multimodality(r, v.cond, kAllPairs, o_.seed);
  };
  struct Row {
    std::string name;
    View v;
  };
  std::vector<Row> rows;
  rows.push_back({"real validation clips", real_view});
  std::vector<int> train_val;
  for (int i = 0; i < real_.train.size(); ++i)
    if (real_.val_conditions.count(real_.train.labels[i])) train_val.push_back(i);
  rows.push_back({"real training clips, same conditions", view(real_.train, train_val)});
  for (const GeneratedSet& g : gens_) {
    std::vector<int> in_val;
    for (int i = 0; i < g.set.size(); ++i)
      if (real_.val_conditions.count(g.set.labels[i])) in_val.push_back(i);
    View all = view(g.set, in_val);
    View matched = as_many_as_real(all);
    rows.push_back({absl::StrCat("generated ", g.label), std::move(all)});
    rows.push_back({absl::StrCat("generated ", g.label, ", as many per condition as real"), std::move(matched)});
  }
  const double e0 = spread(real_view, &View::embedding, false);
  const double p0 = spread(real_view, &View::pose, true);
  const double s0 = spread(real_view, &View::pose_short, true);
  const double g0 = spread(real_view, &View::gait, true);
  std::string md = absl::StrCat(
      "\n## Within-condition spread, three views (issues 13 and 12)\n\n"
      "Mean distance between two windows of one condition, averaged over the conditions with two or more "
      "real validation clips, every pair counted; the ratio is to the real validation clips. *Embedding*: the "
      "classifier's, as Multimodality above. *Pose statistics*: per body joint, its mean position relative to "
      "the hips in the heading frame and its standard deviation over the window, plus the hips' height and "
      "speed, each standardised by the real clips' spread of it (no learned features); over the whole ",
      o_.frames, "-frame window and over its centre ", o_.frames / 2, " frames. *Gait*: the window's turn rate, ",
      "ground speed and cadence (eval/metrics.h GaitStatistics), standardised the same way: the timing and ",
      "path that pose statistics leave out.\n\n",
      "| Set | Windows | Conditions | Embedding | Pose statistics | Pose statistics, ", o_.frames / 2,
      " frames | Gait |\n|---|---|---|---|---|---|---|\n");
  auto cell = [](double v, double ref) { return absl::StrFormat("%.2f (%.2fx)", v, ref > 0 ? v / ref : 0.0); };
  for (const Row& r : rows) {
    std::set<int> conds(r.v.cond.begin(), r.v.cond.end());
    absl::StrAppend(&md, "| ", r.name, " | ", r.v.cond.size(), " | ", conds.size(), " | ",
                    cell(spread(r.v, &View::embedding, false), e0), " | ", cell(spread(r.v, &View::pose, true), p0),
                    " | ", cell(spread(r.v, &View::pose_short, true), s0), " | ",
                    cell(spread(r.v, &View::gait, true), g0), " |\n");
  }
  // Which part of the gait varies: each statistic's own spread within a condition.
  absl::StrAppend(&md,
                  "\nThe gait's parts, standard deviation within a condition (pooled over the same conditions):\n\n"
                  "| Set | Turn rate (deg/s) | Ground speed (cm/s) | Cadence (steps/s) |\n|---|---|---|---|\n");
  const std::vector<double> sd0 = WithinConditionSd(real_view.gait, real_view.cond);
  for (const Row& r : rows) {
    const std::vector<double> sd = WithinConditionSd(r.v.gait, r.v.cond);
    absl::StrAppend(&md, "| ", r.name, " |");
    for (size_t d = 0; d < 3; ++d)
      absl::StrAppend(&md, " ", d < sd.size() && d < sd0.size() ? cell(sd[d], sd0[d]) : std::string("-"), " |");
    absl::StrAppend(&md, "\n");
  }
  return md;
}

std::string Evaluation::StyleTable() const {
  std::string md = "\n### Style accuracy by style (validation conditions)\n\n";
  absl::StrAppend(&md, TableHead("Style", {"Real validation"}, "", gens_, ""));
  for (int st : real_.val_styles) {
    absl::StrAppend(&md, "| ", StyleNames()[st], " | ", StyleAccuracy(real_.val, st, false, real_.val_conditions), " |");
    for (const GeneratedSet& g : gens_) absl::StrAppend(&md, " ", StyleAccuracy(g.set, st, true, real_.val_conditions), " |");
    absl::StrAppend(&md, "\n");
  }
  return md;
}

// Issue 13: the means hide which styles and contents slide, jitter or bend their knees
// unlike real walks, so the same measures per style and per content (validation conditions).
std::string Evaluation::BreakdownTable() const {
  std::string md = "\n### Feet, jitter and knees by style and by content (validation conditions)\n\n";
  absl::StrAppend(&md, "Each cell: contact frames sliding > 10 cm/s / jitter (cm/s^3) / knee flexion range (deg), "
                       "over the windows of that style or content (how many in brackets).\n\n");
  absl::StrAppend(&md, TableHead("Style or content", {"Real validation"}, "", gens_, ""));
  auto cell = [&](const MotionSet& s, const std::function<bool(const Condition&)>& in) {
    std::vector<int> idx;
    for (int i = 0; i < s.size(); ++i)
      if (real_.val_conditions.count(s.labels[i]) && in(s.labels[i])) idx.push_back(i);
    if (idx.empty()) return std::string("-");
    SetMetrics m;
    MeasurePoses(s, idx, &m);
    return absl::StrFormat("%.1f%% / %.0f / %.1f (%d)", m.skate_share, m.jitter, m.knee_range, idx.size());
  };
  auto row = [&](const std::string& name, const std::function<bool(const Condition&)>& in) {
    absl::StrAppend(&md, "| ", name, " | ", cell(real_.val, in), " |");
    for (const GeneratedSet& g : gens_) absl::StrAppend(&md, " ", cell(g.set, in), " |");
    absl::StrAppend(&md, "\n");
  };
  for (int st : real_.val_styles) row(StyleNames()[st], [st](const Condition& c) { return c.style == st; });
  std::set<int> contents;
  for (const Condition& c : real_.val_conditions) contents.insert(c.content);
  for (int ct : contents) row(ContentNames()[ct], [ct](const Condition& c) { return c.content == ct; });
  return md;
}

std::string Name(const std::vector<std::string>& names, int id) {
  return id >= 0 && id < static_cast<int>(names.size()) ? names[id] : "?";
}

// A few walks far from every real one move the Fréchet distance more than the rest together
// (a student that fails on 2 seeds of 210 measured 579 against 131-157 on other draws), and
// the means do not say which walks they are. So: each set's farthest samples from the real
// clips' mean embedding, with the seed that makes each again.
std::string Evaluation::FarthestSamples() const {
  constexpr int kShown = 3;
  const FeatureRows real = Embeddings(real_.val, AllIndices(real_.val));
  if (real.size() < 2) return "";
  const size_t dim = real[0].size();
  std::vector<double> mean(dim, 0.0);
  for (const auto& e : real)
    for (size_t d = 0; d < dim; ++d) mean[d] += e[d] / real.size();
  auto dist = [&](const std::vector<double>& e) {
    double s = 0;
    for (size_t d = 0; d < dim; ++d) s += (e[d] - mean[d]) * (e[d] - mean[d]);
    return std::sqrt(s);
  };
  double rms = 0, real_max = 0;
  for (const auto& e : real) {
    const double x = dist(e);
    rms += x * x / real.size();
    real_max = std::max(real_max, x);
  }
  rms = std::sqrt(std::max(rms, 1e-12));
  std::string md = "\n### The samples farthest from the real clips (validation conditions)\n\n";
  absl::StrAppend(&md, absl::StrFormat(
                           "Distance of a sample's classifier embedding from the real validation clips' mean, in units "
                           "of the real clips' own root-mean-square distance from it (the farthest real clip: %.2f).\n\n",
                           real_max / rms));
  absl::StrAppend(&md, "| Set | Condition | Sample | Seed | Distance | Classified as |\n|---|---|---|---|---|---|\n");
  for (const GeneratedSet& g : gens_) {
    std::vector<std::pair<double, int>> far;
    for (int i = 0; i < g.set.size(); ++i)
      if (real_.val_conditions.count(g.set.labels[i])) far.emplace_back(dist(g.set.classes[i].embedding) / rms, i);
    const size_t shown = std::min<size_t>(kShown, far.size());
    std::partial_sort(far.begin(), far.begin() + shown, far.end(), std::greater<>());
    for (size_t k = 0; k < shown; ++k) {
      const int i = far[k].second;
      const Condition& c = g.set.labels[i];
      const Classification& cl = g.set.classes[i];
      const int n = o_.samples_per_condition;
      absl::StrAppend(&md, absl::StrFormat("| %s | %s/%s | %d | %d | %.2f | %s/%s |\n", g.label, ContentNames()[c.content],
                                           StyleNames()[c.style], i % n, g.seeds[i], far[k].first,
                                           Name(ContentNames(), cl.content), Name(StyleNames(), cl.style)));
    }
  }
  return md;
}

// --all_pairs: the conditions without validation clips, which have no real counterpart.
std::string Evaluation::OtherPairsTable() const {
  std::string md = "\n## Conditions without validation clips (dataset-1 only)\n\n";
  absl::StrAppend(&md, "No real counterpart: the classifier was trained on these very clips (1-2 per cell), so the "
                       "accuracies say whether a sample resembles them.\n\n");
  if (!not_in_model_.empty())
    absl::StrAppend(&md, "Not in the model's catalogue, so not generated: ", absl::StrJoin(not_in_model_, ", "),
                    ".\n\n");
  absl::StrAppend(&md, TableHead("Metric", {}, "", gens_, ""));
  auto row = [&](const char* name, const std::function<std::string(const SetMetrics&)>& cell) {
    absl::StrAppend(&md, "| ", name, " |");
    for (const GeneratedSet& g : gens_) absl::StrAppend(&md, " ", cell(g.others), " |");
    absl::StrAppend(&md, "\n");
  };
  row("Samples", [](const SetMetrics& m) { return absl::StrCat(m.count); });
  row("Style accuracy", [](const SetMetrics& m) { return Pct(m.style_acc); });
  row("Content accuracy", [](const SetMetrics& m) { return Pct(m.content_acc); });
  row("Multimodality", [](const SetMetrics& m) { return Num(m.multimodality); });
  row("Foot skating: contact frames > 10 cm/s", [](const SetMetrics& m) { return Pct(m.skate_share); });
  row("Jitter (cm/s^3)", [](const SetMetrics& m) { return absl::StrFormat("%.0f", m.jitter); });
  return md;
}

// Jobs transferring each usable clip to every other validation style at every strength and
// seed, with their meta; scores the untouched inputs into the last cell as it goes.
absl::StatusOr<std::vector<std::unique_ptr<DenoiseJob>>> Evaluation::TransferJobs(
    const std::vector<int>& clips, std::vector<TransferMeta>* meta, std::vector<TransferCell>* cells) const {
  const MotionSet& val = real_.val;
  std::vector<std::unique_ptr<DenoiseJob>> jobs;
  for (int k : clips) {
    const Motion& input = val.motions[k];
    if (input.num_frames < info().min_frames) continue;
    for (int st : real_.val_styles) {
      if (st == val.labels[k].style) continue;
      for (size_t si = 0; si < o_.strengths.size(); ++si) {
        for (int rep = 0; rep < o_.transfer_seeds; ++rep) {
          TransferSpec t;
          t.input = input;
          t.style = model_style_[st];
          t.content = model_content_[val.labels[k].content];
          t.strength = o_.strengths[si];
          t.seed = (o_.seed << 32) ^ (static_cast<uint64_t>(rep) << 24) ^ (static_cast<uint64_t>(k) << 12) ^
                   (static_cast<uint64_t>(st) << 4) ^ si;
          t.sampler = o_.transfer_sampler;
          t.guidance = o_.transfer_guidance;
          t.guidance_from = o_.transfer_guidance_from;
          t.guide_style_only = o_.transfer_style_only;
          t.keep_path = o_.transfer_keep_path;
          t.keep_timing = o_.transfer_keep_timing;
          t.pace_bound = o_.transfer_pace_bound;
          t.own_pace = o_.transfer_own_pace;
          t.eta = EvalEta(o_.transfer_sampler, o_.transfer_eta);
          ASSIGN_OR_RETURN(std::unique_ptr<DenoiseJob> job, model_->NewTransferJob(t));
          jobs.push_back(std::move(job));
          meta->push_back({k, st, static_cast<int>(si)});
        }
      }
      TransferCell& c = cells->back();
      ++c.count;
      c.target += val.classes[k].style == st;
      c.source += val.classes[k].style == val.labels[k].style;
      c.content += val.classes[k].content == val.labels[k].content;
    }
  }
  return jobs;
}

// Seed spread per strength: the mean classifier-embedding distance between the seeds of
// one (clip, target) transfer, i.e. Multimodality with that pair as the condition.
std::vector<double> Evaluation::SeedSpread(const std::vector<Classification>& cls,
                                           const std::vector<TransferMeta>& meta) const {
  std::vector<double> spread(o_.strengths.size(), 0.0);
  if (o_.transfer_seeds <= 1) return spread;
  for (size_t si = 0; si < o_.strengths.size(); ++si) {
    FeatureRows rows;
    std::vector<int> group;
    for (size_t i = 0; i < cls.size(); ++i) {
      if (meta[i].strength != static_cast<int>(si)) continue;
      rows.push_back(cls[i].embedding);
      group.push_back(meta[i].clip * 1000 + meta[i].target);
    }
    spread[si] = Multimodality(rows, group, o_.multimodality_pairs, o_.seed + 7);
  }
  return spread;
}

std::string Evaluation::TransferTable(size_t clips, const std::vector<TransferCell>& cells,
                                      const std::vector<double>& spread) const {
  std::string md;
  absl::StrAppend(&md, "\n## Style transfer (", clips, " validation clips x every other validation style x ",
                  o_.transfer_seeds, o_.transfer_seeds == 1 ? " seed, " : " seeds, ",
                  SamplerName(o_.transfer_sampler), absl::StrFormat(", guidance %.2f", o_.transfer_guidance),
                  o_.transfer_guidance_from > 0 ? absl::StrFormat(" for t >= %.2f T", o_.transfer_guidance_from) : "",
                  o_.transfer_style_only ? ", style-only guidance" : "",
                  o_.transfer_keep_path ? ", along the input's path" : "",
                  o_.transfer_keep_path && o_.transfer_keep_timing ? " and timing" : "",
                  o_.transfer_keep_path && !o_.transfer_keep_timing && o_.transfer_own_pace
                      ? ", lasting as long as the new style takes to walk it"
                      : "",
                  o_.transfer_keep_path && !o_.transfer_keep_timing && o_.transfer_pace_bound >= 1
                      ? absl::StrFormat(", arriving at its end (pace within x%.2f)", o_.transfer_pace_bound)
                      : "",
                  ")\n\n");
  if (o_.transfer_seeds > 1)
    absl::StrAppend(&md, "Seed spread: mean classifier-embedding distance between the ", o_.transfer_seeds,
                    " seeds of one (clip, target style) transfer. A deterministic transfer method gives one "
                    "answer per input and style, a spread of 0; for scale, the spread between real clips of "
                    "one condition (Multimodality above) is ",
                    Num(real_.val_metrics.multimodality), ".\n\n");
  const double plain_fd = gens_.empty() ? -1 : gens_.front().comparable.frechet;
  absl::StrAppend(&md, "Realism: the transfers' centre ", o_.frames,
                  "-frame windows against the real validation clips, as the samples above are measured",
                  plain_fd > 0 ? absl::StrCat(" (the first sampler's plain samples: FD ", Num(plain_fd), ")") : "",
                  "; the input row is the validation clips themselves. \"Same conditions\": against plain ",
                  SamplerName(o_.transfer_sampler), " samples of exactly the transfers' (content, target style) "
                  "conditions, one per transfer",
                  cells.empty() || cells.front().matched_plain_fd < 0 ? "" :
                  absl::StrCat(" (FD ", Num(cells.front().matched_plain_fd), ")"),
                  "; \"and length\": the same with each plain sample as long as its transfer, measured on its "
                  "centre window",
                  cells.empty() || cells.front().matched_length_fd < 0 ? "" :
                  absl::StrCat(" (FD ", Num(cells.front().matched_length_fd), ")"), ".\n\n");
  absl::StrAppend(&md, "Root-path deviation: the mean ground distance between the input's and the transfer's "
                       "hips, time-aligned (frame by frame), and along the path (at the same fraction of each "
                       "walk, so a transfer at another pace on the same path scores 0); length: the transfer's "
                       "frames over the input's.\n\n");
  absl::StrAppend(&md, "| Strength | Transfers | Root-path deviation (cm) | Along the path (cm) | Length | "
                       "Target style recognised | "
                       "Source style still recognised | Content recognised | Seed spread | FD | FD / plain | "
                       "FD / plain, same conditions | FD / plain, same conditions and length | Jitter (cm/s^3) | "
                       "Sliding contact frames | Knee range (deg) |\n"
                       "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
  auto pct = [](int a, int n) { return n ? Pct(100.0 * a / n) : std::string("-"); };
  for (size_t si = 0; si <= o_.strengths.size(); ++si) {
    const TransferCell& c = cells[si];
    const bool input_row = si == o_.strengths.size();
    const std::string name = !input_row ? absl::StrFormat("%.2f", o_.strengths[si]) : "input (none)";
    absl::StrAppend(&md, "| ", name, " | ", c.count, " | ",
                    !input_row && c.count ? absl::StrFormat("%.1f", c.deviation / c.count) : "0", " | ",
                    !input_row && c.count ? absl::StrFormat("%.1f", c.path_deviation / c.count) : "0", " | ",
                    !input_row && c.count ? absl::StrFormat("%.2fx", c.length_ratio / c.count) : "1x", " | ",
                    pct(c.target, c.count), " | ", pct(c.source, c.count), " | ", pct(c.content, c.count), " | ",
                    !input_row && o_.transfer_seeds > 1 ? Num(spread[si]) : "-", " | ",
                    c.frechet >= 0 ? Num(c.frechet) : "-", " | ",
                    c.frechet >= 0 && plain_fd > 0 ? absl::StrFormat("%.2fx", c.frechet / plain_fd) : "-", " | ",
                    c.frechet >= 0 && c.matched_plain_fd > 0 ? absl::StrFormat("%.2fx", c.frechet / c.matched_plain_fd)
                                                             : "-",
                    " | ",
                    c.frechet >= 0 && c.matched_length_fd > 0
                        ? absl::StrFormat("%.2fx", c.frechet / c.matched_length_fd)
                        : "-",
                    " | ", absl::StrFormat("%.0f", c.metrics.jitter), " | ", Pct(c.metrics.skate_share), " | ",
                    absl::StrFormat("%.1f", c.metrics.knee_range), " |\n");
  }
  return md;
}

// Style transfer of validation clips to the other validation styles: how far the root path
// moves and which style and content the classifier then recognises.
absl::StatusOr<std::string> Evaluation::TransferSection() {
  const MotionSet& val = real_.val;
  std::vector<int> clips;
  const int n = std::min<int>(o_.transfer_clips, static_cast<int>(val_pool_.size()));
  for (int k = 0; k < n; ++k) clips.push_back(static_cast<int>(static_cast<int64_t>(k) * val_pool_.size() / n));
  std::vector<TransferCell> cells(o_.strengths.size() + 1);
  std::vector<TransferMeta> meta;
  ASSIGN_OR_RETURN(std::vector<std::unique_ptr<DenoiseJob>> jobs, TransferJobs(clips, &meta, &cells));
  Log(absl::StrFormat("style transfer: %d jobs (%d clips x other validation styles x %d strengths x %d seeds)",
                      jobs.size(), clips.size(), o_.strengths.size(), o_.transfer_seeds));
  std::vector<Features> out_features(jobs.size());
  std::vector<double> deviation(jobs.size()), path_deviation(jobs.size()), length_ratio(jobs.size());
  MotionSet windows;  // each transfer's centre window, for the realism columns
  windows.Resize(jobs.size());
  windows.labels.resize(jobs.size());
  const double fps = info().fps;
  ProgressLog progress(o_.log, "  transfer");
  RETURN_IF_ERROR(RunJobs(
      model_.get(), std::move(jobs), o_.batch, o_.decode,
      [&](size_t i, const GeneratedMotion& g) -> absl::Status {
        ASSIGN_OR_RETURN(out_features[i], Encode(spec(), skeleton(), g.motion));
        const Motion& input = val.motions[meta[i].clip];
        deviation[i] = RootTrajectoryDeviation(spec(), skeleton(), input, g.motion);
        path_deviation[i] = RootPathDeviation(spec(), skeleton(), input, g.motion);
        length_ratio[i] = static_cast<double>(g.motion.num_frames) / input.num_frames;
        windows.features[i] = CenterWindow(out_features[i], o_.frames);
        windows.labels[i] = {val.labels[meta[i].clip].content, meta[i].target};
        windows.MeasurePoses(i, spec(), skeleton(), ToMotion(spec(), skeleton(), windows.features[i], fps), fps);
        return absl::OkStatus();
      },
      std::ref(progress)));
  std::vector<const Features*> ptrs;
  for (const Features& f : out_features) ptrs.push_back(&f);
  ASSIGN_OR_RETURN(std::vector<Classification> cls, clf_->Classify(ptrs));
  for (size_t i = 0; i < cls.size(); ++i) {
    TransferCell& c = cells[meta[i].strength];
    const Condition& src = val.labels[meta[i].clip];
    ++c.count;
    c.deviation += deviation[i];
    c.path_deviation += path_deviation[i];
    c.length_ratio += length_ratio[i];
    c.target += cls[i].style == meta[i].target;
    c.source += cls[i].style == src.style;
    c.content += cls[i].content == src.content;
  }
  RETURN_IF_ERROR(MeasureTransferRealism(&windows, meta, &cells));
  std::vector<int> lengths;
  for (const Features& f : out_features) lengths.push_back(f.num_frames);
  ASSIGN_OR_RETURN(const MatchedPlain matched, MatchedPlainFrechet(meta, lengths));
  for (TransferCell& c : cells) {
    c.matched_plain_fd = matched.fd;
    c.matched_length_fd = matched.same_length_fd;
  }
  return TransferTable(clips.size(), cells, SeedSpread(cls, meta));
}

absl::StatusOr<Evaluation::MatchedPlain> Evaluation::MatchedPlainFrechet(const std::vector<TransferMeta>& meta,
                                                                         const std::vector<int>& lengths) const {
  const MotionSet& val = real_.val;
  std::vector<std::unique_ptr<DenoiseJob>> jobs;
  // Two plain samples per transfer, interleaved: `--frames` long, and as long as the transfer.
  MotionSet plain[2];
  int index = 0;
  for (size_t i = 0; i < meta.size(); ++i) {
    const TransferMeta& m = meta[i];
    if (m.strength != 0) continue;
    const Condition c{val.labels[m.clip].content, m.target};
    for (int k = 0; k < 2; ++k) {
      const int frames = k == 0 ? o_.frames : std::clamp(lengths[i], info().min_frames, info().max_frames);
      // Seeds apart from the transfers' and the plain sets' (high tag bits), and from each other.
      SampleSpec s = EvalSample(model_content_[c.content], model_style_[c.style],
                                SampleSeed(o_.seed, c.content, c.style, (k == 0 ? 0x8000 : 0xC000) + index), frames,
                                o_.transfer_sampler, 0, o_.guidance);
      s.eta = EvalEta(o_.transfer_sampler, o_.eta);
      ASSIGN_OR_RETURN(std::unique_ptr<DenoiseJob> job, model_->NewJob(s));
      jobs.push_back(std::move(job));
      plain[k].labels.push_back(c);
    }
    ++index;
  }
  if (jobs.size() < 4) return MatchedPlain{};
  for (MotionSet& p : plain) p.Resize(jobs.size() / 2);
  ProgressLog progress(o_.log, "  plain, transfer conditions");
  RETURN_IF_ERROR(RunJobs(
      model_.get(), std::move(jobs), o_.batch, o_.decode,
      [&](size_t i, const GeneratedMotion& g) -> absl::Status {
        ASSIGN_OR_RETURN(Features f, Encode(spec(), skeleton(), g.motion));
        plain[i % 2].features[i / 2] = CenterWindow(f, o_.frames);
        return absl::OkStatus();
      },
      std::ref(progress)));
  MatchedPlain out;
  for (int k = 0; k < 2; ++k) {
    RETURN_IF_ERROR(ClassifySet(*clf_, &plain[k]));
    double& fd = k == 0 ? out.fd : out.same_length_fd;
    ASSIGN_OR_RETURN(fd, Frechet(plain[k], AllIndices(plain[k]), real_.val, AllIndices(real_.val)));
  }
  return out;
}

absl::Status Evaluation::MeasureTransferRealism(MotionSet* windows, const std::vector<TransferMeta>& meta,
                                                std::vector<TransferCell>* cells) const {
  RETURN_IF_ERROR(ClassifySet(*clf_, windows));
  const MotionSet& scored = *windows;
  for (size_t si = 0; si < o_.strengths.size(); ++si) {
    std::vector<int> idx;
    for (size_t i = 0; i < meta.size(); ++i)
      if (meta[i].strength == static_cast<int>(si)) idx.push_back(static_cast<int>(i));
    TransferCell& c = (*cells)[si];
    c.metrics = Measure(scored, idx, o_, o_.seed);
    if (idx.size() >= 2) {
      ASSIGN_OR_RETURN(c.frechet, Frechet(scored, idx, real_.val, AllIndices(real_.val)));
    }
  }
  cells->back().metrics = real_.val_metrics;  // the inputs: the real clips' own numbers
  return absl::OkStatus();
}

absl::StatusOr<std::string> Evaluation::Run() {
  RETURN_IF_ERROR(LoadModel());
  if (o_.dataset1.only) {
    RETURN_IF_ERROR(LoadRealClips(/*dataset1_only=*/true));
    std::string md = absl::StrCat("# walkgen-eval report\n\n", ModelLine());
    ASSIGN_OR_RETURN(std::string section, Dataset1Section(o_, model_.get(), ds_));
    absl::StrAppend(&md, section, absl::StrFormat("\nTotal evaluation time: %.0f s.\n", Seconds(t0_)));
    return md;
  }
  RETURN_IF_ERROR(LoadRealClips(/*dataset1_only=*/false));
  MapLabels();
  RETURN_IF_ERROR(GetClassifier());
  RETURN_IF_ERROR(BuildRealSets());
  RETURN_IF_ERROR(ChooseConditions());
  for (const SamplerSetting& setting : o_.samplers) {
    ASSIGN_OR_RETURN(GeneratedSet g, Generate(setting));
    gens_.push_back(std::move(g));
  }
  for (GeneratedSet& g : gens_) RETURN_IF_ERROR(MeasureGenerated(&g));

  std::string md = ReportHeader();
  absl::StrAppend(&md, ComparisonTable(), StyleTable(), BreakdownTable(), SpreadSection(), FarthestSamples());
  if (o_.all_pairs) absl::StrAppend(&md, OtherPairsTable());
  if (o_.transfer) {
    ASSIGN_OR_RETURN(std::string transfer, TransferSection());
    absl::StrAppend(&md, transfer);
  }
  if (o_.dataset1.enabled) {
    ASSIGN_OR_RETURN(std::string section, Dataset1Section(o_, model_.get(), ds_));
    absl::StrAppend(&md, section);
  }
  absl::StrAppend(&md, absl::StrFormat("\nTotal evaluation time: %.0f s.\n", Seconds(t0_)));
  return md;
}

}  // namespace

std::string SamplerLabel(const SamplerSetting& s, int diffusion_steps) {
  if (s.sampler == SamplerKind::kDdpm) return absl::StrCat("ddpm-", diffusion_steps);
  if (s.sampler == SamplerKind::kFast) return absl::StrCat("fast-", s.steps > 0 ? s.steps : SamplingLimits{}.default_fast_steps);
  return absl::StrCat("ddim-", s.steps > 0 ? s.steps : std::min(SamplingLimits{}.default_ddim_steps, diffusion_steps));
}

absl::StatusOr<std::string> RunEvaluation(const EvalOptions& o) {
  RETURN_IF_ERROR(CheckOptions(o));
  Evaluation evaluation(o);
  return evaluation.Run();
}

}  // namespace walkgen::eval
