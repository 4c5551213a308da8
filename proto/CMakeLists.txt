# Generated protobuf and gRPC code, compiled once into its own target.
set(WALKGEN_PROTO ${CMAKE_CURRENT_SOURCE_DIR}/walkgen/v1/walkgen.proto)
set(GEN ${CMAKE_CURRENT_BINARY_DIR}/walkgen/v1)
add_custom_command(
  OUTPUT ${GEN}/walkgen.pb.cc ${GEN}/walkgen.pb.h ${GEN}/walkgen.grpc.pb.cc ${GEN}/walkgen.grpc.pb.h
  COMMAND protobuf::protoc
    --proto_path=${CMAKE_CURRENT_SOURCE_DIR}
    --cpp_out=${CMAKE_CURRENT_BINARY_DIR}
    --grpc_out=${CMAKE_CURRENT_BINARY_DIR}
    --plugin=protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin>
    ${WALKGEN_PROTO}
  DEPENDS ${WALKGEN_PROTO}
  COMMENT "protoc walkgen.proto")
add_library(walkgen_proto ${GEN}/walkgen.pb.cc ${GEN}/walkgen.grpc.pb.cc)
add_library(walkgen::proto ALIAS walkgen_proto)
# Generated headers (walkgen/v1/*.pb.h) are included from the binary dir; no view.
target_include_directories(walkgen_proto PUBLIC ${CMAKE_CURRENT_BINARY_DIR})
walkgen_component(walkgen_proto proto NO_VIEW)
target_link_libraries(walkgen_proto PUBLIC gRPC::grpc++ protobuf::libprotobuf)
