// A 1D convolution over channels-last activations, (rows, frames, channels) with each frame's
// channels contiguous, run by oneDNN directly. Torch-free.
//
// Why not LibTorch's oneDNN route: it takes a weight packed ahead of time only for plain
// activations, and then reorders every call's input into oneDNN's blocked layout and its output
// back (a tenth of a batch-16 step). Its prepacked channels-last contexts fix the weight's layout
// for one input shape, and oneDNN picks the weight layout by shape: at other batches and lengths
// every call reordered the weight again, on a reference kernel (7 ms per call for a 600-frame
// walk). Here each shape gets its own primitive, and each weight layout oneDNN asks for is
// reordered once and kept. bf16 convolutions write float directly, which saves a pass.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace walkgen {

struct Conv1dShape {
  int64_t in = 0, out = 0, kernel = 1, stride = 1, pad = 0, dilation = 1, groups = 1;
  // Output frames for `frames` input frames (zero padding `pad` on both sides).
  int64_t OutFrames(int64_t frames) const { return (frames + 2 * pad - dilation * (kernel - 1) - 1) / stride + 1; }
};

class ChannelsLastConv1d {
 public:
  // weight: (out, in / groups, kernel) floats, contiguous; bias: `out` floats or nullptr. With
  // bf16, the weights are rounded to bfloat16 and Run takes bfloat16 input.
  static absl::StatusOr<std::unique_ptr<ChannelsLastConv1d>> Create(const Conv1dShape& shape, const float* weight,
                                                                    const float* bias, bool bf16);
  ~ChannelsLastConv1d();

  // src: (rows, frames, in), bfloat16 bits (uint16) with bf16, else float; dst: (rows,
  // shape.OutFrames(frames), out) float. Thread-safe; calls from several threads run at once.
  absl::Status Run(const void* src, int64_t rows, int64_t frames, float* dst);

  // The process keeps the primitives of at most this many (layer, rows, frames), the least
  // recently used dropped first. A pass shape takes 39 (one per convolution of a network),
  // about 0.125 MB each: 4,096 hold about 100 shapes in 0.5 GB. At 1,024 (25 shapes) traffic
  // of mixed lengths kept evicting what it needed next and every pass paid for new kernels.
  static constexpr size_t kMaxCachedPlans = 4096;
  static size_t CachedPlans();

  const Conv1dShape& shape() const { return shape_; }
  bool bf16() const { return bf16_; }

 private:
  struct State;
  ChannelsLastConv1d(const Conv1dShape& shape, bool bf16, std::unique_ptr<State> state);
  Conv1dShape shape_;
  bool bf16_;
  std::unique_ptr<State> state_;
};

}  // namespace walkgen
