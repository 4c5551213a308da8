// walkgen-eval --control: how well steered walks follow, continue and chain (issue 11).
//
// Measured, with the same classifier and metrics as the main report:
//   - path following on fixed paths (a straight line, arcs of 150, 300 and 600 cm radius,
//     an S-bend, a right angle) for every style with validation clips, each walked at the
//     style's own pace to its end: the Hips' ground distance from the path (mean, max), the
//     end's distance from the last waypoint, style accuracy, FD and foot sliding against the
//     same walks without a path;
//   - seams: chains of continued 2 s segments with changing styles; at every seam the root
//     acceleration, the joints' angular-velocity change and the joints' acceleration, against
//     the 95th percentile of the same quantities between consecutive frames of real clips;
//   - continuation of real clips: their first second as history, two seconds generated; the
//     style recognised in the generated part, and the seam as above.
#pragma once

#include <cstdint>
#include <functional>
#include <string>

#include "absl/status/statusor.h"
#include "diffusion/motion_model.h"
#include "eval/classifier.h"
#include "eval/jobs.h"

namespace walkgen::eval {

struct ControlEvalOptions {
  std::string data_dir;
  std::string model_path;
  std::string student_path;  // the few-step student for SamplerKind::kFast ("" for none)
  std::string classifier_path = "runs/classifier.pt";  // trained (and saved) when missing
  ClassifierOptions classifier;
  SamplerKind sampler = SamplerKind::kDdim;
  int steps = 20;
  int seeds = 2;  // per (path, style)
  uint64_t seed = 1;
  int batch = 16;
  MotionModel::DecodeOptions decode;
  SamplingOverrides sampling;  // none: the model's sampling rules, as served
  int chains = 2;
  int chain_segments = 10;
  int segment_frames = 60;
  int history_frames = 30;
  int continuation_clips = 21;
  // When set: a path-following walk and a chained walk are written here as BVH (for
  // docs/images previews).
  std::string bvh_dir;
  std::function<void(const std::string&)> log;
};

// The Markdown section. NotFound / InvalidArgument for a missing data folder or model.
absl::StatusOr<std::string> RunControlEvaluation(const ControlEvalOptions& options);

}  // namespace walkgen::eval
