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

foreach(sub motion batching diffusion eval server client deploy tools bench)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${sub}/CMakeLists.txt)
    add_subdirectory(${sub})
  endif()
endforeach()
