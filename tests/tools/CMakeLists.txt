# The tools' command lines (walkgen-sample), run as a user would, on a random model file.
walkgen_test(NAME tools_test LABEL unit
  SOURCES sample_tool_test.cc
  LIBS walkgen::diffusion walkgen::motion absl::strings)
if(TARGET walkgen-sample)
  add_dependencies(tools_test walkgen-sample)
endif()
