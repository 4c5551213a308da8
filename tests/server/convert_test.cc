#include "server/convert.h"

#include <cmath>
#include <limits>

#include "absl/strings/match.h"
#include "absl/strings/str_replace.h"
#include "gtest/gtest.h"
#include "motion/bvh.h"
#include "motion/dataset.h"
#include "tests/testing/foreign_skeletons.h"
#include "tests/testing/motions.h"
#include "tests/testing/random_model.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

constexpr auto kInvalid = absl::StatusCode::kInvalidArgument;

ModelInfo TestInfo(int T = 100) { return testing::TestModelInfo(T); }

v1::SynthesizeRequest ValidRequest() {
  v1::SynthesizeRequest r;
  r.set_content("walk-turn-left");
  r.set_style("elderly");
  r.set_frames(120);
  r.set_seed(42);
  return r;
}

// `frames` frames on the skeleton: rest offsets, a slowly turning, advancing root.
Motion TestMotion(const Skeleton& sk, int frames) {
  Motion m;
  m.frame_time = 1.0 / 30.0;
  m.Resize(frames, sk.NumJoints());
  for (int f = 0; f < frames; ++f)
    for (int j = 0; j < sk.NumJoints(); ++j) {
      m.T(f, j) = sk.joints[j].offset;
      if (j == 1) {
        m.T(f, j).z += 3.0 * f;
        m.R(f, j) = YawQuat(0.01 * f);
      }
      if (j == 15) m.R(f, j) = Quat::AxisAngle({0, 0, 1}, 0.3);
    }
  return m;
}

std::string TestBvh(const Skeleton& sk, int frames) { return WriteBvh(BvhClip{sk, TestMotion(sk, frames)}); }

v1::TransferRequest ValidTransfer() {
  v1::TransferRequest r;
  r.set_bvh(TestBvh(BandaiNamcoSkeleton(), 40));
  r.set_style("happy");
  r.set_strength(0.5f);
  r.set_seed(7);
  return r;
}

TEST(ResolveSynthesize, ResolvesNamesAndDefaults) {
  const ModelInfo info = TestInfo();
  absl::StatusOr<ResolvedSynthesize> r = ResolveSynthesize(ValidRequest(), info, {});
  ASSERT_OK(r);
  EXPECT_EQ(r->spec.content, 1);
  EXPECT_EQ(r->spec.style, 2);
  EXPECT_EQ(r->spec.frames, 120);
  EXPECT_EQ(r->spec.seed, 42u);
  EXPECT_FALSE(r->seed_chosen);
  // An unset sampler is the measured default, DDIM 20 (issue 12).
  EXPECT_EQ(r->spec.sampler, SamplerKind::kDdim);
  EXPECT_EQ(r->spec.steps, 20);
  EXPECT_FLOAT_EQ(r->spec.guidance, 1.0f);
  EXPECT_EQ(r->preview_every, 0);
}

TEST(ResolveSynthesize, AcceptsDecimalIds) {
  v1::SynthesizeRequest req = ValidRequest();
  req.set_content("5");
  req.set_style("15");
  absl::StatusOr<ResolvedSynthesize> r = ResolveSynthesize(req, TestInfo(), {});
  ASSERT_OK(r);
  EXPECT_EQ(r->spec.content, 5);
  EXPECT_EQ(r->spec.style, 15);
}

TEST(ResolveSynthesize, LabelErrorsNameTheFieldAndListKnownValues) {
  const ModelInfo info = TestInfo();
  v1::SynthesizeRequest req = ValidRequest();
  req.set_content("jog");
  EXPECT_STATUS(ResolveSynthesize(req, info, {}), kInvalid, "content: unknown content 'jog'; known: walk, walk-turn-left");
  req.set_content("");
  EXPECT_STATUS(ResolveSynthesize(req, info, {}), kInvalid, "content: required");
  req.set_content("6");
  EXPECT_STATUS(ResolveSynthesize(req, info, {}), kInvalid, "content: id 6 out of range [0, 6)");
  req.set_content("99999999999999999999");
  EXPECT_STATUS(ResolveSynthesize(req, info, {}), kInvalid, "content: id");
  req = ValidRequest();
  req.set_style("sleepy");
  EXPECT_STATUS(ResolveSynthesize(req, info, {}), kInvalid, "style: unknown style 'sleepy'; known: normal, active");
  // A huge client-chosen name is quoted only in part.
  req.set_style(std::string(5000, 'x'));
  absl::Status st = ResolveSynthesize(req, info, {}).status();
  EXPECT_LT(st.message().size(), 600u);
}

