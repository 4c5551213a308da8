# Iteration-level batch scheduler. Knows only the DenoiseEngine/DenoiseJob interfaces:
# plain C++ and Abseil, no tensors, no gRPC, no protobuf.
find_package(Threads REQUIRED)
add_library(walkgen_batching
  scheduler.cc
)
add_library(walkgen::batching ALIAS walkgen_batching)
walkgen_component(walkgen_batching batching)
target_link_libraries(walkgen_batching
  PUBLIC absl::status absl::statusor absl::synchronization absl::time absl::span absl::function_ref
  PRIVATE absl::inlined_vector
          absl::strings absl::core_headers Threads::Threads)
