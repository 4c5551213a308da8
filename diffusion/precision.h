// The arithmetic of the denoiser's inference convolutions, and the CPU check that picks it.
//
// bf16 rounds a convolution's input, weights and bias to bfloat16 and accumulates in float
// (oneDNN's AVX512-BF16 kernels); everything between the convolutions stays float. On the
// 2-core replica it made the batch-16 step 1.26-1.29x faster and the batch-1 step 1.11-1.15x;
// over five walkgen-eval draws FD and every other row held, but the real-mix FD rose by 0.4-1.8
// (mean 1.1, 1.3%) on each (bench/README.md and models/EVAL.md, 2026-12-22, fifth session).
// A seed's walk is the same bits alone or batched at either precision (PackedLinear and
// diffusion/group_norm.h); the two precisions give slightly different walks. Where the CPU
// has no bf16 dot product oneDNN would emulate it, slower than float, so "auto" (the
// default) takes bf16 only where the CPU has one, and an explicit bf16 is refused there.
#pragma once

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace walkgen {

enum class ConvPrecision { kAuto, kFloat32, kBfloat16 };

// "auto", "fp32" or "bf16"; anything else is INVALID_ARGUMENT naming `field`.
absl::StatusOr<ConvPrecision> ParseConvPrecision(absl::string_view value, absl::string_view field);
absl::string_view ConvPrecisionName(ConvPrecision precision);

// Whether this CPU multiplies bfloat16 natively (AVX512-BF16, with the OS saving the AVX-512
// state). CPUs with AMX have AVX512-BF16 too.
bool CpuHasNativeBf16();

// What `requested` means on a CPU with or without native bf16: auto -> bf16 or fp32; an
// explicit bf16 without it is FAILED_PRECONDITION naming `field`.
absl::StatusOr<ConvPrecision> ResolveConvPrecision(ConvPrecision requested, bool cpu_has_bf16, absl::string_view field);

}  // namespace walkgen
