// The machine's matrix-product peaks as LibTorch reaches them, measured in the bench's own run
// so that achieved GFLOP/s can be compared against them: fp32 `mm` (OpenBLAS, the reference
// issue 12 was filed against) and a large 1x1 convolution in fp32 and bf16 (oneDNN, the
// kernels the denoiser's convolutions run on; on this CPU oneDNN's fp32 beats OpenBLAS's, and
// its bf16 has twice the multiply rate, so a bf16 step is judged against the bf16 peak).
// The only bench file that includes LibTorch.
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

// Times `repeats` 1x1 convolutions (a matrix product of `channels` x `channels` weights with
// a `channels` x `frames` input, 2 channels^2 frames FLOPs) through LibTorch's convolution, in
// bf16 or fp32, with the input and weights in the plain layout the denoiser's activations have
// or channels-last (oneDNN's bf16 kernels reached 1.6x the plain layout's rate with it on this
// CPU, bench/README.md "2026-12-24 (eighth session)"); `n` in the result is `channels`.
// InvalidArgument for sizes or repeats < 1.
absl::StatusOr<MatmulPeak> MeasureConvPeak(int channels, int frames, int repeats, bool bf16, bool channels_last = false);

// LibTorch's intra-op thread count now, and a change of it (for comparing thread splits in
// one run; the process's setting is SetComputeThreads').
int TorchThreads();
void SetTorchThreads(int threads);

}  // namespace walkgen
