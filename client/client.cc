#include "client/client.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <random>
#include <sstream>
#include <utility>

#include <grpcpp/create_channel.h>
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/security/credentials.h>
#include <grpcpp/support/byte_buffer.h>

#include "absl/strings/str_cat.h"
#include "base/text.h"
#include "absl/synchronization/notification.h"

namespace walkgen {

// ---------------------------------------------------------------------------------------
// CancelToken

void CancelToken::Cancel() {
  absl::MutexLock lock(&mu_);
  cancelled_ = true;
  for (grpc::ClientContext* c : contexts_) c->TryCancel();
}

bool CancelToken::cancelled() const {
  absl::MutexLock lock(&mu_);
  return cancelled_;
}

bool CancelToken::Attach(grpc::ClientContext* context) {
  absl::MutexLock lock(&mu_);
  if (cancelled_) return false;
  contexts_.push_back(context);
  return true;
}

void CancelToken::Detach(grpc::ClientContext* context) {
  absl::MutexLock lock(&mu_);
  contexts_.erase(std::remove(contexts_.begin(), contexts_.end(), context), contexts_.end());
}

bool CancelToken::SleepFor(absl::Duration d) {
  absl::MutexLock lock(&mu_);
  auto is_cancelled = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return cancelled_; };
  mu_.AwaitWithTimeout(absl::Condition(&is_cancelled), d);
  return !cancelled_;
}

namespace {

absl::Status CancelledError() { return absl::CancelledError("cancelled by the caller"); }

absl::StatusOr<std::string> ReadWholeFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot read TLS root certificates from ", path));
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

}  // namespace

// ---------------------------------------------------------------------------------------
// WalkGenClient

absl::StatusOr<std::unique_ptr<WalkGenClient>> WalkGenClient::Create(Options options) {
  if (options.target.empty()) return absl::InvalidArgumentError("target is empty (expected host:port)");
  if (options.max_attempts < 1)
    return absl::InvalidArgumentError(absl::StrCat("max_attempts must be >= 1; was ", options.max_attempts));
  if (options.timeout <= absl::ZeroDuration())
    return absl::InvalidArgumentError(
        absl::StrCat("timeout must be positive; was ", absl::FormatDuration(options.timeout)));
  if (options.initial_backoff < absl::ZeroDuration())
    return absl::InvalidArgumentError(
        absl::StrCat("initial_backoff must be >= 0; was ", absl::FormatDuration(options.initial_backoff)));

  std::shared_ptr<grpc::ChannelCredentials> creds;
  if (options.tls) {
    grpc::SslCredentialsOptions ssl;
    if (!options.tls_root_certs_path.empty()) {
      absl::StatusOr<std::string> pem = ReadWholeFile(options.tls_root_certs_path);
      if (!pem.ok()) return pem.status();
      ssl.pem_root_certs = *std::move(pem);
    }
    creds = grpc::SslCredentials(ssl);
  } else {
    creds = grpc::InsecureChannelCredentials();
  }
  grpc::ChannelArguments args;
  // A 600-frame final with joint positions and BVH text is ~2 MB; leave ample headroom.
  args.SetMaxReceiveMessageSize(64 << 20);
  // Every address the target resolves to gets calls in turn: behind a headless Kubernetes
  // Service (DNS lists every replica) or an "ipv4:a:p,b:p" target one client spreads its
  // walks over all replicas, where gRPC's default (pick_first) would pin them to one. A
  // single address behaves as before.
  args.SetLoadBalancingPolicyName("round_robin");
  // Retries are ours (counted and reported); gRPC's own transparent retries stay on, they
  // only replay calls that never reached the server.
  std::shared_ptr<grpc::Channel> channel = grpc::CreateCustomChannel(options.target, creds, args);
  return std::unique_ptr<WalkGenClient>(new WalkGenClient(std::move(options), std::move(channel)));
}

WalkGenClient::WalkGenClient(Options options, std::shared_ptr<grpc::Channel> channel)
    : options_(std::move(options)), channel_(std::move(channel)), stub_(v1::WalkGen::NewStub(channel_)) {}

WalkGenClient::~WalkGenClient() = default;

