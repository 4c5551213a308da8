#include "eval/dataset1.h"

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <random>
#include <set>
#include <utility>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/strip.h"
#include "base/status_macros.h"
#include "eval/evaluator.h"
#include "eval/jobs.h"

namespace walkgen::eval {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

absl::StatusOr<std::vector<int>> ClipGroupedFolds(const std::vector<std::string>& names,
                                                  const std::vector<int>& strata, int folds, uint64_t seed) {
  const int n = static_cast<int>(names.size());
  if (strata.size() != names.size()) return absl::InvalidArgumentError("folds: one stratum per clip");
  if (folds < 2 || folds > n)
    return absl::InvalidArgumentError(absl::StrCat("folds: need 2 to ", n, " folds for ", n, " clips, got ", folds));
  if (std::set<std::string>(names.begin(), names.end()).size() != names.size())
    return absl::InvalidArgumentError("folds: a clip name repeats");
  // Order inside a stratum: a seeded shuffle of the name-sorted clips (std::mt19937_64 and
  // the Fisher-Yates below are fully specified, so this is the same on every platform).
  std::map<int, std::vector<int>> by_stratum;
  for (int i = 0; i < n; ++i) by_stratum[strata[i]].push_back(i);
  std::vector<int> fold_of(n, -1);
  int next = 0;
  for (auto& [stratum, members] : by_stratum) {
    std::sort(members.begin(), members.end(), [&](int a, int b) { return names[a] < names[b]; });
    std::mt19937_64 rng(seed * 0x9E3779B97F4A7C15ull + static_cast<uint64_t>(stratum));
    for (size_t i = members.size(); i > 1; --i) std::swap(members[i - 1], members[rng() % i]);
    for (int m : members) {
      fold_of[m] = next;
      next = (next + 1) % folds;
    }
  }
  return fold_of;
}

FoldSplit FoldPools(const std::vector<int>& fold_of, int k) {
  FoldSplit s;
  for (size_t i = 0; i < fold_of.size(); ++i) (fold_of[i] == k ? s.test : s.train).push_back(static_cast<int>(i));
  return s;
}

absl::StatusOr<ModelStyleChoice> ResolveModelStyle(const std::string& source, const std::vector<std::string>& fallbacks,
                                                   const std::vector<std::string>& model_styles) {
  auto find = [&](const std::string& name) {
    for (size_t i = 0; i < model_styles.size(); ++i)
      if (model_styles[i] == name) return static_cast<int>(i);
    return -1;
  };
  if (const int id = find(source); id >= 0) return ModelStyleChoice{id, source, false};
  for (const std::string& f : fallbacks)
    if (const int id = find(f); id >= 0) return ModelStyleChoice{id, f, true};
  std::vector<std::string> tried = {source};
  tried.insert(tried.end(), fallbacks.begin(), fallbacks.end());
  return absl::NotFoundError(absl::StrCat("dataset-1 style '", source, "': the model has no style named ",
                                          absl::StrJoin(tried, " or "), " (its styles: ",
                                          absl::StrJoin(model_styles, ", "), ")"));
}

std::vector<std::string> Dataset1StyleFallbacks(const std::string& source, const std::string& catalogue_name) {
  // The shipped 16-style model's merge (motion/dataset.h), kept here so that model stays
  // measurable whatever the data index does with these names later.
  static const std::map<std::string, std::string> kShippedMerge = {
      {"masculinity", "masculine"}, {"old", "elderly"}, {"tired", "exhausted"}};
  std::vector<std::string> out;
  auto add = [&](const std::string& name) {
    if (!name.empty() && name != source && std::find(out.begin(), out.end(), name) == out.end()) out.push_back(name);
  };
  add(catalogue_name);
  if (auto it = kShippedMerge.find(source); it != kShippedMerge.end()) add(it->second);
  return out;
}

std::string MostTakenFor(const std::vector<int>& truth, const std::vector<int>& predictions, int label,
                         const std::vector<std::string>& names) {
  std::map<int, int> wrong;
  for (size_t i = 0; i < truth.size() && i < predictions.size(); ++i)
    if (truth[i] == label && predictions[i] != label) ++wrong[predictions[i]];
  int best = -1, count = 0;
  for (const auto& [p, c] : wrong)
    if (c > count) best = p, count = c;
  if (best < 0) return "-";
  const std::string name = best < static_cast<int>(names.size()) ? names[best] : absl::StrCat("#", best);
  return absl::StrCat(name, " (", count, ")");
}

namespace {

double Seconds(Clock::time_point since) { return std::chrono::duration<double>(Clock::now() - since).count(); }

// Scored items: each has a true and a predicted (style, content), in the section's own ids.
struct Scored {
  std::vector<int> style, content, style_pred, content_pred;
  void Add(int s, int c, const Classification& r) {
    style.push_back(s);
    content.push_back(c);
    style_pred.push_back(r.style);
    content_pred.push_back(r.content);
  }
  size_t size() const { return style.size(); }
};

// "80% (4/5)" over the items where keep(i); "-" when none.
template <typename Keep>
std::string Accuracy(const std::vector<int>& truth, const std::vector<int>& pred, Keep keep) {
  int n = 0, ok = 0;
  for (size_t i = 0; i < truth.size(); ++i) {
    if (!keep(i)) continue;
    ++n;
    ok += truth[i] == pred[i];
  }
  return n ? absl::StrFormat("%.0f%% (%d/%d)", 100.0 * ok / n, ok, n) : std::string("-");
}

std::string Pct(const std::vector<int>& truth, const std::vector<int>& pred) {
  if (truth.empty()) return "-";
  int ok = 0;
  for (size_t i = 0; i < truth.size(); ++i) ok += truth[i] == pred[i];
  return absl::StrFormat("%.1f%%", 100.0 * ok / truth.size());
}

struct GeneratedScores {
  std::string label;
  Scored scored;
  double seconds = 0;
};

class Section {
 public:
  Section(const EvalOptions& o, MotionModel* model, const LoadedDataset& ds)
      : o_(o), d_(o.dataset1), model_(model), ds_(ds) {}
  absl::StatusOr<std::string> Run();

