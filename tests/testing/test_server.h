// In-process server options for tests that run the whole WalkGenServer on loopback.
#pragma once

#include <memory>
#include <utility>

#include <grpcpp/create_channel.h>
#include <grpcpp/security/credentials.h>
#include <grpcpp/support/channel_arguments.h>

#include "absl/strings/str_cat.h"
#include "diffusion/motion_model.h"
#include "server/server.h"

namespace walkgen::testing {

// A server for in-process tests: an ephemeral 127.0.0.1 port, one compute thread, no
// metrics endpoint; tests set the rest.
inline ServerOptions InProcessServerOptions(std::shared_ptr<MotionModel> model) {
  ServerOptions o;
  o.listen = "127.0.0.1:0";
  o.model = std::move(model);
  o.threads = 1;
  o.metrics_port = -1;
  return o;
}

// A plaintext channel to an in-process server on 127.0.0.1:port that accepts 600-frame
// finals with joint positions (gRPC's default 4 MiB receive limit does not).
inline std::shared_ptr<grpc::Channel> LoopbackChannel(int port) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(64 << 20);
  args.SetMaxSendMessageSize(64 << 20);
  return grpc::CreateCustomChannel(absl::StrCat("127.0.0.1:", port), grpc::InsecureChannelCredentials(), args);
}

}  // namespace walkgen::testing