TEST(ResolveSynthesize, Length) {
  const ModelInfo info = TestInfo();
  v1::SynthesizeRequest req = ValidRequest();
  req.set_frames(15);
  EXPECT_STATUS(ResolveSynthesize(req, info, {}), kInvalid, "frames: 15 out of range");
  req.set_frames(601);
  EXPECT_STATUS(ResolveSynthesize(req, info, {}), kInvalid, "frames: 601 out of range; the model allows 16 to 600");
  req.set_frames(600);
  EXPECT_OK(ResolveSynthesize(req, info, {}));
  req.set_seconds(4.0f);
  absl::StatusOr<ResolvedSynthesize> r = ResolveSynthesize(req, info, {});
  ASSERT_OK(r);
  EXPECT_EQ(r->spec.frames, 120);
  req.set_seconds(21.0f);
  EXPECT_STATUS(ResolveSynthesize(req, info, {}), kInvalid, "seconds: 21 s is 630 frames");
  req.set_seconds(std::numeric_limits<float>::quiet_NaN());
  EXPECT_STATUS(ResolveSynthesize(req, info, {}), kInvalid, "seconds: must be positive and finite");
  req.set_seconds(-1);
  EXPECT_STATUS(ResolveSynthesize(req, info, {}), kInvalid, "seconds: must be positive");
  req.clear_length();
  EXPECT_STATUS(ResolveSynthesize(req, info, {}), kInvalid, "length: set frames or seconds");
}

TEST(ResolveSynthesize, SamplerAndSteps) {
  const ModelInfo info = TestInfo(100);
  v1::SynthesizeRequest req = ValidRequest();
  req.set_sampler(v1::SAMPLER_DDPM);
  req.set_steps(50);
  EXPECT_STATUS(ResolveSynthesize(req, info, {}), kInvalid, "steps: DDPM runs all 100 steps; got 50");
  req.set_steps(100);
  EXPECT_EQ(ResolveSynthesize(req, info, {})->spec.steps, 100);
  req.set_sampler(v1::SAMPLER_DDIM);
  req.set_steps(0);
  EXPECT_EQ(ResolveSynthesize(req, info, {})->spec.steps, 20);
  EXPECT_EQ(ResolveSynthesize(req, info, {})->spec.sampler, SamplerKind::kDdim);
  req.set_steps(1);
  EXPECT_EQ(ResolveSynthesize(req, info, {})->spec.steps, 1);
  req.set_steps(101);
  EXPECT_STATUS(ResolveSynthesize(req, info, {}), kInvalid, "steps: DDIM needs 1 to 100 steps, got 101");
  // The DDIM default never exceeds T.
  req.set_steps(0);
  EXPECT_EQ(ResolveSynthesize(req, TestInfo(10), {})->spec.steps, 10);
  req.set_sampler(static_cast<v1::Sampler>(7));
  EXPECT_STATUS(ResolveSynthesize(req, info, {}), kInvalid, "sampler: unknown sampler 7");
}

TEST(ResolveSynthesize, Guidance) {
  const ModelInfo info = TestInfo();
  v1::SynthesizeRequest req = ValidRequest();
  for (float bad : {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity(), -0.5f, 10.5f}) {
    req.set_guidance(bad);
    EXPECT_STATUS(ResolveSynthesize(req, info, {}), kInvalid, "guidance: must be finite in [0, 10]");
  }
  for (float good : {0.0f, 2.5f, 10.0f}) {
    req.set_guidance(good);
    absl::StatusOr<ResolvedSynthesize> r = ResolveSynthesize(req, info, {});
    ASSERT_OK(r);
    EXPECT_FLOAT_EQ(r->spec.guidance, good);
  }
}

// temperature: unset leaves the model's default (the Header says which ran); set, [0.01, 1].
TEST(ResolveSynthesize, Temperature) {
  const ModelInfo info = TestInfo();
  v1::SynthesizeRequest req = ValidRequest();
  absl::StatusOr<ResolvedSynthesize> r = ResolveSynthesize(req, info, {});
  ASSERT_OK(r);
  EXPECT_FALSE(r->spec.temperature.has_value());
  EXPECT_FLOAT_EQ(MakeHeader(info, r->spec, 20, MotionModel::JobShape{r->spec.frames, {}}).temperature(), info.sampling.default_temperature);
  for (float bad : {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity(), 0.0f, -0.5f,
                    1e-30f, 0.009f, 1.01f, 1e30f}) {
    req.set_temperature(bad);
    EXPECT_STATUS(ResolveSynthesize(req, info, {}), kInvalid, "temperature: must be in [0.01, 1]");
  }
  for (float good : {0.01f, 0.85f, 1.0f}) {
    req.set_temperature(good);
    r = ResolveSynthesize(req, info, {});
    ASSERT_OK(r);
    EXPECT_FLOAT_EQ(r->spec.temperature.value_or(-1), good);
    EXPECT_FLOAT_EQ(MakeHeader(info, r->spec, 20, MotionModel::JobShape{r->spec.frames, {}}).temperature(), good);
  }
}

TEST(ResolveSynthesize, PicksASeedWhenUnset) {
  v1::SynthesizeRequest req = ValidRequest();
  req.clear_seed();
  absl::StatusOr<ResolvedSynthesize> a = ResolveSynthesize(req, TestInfo(), {});
  absl::StatusOr<ResolvedSynthesize> b = ResolveSynthesize(req, TestInfo(), {});
  ASSERT_OK(a);
  ASSERT_OK(b);
  EXPECT_TRUE(a->seed_chosen);
  EXPECT_NE(a->spec.seed, b->spec.seed);  // 2^-64 chance of a false failure
  req.set_seed(0);                        // zero is a seed like any other
  EXPECT_EQ(ResolveSynthesize(req, TestInfo(), {})->spec.seed, 0u);
  EXPECT_FALSE(ResolveSynthesize(req, TestInfo(), {})->seed_chosen);
}

