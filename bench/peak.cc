#include "bench/peak.h"

#include <algorithm>
#include <chrono>
#include <limits>

#include "absl/strings/str_cat.h"
#include "diffusion/motion_model.h"
#include "libtorch/torch_includes.h"

namespace walkgen {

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
  double best = std::numeric_limits<double>::infinity();
  for (int i = 0; i < repeats; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    at::mm_out(c, a, b);
    const auto t1 = std::chrono::steady_clock::now();
    best = std::min(best, std::chrono::duration<double>(t1 - t0).count());
  }
  if (blas_before > 0) SetBlasThreads(blas_before);
  MatmulPeak p;
  p.n = n;
  p.threads = at::get_num_threads();
  p.best_s = best;
  p.gflops = 2.0 * n * n * static_cast<double>(n) / best / 1e9;
  return p;
}

int TorchThreads() { return at::get_num_threads(); }
void SetTorchThreads(int threads) { at::set_num_threads(threads); }

}  // namespace walkgen
