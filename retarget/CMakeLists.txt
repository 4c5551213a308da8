# Retargeting between foreign humanoid skeletons and the model's: joint mapping by name and
# shape, global-space rotation transfer, root scaling and frame-rate resampling. Plain C++ on
# the motion library; no gRPC, no LibTorch, so the server's heavy headers stay out of it.
add_library(walkgen_retarget
  retarget.cc
  skeleton_map.cc
)
add_library(walkgen::retarget ALIAS walkgen_retarget)
walkgen_component(walkgen_retarget retarget)
target_link_libraries(walkgen_retarget PUBLIC walkgen::motion walkgen::base absl::status absl::statusor absl::strings)