TEST(ResolveSynthesize, PreviewAndFormat) {
  v1::SynthesizeRequest req = ValidRequest();
  req.set_preview_every(5);
  req.mutable_format()->set_include_bvh(true);
  absl::StatusOr<ResolvedSynthesize> r = ResolveSynthesize(req, TestInfo(), {});
  ASSERT_OK(r);
  EXPECT_EQ(r->preview_every, 5);
  EXPECT_TRUE(r->format.include_bvh);
  EXPECT_FALSE(r->format.include_joint_positions);
  req.set_preview_every(4000000000u);
  EXPECT_STATUS(ResolveSynthesize(req, TestInfo(), {}), kInvalid, "preview_every:");
}

TEST(ResolveTransfer, ParsesAValidBvh) {
  absl::StatusOr<ResolvedTransfer> r = ResolveTransfer(ValidTransfer(), TestInfo(), {});
  ASSERT_OK(r);
  EXPECT_EQ(r->spec.input.num_frames, 40);
  EXPECT_EQ(r->spec.input.num_joints, 22);
  EXPECT_EQ(r->spec.style, 7);
  EXPECT_EQ(r->spec.content, -1);  // left to inference
  EXPECT_FLOAT_EQ(r->spec.strength, 0.5f);
  EXPECT_EQ(r->spec.seed, 7u);
  v1::TransferRequest req = ValidTransfer();
  req.set_content("walk-back");
  EXPECT_EQ(ResolveTransfer(req, TestInfo(), {})->spec.content, 3);
  // Unset strength: the served default, 1 with the path followed (the default mode), and
  // TransferSpec's 0.7 with a free path.
  req.clear_strength();
  r = ResolveTransfer(req, TestInfo(), {});
  ASSERT_OK(r);
  EXPECT_FLOAT_EQ(r->spec.strength, 1.0f);
  req.set_path(v1::TRANSFER_PATH_FREE);
  r = ResolveTransfer(req, TestInfo(), {});
  ASSERT_OK(r);
  EXPECT_FLOAT_EQ(r->spec.strength, TransferSpec{}.strength);

  // eta: unset leaves the model's default; set, DDIM takes [0, 1] and the others refuse it.
  req = ValidTransfer();
  req.set_sampler(v1::SAMPLER_DDIM);
  r = ResolveTransfer(req, TestInfo(), {});
  ASSERT_OK(r);
  EXPECT_FALSE(r->spec.eta.has_value());
  req.set_eta(0.25f);
  r = ResolveTransfer(req, TestInfo(), {});
  ASSERT_OK(r);
  EXPECT_FLOAT_EQ(r->spec.eta.value_or(-1), 0.25f);
  EXPECT_FLOAT_EQ(MakeTransferHeader(TestInfo(), r->spec, 0, 20, 40, nullptr).eta(), 0.25f);
  EXPECT_FLOAT_EQ(MakeTransferHeader(TestInfo(), r->spec, 0, 20, 40, nullptr).temperature(),
                  TestInfo().sampling.transfer_temperature);
  req.set_eta(-0.5f);
  EXPECT_STATUS(ResolveTransfer(req, TestInfo(), {}), kInvalid, "eta: must be in [0, 1], got -0.5");
  req.set_eta(0.5f);
  req.set_sampler(v1::SAMPLER_DDPM);
  EXPECT_STATUS(ResolveTransfer(req, TestInfo(), {}), kInvalid, "eta: only the DDIM sampler takes eta");
}

