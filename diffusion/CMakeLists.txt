# The diffusion model: denoiser network, noise schedule, samplers, model files and the
# trainer. The only library (with eval/) that includes LibTorch, and only in its .cc files.
add_library(walkgen_diffusion
  motion_model.cc
  network.cc
  trainer.cc
)
add_library(walkgen::diffusion ALIAS walkgen_diffusion)
target_include_directories(walkgen_diffusion PUBLIC ${CMAKE_SOURCE_DIR})
target_link_libraries(walkgen_diffusion
  PUBLIC walkgen::motion absl::status absl::statusor absl::span
  PRIVATE ${TORCH_LIBRARIES} ${CMAKE_DL_LIBS} absl::strings absl::str_format)
# LibTorch ships headers that need its defines; keep them private to this target.
target_compile_options(walkgen_diffusion PRIVATE -Wno-unused-parameter)
