// Reading a walkgen server's Prometheus metrics from the bench (for --target mode, where
// the server runs in another process and the bench cannot hook its scheduler).
#pragma once

#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace walkgen {

// GET http://<host:port>/metrics with a plain socket (IPv4 address or resolvable name);
// returns the body. Unavailable when the endpoint cannot be reached or does not answer 200
// within `timeout_s`.
absl::StatusOr<std::string> FetchMetrics(const std::string& host_port, double timeout_s = 5.0);

// The value of the sample named exactly `name` (no labels), e.g. "walkgen_batch_size_sum".
// NotFound when absent, InvalidArgument when its value does not parse.
absl::StatusOr<double> MetricValue(absl::string_view text, absl::string_view name);

// The pass statistics the bench reports, from one scrape.
struct PassCounters {
  double passes = 0;     // walkgen_batch_size_count
  double jobs = 0;       // walkgen_batch_size_sum
  double seconds = 0;    // walkgen_pass_latency_seconds_sum
  // walkgen_pass_callbacks_seconds_sum: decoding/encoding after the passes (NaN from a
  // server too old to report it)
  double callback_seconds = 0;
};
absl::StatusOr<PassCounters> ReadPassCounters(absl::string_view text);

}  // namespace walkgen
