# The shared test fixtures, header-only, included as "tests/testing/<name>.h":
#   test_util.h       status matchers (EXPECT_OK, EXPECT_STATUS), DataDir/SKIP_WITHOUT_DATA, ClosedPort
#   skeletons.h       upright test skeletons derived from the dataset's (motion/dataset.h)
#   motions.h         synthetic motions (rest pose, a curved walk)
#   random_model.h    small random MotionModels (walkgen::diffusion)
#   test_server.h     in-process WalkGenServer options (walkgen::service)
#   http_exchange.h   raw loopback HTTP;  grpc_test_server.h  a fake gRPC service's server
#   json_check.h      a strict JSON reader;  test_catalog.h  a client-side Catalog and poses (proto)
# walkgen::testing carries the include folder and GoogleTest; a suite links the libraries
# of the headers it includes (a motion suite must not pull in the server).
add_library(walkgen_testing INTERFACE)
add_library(walkgen::testing ALIAS walkgen_testing)
target_include_directories(walkgen_testing INTERFACE ${CMAKE_SOURCE_DIR})
target_link_libraries(walkgen_testing INTERFACE GTest::gtest absl::status absl::statusor)
