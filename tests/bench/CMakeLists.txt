# Bench tests: the analytic FLOP count, metrics scraping, and walkgen-bench end to end.
if(TARGET walkgen_bench_lib)
  walkgen_test(NAME bench_flops_test LABEL unit
    SOURCES flops_test.cc
    LIBS walkgen::bench_lib walkgen::diffusion)

  walkgen_test(NAME bench_scrape_test LABEL unit
    SOURCES scrape_test.cc
    LIBS walkgen::bench_lib walkgen::service absl::strings)

  walkgen_test(NAME bench_cli_test LABEL integration TIMEOUT 600
    SOURCES bench_cli_test.cc
    LIBS walkgen::diffusion absl::strings absl::time)
  add_dependencies(bench_cli_test walkgen-bench)
  if(WALKGEN_HAVE_TCMALLOC)
    target_compile_definitions(bench_cli_test PRIVATE WALKGEN_EXPECT_TCMALLOC=1)
  endif()
endif()
