// WalkGenClient: the C++ client a game server embeds to ask a walkgen server for motion.
//
//   walkgen::WalkGenClient::Options options;
//   options.target = "walkgen.internal:50051";
//   ASSIGN_OR_RETURN(auto client, walkgen::WalkGenClient::Create(options));
//   walkgen::v1::SynthesizeRequest request;
//   request.set_content("walk-turn-left");
//   request.set_style("elderly");
//   request.set_seconds(4);
//   ASSIGN_OR_RETURN(walkgen::SynthesisResult result, client->Synthesize(request));
//
// Contract:
// - One gRPC channel per client, created by Create() and reused by every call; calls may be
//   made from many threads at once (the channel multiplexes them).
// - Every call has a deadline of Options::timeout from the moment it is made, covering all
//   its attempts and backoff sleeps.
// - UNAVAILABLE (no connection, or a server shutting down), and a CANCELLED this client did
//   not ask for (what a gRPC server answers to a call that arrives as it starts shutting
//   down), are retried up to max_attempts with exponential backoff (initial_backoff,
//   doubling, +-20% jitter). A stream is retried only while nothing was received on it, so
//   callbacks never see a message twice. Nothing else is retried: RESOURCE_EXHAUSTED
//   (queue full) is the caller's decision.
// - Errors are absl::Status with the server's code and message. Connection failures read
//   "server unreachable at <target>: <gRPC detail>"; a client-side deadline reads
//   "no complete answer from <target> within <timeout> ...".
// - Cancellation: pass a CancelToken and call Cancel() from any thread; the call returns
//   CANCELLED promptly (the server frees the request's batch slot before its next pass).
#pragma once

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "walkgen/v1/walkgen.grpc.pb.h"

namespace grpc {
class Channel;
class ClientContext;
}  // namespace grpc

namespace walkgen {

// Lets another thread cancel a call in flight. One token may serve many calls in sequence
// or at once; once cancelled it stays cancelled (later calls fail immediately).
class CancelToken {
 public:
  CancelToken() = default;
  CancelToken(const CancelToken&) = delete;
  CancelToken& operator=(const CancelToken&) = delete;

  void Cancel();
  bool cancelled() const;

 private:
  friend class WalkGenClient;
  // Registers a context to be cancelled; returns false (without registering) when the
  // token is already cancelled.
  bool Attach(grpc::ClientContext* context);
  void Detach(grpc::ClientContext* context);
  // Sleeps up to `d`; returns false early when cancelled.
  bool SleepFor(absl::Duration d);

  mutable absl::Mutex mu_;
  bool cancelled_ ABSL_GUARDED_BY(mu_) = false;
  std::vector<grpc::ClientContext*> contexts_ ABSL_GUARDED_BY(mu_);
};

// What a blocking Synthesize/Transfer returns.
struct SynthesisResult {
  v1::Header header;
  v1::Final final;
};

// Stream callbacks, run on the calling thread in stream order: one header, zero or more
// previews, one final. Any may be empty.
struct StreamCallbacks {
  std::function<void(const v1::Header&)> on_header;
  std::function<void(const v1::Preview&)> on_preview;
  std::function<void(const v1::Final&)> on_final;
};

// Longest content or style name a request may carry (the server's limit too).
inline constexpr size_t kMaxNameBytes = 256;

class WalkGenClient {
 public:
  struct Options {
    // host:port, or any gRPC target URI; calls go round-robin over every address it resolves
    // to (e.g. dns:///walkgen-headless:50051, or ipv4:10.0.0.1:50051,10.0.0.2:50051).
    std::string target = "localhost:50051";
    bool tls = false;
    // PEM root certificates for TLS; empty uses the system's roots.
    std::string tls_root_certs_path;
    absl::Duration timeout = absl::Seconds(60);  // per call, all attempts included
    int max_attempts = 4;                        // >= 1; attempts on UNAVAILABLE
    absl::Duration initial_backoff = absl::Milliseconds(200);
  };

  // InvalidArgument for bad options (empty target, max_attempts < 1, non-positive timeout,
  // negative backoff); NotFound when the TLS root file cannot be read. Does not connect:
  // the first call does.
  static absl::StatusOr<std::unique_ptr<WalkGenClient>> Create(Options options);
  ~WalkGenClient();

  absl::StatusOr<v1::Catalog> GetCatalog(CancelToken* cancel = nullptr);

  // Blocking: returns the header and final. Previews are discarded, so leave
  // request.preview_every at 0 unless you want them (use SynthesizeStream then).
  absl::StatusOr<SynthesisResult> Synthesize(const v1::SynthesizeRequest& request,
                                             CancelToken* cancel = nullptr);
  absl::StatusOr<SynthesisResult> Transfer(const v1::TransferRequest& request,
                                           CancelToken* cancel = nullptr);

  // Streaming: callbacks as messages arrive. OK only after a final was received; a stream
  // that ends without one is an Internal error, and so is one with a non-finite value in
  // any pose (the callback never sees it). A content or style name that is not UTF-8 or
  // longer than kMaxNameBytes is InvalidArgument naming the field, before anything is sent.
  absl::Status SynthesizeStream(const v1::SynthesizeRequest& request, const StreamCallbacks& callbacks,
                                CancelToken* cancel = nullptr);
  absl::Status TransferStream(const v1::TransferRequest& request, const StreamCallbacks& callbacks,
                              CancelToken* cancel = nullptr);

  // OK when the server answers the standard grpc.health.v1 check with SERVING (or, for a
  // server without the health service, answers GetCatalog). Unavailable otherwise.
  absl::Status CheckHealth(CancelToken* cancel = nullptr);

  const Options& options() const { return options_; }

 private:
  WalkGenClient(Options options, std::shared_ptr<grpc::Channel> channel);

  // Runs `attempt` (which fills a fresh context and reports whether anything was received)
  // with deadline, cancellation and retry handling.
  using Attempt = std::function<grpc::Status(grpc::ClientContext*, bool* received)>;
  absl::Status Call(absl::string_view what, const Attempt& attempt, CancelToken* cancel);
  absl::Status ToAbsl(const grpc::Status& status, bool received) const;

  template <typename Request>
  absl::Status Stream(const Request& request, const StreamCallbacks& callbacks, CancelToken* cancel);

  Options options_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::WalkGen::Stub> stub_;
};

}  // namespace walkgen
