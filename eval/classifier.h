// The motion classifier that walkgen-eval measures generated motion with: a small masked
// 1D-convolution network over normalised motion features (the motion/features.h layout),
// with a content head and a style head on a shared penultimate embedding. The embedding
// (kEmbeddingDim numbers, global average pooled over a motion's valid frames) is what the
// Fréchet distance, diversity and multimodality are computed on.
//
// It is trained on random windows of the real training clips and owns its normalisation
// statistics (computed from those clips), so it depends on no diffusion model. LibTorch
// stays behind the pimpl.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "motion/dataset.h"
#include "motion/features.h"

namespace walkgen::eval {

struct ClassifierOptions {
  int steps = 1500;
  int batch = 32;
  int window_min = 60, window_max = 120;  // frames; one length per batch
  double lr = 1e-3;
  uint64_t seed = 1;
  int log_every = 100;  // steps per progress call
};

struct Classification {
  int content = -1, style = -1;    // argmax of each head
  std::vector<double> embedding;   // kEmbeddingDim values
};

class MotionClassifier {
 public:
  // Deliberately small: the validation split holds ~120 clips, and the Fréchet distance
  // fits a covariance of this size to them.
  static constexpr int kEmbeddingDim = 64;
  static constexpr int kWidth = 128;

  // Trains on windows of clips[pool[i]], labelled with each clip's content and style.
  // `progress` (optional) is called every log_every steps and at the end with (step, mean
  // loss since the previous call).
  // InvalidArgument for an empty pool, labels out of range or bad options.
  static absl::StatusOr<std::unique_ptr<MotionClassifier>> Train(
      const std::vector<ClipFeatures>& clips, const std::vector<int>& pool, int num_contents, int num_styles,
      const ClassifierOptions& options, const std::function<void(int, double)>& progress = nullptr);
  // The same with labels of the caller's own (e.g. dataset-1's 15 source styles rather than
  // the merged catalogue ids): clips[pool[i]] is labelled (labels.content[i], labels.style[i]).
  // InvalidArgument also when the label lists do not match the pool, or one clip appears
  // twice with different labels.
  struct Labels {
    std::vector<int> content, style;  // parallel to the pool
  };
  static absl::StatusOr<std::unique_ptr<MotionClassifier>> Train(
      const std::vector<ClipFeatures>& clips, const std::vector<int>& pool, const Labels& labels, int num_contents,
      int num_styles, const ClassifierOptions& options, const std::function<void(int, double)>& progress = nullptr);
  // NotFound when the file is missing; InvalidArgument when it is not a classifier file.
  static absl::StatusOr<std::unique_ptr<MotionClassifier>> Load(const std::string& path);
  ~MotionClassifier();

  // `key` (optional) is stored in the file and returned by key() after Load: what the
  // classifier was trained on and how, so a cache can tell a stale file from a current one.
  absl::Status Save(const std::string& path, const std::string& key = "") const;

  // Classifies motions given as raw (not normalised) features of dimension feature_dim(),
  // each at least 1 frame, in batches. InvalidArgument on a dimension mismatch.
  absl::StatusOr<std::vector<Classification>> Classify(const std::vector<const Features*>& motions) const;

  int feature_dim() const;
  int num_contents() const;
  int num_styles() const;
  int trained_steps() const;
  const std::string& key() const;  // "" for a file saved without one

  struct Impl;

 private:
  explicit MotionClassifier(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace walkgen::eval
