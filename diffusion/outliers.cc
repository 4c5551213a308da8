#include "diffusion/outliers.h"

#include <algorithm>
#include <cmath>

namespace walkgen {
namespace {

// Normalised features have unit variance over the data; a channel whose windows vary less
// than this (a nearly constant contact flag, say) would turn a harmless offset into a huge z.
constexpr double kMinSd = 0.05;

}  // namespace

StyleOutlierReference::StyleOutlierReference(int dim, int num_styles, absl::Span<const float> summaries,
                                             absl::Span<const int> styles)
    : dim_(std::max(0, dim)), styles_(std::max(0, num_styles) + 1) {
  const size_t rows = dim_ > 0 ? std::min(styles.size(), summaries.size() / dim_) : 0;
  // Each row counts for its own style and for the pooled null-style reference.
  auto members = [&](int s) {
    std::vector<size_t> out;
    for (size_t i = 0; i < rows; ++i)
      if (styles[i] >= 0 && styles[i] < num_styles && (s == num_styles || styles[i] == s)) out.push_back(i);
    return out;
  };
  for (int s = 0; s <= num_styles; ++s) {
    const std::vector<size_t> m = members(s);
    if (static_cast<int>(m.size()) < kMinWindows) continue;
    Style& st = styles_[s];
    std::vector<double> sum(dim_, 0), sq(dim_, 0);
    for (size_t i : m)
      for (int c = 0; c < dim_; ++c) {
        const double v = summaries[i * dim_ + c];
        sum[c] += v;
        sq[c] += v * v;
      }
    st.mean.resize(dim_);
    st.sd.resize(dim_);
    for (int c = 0; c < dim_; ++c) {
      const double mu = sum[c] / m.size();
      st.mean[c] = static_cast<float>(mu);
      st.sd[c] = static_cast<float>(std::max(kMinSd, std::sqrt(std::max(0.0, sq[c] / m.size() - mu * mu))));
    }
    st.limit = 1e-12;  // set before Distance, which reports 0 for a style without one
    double farthest = 0;
    for (size_t i : m) farthest = std::max(farthest, Distance(summaries.subspan(i * dim_, dim_), s));
    st.limit = std::max(farthest, 1e-12);
  }
  // Every style's mean exists now; the confusion of a style's own windows sets its limit.
  for (int s = 0; s < num_styles; ++s) {
    Style& st = styles_[s];
    if (st.limit <= 0) continue;
    double most = 0;
    for (size_t i = 0; i < rows; ++i)
      if (styles[i] == s) most = std::max(most, Confusion(summaries.subspan(i * dim_, dim_), s));
    st.confusion_limit = most;
  }
}

double StyleOutlierReference::Confusion(absl::Span<const float> summary, int style) const {
  const int null_style = static_cast<int>(styles_.size()) - 1;
  if (style < 0 || style >= null_style || styles_[style].limit <= 0) return 0;
  double nearest_other = -1;
  for (int s = 0; s < null_style; ++s) {
    if (s == style || styles_[s].limit <= 0) continue;
    const double d = Distance(summary, s);
    // Not "d < nearest_other": a NaN distance must not be skipped as if it were far.
    if (nearest_other < 0 || !(d >= nearest_other)) nearest_other = d;
  }
  if (nearest_other < 0) return 0;
  return Distance(summary, style) / std::max(nearest_other, 1e-12);
}

double StyleOutlierReference::StyleRatio(absl::Span<const float> summary, int style) const {
  if (style < 0 || style >= static_cast<int>(styles_.size()) || styles_[style].confusion_limit <= 0) return 0;
  return Confusion(summary, style) / styles_[style].confusion_limit;
}

double StyleOutlierReference::Distance(absl::Span<const float> summary, int style) const {
  if (style < 0 || style >= static_cast<int>(styles_.size()) || static_cast<int>(summary.size()) != dim_) return 0;
  const Style& st = styles_[style];
  if (st.limit <= 0) return 0;
  double acc = 0;
  for (int c = 0; c < dim_; ++c) {
    const double z = (summary[c] - st.mean[c]) / st.sd[c];
    acc += z * z;
  }
  return dim_ > 0 ? std::sqrt(acc / dim_) : 0;
}

double StyleOutlierReference::Limit(int style) const {
  if (style < 0 || style >= static_cast<int>(styles_.size())) return 0;
  return styles_[style].limit;
}

double StyleOutlierReference::Ratio(absl::Span<const float> summary, int style) const {
  const double limit = Limit(style);
  return limit > 0 ? Distance(summary, style) / limit : 0;
}

std::vector<int> ReplacementRows(absl::Span<const double> far, absl::Span<const double> styled, double margin) {
  const size_t n = std::min(far.size(), styled.size());
  std::vector<int> kept;
  for (size_t i = 0; i < n; ++i)
    if (far[i] <= margin && styled[i] <= margin) kept.push_back(static_cast<int>(i));
  if (kept.empty()) return {};
  std::vector<int> from(n);
  size_t next = 0;
  for (size_t i = 0; i < n; ++i)
    from[i] = (far[i] <= margin && styled[i] <= margin) ? static_cast<int>(i) : kept[next++ % kept.size()];
  return from;
}

}  // namespace walkgen
