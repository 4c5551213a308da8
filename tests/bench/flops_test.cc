// The FLOP count (diffusion/network_cost.h, counted from the U-Net's own layers, and the
// per-step helpers of bench/flops.h) against hand counts, and its network's parameter count
// against the model's.
#include "bench/flops.h"

#include <cmath>

#include "diffusion/motion_model.h"
#include "gtest/gtest.h"
#include "motion/features.h"
#include "tests/testing/random_model.h"
#include "tests/testing/skeletons.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

// D = 10 features, C = 4 (widths 4, 6, 8 at L, L/2, L/4), E = 4 (cond 8).
ModelConfig Small(int blocks) {
  ModelConfig c;
  c.feature_dim = 10;
  c.base_channels = 4;
  c.embed_dim = 4;
  c.blocks_per_level = blocks;
  return c;
}

// Per frame, a multiply-add = 2 FLOPs; Block(in, out) = 6*in*out + 6*out*out + (in != out) 2*in*out.
TEST(FlopsTest, HandCountOneBlockPerLevel) {
  absl::StatusOr<DenoiserFlops> f = CountDenoiserFlops(Small(1));
  ASSERT_OK(f);
  const double per_frame = 240                   // in_conv 6*10*4
                           + 192 + 48            // Block(4,4); downsample 6*4*4 at L/2
                           + 408 * 0.5 + 54      // Block(4,6) at L/2; downsample 6*6*6 at L/4
                           + 768 * 0.25          // Block(6,8) at L/4
                           + 2 * 768 * 0.25      // mid: 2 x Block(8,8)
                           + 1408 * 0.25 + 144   // Block(8+8,8) at L/4; upsample conv 6*8*6 at L/2
                           + 792 * 0.5 + 144     // Block(6+6,6) at L/2; upsample conv 6*6*4 at L
                           + 352                 // Block(4+4,4)
                           + 240;                // out_conv 6*4*10
  EXPECT_DOUBLE_EQ(f->per_frame, per_frame);
  EXPECT_DOUBLE_EQ(f->per_frame, 2942);
  // Conditioning MLP 2*(12*8) + 2*(8*8) = 320; FiLM 2*8*(2*out) = 32*out over block outputs
  // 4+6+8 (down) + 8+8 (mid) + 8+6+4 (up) = 52.
  EXPECT_DOUBLE_EQ(f->per_sample, 320 + 32 * 52);
}

TEST(FlopsTest, HandCountTwoBlocksPerLevel) {
  absl::StatusOr<DenoiserFlops> f = CountDenoiserFlops(Small(2));
  ASSERT_OK(f);
  // The second block of a level is Block(w, w) on both paths.
  const double per_frame = 240 + (192 + 192) + 48 + (408 + 432) * 0.5 + 54 + (768 + 768) * 0.25 +
                           2 * 768 * 0.25 + (1408 + 768) * 0.25 + 144 + (792 + 432) * 0.5 + 144 + (352 + 192) +
                           240;
  EXPECT_DOUBLE_EQ(f->per_frame, per_frame);
  EXPECT_DOUBLE_EQ(f->per_frame, 4142);
  EXPECT_DOUBLE_EQ(f->per_sample, 320 + 32 * (36 + 16 + 36));
}

TEST(FlopsTest, PerSampleStepPadsToMultipleOfEight) {
  const ModelConfig c = Small(1);
  absl::StatusOr<double> f118 = FlopsPerSampleStep(c, 118);
  absl::StatusOr<double> f120 = FlopsPerSampleStep(c, 120);
  absl::StatusOr<double> f121 = FlopsPerSampleStep(c, 121);
  ASSERT_OK(f118);
  ASSERT_OK(f120);
  ASSERT_OK(f121);
  EXPECT_DOUBLE_EQ(*f120, 2942.0 * 120 + 1984);
  EXPECT_DOUBLE_EQ(*f118, *f120);
  EXPECT_DOUBLE_EQ(*f121, 2942.0 * 128 + 1984);
  absl::StatusOr<double> per_frame = FlopsPerFramePerStep(c);
  ASSERT_OK(per_frame);
  EXPECT_DOUBLE_EQ(*per_frame, 2942);
}

TEST(FlopsTest, BadConfigNamesTheField) {
  ModelConfig c = Small(1);
  c.base_channels = 0;
  EXPECT_STATUS(CountDenoiserFlops(c), absl::StatusCode::kInvalidArgument, "base_channels");
  c = Small(1);
  c.feature_dim = -3;
  EXPECT_STATUS(FlopsPerFramePerStep(c), absl::StatusCode::kInvalidArgument, "feature_dim");
  c = Small(0);
  EXPECT_STATUS(CountDenoiserFlops(c), absl::StatusCode::kInvalidArgument, "blocks_per_level");
  EXPECT_STATUS(FlopsPerSampleStep(Small(1), 0), absl::StatusCode::kInvalidArgument, "frames");
}

// The network CountDenoiserFlops walks has the model's parameter count: it is the network
// MotionModel builds for the config.
void ExpectParametersMatchNetwork(ModelConfig config) {
  const Skeleton sk = testing::SyntheticSkeleton();
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
  ASSERT_OK(spec);
  absl::StatusOr<std::unique_ptr<MotionModel>> model =
      MotionModel::CreateRandom(config, sk, testing::UnitStats(spec->Dim()), 1);
  ASSERT_OK(model);
  absl::StatusOr<DenoiserFlops> f = CountDenoiserFlops((*model)->config());
  ASSERT_OK(f);
  EXPECT_EQ(f->parameters, (*model)->info().parameters);
}

TEST(FlopsTest, ParametersMatchTinyNetwork) { ExpectParametersMatchNetwork(testing::TinyConfig()); }

TEST(FlopsTest, ParametersMatchDefaultNetwork) { ExpectParametersMatchNetwork(ModelConfig{}); }

}  // namespace
}  // namespace walkgen
