# The gRPC service, the server wiring and walkgen-server. No LibTorch here: the model is
# reached through diffusion/motion_model.h only.
add_library(walkgen_service
  convert.cc
  metrics.cc
  server.cc
  service.cc
  status_util.cc
)
add_library(walkgen::service ALIAS walkgen_service)
target_include_directories(walkgen_service PUBLIC ${CMAKE_SOURCE_DIR})
target_link_libraries(walkgen_service
  PUBLIC walkgen::proto walkgen::diffusion walkgen::batching walkgen::motion
         gRPC::grpc++ absl::status absl::statusor absl::synchronization absl::time
  PRIVATE gRPC::grpc++_reflection spdlog::spdlog absl::strings absl::str_format)

add_executable(walkgen-server main.cc)
target_link_libraries(walkgen-server PRIVATE walkgen::service spdlog::spdlog absl::flags absl::flags_parse
                                              absl::flags_usage)