TEST(ResolveTransfer, BvhErrors) {
  const ModelInfo info = TestInfo();
  v1::TransferRequest req = ValidTransfer();
  req.clear_bvh();
  EXPECT_STATUS(ResolveTransfer(req, info, {}), kInvalid, "bvh: required");

  req = ValidTransfer();
  RequestLimits small;
  small.max_bvh_bytes = 1000;
  EXPECT_STATUS(ResolveTransfer(req, info, small), kInvalid,
                absl::StrCat("bvh: ", req.bvh().size(), " bytes exceeds the limit of 1000 bytes"));

  req.set_bvh("HIERARCHY\nROOT joint_Root\n{\n  OFFSET 0 0 zero\n}\n");
  EXPECT_STATUS(ResolveTransfer(req, info, {}), kInvalid, "bvh: BVH line 4: OFFSET z is not a finite number: 'zero'");

  // Another name makes it a foreign skeleton, retargeted from its rest pose, and the
  // dataset's rest pose lies flat.
  Skeleton renamed = BandaiNamcoSkeleton();
  renamed.joints[5].name = "Skull";
  req.set_bvh(TestBvh(renamed, 40));
  EXPECT_STATUS(ResolveTransfer(req, info, {}), kInvalid,
                "bvh: cannot map the skeleton (22 joints) onto the model's: the rest pose (every rotation zero) must "
                "stand upright, but the left leg 'UpperLeg_L' to 'Foot_L' does not point down");

  // No legs: what is missing is listed.
  Skeleton fewer = BandaiNamcoSkeleton();
  fewer.joints.resize(14);
  req.set_bvh(TestBvh(fewer, 40));
  EXPECT_STATUS(ResolveTransfer(req, info, {}), kInvalid,
                "bvh: cannot map the skeleton (14 joints) onto the model's: no left upper leg");
  EXPECT_STATUS(ResolveTransfer(req, info, {}), kInvalid, "no right upper leg, lower leg, foot");

  // Same names, different hierarchy (a BVH lists joints depth-first, so check directly).
  Skeleton reparented = BandaiNamcoSkeleton();
  reparented.joints[10].parent = 4;  // Shoulder_R under Neck
  EXPECT_STATUS(CheckSkeleton(reparented, info.skeleton), kInvalid,
                "bvh: joint 'Shoulder_R' has parent 'Neck' but the model skeleton has 'Chest'");
  EXPECT_OK(CheckSkeleton(info.skeleton, info.skeleton));

  req.set_bvh(TestBvh(BandaiNamcoSkeleton(), 10));
  EXPECT_STATUS(ResolveTransfer(req, info, {}), kInvalid, "bvh: 10 frames; the model needs 16 to 600");

  std::string fast = TestBvh(BandaiNamcoSkeleton(), 40);
  const size_t at = fast.find("Frame Time:");
  ASSERT_NE(at, std::string::npos);
  fast.replace(at, fast.find('\n', at) - at, "Frame Time: 0.008333");
  req.set_bvh(fast);
  // Resampled to the model's 30 fps, 40 frames at 120 fps are 10: too short.
  EXPECT_STATUS(ResolveTransfer(req, info, {}), kInvalid,
                "bvh: 40 frames at 120 fps are 10 frames at 30 fps; the model needs 16 to 600");
  fast.replace(at, fast.find('\n', at) - at, "Frame Time: 0.5");
  req.set_bvh(fast);
  EXPECT_STATUS(ResolveTransfer(req, info, {}), kInvalid, "bvh: frame time 0.5 s (2 fps); give 10 to 240 fps");
}

// Worst global joint distance between two motions on one skeleton, in its units.
double WorstJoint(const Skeleton& sk, const Motion& a, const Motion& b) {
  const std::vector<Vec3> pa = JointPositions(sk, a), pb = JointPositions(sk, b);
  double worst = pa.size() == pb.size() ? 0 : 1e300;
  for (size_t i = 0; i < std::min(pa.size(), pb.size()); ++i) worst = std::max(worst, (pa[i] - pb[i]).Norm());
  return worst;
}

TEST(ResolveTransfer, ModelSkeletonAtTheModelRateIsTakenAsItIs) {
  const v1::TransferRequest req = ValidTransfer();
  absl::StatusOr<ResolvedTransfer> r = ResolveTransfer(req, TestInfo(), {});
  ASSERT_OK(r);
  EXPECT_EQ(r->format.source, nullptr);
  const BvhClip parsed = ParseBvh(req.bvh()).value();
  ASSERT_EQ(r->spec.input.rotations.size(), parsed.motion.rotations.size());
  for (size_t i = 0; i < parsed.motion.rotations.size(); ++i) {
    ASSERT_EQ(r->spec.input.rotations[i].x, parsed.motion.rotations[i].x);  // bit for bit
    ASSERT_EQ(r->spec.input.translations[i].z, parsed.motion.translations[i].z);
  }
  EXPECT_FALSE(MakeTransferHeader(TestInfo(), r->spec, 0, 10, 40, nullptr).has_retarget());
}

