// The viewer page: one self-contained HTML file that plays one or several walks side by side
// in 3D (three.js r111 from Debian's libjs-three and its OrbitControls, embedded into the
// binary at build time and into the page, so it works from file:// with no network).
//
// The page draws each walk as a figure of bones (left limbs blue, right red, the rest
// grey), its root path on the ground (green), and marks each heel and toe in contact
// (orange) from the walk's contact channel when it has one. Controls: orbit camera (drag,
// wheel, right-drag), play/pause (space), speed, frame scrubber (arrow keys step).
//
// URL parameters make it scriptable (the browser test uses them): ?frame=N starts paused
// at frame N; ?paused=1 starts paused. The page sets <body data-ready="1"> once it has drawn
// its first frame and data-errors to every error it saw (uncaught exceptions, console
// errors, no WebGL).
#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "motion/bvh.h"

namespace walkgen::formats {

struct ViewerWalk {
  std::string name;  // shown in the page, e.g. the file name
  BvhClip clip;
  std::vector<float> contacts;  // frames x 4 (left heel, left toe, right heel, right toe), or empty
};

struct ViewerOptions {
  std::string title = "walkgen walks";
};

// InvalidArgument naming the walk for no walks, or a walk the page cannot show (see
// CheckClipForExport in formats/gltf.h; a contact channel of the wrong length).
absl::StatusOr<std::string> ViewerHtml(const std::vector<ViewerWalk>& walks, const ViewerOptions& options = {});

// The three.js revision the page embeds (e.g. "111").
std::string EmbeddedThreeRevision();

}  // namespace walkgen::formats
