// Group norm over each sample's valid frames only, in an order fixed by those frames alone.
//
// Why not LibTorch's: a padded batch needs masked statistics, and summing a longer, zero-
// padded row reduces in another order than the same sample's own row does alone, so a job's
// walk moved with its batch mates' lengths: by 0.0003 cm in float, and by 2 cm once bf16
// convolutions rounded those last-bit differences (bench/README.md, 2026-12-22). Here every
// sum runs over the valid frames of one (sample, group) in the same lanes whatever the padded
// length, so a sample's result is the same bits alone, batched, padded or not. Torch-free:
// the caller hands out (sample, group) pairs to threads; each pair is computed by one.
#pragma once

#include <cstdint>

namespace walkgen {

struct GroupNormShape {
  int64_t channels = 0, frames = 0;  // C and padded L of x (B, C, L), contiguous
  int64_t groups = 1;                // C % groups == 0
  float eps = 1e-5f;
};

// A residual block's FiLM, applied in the norm's own pass instead of two more over the batch:
// y * (1 + scale[c]) + shift[c], with (B, C) rows of scale and shift per sample, in the same
// float operations, and so the same bits, as doing it afterwards.
struct FilmRows {
  const float* scale = nullptr;  // (B, C), contiguous; nullptr: no FiLM
  const float* shift = nullptr;
};

// Normalises group `group` of sample `sample` of x into y over its first `valid` frames
// (scaled by weight[c], shifted by bias[c], then FiLM where given) and zeroes its frames from
// `valid` on. valid <= frames; a sample with none is all zeros.
void GroupNormPrefix(const GroupNormShape& shape, const float* x, const float* weight, const float* bias,
                     int64_t sample, int64_t group, int64_t valid, float* y, FilmRows film = {});

// What the channels-last norm writes. Every norm of the denoiser feeds SiLU and then a
// convolution, which in bf16 mode takes bf16 input: writing SiLU(y) as bf16 in the norm's own
// pass saves two more passes over the batch and two LibTorch ops per norm.
struct NormOutput {
  bool silu = false;  // y = v * sigmoid(v) of the normed (and FiLMed) v, exp to about 2 float ulp
  bool bf16 = false;  // y holds bf16 bits (uint16_t), v rounded to nearest even; else float
};

// The same norm for activations stored channels-last, x and y (B, L, C) with each frame's C
// channels contiguous (SetChannelsLast, diffusion/network.h): every group of sample `sample`
// at once, since a group's values are strided there while a frame's channels are one vector.
// Each channel sums its valid frames in order, then each group its channels in order, so a
// sample's result again depends on its own valid frames alone (not on its batch mates or its
// padding), though its last bits differ from GroupNormPrefix's. y is float*, or uint16_t*
// with out.bf16; its padded frames are zeros either way.
void GroupNormPrefixChannelsLast(const GroupNormShape& shape, const float* x, const float* weight, const float* bias,
                                 int64_t sample, int64_t valid, void* y, FilmRows film = {}, NormOutput out = {});

// y[i] = SiLU(x[i]) for n values, as the fused norm writes it (float, or bf16 bits with
// bf16): for a norm whose FiLM runs apart (SetFusedFilm off), which must keep the bits.
void SiluValues(const float* x, int64_t n, void* y, bool bf16);

// v * sigmoid(v) as the fused norm computes it (exposed for its tests); NaN for NaN and -inf.
float SiluOf(float v);
// f rounded to the nearest bf16, ties to even, NaN kept a NaN (as c10::BFloat16 rounds).
uint16_t Bf16Bits(float f);

}  // namespace walkgen
