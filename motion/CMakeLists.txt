# Motion representation: BVH I/O, skeleton and forward kinematics, model features,
# normalization and the dataset index. Plain C++ and Abseil; no tensors, no network.
add_library(walkgen_motion
  bvh.cc
  dataset.cc
  features.cc
  foot_lock.cc
  geometry.cc
  skeleton.cc
  steering.cc
)
add_library(walkgen::motion ALIAS walkgen_motion)
walkgen_component(walkgen_motion motion)
target_link_libraries(walkgen_motion PUBLIC walkgen::base absl::status absl::statusor absl::strings absl::str_format absl::span)
