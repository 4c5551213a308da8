# The diffusion model: denoiser network, noise schedule, samplers, model files and the
# trainer. LibTorch (walkgen::torch) is private: only its .cc files and internal headers
# (network.h, model_impl.h) include it; motion_model.h, trainer.h and network_cost.h do not.
add_library(walkgen_diffusion
  channels_last_conv.cc
  group_norm.cc
  outliers.cc
  energy_distance.cc
  motion_model.cc
  precision.cc
  network.cc
  trainer.cc
)
add_library(walkgen::diffusion ALIAS walkgen_diffusion)
walkgen_component(walkgen_diffusion diffusion)
target_link_libraries(walkgen_diffusion
  PUBLIC walkgen::motion walkgen::batching absl::status absl::statusor absl::span absl::function_ref
  PRIVATE walkgen::base walkgen::torch DNNL::dnnl absl::inlined_vector absl::strings absl::str_format)
target_compile_options(walkgen_diffusion PRIVATE -Wno-unused-parameter)
# Float contraction into FMA could differ between the vectorised lanes and the tail loop of a
# group norm, and the kernel promises the same bits whatever the padded length. Without
# trapping math the fused SiLU's clamps become selects, so its loop vectorises below AVX-512
# too (the values are the same; only FP exception flags, which nothing reads, could differ).
set_source_files_properties(group_norm.cc PROPERTIES COMPILE_OPTIONS "-ffp-contract=off;-fno-trapping-math")