namespace {

// The refusals worth another attempt. UNAVAILABLE: no connection, or a server refusing
// calls while it shuts down. CANCELLED that this client did not ask for (Call() checks its
// token first): gRPC's C++ server cancels, instead of serving or refusing, a call that
// reaches it in the instant between its Shutdown() and the peer seeing the GOAWAY
// (grpc/grpc#41785). Behind a proxy that reuses upstream connections (nginx keepalive)
// that is any call routed to a replica as it starts draining; the next attempt goes to
// another replica or meets a closed port, and every walkgen call is safe to repeat.
bool RetryableRefusal(grpc::StatusCode code) {
  return code == grpc::StatusCode::UNAVAILABLE || code == grpc::StatusCode::CANCELLED;
}

}  // namespace

absl::Status WalkGenClient::ToAbsl(const grpc::Status& status, bool received) const {
  const auto code = static_cast<absl::StatusCode>(status.error_code());
  const std::string& msg = status.error_message();
  if (code == absl::StatusCode::kUnavailable && !received) {
    // Either no connection could be made, or the server refused the call while shutting
    // down; the channel state tells which.
    if (channel_->GetState(false) == GRPC_CHANNEL_READY)
      return absl::UnavailableError(absl::StrCat("server at ", options_.target, " is unavailable: ", msg));
    return absl::UnavailableError(absl::StrCat("server unreachable at ", options_.target, ": ", msg));
  }
  if (code == absl::StatusCode::kCancelled && !received) {
    return absl::CancelledError(absl::StrCat("server at ", options_.target,
                                             " cancelled the call before answering (it was shutting down): ", msg));
  }
  if (code == absl::StatusCode::kDeadlineExceeded) {
    // Ours or the server's (it enforces the deadline we sent): the same deadline either way.
    return absl::DeadlineExceededError(absl::StrCat("no complete answer from ", options_.target, " within ",
                                                    absl::FormatDuration(options_.timeout), " (", msg,
                                                    "; raise the timeout for long clips)"));
  }
  return absl::Status(code, msg);
}

absl::Status WalkGenClient::Call(absl::string_view what, const Attempt& attempt, CancelToken* cancel) {
  const absl::Time deadline = absl::Now() + options_.timeout;
  absl::Duration backoff = options_.initial_backoff;
  std::mt19937_64 rng(std::random_device{}());
  std::uniform_real_distribution<double> jitter(0.8, 1.2);
  for (int n = 1;; ++n) {
    grpc::ClientContext context;
    context.set_deadline(absl::ToChronoTime(deadline));
    if (cancel != nullptr && !cancel->Attach(&context)) return CancelledError();
    bool received = false;
    const grpc::Status status = attempt(&context, &received);
    if (cancel != nullptr) cancel->Detach(&context);
    if (status.ok()) return absl::OkStatus();
    if (cancel != nullptr && cancel->cancelled()) return CancelledError();
    const bool retry = RetryableRefusal(status.error_code()) && !received && n < options_.max_attempts;
    if (!retry) {
      absl::Status st = ToAbsl(status, received);
      if (n > 1 && RetryableRefusal(status.error_code()))
        st = absl::Status(st.code(), absl::StrCat(st.message(), " (", what, ": ", n, " attempts)"));
      return st;
    }
    const absl::Duration sleep = std::min(backoff * jitter(rng), deadline - absl::Now());
    if (sleep <= absl::ZeroDuration()) return ToAbsl(status, received);
    if (cancel != nullptr) {
      if (!cancel->SleepFor(sleep)) return CancelledError();
    } else {
      absl::SleepFor(sleep);
    }
    backoff *= 2;
  }
}

absl::StatusOr<v1::Catalog> WalkGenClient::GetCatalog(CancelToken* cancel) {
  v1::Catalog catalog;
  absl::Status st = Call(
      "GetCatalog",
      [&](grpc::ClientContext* ctx, bool* received) {
        catalog.Clear();
        return stub_->GetCatalog(ctx, v1::GetCatalogRequest(), &catalog);
      },
      cancel);
  if (!st.ok()) return st;
  return catalog;
}

