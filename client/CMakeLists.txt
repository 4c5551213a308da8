# Client side of walkgen: the library a game server embeds (no Cairo, no LibTorch), the
# preview renderer (Cairo) and the `walkgen` command-line tool.
add_library(walkgen_client
  client.cc
  pose_io.cc
  steer.cc
)
add_library(walkgen::client ALIAS walkgen_client)
walkgen_component(walkgen_client client)
target_link_libraries(walkgen_client PUBLIC
  walkgen::proto walkgen::base walkgen::motion gRPC::grpc++
  absl::status absl::statusor absl::strings absl::str_format absl::synchronization absl::time)

add_library(walkgen_client_preview preview.cc)
add_library(walkgen::client_preview ALIAS walkgen_client_preview)
walkgen_component(walkgen_client_preview client)
target_link_libraries(walkgen_client_preview PUBLIC walkgen::client PRIVATE walkgen::motion PkgConfig::CAIRO)

add_executable(walkgen main.cc)
walkgen_component(walkgen client)
target_link_libraries(walkgen PRIVATE walkgen::client walkgen::client_preview absl::strings absl::str_format)
