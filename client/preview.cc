#include "client/preview.h"

#include <cairo.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <memory>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "motion/features.h"

namespace walkgen {
namespace {

struct Rgb {
  double r, g, b;
};
constexpr Rgb kLeft{0.15, 0.35, 0.85};
constexpr Rgb kRight{0.85, 0.2, 0.15};
constexpr Rgb kCentre{0.35, 0.35, 0.35};
constexpr Rgb kContact{1.0, 0.55, 0.0};

void SetColor(cairo_t* cr, const Rgb& c) { cairo_set_source_rgb(cr, c.r, c.g, c.b); }

Rgb SideColor(const std::string& name) {
  if (absl::EndsWith(name, "_L")) return kLeft;
  if (absl::EndsWith(name, "_R")) return kRight;
  return kCentre;
}

cairo_status_t AppendToString(void* closure, const unsigned char* data, unsigned int length) {
  static_cast<std::string*>(closure)->append(reinterpret_cast<const char*>(data), length);
  return CAIRO_STATUS_SUCCESS;
}

void Text(cairo_t* cr, double x, double y, const std::string& s) {
  cairo_move_to(cr, x, y);
  cairo_show_text(cr, s.c_str());
}

// The motion's global joint positions, and what of the skeleton the drawing needs.
struct PoseView {
  const Skeleton& sk;
  const Motion& m;
  int n = 0;       // joints
  int frames = 0;
  int root = 0;
  std::vector<Vec3> pos;  // frame-major
  std::vector<bool> body;  // the root and its descendants

