// Steering requests from the client side: continuing a walk from the frames a game played,
// and the CLI's compact spellings of paths, starts and style mixes. No network here.
//
// A game server steers an NPC in segments: request a walk with a path (or a start), play
// it, and when the character needs more, send the next request with the last frames it
// actually played as `history` (ContinueFrom). Any replica can serve any segment: the
// request carries all the state.
#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "client/pose_io.h"
#include "walkgen/v1/walkgen.pb.h"

namespace walkgen {

// Sets `request`'s history to the last `frames` of `played` (all of them if fewer), keeping
// only what the server reads (root position, local rotations). The walk the request makes
// starts one frame after the last of them.
void ContinueFrom(const google::protobuf::RepeatedPtrField<v1::Pose>& played, int frames,
                  v1::SynthesizeRequest* request);

// History from a motion on the catalog skeleton (e.g. a BVH file the game wrote): the last
// `frames` frames as poses. InvalidArgument when the skeleton's joints differ from the
// catalog's or the motion is shorter than 2 frames.
absl::Status HistoryFromMotion(const ClientMotion& motion, const Skeleton& catalog_skeleton, int frames,
                               v1::SynthesizeRequest* request);

// "X,Z[@FRAME] X,Z[@FRAME] ..." (cm; spaces or semicolons between waypoints).
absl::StatusOr<v1::Path> ParsePath(absl::string_view text);
// "X,Z,YAW" with YAW in degrees.
absl::StatusOr<v1::Placement> ParseStart(absl::string_view text);
// "elderly=0.6,proud=0.4". Plain names without '=' are not mixes (returns an empty list).
absl::StatusOr<std::vector<v1::StyleWeight>> ParseStyleMix(absl::string_view text);

}  // namespace walkgen
