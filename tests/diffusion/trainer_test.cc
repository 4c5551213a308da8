#include "diffusion/trainer.h"

#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

TEST(TrainerTest, RejectsBadOptionsAndMissingData) {
  TrainOptions o;
  o.out_path = ::testing::TempDir() + "/never.pt";
  o.data_dir = ::testing::TempDir() + "/no-such-folder";
  EXPECT_STATUS(Train(o), absl::StatusCode::kNotFound, "no-such-folder");
  o.steps = 0;
  EXPECT_STATUS(Train(o), absl::StatusCode::kInvalidArgument, "steps");
  o.steps = 10;
  o.window_min = 8;
  EXPECT_STATUS(Train(o), absl::StatusCode::kInvalidArgument, "window");
  o.window_min = 48;
  o.resume = true;
  o.init_path = ::testing::TempDir() + "/some.pt";
  EXPECT_STATUS(Train(o), absl::StatusCode::kInvalidArgument, "init");
  o.resume = false;
  o.w_vel = -1;
  EXPECT_STATUS(Train(o), absl::StatusCode::kInvalidArgument, "loss weights");
  o.w_vel = 0;
  o.out_path = "";
  EXPECT_STATUS(Train(o), absl::StatusCode::kInvalidArgument, "out");
}

// The smoke run CI keeps: a few dozen steps on a handful of real clips must lower the eps
// loss on a fixed batch, with every loss term switched on, and the written model loads.
TEST(TrainerTest, SmokeRunLowersTheLoss) {
  SKIP_WITHOUT_DATA();
  TrainOptions o;
  o.data_dir = testing::DataDir();
  o.out_path = ::testing::TempDir() + "/smoke.pt";
  o.loss_log = ::testing::TempDir() + "/smoke.csv";
  o.steps = 30;
  o.batch = 8;
  o.window_min = 32;
  o.window_max = 48;
  o.lr = 2e-3;
  o.warmup = 1;
  o.max_clips = 10;
  o.log_every = 10;
  o.checkpoint_every = 20;
  o.progress = false;
  o.model.base_channels = 32;
  o.model.embed_dim = 32;
  o.model.blocks_per_level = 1;
  o.w_vel = 1;
  absl::StatusOr<TrainReport> r = Train(o);
  ASSERT_OK(r);
  EXPECT_EQ(r->steps_done, 30);
  EXPECT_LT(r->fixed_batch_loss_after, 0.97 * r->fixed_batch_loss_before)
      << r->fixed_batch_loss_before << " -> " << r->fixed_batch_loss_after;
  EXPECT_GT(r->last_contact, 0.0);
  EXPECT_GT(r->last_root, 0.0);
  EXPECT_GT(r->last_disc, 0.0);
  EXPECT_GT(r->last_vel, 0.0);
  absl::StatusOr<std::unique_ptr<MotionModel>> m = MotionModel::Load(o.out_path);
  ASSERT_OK(m);

  // Resuming from the final checkpoint continues to the new target.
  o.resume = true;
  o.steps = 35;
  absl::StatusOr<TrainReport> more = Train(o);
  ASSERT_OK(more);
  EXPECT_EQ(more->steps_done, 35);

  // Fine-tuning starts where the given model is, not from scratch.
  TrainOptions tune = o;
  tune.resume = false;
  tune.init_path = o.out_path;
  tune.out_path = ::testing::TempDir() + "/tuned.pt";
  tune.loss_log = "";
  tune.steps = 5;
  absl::StatusOr<TrainReport> tuned = Train(tune);
  ASSERT_OK(tuned);
  EXPECT_LT(tuned->fixed_batch_loss_before, r->fixed_batch_loss_before)
      << r->fixed_batch_loss_before << " (random) vs " << tuned->fixed_batch_loss_before << " (initialised)";
  // Another architecture cannot take these weights.
  tune.model.base_channels = 48;
  EXPECT_STATUS(Train(tune), absl::StatusCode::kInvalidArgument, "architecture");
  tune.model.base_channels = 32;
  tune.init_path = ::testing::TempDir() + "/missing.pt";
  EXPECT_STATUS(Train(tune), absl::StatusCode::kNotFound, "missing.pt");
}

}  // namespace
}  // namespace walkgen
