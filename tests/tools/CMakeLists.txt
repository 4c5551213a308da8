# The tools' command lines (walkgen-sample, walkgen-train), run as a user would.
walkgen_test(NAME tools_test LABEL unit
  SOURCES sample_tool_test.cc train_tool_test.cc
  LIBS walkgen::diffusion walkgen::motion absl::strings)
foreach(tool walkgen-sample walkgen-train)
  if(TARGET ${tool})
    add_dependencies(tools_test ${tool})
  endif()
endforeach()