  PoseView(const Skeleton& skeleton, const Motion& motion)
      : sk(skeleton), m(motion), n(skeleton.NumJoints()), frames(motion.num_frames), root(RootJoint(skeleton)),
        pos(JointPositions(skeleton, motion)), body(n) {
    // Only the root and its descendants carry geometry (the dataset's joint_Root sits at the
    // origin and would draw a long bone to the hips).
    for (int j = 0; j < n; ++j) body[j] = sk.IsAncestor(root, j);
  }
  const Vec3& P(int f, int j) const { return pos[static_cast<size_t>(f) * n + j]; }
};

absl::Status CheckOptions(const PreviewOptions& options) {
  if (options.height < 50 || options.height > 4096)
    return absl::InvalidArgumentError(absl::StrCat("preview height must be in [50, 4096]; was ", options.height));
  if (options.width <= options.height + 50 || options.width > 8192)
    return absl::InvalidArgumentError(
        absl::StrCat("preview width must exceed the height by 50 and be at most 8192; was ", options.width));
  if (options.figures < 1 || options.figures > 64)
    return absl::InvalidArgumentError(absl::StrCat("preview figures must be in [1, 64]; was ", options.figures));
  return absl::OkStatus();
}

// `figures` evenly spaced frames (at most every frame), first and last included.
std::vector<int> SampleFrames(int figures, int frames) {
  const int k = std::min(figures, frames);
  std::vector<int> sample(k);
  for (int i = 0; i < k; ++i)
    sample[i] = k == 1 ? 0 : static_cast<int>(std::lround(static_cast<double>(i) * (frames - 1) / (k - 1)));
  return sample;
}

// Side-view axis (unit, horizontal): the overall travel direction; for a walk in place, the
// initial heading.
Vec3 SideViewAxis(const PoseView& v) {
  Vec3 dir = v.P(v.frames - 1, v.root) - v.P(0, v.root);
  dir.y = 0;
  if (dir.Norm() < 1.0) {
    absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(v.sk);
    const double yaw = spec.ok() ? HeadingYaw(v.P(0, spec->left_hip), v.P(0, spec->right_hip)) : 0.0;
    dir = {std::sin(yaw), 0, std::cos(yaw)};
  }
  return dir * (1.0 / dir.Norm());
}

// The joints the contact channels belong to; -1 each when the motion has no contacts.
std::array<int, 4> ContactJoints(const ClientMotion& motion) {
  std::array<int, 4> contact_joints{-1, -1, -1, -1};
  if (absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(motion.clip.skeleton);
      spec.ok() && !motion.contacts.empty())
    contact_joints = spec->contact_joints;
  return contact_joints;
}

// Where the filmstrip's figures go: one panel per sampled frame, one scale and ground line.
struct Filmstrip {
  std::vector<int> sample;
  Vec3 dir;
  double panel_w = 0, scale = 0, ground_y = 0;  // ground_y: image y of height 0
};

Filmstrip LayOutFilmstrip(const PoseView& v, const PreviewOptions& options) {
  Filmstrip s;
  s.sample = SampleFrames(options.figures, v.frames);
  s.dir = SideViewAxis(v);
  // Shared scale over the sampled frames.
  double ymin = 0, ymax = 1, dxmax = 1;
  for (int f : s.sample)
    for (int j = 0; j < v.n; ++j) {
      if (!v.body[j]) continue;
      const Vec3 d = v.P(f, j) - v.P(f, v.root);
      ymin = std::min(ymin, v.P(f, j).y);
      ymax = std::max(ymax, v.P(f, j).y);
      dxmax = std::max(dxmax, std::abs(d.Dot(s.dir)));
    }
  const double W = options.width, H = options.height;
  const double top = 28, bottom = 14;
  s.panel_w = (W - H) / static_cast<int>(s.sample.size());
  s.scale = std::min((H - top - bottom) / (ymax - ymin), (s.panel_w - 12) / (2 * dxmax));
  s.ground_y = H - bottom + ymin * s.scale;
  return s;
}

// Panel i's separator (left of every panel but the first) and ground line.
void DrawPanelFrame(cairo_t* cr, const Filmstrip& s, int i, double H) {
  cairo_set_source_rgb(cr, 0.88, 0.88, 0.88);
  cairo_set_line_width(cr, 1);
  if (i > 0) {
    cairo_move_to(cr, s.panel_w * i, 0);
    cairo_line_to(cr, s.panel_w * i, H);
    cairo_stroke(cr);
  }
  cairo_set_source_rgb(cr, 0.6, 0.6, 0.6);
  cairo_move_to(cr, s.panel_w * i + 4, s.ground_y);
  cairo_line_to(cr, s.panel_w * (i + 1) - 4, s.ground_y);
  cairo_stroke(cr);
}

// The stick figure of sampled frame i in its panel: bones, head marker, contact dots, label.
void DrawFigure(cairo_t* cr, const PoseView& v, const Filmstrip& s, const std::array<int, 4>& contact_joints,
                const std::vector<float>& contacts, int i) {
  const int f = s.sample[i];
  const double cx = s.panel_w * (i + 0.5);
  auto X = [&](const Vec3& p) { return cx + (p - v.P(f, v.root)).Dot(s.dir) * s.scale; };
  auto Y = [&](const Vec3& p) { return s.ground_y - p.y * s.scale; };
  // Bones: far (right) side first so the near side draws over it.
  cairo_set_line_width(cr, std::max(1.5, s.scale * 2.5));
  for (const Rgb* side : {&kRight, &kCentre, &kLeft}) {
    for (int j = 0; j < v.n; ++j) {
      const int p = v.sk.joints[j].parent;
      if (p < 0 || !v.body[j] || !v.body[p]) continue;
      const Rgb c = SideColor(v.sk.joints[j].name);
      if (c.r != side->r || c.b != side->b) continue;
      SetColor(cr, c);
      cairo_move_to(cr, X(v.P(f, p)), Y(v.P(f, p)));
      cairo_line_to(cr, X(v.P(f, j)), Y(v.P(f, j)));
      cairo_stroke(cr);
    }
  }
  const int head = v.sk.Find("Head");
  if (head >= 0 && v.body[head]) {
    SetColor(cr, kCentre);
    cairo_arc(cr, X(v.P(f, head)), Y(v.P(f, head)), std::max(3.0, s.scale * 9), 0, 2 * M_PI);
    cairo_stroke(cr);
  }
  for (int c = 0; c < 4; ++c) {
    const int j = contact_joints[c];
    if (j < 0 || contacts[static_cast<size_t>(f) * 4 + c] <= 0.5f) continue;
    SetColor(cr, kContact);
    cairo_arc(cr, X(v.P(f, j)), Y(v.P(f, j)), std::max(3.0, s.scale * 4), 0, 2 * M_PI);
    cairo_fill(cr);
  }
  cairo_set_source_rgb(cr, 0.1, 0.1, 0.1);
  Text(cr, s.panel_w * i + 6, 16, absl::StrFormat("f %d  %.2fs", f, f * v.m.frame_time));
}

// The top view's mapping: the root path's bounding box centred in the H x H square at x0.
struct TopView {
  double x0 = 0, H = 0, ts = 0, mx = 0, mz = 0;
  double X(const Vec3& p) const { return x0 + H / 2 + (p.x - mx) * ts; }
  double Y(const Vec3& p) const { return H / 2 + (p.z - mz) * ts; }
};

constexpr double kTopMargin = 30;

TopView LayOutTopView(const PoseView& v, double x0, double H) {
  double minx = 1e300, maxx = -1e300, minz = 1e300, maxz = -1e300;
  for (int f = 0; f < v.frames; ++f) {
    minx = std::min(minx, v.P(f, v.root).x);
    maxx = std::max(maxx, v.P(f, v.root).x);
    minz = std::min(minz, v.P(f, v.root).z);
    maxz = std::max(maxz, v.P(f, v.root).z);
  }
  const double span = std::max({maxx - minx, maxz - minz, 50.0});
  return TopView{x0, H, (H - 2 * kTopMargin) / span, 0.5 * (minx + maxx), 0.5 * (minz + maxz)};
}

// Background, the path, a tick per filmstrip frame, and start (green) / end (red) markers.
void DrawRootPath(cairo_t* cr, const PoseView& v, const std::vector<int>& sample, const TopView& t) {
  cairo_set_source_rgb(cr, 0.97, 0.97, 0.97);
  cairo_rectangle(cr, t.x0, 0, t.H, t.H);
  cairo_fill(cr);
  cairo_set_source_rgb(cr, 0.75, 0.75, 0.75);
  cairo_set_line_width(cr, 1);
  cairo_move_to(cr, t.x0 + 0.5, 0);
  cairo_line_to(cr, t.x0 + 0.5, t.H);
  cairo_stroke(cr);
  cairo_set_source_rgb(cr, 0.25, 0.25, 0.25);
  cairo_set_line_width(cr, 2);
  cairo_move_to(cr, t.X(v.P(0, v.root)), t.Y(v.P(0, v.root)));
  for (int f = 1; f < v.frames; ++f) cairo_line_to(cr, t.X(v.P(f, v.root)), t.Y(v.P(f, v.root)));
  cairo_stroke(cr);
  for (int f : sample) {
    cairo_arc(cr, t.X(v.P(f, v.root)), t.Y(v.P(f, v.root)), 2.5, 0, 2 * M_PI);
    cairo_fill(cr);
  }
  cairo_set_source_rgb(cr, 0.1, 0.65, 0.2);
  cairo_arc(cr, t.X(v.P(0, v.root)), t.Y(v.P(0, v.root)), 5, 0, 2 * M_PI);
  cairo_fill(cr);
  cairo_set_source_rgb(cr, 0.85, 0.15, 0.1);
  cairo_arc(cr, t.X(v.P(v.frames - 1, v.root)), t.Y(v.P(v.frames - 1, v.root)), 5, 0, 2 * M_PI);
  cairo_fill(cr);
}

// A 1 m scale bar when it fits, else 10 cm, and the panel's title.
void DrawTopViewLabels(cairo_t* cr, const PoseView& v, const TopView& t) {
  const double bar_cm = 100 * t.ts <= t.H - 2 * kTopMargin ? 100 : 10;
  cairo_set_source_rgb(cr, 0.1, 0.1, 0.1);
  cairo_move_to(cr, t.x0 + kTopMargin, t.H - 12);
  cairo_line_to(cr, t.x0 + kTopMargin + bar_cm * t.ts, t.H - 12);
  cairo_stroke(cr);
  Text(cr, t.x0 + kTopMargin + bar_cm * t.ts + 6, t.H - 8, bar_cm == 100 ? "1 m" : "10 cm");
  Text(cr, t.x0 + 8, 16,
       absl::StrFormat("root path, top view (%d frames, %.1fs)", v.frames, v.frames * v.m.frame_time));
}

}  // namespace

absl::Status RenderPreviewPng(const ClientMotion& motion, const std::string& path, const PreviewOptions& options) {
  if (absl::Status s = CheckOptions(options); !s.ok()) return s;
  const Skeleton& sk = motion.clip.skeleton;
  const Motion& m = motion.clip.motion;
  if (m.num_frames < 1 || sk.NumJoints() < 1) return absl::InvalidArgumentError("cannot preview an empty motion");

  const PoseView v(sk, m);
  const Filmstrip strip = LayOutFilmstrip(v, options);
  const std::array<int, 4> contact_joints = ContactJoints(motion);

  std::unique_ptr<cairo_surface_t, decltype(&cairo_surface_destroy)> surface(
      cairo_image_surface_create(CAIRO_FORMAT_ARGB32, options.width, options.height), &cairo_surface_destroy);
  std::unique_ptr<cairo_t, decltype(&cairo_destroy)> ctx(cairo_create(surface.get()), &cairo_destroy);
  cairo_t* cr = ctx.get();
  if (cairo_status(cr) != CAIRO_STATUS_SUCCESS)
    return absl::InternalError(absl::StrCat("cairo: ", cairo_status_to_string(cairo_status(cr))));

  cairo_set_source_rgb(cr, 1, 1, 1);
  cairo_paint(cr);
  cairo_select_font_face(cr, "sans-serif", CAIRO_FONT_SLANT_NORMAL, CAIRO_FONT_WEIGHT_NORMAL);
  cairo_set_font_size(cr, 11);
  cairo_set_line_cap(cr, CAIRO_LINE_CAP_ROUND);
  const double W = options.width, H = options.height;
  for (int i = 0; i < static_cast<int>(strip.sample.size()); ++i) {
    DrawPanelFrame(cr, strip, i, H);
    DrawFigure(cr, v, strip, contact_joints, motion.contacts, i);
  }
  const TopView top = LayOutTopView(v, W - H, H);
  DrawRootPath(cr, v, strip.sample, top);
  DrawTopViewLabels(cr, v, top);

  cairo_surface_flush(surface.get());
  std::string png;
  const cairo_status_t st = cairo_surface_write_to_png_stream(surface.get(), &AppendToString, &png);
  if (st != CAIRO_STATUS_SUCCESS) return absl::InternalError(absl::StrCat("cairo: ", cairo_status_to_string(st)));
  return WriteTextFile(path, png);
}

}  // namespace walkgen
