# The gRPC service, the server wiring and walkgen-server. No LibTorch here: the model is
# reached through diffusion/motion_model.h only.

# Metrics (prometheus-cpp core) and their HTTP endpoint (libmicrohttpd), a library of their
# own so that their tests and the bench need neither gRPC nor the model. Both libraries stay
# private: server/metrics.h includes neither.
find_package(prometheus-cpp CONFIG REQUIRED)
pkg_check_modules(MHD REQUIRED IMPORTED_TARGET libmicrohttpd)
add_library(walkgen_metrics metrics.cc)
add_library(walkgen::metrics ALIAS walkgen_metrics)
walkgen_component(walkgen_metrics server)
target_link_libraries(walkgen_metrics
  PUBLIC absl::status absl::statusor absl::strings absl::synchronization absl::time
  PRIVATE prometheus-cpp::core PkgConfig::MHD)

add_library(walkgen_service
  convert.cc
  server.cc
  service.cc
  status_util.cc
)
add_library(walkgen::service ALIAS walkgen_service)
walkgen_component(walkgen_service server)
target_link_libraries(walkgen_service
  PUBLIC walkgen::proto walkgen::diffusion walkgen::batching walkgen::motion walkgen::retarget walkgen::metrics
         gRPC::grpc++ absl::status absl::statusor absl::synchronization absl::time
  PRIVATE walkgen::base walkgen::formats gRPC::grpc++_reflection spdlog::spdlog absl::strings absl::str_format)

add_executable(walkgen-server main.cc)
walkgen_fast_malloc(walkgen-server)
walkgen_component(walkgen-server server)
target_link_libraries(walkgen-server PRIVATE walkgen::service walkgen::base spdlog::spdlog absl::flags absl::flags_parse
                                              absl::flags_usage absl::flags_config)
