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
// `grow_window` false turns off gRPC's bandwidth-delay probing, so the client's flow-control
// window stays at its initial size: a client that never reads then makes the server's writes
// wait, as a stalled client on a real network does. With probing, on a fast loopback the
// client's transport can take in whole streams unread, and the test measures the client.
inline std::shared_ptr<grpc::Channel> LoopbackChannel(int port, bool grow_window = true) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(64 << 20);
  args.SetMaxSendMessageSize(64 << 20);
  if (!grow_window) args.SetInt(GRPC_ARG_HTTP2_BDP_PROBE, 0);
  return grpc::CreateCustomChannel(absl::StrCat("127.0.0.1:", port), grpc::InsecureChannelCredentials(), args);
}

}  // namespace walkgen::testing
