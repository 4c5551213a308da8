# Evaluation: metrics (plain C++), the LibTorch motion classifier, the evaluation pipeline
# and the walkgen-eval tool. LibTorch (walkgen::torch, private) appears only in classifier.cc.
add_library(walkgen_eval
  classifier.cc
  control.cc
  dataset1.cc
  evaluator.cc
  jobs.cc
  metrics.cc
)
add_library(walkgen::eval ALIAS walkgen_eval)
walkgen_component(walkgen_eval eval)
target_link_libraries(walkgen_eval
  PUBLIC walkgen::motion walkgen::diffusion absl::status absl::statusor
  PRIVATE walkgen::base walkgen::torch absl::strings absl::str_format absl::time)
target_compile_options(walkgen_eval PRIVATE -Wno-unused-parameter)

add_executable(walkgen-eval eval_main.cc)
walkgen_fast_malloc(walkgen-eval)
walkgen_component(walkgen-eval eval)
target_link_libraries(walkgen-eval PRIVATE walkgen::eval walkgen::base walkgen::motion absl::flags absl::flags_parse absl::flags_usage absl::flags_config absl::strings)
