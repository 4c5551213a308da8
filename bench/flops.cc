#include "bench/flops.h"

#include "absl/strings/str_cat.h"

namespace walkgen {

absl::StatusOr<double> FlopsPerSampleStep(const ModelConfig& config, int frames) {
  if (frames < 1) return absl::InvalidArgumentError(absl::StrCat("frames: must be >= 1, got ", frames));
  absl::StatusOr<DenoiserFlops> f = CountDenoiserFlops(config);
  if (!f.ok()) return f.status();
  return f->per_frame * PassLength(frames) + f->per_sample;
}

absl::StatusOr<double> FlopsPerFramePerStep(const ModelConfig& config) {
  absl::StatusOr<DenoiserFlops> f = CountDenoiserFlops(config);
  if (!f.ok()) return f.status();
  return f->per_frame;
}

}  // namespace walkgen
