#include "client/steer.h"

#include <cmath>

#include "gtest/gtest.h"
#include "motion/dataset.h"
#include "tests/testing/test_util.h"

namespace walkgen {
namespace {

TEST(SteerParse, PathsStartsAndMixes) {
  absl::StatusOr<v1::Path> path = ParsePath("0,300 300,300@90;  300,0");
  ASSERT_OK(path);
  ASSERT_EQ(path->waypoints_size(), 3);
  EXPECT_FLOAT_EQ(path->waypoints(1).x(), 300);
  EXPECT_TRUE(path->waypoints(1).has_frame());
  EXPECT_EQ(path->waypoints(1).frame(), 90u);
  EXPECT_FALSE(path->waypoints(2).has_frame());
  EXPECT_STATUS(ParsePath(""), absl::StatusCode::kInvalidArgument, "no waypoints");
  EXPECT_STATUS(ParsePath("1,2,3"), absl::StatusCode::kInvalidArgument, "path: '1,2,3' is not X,Z[@FRAME]");
  EXPECT_STATUS(ParsePath("1,nan"), absl::StatusCode::kInvalidArgument, "is not X,Z");
  EXPECT_STATUS(ParsePath("1,2@-4"), absl::StatusCode::kInvalidArgument, "the frame after @ must be >= 0");

  absl::StatusOr<v1::Placement> start = ParseStart("100,-50,90");
  ASSERT_OK(start);
  EXPECT_FLOAT_EQ(start->z(), -50);
  EXPECT_NEAR(start->yaw(), M_PI / 2, 1e-6);
  EXPECT_STATUS(ParseStart("1,2"), absl::StatusCode::kInvalidArgument, "start: '1,2' is not X,Z,YAW");

  absl::StatusOr<std::vector<v1::StyleWeight>> mix = ParseStyleMix("elderly=0.6, proud=0.4");
  ASSERT_OK(mix);
  ASSERT_EQ(mix->size(), 2u);
  EXPECT_EQ((*mix)[1].style(), "proud");
  EXPECT_FLOAT_EQ((*mix)[0].weight(), 0.6f);
  absl::StatusOr<std::vector<v1::StyleWeight>> plain = ParseStyleMix("elderly");
  ASSERT_OK(plain);
  EXPECT_TRUE(plain->empty());
  EXPECT_STATUS(ParseStyleMix("elderly=x"), absl::StatusCode::kInvalidArgument, "'elderly=x' is not NAME=WEIGHT");
}

TEST(SteerHistory, ContinueFromKeepsTheLastFramesAndOnlyWhatTheServerReads) {
  google::protobuf::RepeatedPtrField<v1::Pose> played;
  for (int f = 0; f < 50; ++f) {
    v1::Pose* p = played.Add();
    p->mutable_root_position()->set_z(f);
    p->add_local_rotations()->set_w(1);
    p->add_foot_contacts(1);
    p->add_joint_positions()->set_x(3);
  }
  v1::SynthesizeRequest r;
  ContinueFrom(played, 30, &r);
  ASSERT_EQ(r.history_size(), 30);
  EXPECT_FLOAT_EQ(r.history(0).root_position().z(), 20);
  EXPECT_FLOAT_EQ(r.history(29).root_position().z(), 49);
  EXPECT_EQ(r.history(0).foot_contacts_size(), 0);
  EXPECT_EQ(r.history(0).joint_positions_size(), 0);
  ContinueFrom(played, 80, &r);  // fewer played than asked for: all of them, replacing the old
  EXPECT_EQ(r.history_size(), 50);
}

TEST(SteerHistory, HistoryFromMotionChecksTheSkeletonAndPlacesTheRoot) {
  const Skeleton sk = BandaiNamcoSkeleton();
  ClientMotion m;
  m.clip.skeleton = sk;
  m.clip.motion.Resize(10, sk.NumJoints());
  const int hips = sk.Find("Hips");
  for (int f = 0; f < 10; ++f)
    for (int j = 0; j < sk.NumJoints(); ++j) m.clip.motion.T(f, j) = j == hips ? Vec3{1, 90, 5.0 * f} : sk.joints[j].offset;
  v1::SynthesizeRequest r;
  ASSERT_OK(HistoryFromMotion(m, sk, 4, &r));
  ASSERT_EQ(r.history_size(), 4);
  EXPECT_NEAR(r.history(3).root_position().z(), 45, 1e-4);
  EXPECT_EQ(r.history(0).local_rotations_size(), sk.NumJoints());
  Skeleton other = sk;
  other.joints[4].name = "Neck2";
  EXPECT_STATUS(HistoryFromMotion(m, other, 4, &r), absl::StatusCode::kInvalidArgument,
                "joint 4 is 'Neck'; the server's skeleton has 'Neck2' there");
}

}  // namespace
}  // namespace walkgen