TEST(ResolveTransfer, ForeignSkeletonIsRetargetedAndComesBackOnIt) {
  const ModelInfo info = TestInfo();
  const BvhClip clip{BandaiNamcoSkeleton(), testing::CurvedWalk(BandaiNamcoSkeleton(), 40)};
  testing::ForeignRig rig;  // Mixamo names, inches, an A-pose rest, fingers, 60 fps
  rig.units_per_cm = 1 / 2.54;
  rig.a_pose = true;
  rig.fingers = true;
  rig.fps = 60;
  const BvhClip foreign = ParseBvh(WriteBvh(MakeForeignClip(clip, rig))).value();
  v1::TransferRequest req = ValidTransfer();
  req.set_bvh(WriteBvh(foreign));
  absl::StatusOr<ResolvedTransfer> r = ResolveTransfer(req, info, {});
  ASSERT_OK(r);
  ASSERT_NE(r->format.source, nullptr);
  // On the model skeleton at 30 fps, where the clip was (the BVH text rounds to 1e-6).
  ASSERT_EQ(r->spec.input.num_frames, 40);
  EXPECT_NEAR(r->spec.input.frame_time, 1.0 / 30, 1e-12);
  EXPECT_LT(WorstJoint(info.skeleton, clip.motion, r->spec.input), 1e-3);

  const v1::Header h = MakeTransferHeader(info, r->spec, 0, 10, r->spec.input.num_frames, r->format.source.get());
  ASSERT_TRUE(h.has_retarget());
  EXPECT_EQ(h.retarget().source_joints(), static_cast<uint32_t>(foreign.skeleton.NumJoints()));
  EXPECT_EQ(h.retarget().mapped_joints(), 21u);
  EXPECT_NEAR(h.retarget().scale(), 2.54, 1e-4);
  EXPECT_NEAR(h.retarget().source_fps(), 60, 1e-3);
  EXPECT_EQ(h.retarget().source_frames(), 80u);
  EXPECT_EQ(h.frames(), 40u);
  bool found = false;
  for (const v1::JointPair& p : h.retarget().joints())
    found = found || (p.model_joint() == "UpperLeg_L" && p.source_joint() == "mixamorig:LeftUpLeg");
  EXPECT_TRUE(found);

  // The final: Final.bvh on the caller's rig (names, order, channels, rate, units), the model
  // BVH on request, poses on the model skeleton.
  GeneratedMotion gm;
  gm.motion = r->spec.input;
  PoseOptions format = r->format;
  format.include_bvh = true;
  format.include_model_bvh = true;
  const v1::Final f = MakeFinal(gm, info, format);
  EXPECT_EQ(f.poses_size(), 40);
  EXPECT_EQ(f.poses(0).local_rotations_size(), 22);
  absl::StatusOr<BvhClip> theirs = ParseBvh(f.bvh());
  ASSERT_OK(theirs);
  ASSERT_EQ(theirs->skeleton.NumJoints(), foreign.skeleton.NumJoints());
  for (int j = 0; j < foreign.skeleton.NumJoints(); ++j) {
    EXPECT_EQ(theirs->skeleton.joints[j].name, foreign.skeleton.joints[j].name);
    EXPECT_EQ(theirs->skeleton.joints[j].parent, foreign.skeleton.joints[j].parent);
    EXPECT_EQ(theirs->skeleton.joints[j].channels, foreign.skeleton.joints[j].channels);
  }
  EXPECT_EQ(theirs->motion.num_frames, 80);
  EXPECT_NEAR(theirs->motion.frame_time, 1.0 / 60, 1e-6);
  // The model motion was the input's, so the caller's motion comes back (every other frame
  // interpolated at 60 fps: within a few mm on this fast synthetic walk).
  const double worst_in = WorstJoint(foreign.skeleton, foreign.motion, theirs->motion);
  EXPECT_LT(worst_in * 2.54, 1.0) << worst_in << " in";
  absl::StatusOr<BvhClip> model_clip = ParseBvh(f.model_bvh());
  ASSERT_OK(model_clip);
  EXPECT_OK(CheckSkeleton(model_clip->skeleton, info.skeleton));
  EXPECT_EQ(model_clip->motion.num_frames, 40);
}

TEST(ResolveTransfer, ModelSkeletonAtAnotherRateIsResampledBothWays) {
  const ModelInfo info = TestInfo();
  const BvhClip clip{BandaiNamcoSkeleton(), testing::CurvedWalk(BandaiNamcoSkeleton(), 40)};
  BvhClip at60 = clip;
  at60.motion = retarget::Resample(clip.motion, 80, 1.0 / 60);
  v1::TransferRequest req = ValidTransfer();
  req.set_bvh(WriteBvh(at60));
  absl::StatusOr<ResolvedTransfer> r = ResolveTransfer(req, info, {});
  ASSERT_OK(r);
  ASSERT_NE(r->format.source, nullptr);
  EXPECT_TRUE(r->format.source->retargeter.is_model_skeleton());
  EXPECT_LT(WorstJoint(info.skeleton, clip.motion, r->spec.input), 1e-3);
  GeneratedMotion gm;
  gm.motion = r->spec.input;
  PoseOptions format = r->format;
  format.include_bvh = true;
  const BvhClip back = ParseBvh(MakeFinal(gm, info, format).bvh()).value();
  EXPECT_EQ(back.motion.num_frames, 80);
  EXPECT_NEAR(back.motion.frame_time, 1.0 / 60, 1e-6);
}