namespace {

template <typename Request>
std::unique_ptr<grpc::ClientReader<v1::SynthesizeResponse>> Open(v1::WalkGen::Stub* stub, grpc::ClientContext* ctx,
                                                                const Request& request);
template <>
std::unique_ptr<grpc::ClientReader<v1::SynthesizeResponse>> Open(v1::WalkGen::Stub* stub, grpc::ClientContext* ctx,
                                                                const v1::SynthesizeRequest& request) {
  return stub->Synthesize(ctx, request);
}
template <>
std::unique_ptr<grpc::ClientReader<v1::SynthesizeResponse>> Open(v1::WalkGen::Stub* stub, grpc::ClientContext* ctx,
                                                                const v1::TransferRequest& request) {
  return stub->Transfer(ctx, request);
}

// A game server must never be handed a NaN pose with an OK status, whatever a server (of
// any version) sends.
absl::Status CheckFinite(const google::protobuf::RepeatedPtrField<v1::Pose>& poses, absl::string_view what) {
  for (int f = 0; f < poses.size(); ++f) {
    const v1::Pose& p = poses[f];
    bool ok = std::isfinite(p.root_position().x()) && std::isfinite(p.root_position().y()) &&
              std::isfinite(p.root_position().z());
    for (const v1::Quaternion& q : p.local_rotations())
      ok = ok && std::isfinite(q.w()) && std::isfinite(q.x()) && std::isfinite(q.y()) && std::isfinite(q.z());
    for (float c : p.foot_contacts()) ok = ok && std::isfinite(c);
    for (const v1::Vec3& v : p.joint_positions()) ok = ok && std::isfinite(v.x()) && std::isfinite(v.y()) && std::isfinite(v.z());
    if (!ok) return absl::InternalError(absl::StrCat("server sent a non-finite pose in the ", what, " (frame ", f, ")"));
  }
  return absl::OkStatus();
}

// What the server would refuse anyway, refused here with the field's name: protobuf cannot
// even send a name that is not UTF-8 as a proto3 string, and the server reports that only
// as a transport error.
absl::Status CheckName(absl::string_view field, const std::string& value) {
  if (value.size() > kMaxNameBytes)
    return absl::InvalidArgumentError(
        absl::StrCat(field, ": a name of ", value.size(), " bytes; names are at most ", kMaxNameBytes, " bytes"));
  if (!IsValidUtf8(value)) return absl::InvalidArgumentError(absl::StrCat(field, ": not valid UTF-8: ", Quote(value)));
  return absl::OkStatus();
}

}  // namespace

template <typename Request>
absl::Status WalkGenClient::Stream(const Request& request, const StreamCallbacks& callbacks, CancelToken* cancel) {
  if (absl::Status name = CheckName("style", request.style()); !name.ok()) return name;
  if (absl::Status name = CheckName("content", request.content()); !name.ok()) return name;
  bool got_header = false, got_final = false;
  absl::Status protocol;  // a stream that breaks the Header, Preview*, Final order
  absl::Status st = Call(
      std::is_same<Request, v1::SynthesizeRequest>::value ? "Synthesize" : "Transfer",
      [&](grpc::ClientContext* ctx, bool* received) {
        auto reader = Open(stub_.get(), ctx, request);
        v1::SynthesizeResponse response;
        while (reader->Read(&response)) {
          *received = true;
          switch (response.kind_case()) {
            case v1::SynthesizeResponse::kHeader:
              if (got_header && protocol.ok()) protocol = absl::InternalError("server sent a second header");
              got_header = true;
              if (callbacks.on_header) callbacks.on_header(response.header());
              break;
            case v1::SynthesizeResponse::kPreview:
              if (!got_header && protocol.ok()) protocol = absl::InternalError("server sent a preview before the header");
              if (protocol.ok()) protocol = CheckFinite(response.preview().poses(), "preview");
              if (protocol.ok() && callbacks.on_preview) callbacks.on_preview(response.preview());
              break;
            case v1::SynthesizeResponse::kFinal:
              if (!got_header && protocol.ok()) protocol = absl::InternalError("server sent the final before the header");
              got_final = true;
              if (protocol.ok()) protocol = CheckFinite(response.final().poses(), "final");
              if (protocol.ok() && callbacks.on_final) callbacks.on_final(response.final());
              break;
            default:
              if (protocol.ok()) protocol = absl::InternalError("server sent an empty response message");
          }
        }
        return reader->Finish();
      },
      cancel);
  if (!st.ok()) return st;
  if (!protocol.ok()) return protocol;
  if (!got_final) return absl::InternalError(absl::StrCat("stream from ", options_.target, " ended without a final"));
  return absl::OkStatus();
}

