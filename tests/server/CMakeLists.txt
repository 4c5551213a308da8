# Server tests: request conversion, status mapping and metrics without a network (unit),
# and the whole server in process on 127.0.0.1:0 with small random models (integration).
walkgen_test(NAME server_convert_test LABEL unit
  SOURCES convert_test.cc
  LIBS walkgen::service absl::strings)

walkgen_test(NAME server_metrics_test LABEL unit
  SOURCES metrics_test.cc
  LIBS walkgen::service absl::strings)

walkgen_test(NAME server_integration_test LABEL integration TIMEOUT 600
  SOURCES service_test.cc
  LIBS walkgen::service gRPC::grpc++ absl::strings absl::synchronization)
