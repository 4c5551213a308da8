# walkgen-bench: load generator and compute-efficiency report for the service.
# walkgen_bench_lib holds the testable pieces (FLOPs per step on top of diffusion's
# CountDenoiserFlops, metrics scraping) without LibTorch headers; peak.cc is the one
# LibTorch translation unit (walkgen::torch), kept out of the library so the unit test does
# not pay for compiling it.
add_library(walkgen_bench_lib flops.cc scrape.cc)
add_library(walkgen::bench_lib ALIAS walkgen_bench_lib)
walkgen_component(walkgen_bench_lib bench)
target_link_libraries(walkgen_bench_lib
  PUBLIC walkgen::diffusion absl::status absl::statusor absl::strings)

add_executable(walkgen-bench bench_main.cc peak.cc)
walkgen_fast_malloc(walkgen-bench)
walkgen_component(walkgen-bench bench)
target_link_libraries(walkgen-bench PRIVATE
  walkgen::bench_lib walkgen::service walkgen::client walkgen::diffusion walkgen::motion walkgen::base walkgen::torch
  absl::flags absl::flags_parse absl::flags_usage absl::flags_config absl::str_format absl::strings absl::synchronization absl::time spdlog::spdlog)
target_compile_options(walkgen-bench PRIVATE -Wno-unused-parameter)

# What steering (paths, history) costs per denoiser job-step, against plain jobs.
add_executable(walkgen-steer-bench steer_bench.cc)
walkgen_fast_malloc(walkgen-steer-bench)
walkgen_component(walkgen-steer-bench bench)
target_link_libraries(walkgen-steer-bench PRIVATE
  walkgen::diffusion walkgen::motion walkgen::base absl::flags absl::flags_parse absl::flags_usage absl::flags_config
  absl::time)
