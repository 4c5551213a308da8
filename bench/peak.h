// The machine's fp32 matrix-product peak as LibTorch reaches it (the same BLAS and thread
// pool the denoiser uses), measured in the bench's own run so that achieved GFLOP/s can be
// compared against it. The only bench file that includes LibTorch.
#pragma once

#include "absl/status/statusor.h"

namespace walkgen {

struct MatmulPeak {
  int n = 0;
  int threads = 0;      // LibTorch intra-op threads in effect
  double best_s = 0;    // fastest of the repeats
  double gflops = 0;    // 2 n^3 / best_s / 1e9
};

// Times `repeats` products of two n x n float tensors (after one untimed warm-up) on the
// current LibTorch thread count (set it first with SetComputeThreads), with the BLAS library
// on that many threads for the duration. InvalidArgument for
// n < 1 or repeats < 1.
absl::StatusOr<MatmulPeak> MeasureMatmulPeak(int n, int repeats);

// LibTorch's intra-op thread count now, and a change of it (for comparing thread splits in
// one run; the process's setting is SetComputeThreads').
int TorchThreads();
void SetTorchThreads(int threads);

}  // namespace walkgen
