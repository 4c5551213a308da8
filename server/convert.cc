#include "server/convert.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <random>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "motion/bvh.h"
#include "base/status_macros.h"
#include "base/text.h"

namespace walkgen {
namespace {

absl::Status FieldError(absl::string_view field, absl::string_view what) {
  return absl::InvalidArgumentError(absl::StrCat(field, ": ", what));
}

// Unset guidance takes the model library's defaults (see TransferSpec for why they differ).
constexpr float kSynthesizeDefaultGuidance = SampleSpec{}.guidance;
const float kTransferDefaultGuidance = TransferSpec{}.guidance;

// As many digits as it takes to tell the value apart: 10.000001 must not read "got 10" next
// to "at most 10", and 0.5 should still read 0.5.
std::string Exact(float v) {
  for (int digits = 6; digits < 9; ++digits) {
    const std::string s = absl::StrFormat("%.*g", digits, v);
    if (std::strtof(s.c_str(), nullptr) == v) return s;
  }
  return absl::StrFormat("%.9g", v);
}

absl::StatusOr<float> ResolveGuidance(bool has, float value, const RequestLimits& limits, float unset) {
  if (!has) return unset;
  if (!std::isfinite(value) || value < 0.0f || value > limits.max_guidance)
    return FieldError("guidance", absl::StrCat("must be finite in [0, ", limits.max_guidance, "], got ", Exact(value)));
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
  return FieldError("length", absl::StrCat("set frames or seconds; ", range()));
}

absl::StatusOr<int> ResolveSteps(SamplerKind sampler, uint32_t steps, const ModelInfo& info,
                                 const RequestLimits& limits) {
  const int T = info.diffusion_steps;
  if (sampler == SamplerKind::kDdpm) {
    if (steps != 0 && steps != static_cast<uint32_t>(T))
      return FieldError("steps", absl::StrCat("DDPM runs all ", T, " steps; got ", steps,
                                              " (use 0 for the default, or DDIM for fewer steps)"));
    return T;
  }
  if (steps == 0) return std::min(limits.default_ddim_steps, T);
  if (steps > static_cast<uint32_t>(T))
    return FieldError("steps", absl::StrCat("DDIM needs 1 to ", T, " steps, got ", steps));
  return static_cast<int>(steps);
}

PoseOptions ToOptions(const v1::PoseFormat& f) {
  PoseOptions o;
  o.include_bvh = f.include_bvh();
  o.include_joint_positions = f.include_joint_positions();
  o.raw_feet = f.raw_feet();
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

absl::StatusOr<SamplerKind> ResolveSampler(v1::Sampler sampler) {
  switch (sampler) {
    case v1::SAMPLER_UNSPECIFIED:
    case v1::SAMPLER_DDPM:
      return SamplerKind::kDdpm;
    case v1::SAMPLER_DDIM:
      return SamplerKind::kDdim;
    default:
      return FieldError("sampler", absl::StrCat("unknown sampler ", static_cast<int>(sampler),
                                                " (SAMPLER_DDPM = 1, SAMPLER_DDIM = 2)"));
  }
}

v1::Sampler ToProto(SamplerKind sampler) {
  return sampler == SamplerKind::kDdim ? v1::SAMPLER_DDIM : v1::SAMPLER_DDPM;
}

absl::StatusOr<ResolvedSynthesize> ResolveSynthesize(const v1::SynthesizeRequest& r, const ModelInfo& info,
                                                     const RequestLimits& limits) {
  ResolvedSynthesize out;
  SampleSpec& s = out.spec;
  ASSIGN_OR_RETURN(s.content, ResolveLabel("content", r.content(), info.contents));
  ASSIGN_OR_RETURN(s.style, ResolveLabel("style", r.style(), info.styles));
  ASSIGN_OR_RETURN(s.frames, ResolveFrames(r, info));
  ASSIGN_OR_RETURN(s.sampler, ResolveSampler(r.sampler()));
  ASSIGN_OR_RETURN(s.steps, ResolveSteps(s.sampler, r.steps(), info, limits));
  ASSIGN_OR_RETURN(s.guidance, ResolveGuidance(r.has_guidance(), r.guidance(), limits, kSynthesizeDefaultGuidance));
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

absl::StatusOr<ResolvedTransfer> ResolveTransfer(const v1::TransferRequest& r, const ModelInfo& info,
                                                 const RequestLimits& limits) {
  ResolvedTransfer out;
  TransferSpec& s = out.spec;
  if (r.bvh().empty()) return FieldError("bvh", "required: BVH text on the model skeleton (see GetCatalog)");
  if (r.bvh().size() > limits.max_bvh_bytes)
    return FieldError("bvh", absl::StrCat(r.bvh().size(), " bytes exceeds the limit of ", limits.max_bvh_bytes, " bytes"));
  ASSIGN_OR_RETURN(s.style, ResolveLabel("style", r.style(), info.styles));
  if (!r.content().empty()) {
    ASSIGN_OR_RETURN(s.content, ResolveLabel("content", r.content(), info.contents));
  } else {
    s.content = -1;
  }
  if (r.has_strength()) {
    if (!std::isfinite(r.strength()) || r.strength() <= 0.0f || r.strength() > 1.0f)
      return FieldError("strength", absl::StrCat("must be in (0, 1], got ", Exact(r.strength())));
    s.strength = r.strength();
  }  // else TransferSpec's default
  ASSIGN_OR_RETURN(s.sampler, ResolveSampler(r.sampler()));
  ASSIGN_OR_RETURN(s.guidance, ResolveGuidance(r.has_guidance(), r.guidance(), limits, kTransferDefaultGuidance));
  ASSIGN_OR_RETURN(out.preview_every, ResolvePreviewEvery(r.preview_every()));
  out.format = ToOptions(r.format());

  BvhLimits bvh_limits;
  bvh_limits.max_bytes = limits.max_bvh_bytes;
  bvh_limits.max_frames = info.max_frames;
  absl::StatusOr<BvhClip> clip = ParseBvh(r.bvh(), bvh_limits);
  if (!clip.ok()) return FieldError("bvh", clip.status().message());
  RETURN_IF_ERROR(CheckSkeleton(clip->skeleton, info.skeleton));
  const int frames = clip->motion.num_frames;
  if (frames < info.min_frames || frames > info.max_frames)
    return FieldError("bvh", absl::StrCat(frames, " frames; the model needs ", info.min_frames, " to ", info.max_frames));
  // The model only knows motion at its own rate; resampling silently would change timing.
  const double want = 1.0 / info.fps;
  if (!(std::abs(clip->motion.frame_time - want) <= 0.01 * want))
    return FieldError("bvh", absl::StrFormat("frame time %g s (%.1f fps); the model runs at %g fps",
                                             clip->motion.frame_time, 1.0 / clip->motion.frame_time, info.fps));
  // The features are what the model sees: a value that fits a double but not a float
  // (1e38 cm) is refused here, naming its frame, not met as an infinity in the sampler.
  if (absl::StatusOr<Features> f = Encode(info.spec, info.skeleton, clip->motion); !f.ok())
    return FieldError("bvh", f.status().message());
  s.input = std::move(clip->motion);
  out.seed_chosen = !r.has_seed();
  s.seed = r.has_seed() ? r.seed() : RandomSeed();
  return out;
}

v1::Header MakeHeader(const ModelInfo& info, const SampleSpec& spec, int total_steps) {
  v1::Header h;
  h.set_content_id(spec.content);
  h.set_content(info.contents.at(spec.content));
  h.set_style_id(spec.style);
  h.set_style(info.styles.at(spec.style));
  h.set_seed(spec.seed);
  h.set_fps(static_cast<float>(info.fps));
  h.set_frames(spec.frames);
  h.set_sampler(ToProto(spec.sampler));
  h.set_steps(total_steps);
  h.set_guidance(spec.guidance);
  h.set_model_version(info.version);
  return h;
}

v1::Header MakeTransferHeader(const ModelInfo& info, const TransferSpec& spec, int content, int total_steps) {
  v1::Header h;
  h.set_content_id(content);
  h.set_content(info.contents.at(content));
  h.set_style_id(spec.style);
  h.set_style(info.styles.at(spec.style));
  h.set_seed(spec.seed);
  h.set_fps(static_cast<float>(info.fps));
  h.set_frames(spec.input.num_frames);
  h.set_sampler(ToProto(spec.sampler));
  h.set_steps(total_steps);
  h.set_guidance(spec.guidance);
  h.set_model_version(info.version);
  h.set_strength(spec.strength);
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
  if (format.include_bvh) {
    BvhClip clip;
    clip.skeleton = info.skeleton;
    clip.motion = gm.motion;
    f.set_bvh(WriteBvh(clip));
  }
  return f;
}

v1::Catalog MakeCatalog(const ModelInfo& info, const RequestLimits& limits) {
  v1::Catalog c;
  for (size_t i = 0; i < info.contents.size(); ++i) {
    v1::Label* l = c.add_contents();
    l->set_id(static_cast<uint32_t>(i));
    l->set_name(info.contents[i]);
  }
  for (size_t i = 0; i < info.styles.size(); ++i) {
    v1::Label* l = c.add_styles();
    l->set_id(static_cast<uint32_t>(i));
    l->set_name(info.styles[i]);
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
  l->set_max_guidance(limits.max_guidance);
  c.set_model_version(info.version);
  return c;
}

}  // namespace walkgen
