// In-process server options for tests that run the whole WalkGenServer on loopback.
#pragma once

#include <memory>
#include <utility>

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

}  // namespace walkgen::testing
