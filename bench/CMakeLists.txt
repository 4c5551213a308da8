# walkgen-bench: load generator and compute-efficiency report for the service.
# walkgen_bench_lib holds the testable pieces (FLOP counting, metrics scraping) without
# LibTorch; peak.cc is the one LibTorch translation unit, kept out of the library so the
# unit test does not pay for it.
add_library(walkgen_bench_lib flops.cc scrape.cc)
add_library(walkgen::bench_lib ALIAS walkgen_bench_lib)
target_include_directories(walkgen_bench_lib PUBLIC ${CMAKE_SOURCE_DIR})
target_link_libraries(walkgen_bench_lib
  PUBLIC walkgen::diffusion absl::status absl::statusor absl::strings)

add_executable(walkgen-bench bench_main.cc peak.cc)
target_link_libraries(walkgen-bench PRIVATE
  walkgen::bench_lib walkgen::service walkgen::client walkgen::diffusion ${TORCH_LIBRARIES}
  absl::flags absl::flags_parse absl::flags_usage absl::flags_config absl::str_format absl::strings absl::synchronization absl::time spdlog::spdlog)
target_compile_options(walkgen-bench PRIVATE -Wno-unused-parameter)