absl::Status WalkGenClient::SynthesizeStream(const v1::SynthesizeRequest& request, const StreamCallbacks& callbacks,
                                             CancelToken* cancel) {
  return Stream(request, callbacks, cancel);
}

absl::Status WalkGenClient::TransferStream(const v1::TransferRequest& request, const StreamCallbacks& callbacks,
                                           CancelToken* cancel) {
  return Stream(request, callbacks, cancel);
}

namespace {

template <typename Request>
absl::StatusOr<SynthesisResult> Collect(const Request& request, CancelToken* cancel,
                                        absl::Status (WalkGenClient::*stream)(const Request&, const StreamCallbacks&,
                                                                              CancelToken*),
                                        WalkGenClient* client) {
  SynthesisResult result;
  StreamCallbacks callbacks;
  callbacks.on_header = [&](const v1::Header& h) { result.header = h; };
  callbacks.on_final = [&](const v1::Final& f) { result.final = f; };
  absl::Status st = (client->*stream)(request, callbacks, cancel);
  if (!st.ok()) return st;
  return result;
}

}  // namespace

absl::StatusOr<SynthesisResult> WalkGenClient::Synthesize(const v1::SynthesizeRequest& request,
                                                          CancelToken* cancel) {
  return Collect(request, cancel, &WalkGenClient::SynthesizeStream, this);
}

absl::StatusOr<SynthesisResult> WalkGenClient::Transfer(const v1::TransferRequest& request, CancelToken* cancel) {
  return Collect(request, cancel, &WalkGenClient::TransferStream, this);
}

absl::Status WalkGenClient::CheckHealth(CancelToken* cancel) {
  // grpc.health.v1.Health/Check with an empty HealthCheckRequest (service ""), encoded by
  // hand: a generated health.pb would clash with any copy the server links in.
  grpc::GenericStub generic(channel_);
  int serving = -1;
  absl::Status st = Call(
      "Health/Check",
      [&](grpc::ClientContext* ctx, bool* received) {
        grpc::Slice empty("", 0);
        grpc::ByteBuffer request(&empty, 1);
        grpc::ByteBuffer response;
        grpc::Status status;
        absl::Notification done;
        generic.UnaryCall(ctx, "/grpc.health.v1.Health/Check", grpc::StubOptions(), &request, &response,
                          [&](grpc::Status s) {
                            status = std::move(s);
                            done.Notify();
                          });
        done.WaitForNotification();
        if (!status.ok()) return status;
        std::vector<grpc::Slice> slices;
        if (!response.Dump(&slices).ok()) return grpc::Status(grpc::StatusCode::INTERNAL, "unreadable health response");
        std::string bytes;
        for (const grpc::Slice& s : slices) bytes.append(reinterpret_cast<const char*>(s.begin()), s.size());
        // HealthCheckResponse { ServingStatus status = 1; }: tag 0x08 then a small varint;
        // an empty message means UNKNOWN (0).
        serving = 0;
        if (bytes.size() >= 2 && bytes[0] == 0x08) serving = static_cast<unsigned char>(bytes[1]);
        return status;
      },
      cancel);
  if (st.code() == absl::StatusCode::kUnimplemented) {
    // No health service registered: a served catalog is as good a sign of life.
    absl::StatusOr<v1::Catalog> catalog = GetCatalog(cancel);
    return catalog.status();
  }
  if (!st.ok()) return st;
  static const char* const kNames[] = {"UNKNOWN", "SERVING", "NOT_SERVING", "SERVICE_UNKNOWN"};
  if (serving == 1) return absl::OkStatus();
  return absl::UnavailableError(absl::StrCat("server at ", options_.target, " reports ",
                                             serving >= 0 && serving <= 3 ? kNames[serving] : "an unknown status"));
}

}  // namespace walkgen
