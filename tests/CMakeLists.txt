include(GoogleTest)

# walkgen_test(NAME <name> LABEL unit|integration SOURCES <files> LIBS <targets>)
# One executable per suite; each GoogleTest case becomes a CTest test with the label.
function(walkgen_test)
  cmake_parse_arguments(T "" "NAME;LABEL;TIMEOUT" "SOURCES;LIBS" ${ARGN})
  add_executable(${T_NAME} ${T_SOURCES})
  target_link_libraries(${T_NAME} PRIVATE ${T_LIBS} GTest::gtest GTest::gtest_main)
  target_include_directories(${T_NAME} PRIVATE ${CMAKE_SOURCE_DIR})
  target_compile_definitions(${T_NAME} PRIVATE
    WALKGEN_DATA_DIR="${WALKGEN_DATA_DIR}"
    WALKGEN_SOURCE_DIR="${CMAKE_SOURCE_DIR}"
    WALKGEN_BINARY_DIR="${CMAKE_BINARY_DIR}")
  if(NOT T_TIMEOUT)
    set(T_TIMEOUT 300)
  endif()
  gtest_discover_tests(${T_NAME} PROPERTIES LABELS ${T_LABEL} TIMEOUT ${T_TIMEOUT}
                       DISCOVERY_TIMEOUT 60)
endfunction()

foreach(sub testing motion retarget formats batching diffusion eval tools server client deploy bench)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${sub}/CMakeLists.txt)
    add_subdirectory(${sub})
  endif()
endforeach()

# The layers (cmake/layers.txt): every library's #include "X/..." folders are its own or
# ones it links, checked with a readable message...
add_test(NAME LayerCheck COMMAND ${CMAKE_SOURCE_DIR}/scripts/check-layers.sh)
set_tests_properties(LayerCheck PROPERTIES LABELS unit TIMEOUT 60)

# ...and enforced by the include views: with walkgen::batching's usage requirements only (its
# include folders and those of what it links), a server header is not found (the compiler's
# "No such file" is the pass condition, so an unrelated failure does not pass), while
# batching's own header is (so the -I flags are right).
set(layer_probe_dir ${CMAKE_CURRENT_BINARY_DIR}/layer-probe)
file(WRITE ${layer_probe_dir}/batching_includes_server.cc "#include \"server/service.h\"\n")
file(WRITE ${layer_probe_dir}/batching_includes_batching.cc "#include \"batching/scheduler.h\"\n")
add_test(NAME LayerWrongIncludeFails
  COMMAND ${CMAKE_CXX_COMPILER} -std=c++17 -fsyntax-only "-I$<JOIN:$<REMOVE_DUPLICATES:$<TARGET_PROPERTY:walkgen_batching,INTERFACE_INCLUDE_DIRECTORIES>>,;-I>"
          ${layer_probe_dir}/batching_includes_server.cc
  COMMAND_EXPAND_LISTS)
set_tests_properties(LayerWrongIncludeFails PROPERTIES LABELS unit TIMEOUT 60
  ENVIRONMENT LC_ALL=C PASS_REGULAR_EXPRESSION "server/service\\.h: No such file or directory")
add_test(NAME LayerOwnIncludeCompiles
  COMMAND ${CMAKE_CXX_COMPILER} -std=c++17 -fsyntax-only "-I$<JOIN:$<REMOVE_DUPLICATES:$<TARGET_PROPERTY:walkgen_batching,INTERFACE_INCLUDE_DIRECTORIES>>,;-I>"
          ${layer_probe_dir}/batching_includes_batching.cc
  COMMAND_EXPAND_LISTS)
set_tests_properties(LayerOwnIncludeCompiles PROPERTIES LABELS unit TIMEOUT 60)
