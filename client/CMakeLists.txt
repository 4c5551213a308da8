# Client side of walkgen: the library a game server embeds (no Cairo, no LibTorch), the
# preview renderer (Cairo) and the `walkgen` command-line tool.
add_library(walkgen_client
  client.cc
  pose_io.cc
)
add_library(walkgen::client ALIAS walkgen_client)
target_include_directories(walkgen_client PUBLIC ${CMAKE_SOURCE_DIR})
target_link_libraries(walkgen_client PUBLIC
  walkgen::proto walkgen::base walkgen::motion gRPC::grpc++
  absl::status absl::statusor absl::strings absl::str_format absl::synchronization absl::time)

add_library(walkgen_client_preview preview.cc)
add_library(walkgen::client_preview ALIAS walkgen_client_preview)
target_include_directories(walkgen_client_preview PUBLIC ${CMAKE_SOURCE_DIR})
target_link_libraries(walkgen_client_preview PUBLIC walkgen::client PRIVATE PkgConfig::CAIRO)

add_executable(walkgen main.cc)
target_link_libraries(walkgen PRIVATE walkgen::client walkgen::client_preview absl::strings absl::str_format)
