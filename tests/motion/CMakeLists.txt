# Motion library suites: BVH I/O, rotation math and FK, features, dataset index, and the
# walkgen-data tool run as a subprocess. Data-dependent cases skip without the dataset.
walkgen_test(NAME motion_test LABEL unit
  SOURCES
    bvh_test.cc
    data_tool_test.cc
    dataset_test.cc
    features_test.cc
    foot_lock_test.cc
    geometry_test.cc
    steering_test.cc
  LIBS walkgen::motion absl::strings)
# The tool tests run the built binary; build it whenever the suite is built.
if(TARGET walkgen-data)
  add_dependencies(motion_test walkgen-data)
endif()