 private:
  void Log(const std::string& s) const {
    if (o_.log) o_.log(s);
  }
  absl::Status PickClips();
  absl::Status ResolveModelLabels();
  std::string Key(const std::string& what, const std::vector<int>& positions) const;
  absl::StatusOr<std::unique_ptr<MotionClassifier>> Classifier(const std::string& path, const std::string& what,
                                                               const std::vector<int>& positions);
  absl::Status CrossValidate();
  absl::StatusOr<GeneratedScores> Generate(const SamplerSetting& setting);
  std::string Report() const;

  const EvalOptions& o_;
  const Dataset1Options& d_;
  MotionModel* model_;
  const LoadedDataset& ds_;

  std::vector<int> clips_;                       // indices into ds_.clips
  std::vector<int> clip_style_, clip_content_;   // parallel to clips_, section ids
  std::vector<std::string> styles_, contents_;   // section ids -> names
  std::vector<int> content_global_;              // section content -> ContentNames() id
  std::vector<ModelStyleChoice> asked_;          // per section style
  std::vector<int> model_content_;               // per section content
  std::vector<int> fold_of_;
  std::unique_ptr<MotionClassifier> full_;
  Scored real_;         // CV: each clip scored by the fold that held it out
  Scored real_fit_;     // each clip scored by the all-clip classifier (its own training data)
  int trained_ = 0, loaded_ = 0;
  double classifier_seconds_ = 0;
  std::vector<GeneratedScores> gens_;
};

// Dataset-1's clips (name-sorted, optionally thinned), their labels and the label lists:
// styles in dataset-1's cfg/style_label.txt order where that file is there.
absl::Status Section::PickClips() {
  std::vector<int> all;
  for (size_t i = 0; i < ds_.clips.size(); ++i)
    if (ds_.clips[i].info.dataset == 1) all.push_back(static_cast<int>(i));
  std::sort(all.begin(), all.end(), [&](int a, int b) { return ds_.clips[a].info.name < ds_.clips[b].info.name; });
  if (all.empty()) return absl::NotFoundError(absl::StrCat("dataset-1: no dataset-1 clips in '", o_.data_dir, "'"));
  if (d_.max_clips > 0 && d_.max_clips < static_cast<int>(all.size())) {
    // As many styles and contents as the cap allows: round r takes each style's clip number
    // (r + the style's rank) of its name-sorted list (so the styles start at different
    // contents), until max_clips are picked; then back to name order.
    std::map<std::string, std::vector<int>> by_style;
    for (int i : all) by_style[ds_.clips[i].info.source_style].push_back(i);
    for (size_t round = 0; static_cast<int>(clips_.size()) < d_.max_clips; ++round) {
      size_t rank = 0;
      for (const auto& [style, members] : by_style) {
        if (round < members.size() && static_cast<int>(clips_.size()) < d_.max_clips)
          clips_.push_back(members[(round + rank) % members.size()]);
        ++rank;
      }
    }
    std::sort(clips_.begin(), clips_.end(),
              [&](int a, int b) { return ds_.clips[a].info.name < ds_.clips[b].info.name; });
  } else {
    clips_ = all;
  }
  std::set<std::string> present;
  std::set<int> contents;
  for (int i : clips_) {
    present.insert(ds_.clips[i].info.source_style);
    contents.insert(ds_.clips[i].info.content);
  }
  std::ifstream cfg(fs::path(o_.data_dir) / "dataset-1" / "cfg" / "style_label.txt");
  for (std::string line; std::getline(cfg, line);) {
    absl::string_view name = absl::StripAsciiWhitespace(line);
    absl::ConsumePrefix(&name, "dataset-1_");
    if (present.erase(std::string(name))) styles_.emplace_back(name);
  }
  styles_.insert(styles_.end(), present.begin(), present.end());  // any the file does not list
  for (int c : contents) {
    content_global_.push_back(c);
    contents_.push_back(ContentNames()[c]);
  }
  for (int i : clips_) {
    const ClipInfo& info = ds_.clips[i].info;
    clip_style_.push_back(static_cast<int>(std::find(styles_.begin(), styles_.end(), info.source_style) - styles_.begin()));
    clip_content_.push_back(static_cast<int>(std::find(content_global_.begin(), content_global_.end(), info.content) -
                                             content_global_.begin()));
  }
  return absl::OkStatus();
}

// The model's ids for each source style and content (by name, from the model file).
absl::Status Section::ResolveModelLabels() {
  const ModelInfo& info = model_->info();
  for (const std::string& s : styles_) {
    std::string catalogue;
    for (size_t k = 0; k < clips_.size(); ++k)
      if (styles_[clip_style_[k]] == s) catalogue = StyleNames()[ds_.clips[clips_[k]].info.style];
    ASSIGN_OR_RETURN(ModelStyleChoice choice, ResolveModelStyle(s, Dataset1StyleFallbacks(s, catalogue), info.styles));
    asked_.push_back(choice);
  }
  for (const std::string& c : contents_) {
    const auto it = std::find(info.contents.begin(), info.contents.end(), c);
    if (it == info.contents.end())
      return absl::NotFoundError(absl::StrCat("dataset-1 content '", c, "': the model has no such content (its contents: ",
                                              absl::StrJoin(info.contents, ", "), ")"));
    model_content_.push_back(static_cast<int>(it - info.contents.begin()));
  }
  std::vector<std::string> asked;
  for (size_t s = 0; s < styles_.size(); ++s)
    asked.push_back(asked_[s].fallback ? absl::StrCat(styles_[s], " -> ", asked_[s].asked) : styles_[s]);
  Log(absl::StrCat("dataset-1: model styles asked: ", absl::StrJoin(asked, ", ")));
  return absl::OkStatus();
}

// What a classifier was trained on and how; a cached file with another key is stale.
std::string Section::Key(const std::string& what, const std::vector<int>& positions) const {
  const ClassifierOptions& c = d_.classifier;
  std::string key = absl::StrCat("walkgen-eval dataset-1 classifier v1; ", what, "; steps ", c.steps, ", batch ",
                                 c.batch, ", windows ", c.window_min, "-", c.window_max, ", lr ", c.lr, ", seed ",
                                 c.seed, "; styles ", absl::StrJoin(styles_, ","), "; contents ",
                                 absl::StrJoin(contents_, ","), "; clips");
  for (int p : positions)
    absl::StrAppend(&key, " ", ds_.clips[clips_[p]].info.name, ":", clip_content_[p], ":", clip_style_[p], ":",
                    ds_.clips[clips_[p]].features.num_frames);
  return key;
}

absl::StatusOr<std::unique_ptr<MotionClassifier>> Section::Classifier(const std::string& path, const std::string& what,
                                                                      const std::vector<int>& positions) {
  const std::string key = Key(what, positions);
  const int num_styles = static_cast<int>(styles_.size()), num_contents = static_cast<int>(contents_.size());
  if (!d_.retrain) {
    absl::StatusOr<std::unique_ptr<MotionClassifier>> loaded = MotionClassifier::Load(path);
    if (loaded.ok() && (*loaded)->key() == key && (*loaded)->feature_dim() == ds_.spec.Dim() &&
        (*loaded)->num_styles() == num_styles && (*loaded)->num_contents() == num_contents) {
      ++loaded_;
      return std::move(*loaded);
    }
    if (loaded.ok()) Log(absl::StrCat("dataset-1: ", path, " was trained on other clips or settings; retraining"));
    else if (!absl::IsNotFound(loaded.status()))
      Log(absl::StrCat("dataset-1: ", path, " not usable (", loaded.status().message(), "); retraining"));
  }
  std::vector<int> pool;
  MotionClassifier::Labels labels;
  for (int p : positions) {
    pool.push_back(clips_[p]);
    labels.content.push_back(clip_content_[p]);
    labels.style.push_back(clip_style_[p]);
  }
  Log(absl::StrFormat("dataset-1: training the %s classifier (%d clips, %d steps of batch %d)", what, pool.size(),
                      d_.classifier.steps, d_.classifier.batch));
  const auto t = Clock::now();
  ASSIGN_OR_RETURN(std::unique_ptr<MotionClassifier> clf,
                   MotionClassifier::Train(ds_.clips, pool, labels, num_contents, num_styles, d_.classifier,
                                           [&](int step, double loss) {
                                             if (step == d_.classifier.steps || step % 500 == 0)
                                               Log(absl::StrFormat("  step %d/%d loss %.4f (%.0f s)", step,
                                                                   d_.classifier.steps, loss, Seconds(t)));
                                           }));
  std::error_code ec;
  if (fs::path(path).has_parent_path()) fs::create_directories(fs::path(path).parent_path(), ec);
  RETURN_IF_ERROR(clf->Save(path, key));
  ++trained_;
  return clf;
}

// Fold k's classifier file: runs/classifier-d1.pt -> runs/classifier-d1.fold1of5.pt.
std::string FoldPath(const std::string& path, int k, int folds) {
  fs::path p(path);
  const std::string ext = p.has_extension() ? p.extension().string() : ".pt";
  return (p.parent_path() / absl::StrCat(p.stem().string(), ".fold", k + 1, "of", folds, ext)).string();
}

absl::Status Section::CrossValidate() {
  std::vector<std::string> names;
  for (int i : clips_) names.push_back(ds_.clips[i].info.name);
  ASSIGN_OR_RETURN(fold_of_, ClipGroupedFolds(names, clip_style_, d_.folds, d_.classifier.seed));
  const auto t = Clock::now();
  // Centre windows of every clip, the same length as the generated samples.
  std::vector<Features> windows;
  for (int i : clips_) windows.push_back(CenterWindow(ds_.clips[i].features, o_.frames));
  std::vector<Classification> cv(clips_.size());
  for (int k = 0; k < d_.folds; ++k) {
    const FoldSplit split = FoldPools(fold_of_, k);
    ASSIGN_OR_RETURN(std::unique_ptr<MotionClassifier> clf,
                     Classifier(FoldPath(d_.classifier_path, k, d_.folds),
                                absl::StrCat("fold ", k + 1, "/", d_.folds), split.train));
    std::vector<const Features*> ptrs;
    for (int p : split.test) ptrs.push_back(&windows[p]);
    ASSIGN_OR_RETURN(std::vector<Classification> got, clf->Classify(ptrs));
    for (size_t j = 0; j < split.test.size(); ++j) cv[split.test[j]] = got[j];
  }
  std::vector<int> everything(clips_.size());
  for (size_t p = 0; p < clips_.size(); ++p) everything[p] = static_cast<int>(p);
  ASSIGN_OR_RETURN(full_, Classifier(d_.classifier_path, "all-clip", everything));
  std::vector<const Features*> ptrs;
  for (const Features& w : windows) ptrs.push_back(&w);
  ASSIGN_OR_RETURN(std::vector<Classification> fit, full_->Classify(ptrs));
  for (size_t p = 0; p < clips_.size(); ++p) {
    real_.Add(clip_style_[p], clip_content_[p], cv[p]);
    real_fit_.Add(clip_style_[p], clip_content_[p], fit[p]);
  }
  classifier_seconds_ = Seconds(t);
  Log(absl::StrFormat("dataset-1: real clips under %d-fold clip-grouped CV: style %s, content %s (%d clips; "
                      "%d classifiers trained, %d loaded, %.0f s)",
                      d_.folds, Pct(real_.style, real_.style_pred), Pct(real_.content, real_.content_pred),
                      clips_.size(), trained_, loaded_, classifier_seconds_));
  return absl::OkStatus();
}

absl::StatusOr<GeneratedScores> Section::Generate(const SamplerSetting& setting) {
  GeneratedScores out;
  out.label = SamplerLabel(setting, model_->info().diffusion_steps);
  std::vector<std::unique_ptr<DenoiseJob>> jobs;
  std::vector<std::pair<int, int>> labels;  // (style, content), section ids
  for (size_t c = 0; c < contents_.size(); ++c) {
    for (size_t s = 0; s < styles_.size(); ++s) {
      for (int k = 0; k < d_.samples; ++k) {
        // Fixed by (--seed, content, source style, k): the same samples every run, whatever
        // the model calls the style.
        const SampleSpec spec =
            EvalSample(model_content_[c], asked_[s].model_style,
                       SampleSeed(o_.seed, content_global_[c], static_cast<int>(s), k), o_.frames, setting.sampler,
                       setting.steps, o_.guidance);
        ASSIGN_OR_RETURN(std::unique_ptr<DenoiseJob> job, model_->NewJob(spec));
        jobs.push_back(std::move(job));
        labels.emplace_back(static_cast<int>(s), static_cast<int>(c));
      }
    }
  }
  Log(absl::StrFormat("dataset-1: generating %d samples (%d contents x %d styles x %d) with %s", jobs.size(),
                      contents_.size(), styles_.size(), d_.samples, out.label));
  std::vector<Features> feats(jobs.size());
  const auto t = Clock::now();
  ProgressLog progress(o_.log, "  dataset-1 " + out.label);
  RETURN_IF_ERROR(RunJobs(
      model_, std::move(jobs), o_.batch, o_.decode,
      [&](size_t i, const GeneratedMotion& g) -> absl::Status {
        // Re-encoded from the decoded (foot-locked) poses, as the validation-set report does.
        ASSIGN_OR_RETURN(feats[i], Encode(ds_.spec, ds_.skeleton, g.motion));
        return absl::OkStatus();
      },
      std::ref(progress)));
  out.seconds = Seconds(t);
  std::vector<const Features*> ptrs;
  for (const Features& f : feats) ptrs.push_back(&f);
  ASSIGN_OR_RETURN(std::vector<Classification> got, full_->Classify(ptrs));
  for (size_t i = 0; i < got.size(); ++i) out.scored.Add(labels[i].first, labels[i].second, got[i]);
  return out;
}

std::string Section::Report() const {
  std::string md = absl::StrCat("\n## Dataset-1 styles (", styles_.size(), " source styles x ", contents_.size(),
                                " contents, scored by a dataset-1 classifier)\n\n");
  const ClassifierOptions& c = d_.classifier;
  absl::StrAppend(&md, absl::StrFormat(
                           "- classifiers: %d-fold clip-grouped cross-validation over %d dataset-1 clips (folds "
                           "stratified by source style; no clip has windows on both sides of a fold) for the real "
                           "reference, and one on all %d clips (`%s`) for the generated samples; %d steps of batch "
                           "%d, seed %d; %d trained, %d loaded from cache, %.0f s\n",
                           d_.folds, clips_.size(), clips_.size(), d_.classifier_path, c.steps, c.batch, c.seed,
                           trained_, loaded_, classifier_seconds_));
  absl::StrAppend(&md, absl::StrFormat(
                           "- labels: dataset-1's own %d styles and %d contents (chance %.1f%% / %.1f%%); real "
                           "motion is each clip's centre %d-frame window; the all-clip classifier on those windows "
                           "(its own training clips): style %s, content %s\n",
                           styles_.size(), contents_.size(), 100.0 / styles_.size(), 100.0 / contents_.size(),
                           o_.frames, Pct(real_fit_.style, real_fit_.style_pred),
                           Pct(real_fit_.content, real_fit_.content_pred)));
  std::vector<std::string> merged;
  for (size_t s = 0; s < styles_.size(); ++s)
    if (asked_[s].fallback) merged.push_back(absl::StrCat(styles_[s], " -> ", asked_[s].asked));
  absl::StrAppend(&md, "- model styles asked (from the model file's catalogue): ",
                  merged.empty() ? std::string("every source style by its own name")
                                 : absl::StrCat(absl::StrJoin(merged, ", "), " (merged names); the others by their own"),
                  "\n");
  absl::StrAppend(&md, absl::StrFormat("- generated: %d samples per (content, style), %d frames, guidance %.2f, "
                                       "decoded as served (foot locking %s), seed %d\n",
                                       d_.samples, o_.frames, o_.guidance, o_.decode.lock_feet ? "on" : "off",
                                       o_.seed));
  for (const GeneratedScores& g : gens_)
    absl::StrAppend(&md, absl::StrFormat("- %s: %d samples in %.0f s\n", g.label, g.scored.size(), g.seconds));

  auto head = [&](const std::string& first, const std::vector<std::string>& fixed,
                  const std::vector<std::string>& per_gen) {
    std::string h = absl::StrCat("| ", first, " |"), rule = "|---|";
    for (const std::string& f : fixed) absl::StrAppend(&h, " ", f, " |"), absl::StrAppend(&rule, "---|");
    for (const GeneratedScores& g : gens_)
      for (const std::string& f : per_gen) absl::StrAppend(&h, " ", g.label, f, " |"), absl::StrAppend(&rule, "---|");
    return absl::StrCat(h, "\n", rule, "\n");
  };

  absl::StrAppend(&md, "\n### Accuracy\n\n", head("", {"Real (CV)"}, {""}));
  absl::StrAppend(&md, "| Motions | ", real_.size(), " clips |");
  for (const GeneratedScores& g : gens_) absl::StrAppend(&md, " ", g.scored.size(), " |");
  absl::StrAppend(&md, "\n| Style accuracy | ", Pct(real_.style, real_.style_pred), " |");
  for (const GeneratedScores& g : gens_) absl::StrAppend(&md, " ", Pct(g.scored.style, g.scored.style_pred), " |");
  absl::StrAppend(&md, "\n| Content accuracy | ", Pct(real_.content, real_.content_pred), " |");
  for (const GeneratedScores& g : gens_) absl::StrAppend(&md, " ", Pct(g.scored.content, g.scored.content_pred), " |");
  absl::StrAppend(&md, "\n");

  absl::StrAppend(&md, "\n### By style\n\n",
                  head("Source style", {"Asked for", "Real (CV)", "Real: most taken for"}, {"", ": most taken for"}));
  for (size_t s = 0; s < styles_.size(); ++s) {
    const int st = static_cast<int>(s);
    absl::StrAppend(&md, "| ", styles_[s], " | ", asked_[s].asked, " | ",
                    Accuracy(real_.style, real_.style_pred, [&](size_t i) { return real_.style[i] == st; }), " | ",
                    MostTakenFor(real_.style, real_.style_pred, st, styles_), " |");
    for (const GeneratedScores& g : gens_)
      absl::StrAppend(&md, " ",
                      Accuracy(g.scored.style, g.scored.style_pred, [&](size_t i) { return g.scored.style[i] == st; }),
                      " | ", MostTakenFor(g.scored.style, g.scored.style_pred, st, styles_), " |");
    absl::StrAppend(&md, "\n");
  }

  absl::StrAppend(&md, "\n### By content\n\n",
                  head("Content", {"Real (CV): content", "Real: taken for", "Real (CV): style"},
                       {": content", ": taken for", ": style"}));
  for (size_t c = 0; c < contents_.size(); ++c) {
    const int ct = static_cast<int>(c);
    auto row = [&](const Scored& x) {
      auto keep = [&](size_t i) { return x.content[i] == ct; };
      return absl::StrCat(Accuracy(x.content, x.content_pred, keep), " | ",
                          MostTakenFor(x.content, x.content_pred, ct, contents_), " | ",
                          Accuracy(x.style, x.style_pred, keep), " |");
    };
    absl::StrAppend(&md, "| ", contents_[c], " | ", row(real_));
    for (const GeneratedScores& g : gens_) absl::StrAppend(&md, " ", row(g.scored));
    absl::StrAppend(&md, "\n");
  }

  for (const GeneratedScores& g : gens_) {
    absl::StrAppend(&md, "\n### Style recognised by style and content, ", g.label, "\n\n| Source style |");
    for (const std::string& c : contents_) absl::StrAppend(&md, " ", c, " |");
    absl::StrAppend(&md, "\n|---|");
    for (size_t c = 0; c < contents_.size(); ++c) absl::StrAppend(&md, "---|");
    absl::StrAppend(&md, "\n");
    for (size_t s = 0; s < styles_.size(); ++s) {
      absl::StrAppend(&md, "| ", styles_[s], " |");
      for (size_t c = 0; c < contents_.size(); ++c) {
        int n = 0, ok = 0;
        for (size_t i = 0; i < g.scored.size(); ++i) {
          if (g.scored.style[i] != static_cast<int>(s) || g.scored.content[i] != static_cast<int>(c)) continue;
          ++n;
          ok += g.scored.style_pred[i] == g.scored.style[i];
        }
        absl::StrAppend(&md, " ", ok, "/", n, " |");
      }
      absl::StrAppend(&md, "\n");
    }
  }
  return md;
}

absl::StatusOr<std::string> Section::Run() {
  if (d_.samples < 1) return absl::InvalidArgumentError("dataset1_n: need at least 1 sample per condition");
  RETURN_IF_ERROR(PickClips());
  RETURN_IF_ERROR(ResolveModelLabels());
  RETURN_IF_ERROR(CrossValidate());
  for (const SamplerSetting& setting : o_.samplers) {
    ASSIGN_OR_RETURN(GeneratedScores g, Generate(setting));
    gens_.push_back(std::move(g));
  }
  return Report();
}

}  // namespace

absl::StatusOr<std::string> Dataset1Section(const EvalOptions& o, MotionModel* model, const LoadedDataset& ds) {
  Section section(o, model, ds);
  return section.Run();
}

}  // namespace walkgen::eval