TEST(ResolveTransfer, ForeignSkeletonLimits) {
  const ModelInfo info = TestInfo();
  testing::ForeignRig rig;
  rig.fps = 120;
  // 601 model frames' worth at 120 fps: within the parser's frame limit, over the model's.
  const BvhClip clip{BandaiNamcoSkeleton(), testing::CurvedWalk(BandaiNamcoSkeleton(), 601)};
  v1::TransferRequest req = ValidTransfer();
  req.set_bvh(WriteBvh(MakeForeignClip(clip, rig)));
  EXPECT_STATUS(ResolveTransfer(req, info, {}), kInvalid,
                "bvh: 2404 frames at 120 fps are 601 frames at 30 fps; the model needs 16 to 600");
  // 24 fps: upsampled; 12 frames at 24 fps are 15 model frames, one short.
  rig.fps = 24;
  const BvhClip short_clip{BandaiNamcoSkeleton(), testing::CurvedWalk(BandaiNamcoSkeleton(), 15)};
  req.set_bvh(WriteBvh(MakeForeignClip(short_clip, rig)));
  EXPECT_STATUS(ResolveTransfer(req, info, {}), kInvalid, "bvh: 12 frames at 24 fps are 15 frames at 30 fps");
  const BvhClip ok_clip{BandaiNamcoSkeleton(), testing::CurvedWalk(BandaiNamcoSkeleton(), 20)};
  req.set_bvh(WriteBvh(MakeForeignClip(ok_clip, rig)));
  absl::StatusOr<ResolvedTransfer> r = ResolveTransfer(req, info, {});
  ASSERT_OK(r);
  EXPECT_EQ(r->spec.input.num_frames, 20);
  // Frames x joints bounded: 200,000 joint-frames (the fingers make this rig 33 joints).
  {
    testing::ForeignRig big;
    big.fingers = true;
    big.fps = 240;
    const BvhClip long_clip{BandaiNamcoSkeleton(), testing::CurvedWalk(BandaiNamcoSkeleton(), 600)};
    BvhClip rig = MakeForeignClip(long_clip, big);
    // 20 more joints, a chain under the last one (so the file's depth-first order holds).
    Motion m;
    m.frame_time = rig.motion.frame_time;
    m.Resize(rig.motion.num_frames, rig.skeleton.NumJoints() + 20);
    rig.skeleton.joints.back().has_end_site = false;
    for (int k = 0; k < 20; ++k) {
      Joint extra;
      extra.name = absl::StrCat("extra", k);
      extra.parent = rig.skeleton.NumJoints() - 1;
      extra.offset = {0, 0, 1};
      extra.channels = {Channel::kZrotation, Channel::kXrotation, Channel::kYrotation};
      rig.skeleton.joints.push_back(extra);
    }
    for (int f = 0; f < m.num_frames; ++f)
      for (int j = 0; j < m.num_joints; ++j) {
        m.R(f, j) = j < rig.motion.num_joints ? rig.motion.R(f, j) : Quat{};
        m.T(f, j) = j < rig.motion.num_joints ? rig.motion.T(f, j) : rig.skeleton.joints[j].offset;
      }
    rig.motion = m;
    req.set_bvh(WriteBvh(rig));
    RequestLimits roomy;
    roomy.max_bvh_bytes = 64u << 20;
    EXPECT_STATUS(ResolveTransfer(req, info, roomy), kInvalid,
                  "bvh: 4800 frames of 53 joints on another skeleton or frame rate are 254400 joint-frames; at most "
                  "200000");
  }
  // Legs a thousandth of a millimetre long: no unit makes that a person.
  BvhClip tiny = MakeForeignClip(ok_clip, rig);
  for (Joint& j : tiny.skeleton.joints) j.offset = j.offset * 1e-8;
  for (Vec3& t : tiny.motion.translations) t = t * 1e-8;
  req.set_bvh(WriteBvh(tiny));
  EXPECT_STATUS(ResolveTransfer(req, info, {}), kInvalid, "bvh:");
}

TEST(ResolveTransfer, OtherFields) {
  const ModelInfo info = TestInfo();
  for (float bad : {0.0f, -0.1f, 1.5f, std::numeric_limits<float>::quiet_NaN()}) {
    v1::TransferRequest req = ValidTransfer();
    req.set_strength(bad);
    EXPECT_STATUS(ResolveTransfer(req, info, {}), kInvalid, "strength: must be in (0, 1]");
  }
  v1::TransferRequest req = ValidTransfer();
  req.set_style("");
  EXPECT_STATUS(ResolveTransfer(req, info, {}), kInvalid, "style: required");
  req = ValidTransfer();
  req.set_content("jog");
  EXPECT_STATUS(ResolveTransfer(req, info, {}), kInvalid, "content: unknown content 'jog'");
  req = ValidTransfer();
  req.set_guidance(std::numeric_limits<float>::infinity());
  EXPECT_STATUS(ResolveTransfer(req, info, {}), kInvalid, "guidance:");

  // Unset guidance is 3 for a free transfer (1 for a synthesis); an explicit value is kept.
  req = ValidTransfer();
  req.set_path(v1::TRANSFER_PATH_FREE);
  req.clear_guidance();
  absl::StatusOr<ResolvedTransfer> r = ResolveTransfer(req, info, {});
  ASSERT_OK(r);
  EXPECT_FLOAT_EQ(r->spec.guidance, 3.0f);
  req.set_guidance(1.0f);
  r = ResolveTransfer(req, info, {});
  ASSERT_OK(r);
  EXPECT_FLOAT_EQ(r->spec.guidance, 1.0f);
}

