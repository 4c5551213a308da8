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
  absl::status absl::statusor absl::strings absl::str_format absl::synchronization absl::time
  PRIVATE walkgen::formats)

add_library(walkgen_client_preview preview.cc)
add_library(walkgen::client_preview ALIAS walkgen_client_preview)
walkgen_component(walkgen_client_preview client)
target_link_libraries(walkgen_client_preview PUBLIC walkgen::client PRIVATE walkgen::motion PkgConfig::CAIRO)

# The command-line parser, a module of its own so it is tested apart from the commands.
add_library(walkgen_cli cli_args.cc)
add_library(walkgen::cli ALIAS walkgen_cli)
walkgen_component(walkgen_cli client)
target_link_libraries(walkgen_cli PUBLIC absl::strings)

add_executable(walkgen main.cc)
walkgen_component(walkgen client)
target_link_libraries(walkgen PRIVATE walkgen::cli walkgen::client walkgen::client_preview walkgen::formats absl::strings
                                      absl::str_format)
