// Between walkgen.v1 messages and the model's plain types: request validation and
// resolution, and decoded motion -> Pose messages. Free of the scheduler and of gRPC
// server machinery so every rule here is unit-testable against a hand-built ModelInfo.
//
// Every error is INVALID_ARGUMENT and its message starts with the request field it is
// about ("content: unknown content 'jog'; known: walk, ..."), so a client can act on it.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "diffusion/motion_model.h"
#include "retarget/retarget.h"
#include "walkgen/v1/walkgen.pb.h"

namespace walkgen {

// Server-side request limits (the model's own limits come from ModelInfo).
// The sampling rules (steps, guidance) are the model's, ModelInfo::sampling.
struct RequestLimits {
  size_t max_bvh_bytes = 4u << 20;  // Transfer input; checked before parsing
  int max_batch = 16;               // only reported in the catalog
};

// A Transfer input that was not the model skeleton at the model's fps: the caller's
// skeleton and motion as uploaded, and how to bring the result back onto them.
struct SourceRig {
  retarget::Retargeter retargeter;
  Motion input;  // at the input's own frame rate
};

struct PoseOptions {
  bool include_bvh = false;
  bool include_joint_positions = false;
  bool raw_feet = false;  // decode without foot locking
  bool include_glb = false;
  bool include_model_bvh = false;
  // Set for a retargeted Transfer: Final.bvh is written on this rig.
  std::shared_ptr<const SourceRig> source;
};

// The frame rates a Transfer's BVH may have; it is resampled to the model's.
inline constexpr double kMinBvhFps = 10;
inline constexpr double kMaxBvhFps = 240;
// Frames x joints of a retargeted Transfer input, which the call keeps until its final.
inline constexpr int64_t kMaxBvhJointFrames = 200000;

struct ResolvedSynthesize {
  SampleSpec spec;  // steps resolved (never 0)
  int preview_every = 0;
  PoseOptions format;
  bool seed_chosen = false;  // the request left the seed unset and the server picked it
};

struct ResolvedTransfer {
  TransferSpec spec;  // content is -1 when the request leaves it to inference
  int preview_every = 0;
  PoseOptions format;
  bool seed_chosen = false;
};

// 64 bits from std::random_device, for requests without a seed.
uint64_t RandomSeed();

// Longest content or style name a request may carry (the catalog's are a few bytes).
inline constexpr size_t kMaxLabelBytes = 256;

// A label given as a name from `names` or as its decimal id. `field` prefixes errors.
absl::StatusOr<int> ResolveLabel(absl::string_view field, absl::string_view value,
                                 const std::vector<std::string>& names);

// SAMPLER_UNSPECIFIED is the model's default for that kind of request (ModelInfo::DefaultSampler).
absl::StatusOr<SamplerKind> ResolveSampler(v1::Sampler sampler, const ModelInfo& info, RequestKind kind);
v1::Sampler ToProto(SamplerKind sampler);

absl::StatusOr<ResolvedSynthesize> ResolveSynthesize(const v1::SynthesizeRequest& request, const ModelInfo& info,
                                                     const RequestLimits& limits);
// Parses the BVH (size checked first, then walkgen::ParseBvh with limits). On the model
// skeleton at the model's fps it is the input as it is; otherwise it is retargeted and
// resampled (retarget/retarget.h) and format.source keeps the caller's rig.
absl::StatusOr<ResolvedTransfer> ResolveTransfer(const v1::TransferRequest& request, const ModelInfo& info,
                                                 const RequestLimits& limits);

// OK when `input` has the model skeleton's joints (names and parents, in order); otherwise
// an error starting with "bvh: " that names the first mismatch.
absl::Status CheckSkeleton(const Skeleton& input, const Skeleton& model);

// `shape` is what the job generates (its frames when the path chose them, its start).
v1::Header MakeHeader(const ModelInfo& info, const SampleSpec& spec, int total_steps,
                      const MotionModel::JobShape& shape);
// `content` is the resolved (or inferred) content id, `frames` what the job generates (the
// input's length, or the new style's time for the whole path with own_pace).
// `source` is the resolved format's (null when the input was the model skeleton at its fps).
v1::Header MakeTransferHeader(const ModelInfo& info, const TransferSpec& spec, int content, int total_steps, int frames,
                              const SourceRig* source = nullptr);

// One Pose per frame: root (the FeatureSpec root, Hips) global position, every joint's local
// rotation in skeleton order, the four contact probabilities, and optionally the global
// joint positions (forward kinematics on the model skeleton).
void AppendPoses(const GeneratedMotion& motion, const ModelInfo& info, bool include_joint_positions,
                 google::protobuf::RepeatedPtrField<v1::Pose>* out);
v1::Preview MakePreview(const GeneratedMotion& motion, const ModelInfo& info, const PoseOptions& format);
v1::Final MakeFinal(const GeneratedMotion& motion, const ModelInfo& info, const PoseOptions& format);
// Final.glb for format.include_glb: the motion on the model skeleton as binary glTF. INTERNAL
// if the writer refuses it (a decoded motion is finite, so this is a bug, not bad input).
absl::Status AddGlb(const GeneratedMotion& motion, const ModelInfo& info, v1::Final* final);

// What a Transfer needs of a foreign skeleton (Catalog.transfer_skeletons).
extern const char kTransferSkeletons[];

v1::Catalog MakeCatalog(const ModelInfo& info, const RequestLimits& limits, ConvPrecision precision);

}  // namespace walkgen