TEST(ResolveTransfer, PathModes) {
  const ModelInfo info = TestInfo();
  v1::TransferRequest req = ValidTransfer();
  req.clear_strength();
  req.clear_guidance();
  // Unset: the path is followed, the whole body restyled (strength 1, guidance 2).
  absl::StatusOr<ResolvedTransfer> r = ResolveTransfer(req, info, {});
  ASSERT_OK(r);
  EXPECT_TRUE(r->spec.keep_path);
  EXPECT_FALSE(r->spec.keep_timing);
  EXPECT_TRUE(r->spec.guide_style_only);
  EXPECT_FLOAT_EQ(r->spec.strength, 1.0f);
  EXPECT_FLOAT_EQ(r->spec.guidance, 2.0f);
  req.set_path(v1::TRANSFER_PATH_FOLLOW);
  r = ResolveTransfer(req, info, {});
  ASSERT_OK(r);
  EXPECT_TRUE(r->spec.keep_path);
  EXPECT_FLOAT_EQ(r->spec.strength, 1.0f);
  // A free path keeps part of the input: strength 0.7, guidance 3, both branches guided.
  req.set_path(v1::TRANSFER_PATH_FREE);
  r = ResolveTransfer(req, info, {});
  ASSERT_OK(r);
  EXPECT_FALSE(r->spec.keep_path);
  EXPECT_FALSE(r->spec.guide_style_only);
  EXPECT_FLOAT_EQ(r->spec.strength, 0.7f);
  EXPECT_FLOAT_EQ(r->spec.guidance, 3.0f);
  // Given values win in either mode.
  req.set_strength(0.4f);
  req.set_guidance(1.5f);
  r = ResolveTransfer(req, info, {});
  ASSERT_OK(r);
  EXPECT_FLOAT_EQ(r->spec.strength, 0.4f);
  EXPECT_FLOAT_EQ(r->spec.guidance, 1.5f);
  req.set_path(v1::TRANSFER_PATH_FOLLOW_TIMED);
  r = ResolveTransfer(req, info, {});
  ASSERT_OK(r);
  EXPECT_TRUE(r->spec.keep_path);
  EXPECT_TRUE(r->spec.keep_timing);
  EXPECT_FALSE(r->spec.own_pace);
  // To the end: the path, untimed, at the new style's own pace.
  req.set_path(v1::TRANSFER_PATH_FOLLOW_TO_END);
  r = ResolveTransfer(req, info, {});
  ASSERT_OK(r);
  EXPECT_TRUE(r->spec.keep_path);
  EXPECT_FALSE(r->spec.keep_timing);
  EXPECT_TRUE(r->spec.own_pace);
  EXPECT_TRUE(r->spec.guide_style_only);
  req.set_path(v1::TRANSFER_PATH_FOLLOW);
  r = ResolveTransfer(req, info, {});
  ASSERT_OK(r);
  EXPECT_FALSE(r->spec.own_pace);
  req.set_path(static_cast<v1::TransferPath>(7));
  EXPECT_STATUS(ResolveTransfer(req, info, {}), kInvalid, "path: unknown value 7");
}

TEST(Poses, RootRotationsContactsAndJointPositions) {
  const ModelInfo info = TestInfo();
  GeneratedMotion gm;
  gm.motion = TestMotion(info.skeleton, 20);
  gm.contacts.resize(20 * 4);
  for (size_t i = 0; i < gm.contacts.size(); ++i) gm.contacts[i] = (i % 5) * 0.25f;
  gm.step = 20;
  gm.total_steps = 20;

  v1::Final plain = MakeFinal(gm, info, {});
  ASSERT_EQ(plain.poses_size(), 20);
  EXPECT_EQ(plain.total_steps(), 20u);
  EXPECT_TRUE(plain.bvh().empty());
  EXPECT_EQ(plain.poses(0).joint_positions_size(), 0);

  PoseOptions all;
  all.include_bvh = true;
  all.include_joint_positions = true;
  v1::Final f = MakeFinal(gm, info, all);
  const std::vector<Vec3> positions = JointPositions(info.skeleton, gm.motion);
  for (int frame = 0; frame < 20; ++frame) {
    const v1::Pose& p = f.poses(frame);
    const Vec3& hips = positions[static_cast<size_t>(frame) * 22 + info.spec.root];
    EXPECT_NEAR(p.root_position().z(), hips.z, 1e-3);
    EXPECT_NEAR(p.root_position().y(), hips.y, 1e-3);
    ASSERT_EQ(p.local_rotations_size(), 22);
    for (int j = 0; j < 22; ++j) {
      const Quat& q = gm.motion.R(frame, j);
      EXPECT_NEAR(p.local_rotations(j).w(), q.w, 1e-6);
      EXPECT_NEAR(p.local_rotations(j).y(), q.y, 1e-6);
      EXPECT_NEAR(p.local_rotations(j).z(), q.z, 1e-6);
    }
    ASSERT_EQ(p.foot_contacts_size(), 4);
    EXPECT_FLOAT_EQ(p.foot_contacts(3), gm.contacts[frame * 4 + 3]);
    ASSERT_EQ(p.joint_positions_size(), 22);
    EXPECT_NEAR(p.joint_positions(17).x(), positions[frame * 22 + 17].x, 1e-3);
  }
  // The BVH is on the model skeleton and carries the motion.
  absl::StatusOr<BvhClip> clip = ParseBvh(f.bvh());
  ASSERT_OK(clip);
  EXPECT_OK(CheckSkeleton(clip->skeleton, info.skeleton));
  EXPECT_EQ(clip->motion.num_frames, 20);
  EXPECT_NEAR(clip->motion.T(19, 1).z, gm.motion.T(19, 1).z, 1e-4);

  gm.step = 7;
  v1::Preview pv = MakePreview(gm, info, {});
  EXPECT_EQ(pv.step(), 7u);
  EXPECT_EQ(pv.total_steps(), 20u);
  EXPECT_EQ(pv.poses_size(), 20);

  gm.contacts.clear();  // a motion without contacts gets none rather than garbage
  EXPECT_EQ(MakeFinal(gm, info, {}).poses(0).foot_contacts_size(), 0);
}

