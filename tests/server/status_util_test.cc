#include "server/status_util.h"

#include <string>

#include "absl/strings/match.h"
#include "gtest/gtest.h"

namespace walkgen {
namespace {

TEST(StatusUtil, MapsCodesAndKeepsShortMessages) {
  EXPECT_TRUE(ToGrpcStatus(absl::OkStatus()).ok());
  const grpc::Status s = ToGrpcStatus(absl::InvalidArgumentError("content: unknown"));
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_EQ(s.error_message(), "content: unknown");
  EXPECT_EQ(ToGrpcStatus(absl::ResourceExhaustedError("full")).error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_EQ(ToGrpcStatus(absl::DeadlineExceededError("late")).error_code(), grpc::StatusCode::DEADLINE_EXCEEDED);
  EXPECT_EQ(ToGrpcStatus(absl::UnavailableError("bye")).error_code(), grpc::StatusCode::UNAVAILABLE);
  EXPECT_EQ(ToGrpcStatus(absl::CancelledError("x")).error_code(), grpc::StatusCode::CANCELLED);
}

TEST(StatusUtil, TruncatesLongMessagesOnACharacterBoundary) {
  const grpc::Status s = ToGrpcStatus(absl::InternalError(std::string(5000, 'a')));
  EXPECT_EQ(s.error_message().size(), kMaxGrpcStatusMessage);
  EXPECT_TRUE(absl::EndsWith(s.error_message(), "..."));
  // Two-byte characters: the cut must not leave half of one.
  std::string utf8;
  for (int i = 0; i < 1000; ++i) utf8 += "\xc3\xa9";  // é
  const grpc::Status u = ToGrpcStatus(absl::InternalError(utf8));
  ASSERT_LE(u.error_message().size(), kMaxGrpcStatusMessage);
  const std::string body = u.error_message().substr(0, u.error_message().size() - 3);
  EXPECT_EQ(body.size() % 2, 0u);
  EXPECT_EQ(static_cast<unsigned char>(body.back()), 0xa9);
}

}  // namespace
}  // namespace walkgen
