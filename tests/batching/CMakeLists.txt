walkgen_test(NAME batching_test LABEL unit
  SOURCES scheduler_test.cc
  LIBS walkgen::batching absl::synchronization absl::time absl::strings GTest::gmock)
