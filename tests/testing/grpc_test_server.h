// A plaintext gRPC server on an ephemeral 127.0.0.1 port for a test's fake service.
#pragma once

#include <grpcpp/security/server_credentials.h>
#include <grpcpp/server_builder.h>

#include <memory>

namespace walkgen::testing {

// Null (and *port 0) when the server cannot start; the caller asserts on it.
inline std::unique_ptr<grpc::Server> StartFakeServer(grpc::Service* service, int* port) {
  grpc::ServerBuilder b;
  b.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), port);
  b.RegisterService(service);
  return b.BuildAndStart();
}

}  // namespace walkgen::testing
