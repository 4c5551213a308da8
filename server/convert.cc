#include "server/convert.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <random>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "formats/gltf.h"
#include "motion/bvh.h"
#include "motion/dataset.h"
#include "base/status_macros.h"
#include "base/text.h"

namespace walkgen {
namespace {

absl::Status FieldError(absl::string_view field, absl::string_view what) {
  return absl::InvalidArgumentError(absl::StrCat(field, ": ", what));
}

// A world coordinate beyond 1,000 km is a unit mistake, not a place.
constexpr double kMaxWorldCm = 1e8;

// Unset guidance takes the model library's defaults (see TransferSpec for why they differ).
const float kSynthesizeDefaultGuidance = SampleSpec{}.guidance;
const float kTransferDefaultGuidance = TransferSpec{}.guidance;
const float kFollowDefaultStrength = 1.0f;
const float kFollowDefaultGuidance = 2.0f;
// The few-step sampler from pure noise (strength 1): along the input's path guidance 2 took
// its FD from 265-312 to 527-598 over three draws, the target style 100% either way; with a
// free path guidance 3 took it from 190 to 1,850 (one draw; models/EVAL.md, "The default
// sampler"). Its student learned the guided passes' unconditional branch from 10% of rows.
const float kFastFromNoiseDefaultGuidance = 1.0f;

// As many digits as it takes to tell the value apart: 10.000001 must not read "got 10" next
// to "at most 10", and 0.5 should still read 0.5.
std::string Exact(float v) {
  for (int digits = 6; digits < 9; ++digits) {
    const std::string s = absl::StrFormat("%.*g", digits, v);
    if (std::strtof(s.c_str(), nullptr) == v) return s;
  }
  return absl::StrFormat("%.9g", v);
}

absl::StatusOr<float> ResolveGuidance(bool has, float value, const ModelInfo& info, float unset) {
  if (!has) return unset;
  const float max = info.sampling.max_guidance;
  if (!std::isfinite(value) || value < 0.0f || value > max)
    return FieldError("guidance", absl::StrCat("must be finite in [0, ", max, "], got ", Exact(value)));
  return value;
}

absl::StatusOr<int> ResolveFrames(const v1::SynthesizeRequest& r, const ModelInfo& info) {
  const auto range = [&] {
    return absl::StrFormat("the model allows %d to %d frames (%.2f to %.2f s at %g fps)", info.min_frames,
                           info.max_frames, info.min_frames / info.fps, info.max_frames / info.fps, info.fps);
  };
  switch (r.length_case()) {
    case v1::SynthesizeRequest::kFrames:
      if (r.frames() < static_cast<uint32_t>(info.min_frames) || r.frames() > static_cast<uint32_t>(info.max_frames))
        return FieldError("frames", absl::StrCat(r.frames(), " out of range; ", range()));
      return static_cast<int>(r.frames());
    case v1::SynthesizeRequest::kSeconds: {
      const float s = r.seconds();
      if (!std::isfinite(s) || s <= 0) return FieldError("seconds", absl::StrCat("must be positive and finite, got ", Exact(s)));
      const double frames = std::round(static_cast<double>(s) * info.fps);
      if (frames < info.min_frames || frames > info.max_frames)
        return FieldError("seconds", absl::StrFormat("%g s is %.0f frames; %s", s, frames, range()));
      return static_cast<int>(frames);
    }
    case v1::SynthesizeRequest::LENGTH_NOT_SET:
      break;
  }
  return FieldError("length", absl::StrCat("set frames or seconds (or give a path); ", range()));
}

absl::StatusOr<int> ResolveSteps(SamplerKind sampler, uint32_t steps, const ModelInfo& info) {
  const int T = info.diffusion_steps;
  if (sampler == SamplerKind::kDdpm) {
    if (steps != 0 && steps != static_cast<uint32_t>(T))
      return FieldError("steps", absl::StrCat("DDPM runs all ", T, " steps; got ", steps,
                                              " (use 0 for the default, or DDIM for fewer steps)"));
    return T;
  }
  if (sampler == SamplerKind::kFast) {
    if (!info.HasFastSampler())
      return FieldError("sampler", "SAMPLER_FAST: this server has no few-step student (Catalog.fast_sampler is empty)");
    const uint32_t max = static_cast<uint32_t>(info.sampling.max_fast_steps);
    if (steps == 0) return info.DefaultFastSteps();
    if (steps > max) return FieldError("steps", absl::StrCat("SAMPLER_FAST needs 1 to ", max, " steps, got ", steps));
    return static_cast<int>(steps);
  }
  if (steps == 0) return info.DefaultDdimSteps();
  if (steps > static_cast<uint32_t>(T))
    return FieldError("steps", absl::StrCat("DDIM needs 1 to ", T, " steps, got ", steps));
  return static_cast<int>(steps);
}

// A request that names no sampler gets the server's default; when that sampler refuses a
// setting the caller meant for another (DDIM's eta or its 20 steps), the error says which
// sampler refused it, since the caller chose none.
absl::Status UnderDefault(absl::Status status, v1::Sampler requested, SamplerKind resolved) {
  if (status.ok() || requested != v1::SAMPLER_UNSPECIFIED) return status;
  return absl::Status(status.code(),
                      absl::StrCat(status.message(), " (sampler unset, so this server's default for the request, ",
                                   v1::Sampler_Name(ToProto(resolved)),
                                   ", see Catalog.limits; name one, e.g. SAMPLER_DDIM)"));
}

PoseOptions ToOptions(const v1::PoseFormat& f) {
  PoseOptions o;
  o.include_bvh = f.include_bvh();
  o.include_joint_positions = f.include_joint_positions();
  o.raw_feet = f.raw_feet();
  o.include_glb = f.include_glb();
  o.include_model_bvh = f.include_model_bvh();
  return o;
}

absl::StatusOr<int> ResolvePreviewEvery(uint32_t every) {
  // Bounded only so the int conversion is safe; a period beyond the step count simply
  // yields no previews.
  if (every > 100000) return FieldError("preview_every", absl::StrCat("must be at most 100000, got ", every));
  return static_cast<int>(every);
}

void SetVec3(const Vec3& v, v1::Vec3* out) {
  out->set_x(static_cast<float>(v.x));
  out->set_y(static_cast<float>(v.y));
  out->set_z(static_cast<float>(v.z));
}

}  // namespace

uint64_t RandomSeed() {
  std::random_device rd;
  return (static_cast<uint64_t>(rd()) << 32) ^ static_cast<uint64_t>(rd());
}

absl::StatusOr<int> ResolveLabel(absl::string_view field, absl::string_view value,
                                 const std::vector<std::string>& names) {
  const std::string known = absl::StrJoin(names, ", ");
  if (value.empty()) return FieldError(field, absl::StrCat("required; known: ", known));
  if (value.size() > kMaxLabelBytes)
    return FieldError(field, absl::StrCat("a name of ", value.size(), " bytes; names are at most ", kMaxLabelBytes,
                                          " bytes; known: ", known));
  for (size_t i = 0; i < names.size(); ++i)
    if (names[i] == value) return static_cast<int>(i);
  if (std::all_of(value.begin(), value.end(), [](char c) { return c >= '0' && c <= '9'; })) {
    uint32_t id = 0;
    if (absl::SimpleAtoi(value, &id) && id < names.size()) return static_cast<int>(id);
    return FieldError(field, absl::StrCat("id ", value, " out of range [0, ", names.size(), "); known: ", known));
  }
  // Quoted escaped and bounded: the value is client-controlled.
  return FieldError(field, absl::StrCat("unknown ", field, " ", Quote(value), "; known: ", known));
}

absl::StatusOr<SamplerKind> ResolveSampler(v1::Sampler sampler, const ModelInfo& info, RequestKind kind) {
  switch (sampler) {
    case v1::SAMPLER_UNSPECIFIED:
      return info.DefaultSampler(kind);
    case v1::SAMPLER_DDPM:
      return SamplerKind::kDdpm;
    case v1::SAMPLER_DDIM:
      return SamplerKind::kDdim;
    case v1::SAMPLER_FAST:
      return SamplerKind::kFast;
    default:
      return FieldError("sampler", absl::StrCat("unknown sampler ", static_cast<int>(sampler),
                                                " (SAMPLER_DDPM = 1, SAMPLER_DDIM = 2, SAMPLER_FAST = 3)"));
  }
}

v1::Sampler ToProto(SamplerKind sampler) {
  switch (sampler) {
    case SamplerKind::kDdim:
      return v1::SAMPLER_DDIM;
    case SamplerKind::kFast:
      return v1::SAMPLER_FAST;
    case SamplerKind::kDdpm:
      break;
  }
  return v1::SAMPLER_DDPM;
}

namespace {

absl::StatusOr<StyleMix> ResolveStyleMix(const google::protobuf::RepeatedPtrField<v1::StyleWeight>& mix,
                                         const ModelInfo& info) {
  if (mix.size() > static_cast<int>(info.styles.size()))
    return FieldError("style_mix", absl::StrCat(mix.size(), " entries; at most ", info.styles.size()));
  StyleMix out;
  double sum = 0;
  for (int i = 0; i < mix.size(); ++i) {
    const std::string field = absl::StrCat("style_mix[", i, "]");
    ASSIGN_OR_RETURN(const int style, ResolveLabel(absl::StrCat(field, ".style"), mix[i].style(), info.styles));
    const float w = mix[i].weight();
    if (!std::isfinite(w) || w < 0)
      return FieldError(absl::StrCat(field, ".weight"), absl::StrCat("must be finite and >= 0, got ", Exact(w)));
    sum += w;
    out.emplace_back(style, w);
  }
  if (!(sum > 0)) return FieldError("style_mix", "the weights must sum to more than 0");
  return out;
}

// `style` or `style_mix`, exactly one.
absl::Status ResolveStyles(const std::string& style, const google::protobuf::RepeatedPtrField<v1::StyleWeight>& mix,
                           const ModelInfo& info, int* style_id, StyleMix* style_mix) {
  if (!mix.empty()) {
    if (!style.empty()) return FieldError("style", "leave it empty when style_mix is given");
    ASSIGN_OR_RETURN(*style_mix, ResolveStyleMix(mix, info));
    // The heaviest style names the walk in headers and logs.
    *style_id = std::max_element(style_mix->begin(), style_mix->end(),
                                 [](const auto& a, const auto& b) { return a.second < b.second; })->first;
    return absl::OkStatus();
  }
  ASSIGN_OR_RETURN(*style_id, ResolveLabel("style", style, info.styles));
  return absl::OkStatus();
}

absl::StatusOr<std::optional<Placement>> ResolvePlacement(bool has, const v1::Placement& p) {
  if (!has) return std::optional<Placement>();
  if (!std::isfinite(p.x()) || !std::isfinite(p.z()) || !std::isfinite(p.yaw()) || std::abs(p.x()) > kMaxWorldCm ||
      std::abs(p.z()) > kMaxWorldCm)
    return FieldError("start", absl::StrCat("x, z and yaw must be finite and |x|, |z| at most 1e8 cm; got (",
                                            Exact(p.x()), ", ", Exact(p.z()), ", ", Exact(p.yaw()), ")"));
  return Placement{p.x(), p.z(), p.yaw()};
}

absl::StatusOr<Motion> ResolveHistory(const google::protobuf::RepeatedPtrField<v1::Pose>& poses, const ModelInfo& info) {
  Motion m;
  if (poses.empty()) return m;
  if (poses.size() < 2 || poses.size() > info.max_history_frames)
    return FieldError("history", absl::StrCat(poses.size(), " poses; give 2 to ", info.max_history_frames));
  const Skeleton& sk = info.skeleton;
  const int J = sk.NumJoints();
  const int root = info.spec.root;
  Vec3 above;  // the static chain above the root (joint_Root)
  for (int j = sk.joints[root].parent; j >= 0; j = sk.joints[j].parent) above = above + sk.joints[j].offset;
  m.frame_time = 1.0 / info.fps;
  m.Resize(poses.size(), J);
  for (int f = 0; f < poses.size(); ++f) {
    const v1::Pose& p = poses[f];
    const std::string field = absl::StrCat("history[", f, "]");
    if (p.local_rotations_size() != J)
      return FieldError(absl::StrCat(field, ".local_rotations"),
                        absl::StrCat(p.local_rotations_size(), " rotations; the catalog skeleton has ", J, " joints"));
    const v1::Vec3& r = p.root_position();
    if (!std::isfinite(r.x()) || !std::isfinite(r.y()) || !std::isfinite(r.z()) || std::abs(r.x()) > kMaxWorldCm ||
        std::abs(r.y()) > kMaxWorldCm || std::abs(r.z()) > kMaxWorldCm)
      return FieldError(absl::StrCat(field, ".root_position"), "must be finite, each coordinate at most 1e8 cm");
    for (int j = 0; j < J; ++j) {
      m.T(f, j) = sk.joints[j].offset;
      const v1::Quaternion& q = p.local_rotations(j);
      const double norm = std::sqrt(double{q.w()} * q.w() + double{q.x()} * q.x() + double{q.y()} * q.y() +
                                    double{q.z()} * q.z());
      if (!std::isfinite(norm) || norm < 1e-6)
        return FieldError(absl::StrCat(field, ".local_rotations[", j, "]"), "not a rotation (zero or non-finite)");
      m.R(f, j) = Quat{q.w() / norm, q.x() / norm, q.y() / norm, q.z() / norm};
    }
    m.T(f, root) = Vec3{r.x(), r.y(), r.z()} - above;
  }
  return m;
}

absl::StatusOr<std::vector<Waypoint>> ResolvePath(const v1::Path& path, const ModelInfo& info) {
  if (path.waypoints_size() > info.max_waypoints)
    return FieldError("path.waypoints", absl::StrCat(path.waypoints_size(), " waypoints; at most ", info.max_waypoints));
  std::vector<Waypoint> out;
  for (int i = 0; i < path.waypoints_size(); ++i) {
    const v1::Waypoint& w = path.waypoints(i);
    if (!std::isfinite(w.x()) || !std::isfinite(w.z()) || std::abs(w.x()) > kMaxWorldCm || std::abs(w.z()) > kMaxWorldCm)
      return FieldError(absl::StrCat("path.waypoints[", i, "]"), "x and z must be finite and at most 1e8 cm");
    if (w.has_frame() && w.frame() > 100000)
      return FieldError(absl::StrCat("path.waypoints[", i, "].frame"), absl::StrCat(w.frame(), " is too large"));
    out.push_back(Waypoint{w.x(), w.z(), w.has_frame() ? static_cast<int>(w.frame()) : -1});
  }
  if (path.has_final_yaw() && !std::isfinite(path.final_yaw())) return FieldError("path.final_yaw", "not finite");
  return out;
}

}  // namespace

absl::StatusOr<ResolvedSynthesize> ResolveSynthesize(const v1::SynthesizeRequest& r, const ModelInfo& info,
                                                     const RequestLimits& limits) {
  ResolvedSynthesize out;
  SampleSpec& s = out.spec;
  ASSIGN_OR_RETURN(s.content, ResolveLabel("content", r.content(), info.contents));
  RETURN_IF_ERROR(ResolveStyles(r.style(), r.style_mix(), info, &s.style, &s.style_mix));
  SteeringSpec& steer = s.steering;
  ASSIGN_OR_RETURN(steer.start, ResolvePlacement(r.has_start(), r.start()));
  ASSIGN_OR_RETURN(steer.history, ResolveHistory(r.history(), info));
  if (steer.start && steer.history.num_frames > 0)
    return FieldError("start", "a continued walk starts where its history ends; give start or history, not both");
  if (r.has_path()) {
    ASSIGN_OR_RETURN(steer.path, ResolvePath(r.path(), info));
    if (steer.path.empty()) return FieldError("path.waypoints", "a path needs at least one waypoint");
    if (r.path().has_final_yaw()) steer.final_yaw = r.path().final_yaw();
  }
  if (r.length_case() == v1::SynthesizeRequest::LENGTH_NOT_SET && !steer.path.empty()) {
    s.frames = 0;  // as long as the style takes to walk the path
  } else {
    ASSIGN_OR_RETURN(s.frames, ResolveFrames(r, info));
  }
  ASSIGN_OR_RETURN(s.sampler, ResolveSampler(r.sampler(), info,
                                             steer.history.num_frames > 0 ? RequestKind::kContinuation
                                                                          : RequestKind::kWalk));
  absl::StatusOr<int> steps = ResolveSteps(s.sampler, r.steps(), info);
  RETURN_IF_ERROR(UnderDefault(steps.status(), r.sampler(), s.sampler));
  s.steps = *steps;
  ASSIGN_OR_RETURN(s.guidance, ResolveGuidance(r.has_guidance(), r.guidance(), info, kSynthesizeDefaultGuidance));
  if (r.has_eta()) s.eta = r.eta();
  RETURN_IF_ERROR(UnderDefault(ResolveEta(info, s.sampler, s.eta).status(), r.sampler(), s.sampler));
  if (r.has_temperature()) s.temperature = r.temperature();
  RETURN_IF_ERROR(ResolveTemperature(info, s.sampler, s.temperature).status());
  ASSIGN_OR_RETURN(out.preview_every, ResolvePreviewEvery(r.preview_every()));
  out.format = ToOptions(r.format());
  out.seed_chosen = !r.has_seed();
  s.seed = r.has_seed() ? r.seed() : RandomSeed();
  return out;
}

absl::Status CheckSkeleton(const Skeleton& input, const Skeleton& model) {
  const auto names = [&] {
    std::vector<std::string> v;
    for (const Joint& j : model.joints) v.push_back(j.name);
    return absl::StrJoin(v, ", ");
  };
  if (input.NumJoints() != model.NumJoints())
    return FieldError("bvh", absl::StrCat("the skeleton has ", input.NumJoints(), " joints; the model skeleton has ",
                                          model.NumJoints(), " (", names(), ")"));
  for (int j = 0; j < model.NumJoints(); ++j) {
    const Joint& a = input.joints[j];
    const Joint& b = model.joints[j];
    if (a.name != b.name)
      return FieldError("bvh", absl::StrCat("joint ", j, " is ", Quote(a.name), " but the model skeleton has '", b.name,
                                            "' there (model joints: ", names(), ")"));
    if (a.parent != b.parent) {
      const auto parent = [](const Skeleton& sk, int p) {
        return p < 0 ? std::string("(none)") : Quote(sk.joints[p].name);
      };
      return FieldError("bvh", absl::StrCat("joint ", Quote(a.name), " has parent ", parent(input, a.parent),
                                            " but the model skeleton has ", parent(model, b.parent)));
    }
  }
  return absl::OkStatus();
}

namespace {

// A Transfer input on another skeleton or frame rate, onto the model skeleton at its fps.
absl::StatusOr<Motion> RetargetInput(BvhClip clip, const ModelInfo& info, PoseOptions* format) {
  const double frame_time = clip.motion.frame_time;
  const double fps = 1.0 / frame_time;
  if (!(fps >= kMinBvhFps * (1 - 1e-6) && fps <= kMaxBvhFps * (1 + 1e-6)))
    return FieldError("bvh", absl::StrFormat("frame time %g s (%.4g fps); give %g to %g fps (the model runs at %g)",
                                             frame_time, fps, kMinBvhFps, kMaxBvhFps, info.fps));
  // The parsed input stays with the call until its final is written back onto it; bound it
  // (a 4 MiB file of many short numbers would parse to ~40 MB). 20 s at 120 fps of an
  // 80-joint rig fit.
  const int64_t joint_frames = int64_t{clip.motion.num_frames} * clip.skeleton.NumJoints();
  if (joint_frames > kMaxBvhJointFrames)
    return FieldError("bvh", absl::StrCat(clip.motion.num_frames, " frames of ", clip.skeleton.NumJoints(),
                                          " joints on another skeleton or frame rate are ", joint_frames,
                                          " joint-frames; at most ", kMaxBvhJointFrames));
  absl::StatusOr<retarget::Retargeter> r = retarget::Retargeter::Create(clip.skeleton, info.skeleton);
  if (!r.ok()) {
    if (r.status().code() != absl::StatusCode::kInvalidArgument)
      return absl::FailedPreconditionError(
          absl::StrCat("bvh: this server's model cannot take other skeletons: ", r.status().message()));
    return FieldError("bvh", absl::StrCat("cannot map the skeleton (", clip.skeleton.NumJoints(),
                                          " joints) onto the model's: ", r.status().message(),
                                          " (Catalog.transfer_skeletons says what is needed)"));
  }
  // Units from centimetres to kilometres pass; beyond that the legs are not legs.
  if (!(r->scale() >= 1e-5 && r->scale() <= 1e5))
    return FieldError("bvh", absl::StrFormat("the legs measure %g units from hip to ankle, so a unit would be %g cm; "
                                             "the model's legs are about 80 cm",
                                             80 / r->scale(), r->scale()));
  const int frames = retarget::ResampledFrames(clip.motion.num_frames, frame_time, info.fps);
  if (frames < info.min_frames || frames > info.max_frames)
    return FieldError("bvh", absl::StrFormat("%d frames at %.4g fps are %d frames at %g fps; the model needs %d to %d",
                                             clip.motion.num_frames, fps, frames, info.fps, info.min_frames,
                                             info.max_frames));
  Motion input = r->ToModel(clip.motion, frames, 1.0 / info.fps);
  const int hips = info.skeleton.Find("Hips");
  for (int f = 0; f < input.num_frames; ++f) {
    const Vec3& p = input.T(f, hips);
    if (!(std::abs(p.x) <= kMaxWorldCm && std::abs(p.y) <= kMaxWorldCm && std::abs(p.z) <= kMaxWorldCm))
      return FieldError("bvh", absl::StrFormat("frame %d: the root is %g cm from the origin at the model's size; "
                                               "at most 1e8 cm", f, p.Norm()));
  }
  format->source = std::make_shared<SourceRig>(SourceRig{*std::move(r), std::move(clip.motion)});
  return input;
}

}  // namespace

absl::StatusOr<ResolvedTransfer> ResolveTransfer(const v1::TransferRequest& r, const ModelInfo& info,
                                                 const RequestLimits& limits) {
  ResolvedTransfer out;
  TransferSpec& s = out.spec;
  if (r.bvh().empty()) return FieldError("bvh", "required: BVH text of a humanoid motion (see GetCatalog)");
  if (r.bvh().size() > limits.max_bvh_bytes)
    return FieldError("bvh", absl::StrCat(r.bvh().size(), " bytes exceeds the limit of ", limits.max_bvh_bytes, " bytes"));
  RETURN_IF_ERROR(ResolveStyles(r.style(), r.style_mix(), info, &s.style, &s.style_mix));
  ASSIGN_OR_RETURN(s.start, ResolvePlacement(r.has_start(), r.start()));
  if (!r.content().empty()) {
    ASSIGN_OR_RETURN(s.content, ResolveLabel("content", r.content(), info.contents));
  } else {
    s.content = -1;
  }
  switch (r.path()) {
    case v1::TRANSFER_PATH_FREE: break;
    case v1::TRANSFER_PATH_FOLLOW_TIMED: s.keep_timing = true; [[fallthrough]];
    case v1::TRANSFER_PATH_UNSPECIFIED:
    case v1::TRANSFER_PATH_FOLLOW:
    case v1::TRANSFER_PATH_FOLLOW_TO_END:
      // Unset is FOLLOW_TO_END: the whole path, at the new style's pace (models/EVAL.md,
      // "Transfer realism as the issue measures it").
      s.own_pace = r.path() == v1::TRANSFER_PATH_FOLLOW_TO_END || r.path() == v1::TRANSFER_PATH_UNSPECIFIED;
      s.keep_path = true;
      s.guide_style_only = true;  // measured best with the path held (models/EVAL.md)
      break;
    default:
      return FieldError("path", absl::StrCat("unknown value ", static_cast<int>(r.path()),
                                             "; TRANSFER_PATH_FOLLOW, _FOLLOW_TIMED, _FOLLOW_TO_END or _FREE"));
  }
  // The defaults follow the path mode: a followed path frees the whole body to restyle
  // (strength 1, guidance 2: 100% target style at 1.2-1.5x the FD of plain samples of the
  // same conditions and length); a free one
  // must keep some of the input (0.7, guidance 3). Measured in models/EVAL.md.
  s.strength = s.keep_path ? kFollowDefaultStrength : TransferSpec{}.strength;
  if (r.has_strength()) {
    if (!std::isfinite(r.strength()) || r.strength() <= 0.0f || r.strength() > 1.0f)
      return FieldError("strength", absl::StrCat("must be in (0, 1], got ", Exact(r.strength())));
    s.strength = r.strength();
  }
  const bool from_noise = s.strength == 1.0f;
  ASSIGN_OR_RETURN(s.sampler, ResolveSampler(r.sampler(), info,
                                             from_noise ? RequestKind::kTransfer : RequestKind::kPartialTransfer));
  RETURN_IF_ERROR(ResolveSteps(s.sampler, 0, info).status());  // a transfer's steps follow its strength
  const float guidance = s.sampler == SamplerKind::kFast && from_noise ? kFastFromNoiseDefaultGuidance
                         : s.keep_path                                 ? kFollowDefaultGuidance
                                                                       : kTransferDefaultGuidance;
  ASSIGN_OR_RETURN(s.guidance, ResolveGuidance(r.has_guidance(), r.guidance(), info, guidance));
  if (r.has_eta()) s.eta = r.eta();
  RETURN_IF_ERROR(UnderDefault(ResolveEta(info, s.sampler, s.eta).status(), r.sampler(), s.sampler));
  ASSIGN_OR_RETURN(out.preview_every, ResolvePreviewEvery(r.preview_every()));
  out.format = ToOptions(r.format());

  BvhLimits bvh_limits;
  bvh_limits.max_bytes = limits.max_bvh_bytes;
  // At the highest rate accepted, the model's longest input (resampled) has this many frames.
  bvh_limits.max_frames = static_cast<int>(std::ceil(info.max_frames * kMaxBvhFps / info.fps));
  absl::StatusOr<BvhClip> clip = ParseBvh(r.bvh(), bvh_limits);
  if (!clip.ok()) return FieldError("bvh", clip.status().message());
  const double want = 1.0 / info.fps;
  const double frame_time = clip->motion.frame_time;
  if (CheckSkeleton(clip->skeleton, info.skeleton).ok() && std::abs(frame_time - want) <= 0.01 * want) {
    // The model's own skeleton and rate: restyled exactly as it is.
    const int frames = clip->motion.num_frames;
    if (frames < info.min_frames || frames > info.max_frames)
      return FieldError("bvh",
                        absl::StrCat(frames, " frames; the model needs ", info.min_frames, " to ", info.max_frames));
    s.input = std::move(clip->motion);
  } else {
    ASSIGN_OR_RETURN(s.input, RetargetInput(*std::move(clip), info, &out.format));
  }
  // The features are what the model sees: a value that fits a double but not a float
  // (1e38 cm) is refused here, naming its frame, not met as an infinity in the sampler.
  if (absl::StatusOr<Features> f = Encode(info.spec, info.skeleton, s.input); !f.ok())
    return FieldError("bvh", f.status().message());
  out.seed_chosen = !r.has_seed();
  s.seed = r.has_seed() ? r.seed() : RandomSeed();
  return out;
}

namespace {
void SetMix(const ModelInfo& info, const StyleMix& mix, v1::Header* h) {
  for (const auto& [style, weight] : mix) {
    v1::StyleWeight* w = h->add_style_mix();
    w->set_style(info.styles.at(style));
    w->set_weight(weight);
  }
}
}  // namespace

v1::Header MakeHeader(const ModelInfo& info, const SampleSpec& spec, int total_steps,
                      const MotionModel::JobShape& shape) {
  v1::Header h;
  h.set_content_id(spec.content);
  h.set_content(info.contents.at(spec.content));
  h.set_style_id(spec.style);
  h.set_style(info.styles.at(spec.style));
  SetMix(info, spec.style_mix, &h);
  h.set_seed(spec.seed);
  h.set_fps(static_cast<float>(info.fps));
  h.set_frames(shape.frames);
  h.mutable_start()->set_x(static_cast<float>(shape.start.position.x));
  h.mutable_start()->set_z(static_cast<float>(shape.start.position.z));
  h.mutable_start()->set_yaw(static_cast<float>(shape.start.yaw));
  h.set_history_frames(spec.steering.history.num_frames);
  h.set_sampler(ToProto(spec.sampler));
  h.set_steps(total_steps);
  h.set_guidance(spec.guidance);
  h.set_eta(ResolveEta(info, spec.sampler, spec.eta).value_or(0.0f));
  h.set_temperature(ResolveTemperature(info, spec.sampler, spec.temperature).value_or(1.0f));
  h.set_model_version(info.version);
  return h;
}

v1::Header MakeTransferHeader(const ModelInfo& info, const TransferSpec& spec, int content, int total_steps, int frames,
                              const SourceRig* source) {
  v1::Header h;
  h.set_content_id(content);
  h.set_content(info.contents.at(content));
  h.set_style_id(spec.style);
  h.set_style(info.styles.at(spec.style));
  SetMix(info, spec.style_mix, &h);
  h.set_seed(spec.seed);
  h.set_fps(static_cast<float>(info.fps));
  h.set_frames(frames);
  if (spec.start) {
    h.mutable_start()->set_x(static_cast<float>(spec.start->x));
    h.mutable_start()->set_z(static_cast<float>(spec.start->z));
    h.mutable_start()->set_yaw(static_cast<float>(spec.start->yaw));
  }
  h.set_sampler(ToProto(spec.sampler));
  h.set_steps(total_steps);
  h.set_guidance(spec.guidance);
  h.set_temperature(info.sampling.transfer_temperature);
  h.set_eta(ResolveEta(info, spec.sampler, spec.eta).value_or(0.0f));
  h.set_model_version(info.version);
  h.set_strength(spec.strength);
  if (source != nullptr) {
    const retarget::Retargeter& rt = source->retargeter;
    v1::Retarget* rh = h.mutable_retarget();
    rh->set_source_joints(rt.source().NumJoints());
    rh->set_mapped_joints(rt.map().MappedCount() - (rt.is_model_skeleton() ? 1 : 0));
    rh->set_scale(static_cast<float>(rt.scale()));
    rh->set_source_fps(static_cast<float>(1.0 / source->input.frame_time));
    rh->set_source_frames(source->input.num_frames);
    for (int j = 0; j < rt.model().NumJoints(); ++j) {
      const int s = rt.map().source_of[j];
      if (s < 0 || (rt.is_model_skeleton() && j == 0)) continue;
      v1::JointPair* pair = rh->add_joints();
      pair->set_model_joint(rt.model().joints[j].name);
      pair->set_source_joint(rt.source().joints[s].name);
    }
  }
  return h;
}

void AppendPoses(const GeneratedMotion& gm, const ModelInfo& info, bool include_joint_positions,
                 google::protobuf::RepeatedPtrField<v1::Pose>* out) {
  const Motion& m = gm.motion;
  const Skeleton& sk = info.skeleton;
  const int root = info.spec.root >= 0 ? info.spec.root : 0;
  const bool has_contacts = gm.contacts.size() == static_cast<size_t>(m.num_frames) * 4;
  out->Reserve(out->size() + m.num_frames);
  GlobalPose global;
  for (int f = 0; f < m.num_frames; ++f) {
    ForwardKinematics(sk, m, f, &global);
    v1::Pose* pose = out->Add();
    SetVec3(global.positions[root], pose->mutable_root_position());
    pose->mutable_local_rotations()->Reserve(m.num_joints);
    for (int j = 0; j < m.num_joints; ++j) {
      const Quat& q = m.R(f, j);
      v1::Quaternion* pq = pose->add_local_rotations();
      pq->set_w(static_cast<float>(q.w));
      pq->set_x(static_cast<float>(q.x));
      pq->set_y(static_cast<float>(q.y));
      pq->set_z(static_cast<float>(q.z));
    }
    if (has_contacts)
      for (int c = 0; c < 4; ++c) pose->add_foot_contacts(gm.contacts[static_cast<size_t>(f) * 4 + c]);
    if (include_joint_positions) {
      pose->mutable_joint_positions()->Reserve(m.num_joints);
      for (const Vec3& p : global.positions) SetVec3(p, pose->add_joint_positions());
    }
  }
}

v1::Preview MakePreview(const GeneratedMotion& gm, const ModelInfo& info, const PoseOptions& format) {
  v1::Preview p;
  p.set_step(gm.step);
  p.set_total_steps(gm.total_steps);
  AppendPoses(gm, info, format.include_joint_positions, p.mutable_poses());
  return p;
}

v1::Final MakeFinal(const GeneratedMotion& gm, const ModelInfo& info, const PoseOptions& format) {
  v1::Final f;
  f.set_total_steps(gm.total_steps);
  AppendPoses(gm, info, format.include_joint_positions, f.mutable_poses());
  if (format.include_bvh || format.include_model_bvh) {
    BvhClip clip;
    clip.skeleton = info.skeleton;
    clip.motion = gm.motion;
    std::string model_bvh = WriteBvh(clip);
    if (format.include_bvh && format.source != nullptr) {
      BvhClip theirs;
      theirs.skeleton = format.source->retargeter.source();
      theirs.motion = format.source->retargeter.ToSource(gm.motion, format.source->input);
      f.set_bvh(WriteBvh(theirs));
    } else if (format.include_bvh) {
      f.set_bvh(model_bvh);
    }
    if (format.include_model_bvh) f.set_model_bvh(std::move(model_bvh));
  }
  return f;
}

absl::Status AddGlb(const GeneratedMotion& gm, const ModelInfo& info, v1::Final* final) {
  BvhClip clip;
  clip.skeleton = info.skeleton;
  clip.motion = gm.motion;
  absl::StatusOr<std::string> glb = formats::ClipToGlb(clip);
  if (!glb.ok()) return absl::InternalError(absl::StrCat("glb: ", glb.status().message()));
  final->set_glb(*std::move(glb));
  return absl::OkStatus();
}

const char kTransferSkeletons[] =
    "Transfer takes BVH on `skeleton` or on another humanoid skeleton. A foreign skeleton needs one root and, "
    "found by joint names (any case; prefixes such as 'mixamorig:', 'Bip01 ', 'DEF-'; sides as Left/Right, L_/_L, "
    ".L, a leading l/r; aliases such as Thigh/UpLeg/UpperLeg, Shin/Leg/Calf/Knee, Foot/Ankle, ToeBase/Toes, "
    "Clavicle/Shoulder/Collar, Arm/UpperArm, ForeArm/LowerArm/Elbow, Hand/Wrist, Hips/Pelvis) or, where names "
    "say nothing, by shape: two legs (upper leg, lower leg, foot; toes optional) meeting at the hips, and two arms "
    "(upper arm, lower arm; shoulder and hand optional) meeting on a spine above the hips; neck and head optional. "
    "Its rest pose (every rotation zero) must stand upright (legs below the hips; T-pose or A-pose arms), and the "
    "hips or a joint above them must have position channels. Units are read from the leg length, any frame rate "
    "from min_bvh_fps to max_bvh_fps is resampled. Other joints (fingers, twist bones, extra spine joints) are "
    "not used and come back with their input rotations.";

v1::Catalog MakeCatalog(const ModelInfo& info, const RequestLimits& limits, ConvPrecision precision) {
  v1::Catalog c;
  for (size_t i = 0; i < info.contents.size(); ++i) {
    v1::Label* l = c.add_contents();
    l->set_id(static_cast<uint32_t>(i));
    l->set_name(info.contents[i]);
    l->set_description(std::string(ContentDescription(info.contents[i])));
  }
  for (size_t i = 0; i < info.styles.size(); ++i) {
    v1::Label* l = c.add_styles();
    l->set_id(static_cast<uint32_t>(i));
    l->set_name(info.styles[i]);
    l->set_description(std::string(StyleDescription(info.styles[i])));
  }
  for (const Joint& j : info.skeleton.joints) {
    v1::SkeletonJoint* sj = c.add_skeleton();
    sj->set_name(j.name);
    sj->set_parent(j.parent);
    SetVec3(j.offset, sj->mutable_offset());
  }
  c.set_fps(static_cast<float>(info.fps));
  v1::Limits* l = c.mutable_limits();
  l->set_min_frames(info.min_frames);
  l->set_max_frames(info.max_frames);
  l->set_max_steps(info.diffusion_steps);
  l->set_max_batch(limits.max_batch);
  l->set_max_bvh_bytes(limits.max_bvh_bytes);
  l->set_max_guidance(info.sampling.max_guidance);
  l->set_default_ddim_steps(info.DefaultDdimSteps());
  l->set_default_ddim_eta(info.sampling.default_ddim_eta);
  l->set_default_temperature(info.sampling.default_temperature);
  l->set_fast_default_temperature(info.sampling.fast_default_temperature);
  l->set_default_sampler(ToProto(info.DefaultSampler(RequestKind::kWalk)));
  l->set_default_continuation_sampler(ToProto(info.DefaultSampler(RequestKind::kContinuation)));
  l->set_default_transfer_sampler(ToProto(info.DefaultSampler(RequestKind::kTransfer)));
  l->set_default_partial_transfer_sampler(ToProto(info.DefaultSampler(RequestKind::kPartialTransfer)));
  l->set_default_fast_steps(info.sampling.default_fast_steps);
  l->set_max_fast_steps(info.sampling.max_fast_steps);
  // Where the default schedules end and hand over, as the model computes them.
  const int start = info.diffusion_steps - 1;
  const std::vector<int> ddim = SamplerTimesteps(SamplerKind::kDdim, start, info.DefaultDdimSteps(), info.sampling);
  const std::vector<int> fast = SamplerTimesteps(SamplerKind::kFast, start, 2, info.sampling);
  l->set_ddim_last_step(ddim.empty() ? 0u : static_cast<uint32_t>(ddim.back()));
  l->set_fast_refine_step(fast.empty() ? 0u : static_cast<uint32_t>(fast.back()));
  l->set_max_history_frames(info.max_history_frames);
  l->set_max_waypoints(info.max_waypoints);
  l->set_max_path_speed(static_cast<float>(info.max_path_speed));
  l->set_max_style_mix(static_cast<uint32_t>(info.styles.size()));
  c.set_model_version(info.version);
  c.set_fast_sampler(info.student_version);
  l->set_min_bvh_fps(static_cast<float>(kMinBvhFps));
  l->set_max_bvh_fps(static_cast<float>(kMaxBvhFps));
  c.set_transfer_skeletons(kTransferSkeletons);
  c.set_convolution_precision(std::string(ConvPrecisionName(precision)));
  return c;
}

}  // namespace walkgen
