# Evaluation: metrics (plain C++), the LibTorch motion classifier, the evaluation pipeline
# and the walkgen-eval tool. LibTorch appears only in classifier.cc.
add_library(walkgen_eval
  classifier.cc
  evaluator.cc
  metrics.cc
)
add_library(walkgen::eval ALIAS walkgen_eval)
target_include_directories(walkgen_eval PUBLIC ${CMAKE_SOURCE_DIR})
target_link_libraries(walkgen_eval
  PUBLIC walkgen::motion walkgen::diffusion absl::status absl::statusor
  PRIVATE ${TORCH_LIBRARIES} absl::strings absl::str_format)
target_compile_options(walkgen_eval PRIVATE -Wno-unused-parameter)

add_executable(walkgen-eval eval_main.cc)
target_link_libraries(walkgen-eval PRIVATE walkgen::eval absl::flags absl::flags_parse absl::flags_usage absl::flags_config absl::strings)