TEST(Catalog, ListsLabelsSkeletonAndLimits) {
  RequestLimits limits;
  limits.max_batch = 8;
  const v1::Catalog c = MakeCatalog(TestInfo(), limits, ConvPrecision::kBfloat16);
  EXPECT_EQ(c.convolution_precision(), "bf16");
  EXPECT_EQ(MakeCatalog(TestInfo(), limits, ConvPrecision::kFloat32).convolution_precision(), "fp32");
  ASSERT_EQ(c.contents_size(), 6);
  EXPECT_EQ(c.contents(1).name(), "walk-turn-left");
  EXPECT_EQ(c.contents(1).id(), 1u);
  ASSERT_EQ(c.styles_size(), static_cast<int>(TestInfo().styles.size()));
  EXPECT_EQ(c.styles(2).name(), "elderly");
  EXPECT_TRUE(absl::StrContains(c.styles(2).description(), "dataset-1's manner is 'old'")) << c.styles(2).description();
  EXPECT_TRUE(absl::StrContains(c.contents(3).description(), "backwards")) << c.contents(3).description();
  ASSERT_EQ(c.skeleton_size(), 22);
  EXPECT_EQ(c.skeleton(0).parent(), -1);
  EXPECT_EQ(c.skeleton(5).name(), "Head");
  EXPECT_EQ(c.skeleton(5).parent(), 4);
  EXPECT_NEAR(c.skeleton(1).offset().y(), 91.4895, 1e-4);
  EXPECT_FLOAT_EQ(c.fps(), 30);
  EXPECT_FLOAT_EQ(c.limits().min_bvh_fps(), 10);
  EXPECT_FLOAT_EQ(c.limits().max_bvh_fps(), 240);
  EXPECT_TRUE(absl::StrContains(c.transfer_skeletons(), "two legs (upper leg, lower leg, foot"));
  EXPECT_TRUE(absl::StrContains(c.transfer_skeletons(), "must stand upright"));
  EXPECT_EQ(c.limits().min_frames(), 16u);
  EXPECT_EQ(c.limits().max_frames(), 600u);
  EXPECT_EQ(c.limits().max_steps(), 100u);
  EXPECT_EQ(c.limits().max_batch(), 8u);
  EXPECT_EQ(c.limits().max_bvh_bytes(), 4u << 20);
  EXPECT_FLOAT_EQ(c.limits().max_guidance(), 10);
  EXPECT_FLOAT_EQ(c.limits().default_ddim_eta(), TestInfo().sampling.default_ddim_eta);
  EXPECT_FLOAT_EQ(c.limits().default_temperature(), TestInfo().sampling.default_temperature);
  EXPECT_EQ(c.limits().ddim_last_step(), 20u);
  EXPECT_EQ(c.limits().fast_refine_step(), 89u);
  EXPECT_EQ(c.model_version(), "test-model");
}

TEST(Header, ReportsTheResolvedRequest) {
  const ModelInfo info = TestInfo();
  absl::StatusOr<ResolvedSynthesize> r = ResolveSynthesize(ValidRequest(), info, {});
  ASSERT_OK(r);
  const v1::Header h = MakeHeader(info, r->spec, 20, MotionModel::JobShape{r->spec.frames, {}});
  EXPECT_EQ(h.content(), "walk-turn-left");
  EXPECT_EQ(h.content_id(), 1u);
  EXPECT_EQ(h.style(), "elderly");
  EXPECT_EQ(h.seed(), 42u);
  EXPECT_EQ(h.frames(), 120u);
  EXPECT_EQ(h.steps(), 20u);  // the default sampler, DDIM 20
  EXPECT_EQ(h.sampler(), v1::SAMPLER_DDIM);
  EXPECT_EQ(h.model_version(), "test-model");
  absl::StatusOr<ResolvedTransfer> t = ResolveTransfer(ValidTransfer(), info, {});
  ASSERT_OK(t);
  const v1::Header th = MakeTransferHeader(info, t->spec, 4, 10, 40);
  EXPECT_EQ(th.content(), "walk-left");
  EXPECT_EQ(th.frames(), 40u);
  EXPECT_FLOAT_EQ(th.strength(), 0.5f);
}

}  // namespace
}  // namespace walkgen
