// A small skeleton derived from the dataset's as a Catalog, and poses on it, for client tests
// that run without a model or a server.
#pragma once

#include <cmath>

#include "motion/dataset.h"
#include "motion/skeleton.h"
#include "tests/testing/skeletons.h"
#include "walkgen/v1/walkgen.pb.h"

namespace walkgen::testing {

inline void AddJoint(v1::Catalog* c, const char* name, int parent, double x, double y, double z) {
  v1::SkeletonJoint* j = c->add_skeleton();
  j->set_name(name);
  j->set_parent(parent);
  j->mutable_offset()->set_x(x);
  j->mutable_offset()->set_y(y);
  j->mutable_offset()->set_z(z);
}

// The dataset's joint_Root (offset (10, 0, 5), so the root's local translation must subtract
// it), Hips, Spine, Head and both legs with the contact joints FeatureSpec needs, upright.
inline v1::Catalog TestCatalog() {
  Skeleton sk = KeepJoints(BandaiNamcoSkeleton(), {"joint_Root", "Hips", "Spine", "Head", "UpperLeg_L", "LowerLeg_L",
                                                   "Foot_L", "Toes_L", "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R"});
  SetUprightOffsets(&sk, {
      {"joint_Root", {10, 0, 5}},  {"Hips", {0, 90, 0}},        {"Spine", {0, 20, 0}},   {"Head", {0, 40, 0}},
      {"UpperLeg_L", {10, 0, 0}},  {"LowerLeg_L", {0, -40, 0}}, {"Foot_L", {0, -40, 0}}, {"Toes_L", {0, -8, 12}},
      {"UpperLeg_R", {-10, 0, 0}}, {"LowerLeg_R", {0, -40, 0}}, {"Foot_R", {0, -40, 0}}, {"Toes_R", {0, -8, 12}},
  });
  v1::Catalog c;
  for (const Joint& j : sk.joints) AddJoint(&c, j.name.c_str(), j.parent, j.offset.x, j.offset.y, j.offset.z);
  c.set_fps(30);
  c.set_model_version("test-catalog");
  for (const char* name : {"walk", "walk-turn-left"}) {
    v1::Label* l = c.add_contents();
    l->set_id(c.contents_size() - 1);
    l->set_name(name);
  }
  for (const char* name : {"normal", "elderly"}) {
    v1::Label* l = c.add_styles();
    l->set_id(c.styles_size() - 1);
    l->set_name(name);
  }
  c.mutable_limits()->set_min_frames(2);
  c.mutable_limits()->set_max_frames(600);
  c.mutable_limits()->set_max_steps(10);
  c.mutable_limits()->set_max_batch(4);
  c.mutable_limits()->set_max_bvh_bytes(1 << 20);
  c.mutable_limits()->set_max_guidance(10);
  c.mutable_limits()->set_default_ddim_steps(20);
  return c;
}

// `frames` poses: the root walks +Z at 3 cm/frame and turns slowly; the left knee bends;
// contacts alternate between the feet.
inline void TestPoses(const v1::Catalog& c, int frames, google::protobuf::RepeatedPtrField<v1::Pose>* out) {
  for (int f = 0; f < frames; ++f) {
    v1::Pose* p = out->Add();
    p->mutable_root_position()->set_x(0);
    p->mutable_root_position()->set_y(90);
    p->mutable_root_position()->set_z(3.0 * f);
    for (int j = 0; j < c.skeleton_size(); ++j) {
      v1::Quaternion* q = p->add_local_rotations();
      double angle = 0;
      double ax = 0, ay = 0;
      if (c.skeleton(j).name() == "Hips") angle = 0.02 * f, ay = 1;
      if (c.skeleton(j).name() == "LowerLeg_L") angle = 0.5 * std::sin(0.3 * f), ax = 1;
      q->set_w(std::cos(angle / 2));
      q->set_x(ax * std::sin(angle / 2));
      q->set_y(ay * std::sin(angle / 2));
      q->set_z(0);
    }
    const bool left = (f / 10) % 2 == 0;
    for (float v : {left ? 0.9f : 0.1f, left ? 0.8f : 0.1f, left ? 0.1f : 0.9f, left ? 0.2f : 0.7f})
      p->add_foot_contacts(v);
  }
}

}  // namespace walkgen::testing
