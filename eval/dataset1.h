// walkgen-eval's dataset-1 section (`--dataset1`): the 15 dataset-1 styles as dataset-1
// itself labels them (ClipInfo::source_style: normal, happy, ..., masculinity, old, tired,
// ..., chimpira) x its 4 contents (walk, walk-back, walk-left, walk-right).
//
// Dataset-1 has no validation split (its cells hold 1-2 clips), so the real reference is a
// clip-grouped cross-validation: the clips are dealt into folds (stratified by source
// style; a clip's windows are only ever on one side of a fold), a classifier is trained on
// each fold's other clips and scores the held-out clips' centre windows. The generated
// samples are scored by one more classifier, trained on all dataset-1 clips. All are the
// MotionClassifier of classifier.h with dataset-1's own labels, cached next to each other
// (Dataset1Options::classifier_path) under a key naming their training data and settings.
//
// Which model style is asked for a source style: its own name when the model's catalogue
// (ModelInfo::styles) has it, else the merged name the data index gives it (masculinity ->
// masculine, old -> elderly, tired -> exhausted for the shipped 16-style model), so a model
// that adds `old`, `tired` and `masculinity` as styles of their own is asked for those.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "diffusion/motion_model.h"
#include "eval/classifier.h"
#include "motion/dataset.h"

namespace walkgen::eval {

struct Dataset1Options {
  bool enabled = false;  // --dataset1: append the section to the report
  bool only = false;     // --dataset1_only: the section alone (no validation-set report)
  // The classifier on all dataset-1 clips; the fold classifiers go next to it
  // ("runs/classifier-d1.fold1of5.pt", ...). Each is retrained when its file is missing,
  // unusable or was trained on other clips or settings (the key), or with `retrain`.
  std::string classifier_path = "runs/classifier-d1.pt";
  bool retrain = false;
  ClassifierOptions classifier = [] {
    ClassifierOptions c;
    c.steps = 500;  // 5-fold CV on the shipped data: 52% style at 500 steps, 49% at 1000, 45% at 200
    return c;
  }();
  int samples = 5;   // per (content, source style) and sampler setting
  int folds = 5;
  int max_clips = 0;  // > 0: only this many dataset-1 clips, spread over the styles and contents (smoke runs)
};

// Deals n clips into `folds` folds, stratified by strata[i] (the source style): within each
// stratum the clips are ordered by a hash of (seed, name) and dealt round-robin, each stratum
// continuing where the previous one stopped, so fold sizes differ by at most one and a fold
// holds at most ceil(n_s / folds) clips of a stratum of n_s. Returns each clip's fold in
// [0, folds). Depends only on the set of (name, stratum) pairs and the seed, not their order.
// InvalidArgument when folds < 2 or > n, the sizes differ or a name repeats.
absl::StatusOr<std::vector<int>> ClipGroupedFolds(const std::vector<std::string>& names,
                                                  const std::vector<int>& strata, int folds, uint64_t seed);

// Fold k's sides as positions into the clip list: test = the clips dealt to fold k, train =
// all the others.
struct FoldSplit {
  std::vector<int> train, test;
};
FoldSplit FoldPools(const std::vector<int>& fold_of, int k);

// The model style asked for a dataset-1 source style.
struct ModelStyleChoice {
  int model_style = -1;  // index into ModelInfo::styles
  std::string asked;     // its name
  bool fallback = false; // true when the source name itself is not in the model
};
// The source name when `model_styles` has it, else the first of `fallbacks` it has.
// NotFound naming the source style, the names tried and the model's styles otherwise.
absl::StatusOr<ModelStyleChoice> ResolveModelStyle(const std::string& source, const std::vector<std::string>& fallbacks,
                                                   const std::vector<std::string>& model_styles);

// The other names a dataset-1 source style may go by in a model: `catalogue_name` (the data
// index's merged name, StyleNames()[info.style]) and the merge the shipped 16-style model
// was trained with (masculinity -> masculine, old -> elderly, tired -> exhausted), which
// stays valid for that model even when the data index stops merging. Without the source
// name itself and without repeats.
std::vector<std::string> Dataset1StyleFallbacks(const std::string& source, const std::string& catalogue_name);

// "chimpira (12)": the most frequent wrong answer among predictions[i] for the items whose
// truth is `label`, with its count; "-" when there is none. Ties go to the lower id.
std::string MostTakenFor(const std::vector<int>& truth, const std::vector<int>& predictions, int label,
                         const std::vector<std::string>& names);

struct EvalOptions;

// The section, in Markdown: CV accuracies of real dataset-1 clips, then for each of
// o.samplers o.dataset1.samples samples per (content, source style) of `model`, decoded
// with o.decode and scored by the all-clip classifier. `ds` holds the clips (the section
// takes those of dataset 1) on the model's skeleton; `data_dir` gives dataset-1's
// cfg/style_label.txt order for the tables (name order without it).
absl::StatusOr<std::string> Dataset1Section(const EvalOptions& o, MotionModel* model, const LoadedDataset& ds);

}  // namespace walkgen::eval
