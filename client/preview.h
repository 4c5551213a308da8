// Preview images of a motion, drawn with Cairo: a filmstrip of stick figures plus a top view
// of the root path, written as PNG.
//
// Layout (default 1200 x 400 px, white background):
//   left  (width - height) px: `figures` evenly spaced frames (first and last included), each
//         a side view (horizontal axis = the clip's overall travel direction, vertical = up)
//         centred on its own root, on a shared scale and ground line, labelled with frame
//         and time. Left limbs blue, right limbs red, spine grey; a foot joint in contact
//         (probability > 0.5) gets an orange dot.
//   right (height x height) px: the root path seen from above (x right, z down the image)
//         with start (green) and end (red) markers and a tick per filmstrip frame.
#pragma once

#include <string>

#include "absl/status/status.h"
#include "client/pose_io.h"

namespace walkgen {

struct PreviewOptions {
  int width = 1200;  // >= 2 * height is not required, but the filmstrip needs width > height
  int height = 400;
  int figures = 8;   // >= 1; fewer when the clip has fewer frames
};

// InvalidArgument for bad options or an empty motion; errors name the path when the PNG
// cannot be written.
absl::Status RenderPreviewPng(const ClientMotion& motion, const std::string& path, const PreviewOptions& options = {});

}  // namespace walkgen
