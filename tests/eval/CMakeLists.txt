# Evaluation suites: the metrics on synthetic data, the classifier on a tiny synthetic
# problem, and the pipeline's / tool's error paths (no dataset needed).
walkgen_test(NAME eval_test LABEL unit
  SOURCES
    classifier_test.cc
    dataset1_test.cc
    evaluator_test.cc
    metrics_test.cc
  LIBS walkgen::eval walkgen::diffusion walkgen::motion absl::strings)
if(TARGET walkgen-eval)
  add_dependencies(eval_test walkgen-eval)
endif()

# The pipeline end to end on the real clips (skips without them), the validation-set report
# and the dataset-1 section; about 10-60 s.
walkgen_test(NAME eval_data_test LABEL integration
  SOURCES evaluator_data_test.cc dataset1_data_test.cc
  LIBS walkgen::eval walkgen::diffusion walkgen::motion)
