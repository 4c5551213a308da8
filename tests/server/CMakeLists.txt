# Server tests: request conversion and status mapping without a network, metrics and their
# HTTP endpoint on 127.0.0.1 (unit), and the whole server in process on 127.0.0.1:0 with
# small random models (integration).
walkgen_test(NAME server_convert_test LABEL unit
  SOURCES convert_test.cc
  LIBS walkgen::service walkgen::retarget absl::strings)

walkgen_test(NAME server_status_util_test LABEL unit
  SOURCES status_util_test.cc
  LIBS walkgen::service walkgen::retarget absl::strings)

# Metrics and their HTTP endpoint only: no gRPC, no model.
walkgen_test(NAME server_metrics_test LABEL unit
  SOURCES metrics_test.cc
  LIBS walkgen::metrics absl::status absl::statusor absl::strings absl::time)

walkgen_test(NAME server_integration_test LABEL integration TIMEOUT 600
  SOURCES service_test.cc
  LIBS walkgen::service gRPC::grpc++ spdlog::spdlog absl::strings absl::synchronization)

# Issue 10's failure classes end to end: bad numbers, unread streams, a stalled scheduler,
# idle metrics connections, --help.
walkgen_test(NAME server_reliability_test LABEL integration TIMEOUT 600
  SOURCES reliability_test.cc
  LIBS walkgen::service gRPC::grpc++ absl::strings absl::synchronization)
add_dependencies(server_reliability_test walkgen-server)
if(WALKGEN_HAVE_TCMALLOC)
  target_compile_definitions(server_reliability_test PRIVATE WALKGEN_EXPECT_TCMALLOC=1)
endif()

# PoseFormat.include_glb: Final.glb read back with tinygltf.
find_package(TinyGLTF REQUIRED)
walkgen_test(NAME server_glb_test LABEL integration
  SOURCES glb_test.cc
  LIBS walkgen::service TinyGLTF::TinyGLTF gRPC::grpc++)

# Deterministic mutation fuzzing of the BVH parser and the request validation.
walkgen_test(NAME server_fuzz_test LABEL unit
  SOURCES fuzz_test.cc
  LIBS walkgen::service walkgen::retarget absl::strings)

# Issue 11: placement, paths, continuation and style mixes through the service, batched.
walkgen_test(NAME server_steering_test LABEL integration TIMEOUT 600
  SOURCES steering_test.cc
  LIBS walkgen::service gRPC::grpc++ absl::strings)
