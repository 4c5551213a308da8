// Which teacher samples no real walk of their style resembles (issue 12, the student's tail).
//
// A deterministic teacher (DDIM at eta 0) maps a few starting noises far from every real clip
// of their condition (models/EVAL.md, "Why a student distilled from the new weights breaks on
// one draw": two walk/elderly samples of 210 in another dataset's manner, classified as its
// *old*, made the FD 9x larger), and a student taught its pairs learns those paths too. This
// reference measures a motion's per-channel time means against the real windows of its style
// in two ways, each in units of the most extreme real window of that style, so the trainer
// can leave such pairs out:
// - how far they lie from the style's mean (Ratio);
// - how much nearer another style's mean is than its own (StyleRatio): a sample in another
//   style's manner need not lie far from its own.
// Torch-free (plain float rows), so it is tested without a network.
#pragma once

#include <vector>

#include "absl/types/span.h"

namespace walkgen {

class StyleOutlierReference {
 public:
  // A style with fewer real windows than this has no reference (nothing is rejected for it).
  static constexpr int kMinWindows = 8;

  // `summaries`: `styles.size()` rows of `dim` floats, row-major, each a real window's
  // per-channel time mean (normalised features); `styles[i]` its style in [0, num_styles).
  // Style id `num_styles` (the null style of an unconditioned row) gets the reference of every
  // window together. Rows with a style outside [0, num_styles) are ignored.
  StyleOutlierReference(int dim, int num_styles, absl::Span<const float> summaries, absl::Span<const int> styles);

  // RMS over the channels of (summary - the style's mean) / the style's standard deviation
  // (floored, so a channel that barely varies in the data cannot dominate); 0 without a
  // reference for the style.
  double Distance(absl::Span<const float> summary, int style) const;
  // The farthest real window of the style, by Distance; 0 without a reference.
  double Limit(int style) const;
  // Distance / Limit: above 1 lies farther than every real window of the style; 0 without a
  // reference.
  double Ratio(absl::Span<const float> summary, int style) const;
  // Distance to its own style over the distance to the nearest other style (each in that
  // style's own units); 0 for the null style, or without references to compare.
  double Confusion(absl::Span<const float> summary, int style) const;
  // Confusion / the largest Confusion of the style's real windows: above 1 leans further
  // towards another style than every real window of its own; 0 without a reference.
  double StyleRatio(absl::Span<const float> summary, int style) const;

 private:
  struct Style {
    std::vector<float> mean, sd;
    double limit = 0, confusion_limit = 0;
  };
  int dim_;
  std::vector<Style> styles_;  // num_styles + 1
};

// Which row each row of a group takes its pair from: itself where both its ratios (Ratio,
// StyleRatio) are <= margin, otherwise the kept rows in turn. Empty when no row is kept (a
// NaN ratio is not within any margin).
std::vector<int> ReplacementRows(absl::Span<const double> far, absl::Span<const double> styled, double margin);

}  // namespace walkgen
