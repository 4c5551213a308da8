// The one place where absl::Status becomes grpc::Status.
#pragma once

#include <grpcpp/support/status.h>

#include "absl/status/status.h"

namespace walkgen {

// Longest message a client receives; longer messages are cut (with "...") so a pathological
// error (say, one naming a whole BVH line) cannot bloat the trailers.
inline constexpr size_t kMaxGrpcStatusMessage = 1024;

// absl and gRPC share the canonical code numbering, so the code maps by value.
grpc::Status ToGrpcStatus(const absl::Status& status);

}  // namespace walkgen
