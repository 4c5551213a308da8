#include "bench/peak.h"

#include <algorithm>
#include <chrono>
#include <functional>
#include <limits>

#include "absl/strings/str_cat.h"
#include "diffusion/motion_model.h"
#include "libtorch/torch_includes.h"

namespace walkgen {
namespace {
// The fastest of `repeats` timed calls of `op` (after the caller's warm-up), as a peak of
// `flops` per call.
MatmulPeak BestOf(int repeats, double flops, int n, const std::function<void()>& op) {
  double best = std::numeric_limits<double>::infinity();
  for (int i = 0; i < repeats; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    op();
    const auto t1 = std::chrono::steady_clock::now();
    best = std::min(best, std::chrono::duration<double>(t1 - t0).count());
  }
  MatmulPeak p;
  p.n = n;
  p.threads = at::get_num_threads();
  p.best_s = best;
  p.gflops = flops / best / 1e9;
  return p;
}
}  // namespace

absl::StatusOr<MatmulPeak> MeasureMatmulPeak(int n, int repeats) {
  if (n < 1) return absl::InvalidArgumentError(absl::StrCat("n: must be >= 1, got ", n));
  if (repeats < 1) return absl::InvalidArgumentError(absl::StrCat("repeats: must be >= 1, got ", repeats));
  at::InferenceMode guard;
  // The peak is the machine's: BLAS on every intra-op thread, not the single thread the
  // denoiser gives it (SetComputeThreads), restored afterwards.
  const int blas_before = BlasThreads();
  if (blas_before > 0) SetBlasThreads(at::get_num_threads());
  at::Tensor a = at::randn({n, n}, at::kFloat);
  at::Tensor b = at::randn({n, n}, at::kFloat);
  at::Tensor c = at::empty({n, n}, at::kFloat);
  at::mm_out(c, a, b);  // warm-up: first-touch pages, BLAS thread start-up
  const MatmulPeak p = BestOf(repeats, 2.0 * n * n * static_cast<double>(n), n, [&] { at::mm_out(c, a, b); });
  if (blas_before > 0) SetBlasThreads(blas_before);
  return p;
}

absl::StatusOr<MatmulPeak> MeasureConvPeak(int channels, int frames, int repeats, bool bf16, bool channels_last) {
  if (channels < 1 || frames < 1)
    return absl::InvalidArgumentError(absl::StrCat("channels and frames: must be >= 1, got ", channels, " and ", frames));
  if (repeats < 1) return absl::InvalidArgumentError(absl::StrCat("repeats: must be >= 1, got ", repeats));
  at::InferenceMode guard;
  const auto type = bf16 ? at::kBFloat16 : at::kFloat;
  const auto layout = channels_last ? at::MemoryFormat::ChannelsLast : at::MemoryFormat::Contiguous;
  const at::Tensor x = at::randn({1, channels, 1, frames}).to(type).contiguous(layout);
  const at::Tensor w = at::randn({channels, channels, 1, 1}).to(type).contiguous(layout);
  at::Tensor y = at::conv2d(x, w);  // warm-up: oneDNN picks and caches its kernel
  return BestOf(repeats, 2.0 * channels * static_cast<double>(channels) * frames, channels,
                [&] { y = at::conv2d(x, w); });
}

int TorchThreads() { return at::get_num_threads(); }
void SetTorchThreads(int threads) { at::set_num_threads(threads); }

}  // namespace walkgen
