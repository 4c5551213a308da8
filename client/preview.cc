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

}  // namespace

absl::Status RenderPreviewPng(const ClientMotion& motion, const std::string& path, const PreviewOptions& options) {
  if (options.height < 50 || options.height > 4096)
    return absl::InvalidArgumentError(absl::StrCat("preview height must be in [50, 4096]; was ", options.height));
  if (options.width <= options.height + 50 || options.width > 8192)
    return absl::InvalidArgumentError(
        absl::StrCat("preview width must exceed the height by 50 and be at most 8192; was ", options.width));
  if (options.figures < 1 || options.figures > 64)
    return absl::InvalidArgumentError(absl::StrCat("preview figures must be in [1, 64]; was ", options.figures));
  const Skeleton& sk = motion.clip.skeleton;
  const Motion& m = motion.clip.motion;
  if (m.num_frames < 1 || sk.NumJoints() < 1) return absl::InvalidArgumentError("cannot preview an empty motion");

  const int n = sk.NumJoints();
  const int frames = m.num_frames;
  const int root = RootJoint(sk);
  const std::vector<Vec3> pos = JointPositions(sk, m);
  auto P = [&](int f, int j) -> const Vec3& { return pos[static_cast<size_t>(f) * n + j]; };

  // Sampled frames, first and last included.
  const int k = std::min(options.figures, frames);
  std::vector<int> sample(k);
  for (int i = 0; i < k; ++i)
    sample[i] = k == 1 ? 0 : static_cast<int>(std::lround(static_cast<double>(i) * (frames - 1) / (k - 1)));

  // Side-view axis: the overall travel direction; for a walk in place, the initial heading.
  Vec3 dir = P(frames - 1, root) - P(0, root);
  dir.y = 0;
  if (dir.Norm() < 1.0) {
    absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk);
    const double yaw = spec.ok() ? HeadingYaw(P(0, spec->left_hip), P(0, spec->right_hip)) : 0.0;
    dir = {std::sin(yaw), 0, std::cos(yaw)};
  }
  dir = dir * (1.0 / dir.Norm());
  std::array<int, 4> contact_joints{-1, -1, -1, -1};
  if (absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(sk); spec.ok() && !motion.contacts.empty())
    contact_joints = spec->contact_joints;

  // Only the root and its descendants carry geometry (the dataset's joint_Root sits at the
  // origin and would draw a long bone to the hips).
  std::vector<bool> body(n);
  for (int j = 0; j < n; ++j) body[j] = sk.IsAncestor(root, j);

  // Shared scale over the sampled frames.
  double ymin = 0, ymax = 1, dxmax = 1;
  for (int f : sample)
    for (int j = 0; j < n; ++j) {
      if (!body[j]) continue;
      const Vec3 d = P(f, j) - P(f, root);
      ymin = std::min(ymin, P(f, j).y);
      ymax = std::max(ymax, P(f, j).y);
      dxmax = std::max(dxmax, std::abs(d.Dot(dir)));
    }

  const double W = options.width, H = options.height;
  const double strip_w = W - H;
  const double panel_w = strip_w / k;
  const double top = 28, bottom = 14;
  const double scale = std::min((H - top - bottom) / (ymax - ymin), (panel_w - 12) / (2 * dxmax));
  const double ground_y = H - bottom + ymin * scale;  // image y of height 0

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

  for (int i = 0; i < k; ++i) {
    const int f = sample[i];
    const double cx = panel_w * (i + 0.5);
    auto X = [&](const Vec3& p) { return cx + (p - P(f, root)).Dot(dir) * scale; };
    auto Y = [&](const Vec3& p) { return ground_y - p.y * scale; };
    // Panel separator and ground.
    cairo_set_source_rgb(cr, 0.88, 0.88, 0.88);
    cairo_set_line_width(cr, 1);
    if (i > 0) {
      cairo_move_to(cr, panel_w * i, 0);
      cairo_line_to(cr, panel_w * i, H);
      cairo_stroke(cr);
    }
    cairo_set_source_rgb(cr, 0.6, 0.6, 0.6);
    cairo_move_to(cr, panel_w * i + 4, ground_y);
    cairo_line_to(cr, panel_w * (i + 1) - 4, ground_y);
    cairo_stroke(cr);
    // Bones: far (right) side first so the near side draws over it.
    cairo_set_line_width(cr, std::max(1.5, scale * 2.5));
    for (const Rgb* side : {&kRight, &kCentre, &kLeft}) {
      for (int j = 0; j < n; ++j) {
        const int p = sk.joints[j].parent;
        if (p < 0 || !body[j] || !body[p]) continue;
        const Rgb c = SideColor(sk.joints[j].name);
        if (c.r != side->r || c.b != side->b) continue;
        SetColor(cr, c);
        cairo_move_to(cr, X(P(f, p)), Y(P(f, p)));
        cairo_line_to(cr, X(P(f, j)), Y(P(f, j)));
        cairo_stroke(cr);
      }
    }
    // Head marker and contacts.
    const int head = sk.Find("Head");
    if (head >= 0 && body[head]) {
      SetColor(cr, kCentre);
      cairo_arc(cr, X(P(f, head)), Y(P(f, head)), std::max(3.0, scale * 9), 0, 2 * M_PI);
      cairo_stroke(cr);
    }
    for (int c = 0; c < 4; ++c) {
      const int j = contact_joints[c];
      if (j < 0 || motion.contacts[static_cast<size_t>(f) * 4 + c] <= 0.5f) continue;
      SetColor(cr, kContact);
      cairo_arc(cr, X(P(f, j)), Y(P(f, j)), std::max(3.0, scale * 4), 0, 2 * M_PI);
      cairo_fill(cr);
    }
    cairo_set_source_rgb(cr, 0.1, 0.1, 0.1);
    Text(cr, panel_w * i + 6, 16, absl::StrFormat("f %d  %.2fs", f, f * m.frame_time));
  }

  // Top view of the root path.
  const double x0 = strip_w, margin = 30;
  double minx = 1e300, maxx = -1e300, minz = 1e300, maxz = -1e300;
  for (int f = 0; f < frames; ++f) {
    minx = std::min(minx, P(f, root).x);
    maxx = std::max(maxx, P(f, root).x);
    minz = std::min(minz, P(f, root).z);
    maxz = std::max(maxz, P(f, root).z);
  }
  const double span = std::max({maxx - minx, maxz - minz, 50.0});
  const double ts = (H - 2 * margin) / span;
  const double mx = 0.5 * (minx + maxx), mz = 0.5 * (minz + maxz);
  auto TX = [&](const Vec3& p) { return x0 + H / 2 + (p.x - mx) * ts; };
  auto TY = [&](const Vec3& p) { return H / 2 + (p.z - mz) * ts; };
  cairo_set_source_rgb(cr, 0.97, 0.97, 0.97);
  cairo_rectangle(cr, x0, 0, H, H);
  cairo_fill(cr);
  cairo_set_source_rgb(cr, 0.75, 0.75, 0.75);
  cairo_set_line_width(cr, 1);
  cairo_move_to(cr, x0 + 0.5, 0);
  cairo_line_to(cr, x0 + 0.5, H);
  cairo_stroke(cr);
  cairo_set_source_rgb(cr, 0.25, 0.25, 0.25);
  cairo_set_line_width(cr, 2);
  cairo_move_to(cr, TX(P(0, root)), TY(P(0, root)));
  for (int f = 1; f < frames; ++f) cairo_line_to(cr, TX(P(f, root)), TY(P(f, root)));
  cairo_stroke(cr);
  for (int f : sample) {
    cairo_arc(cr, TX(P(f, root)), TY(P(f, root)), 2.5, 0, 2 * M_PI);
    cairo_fill(cr);
  }
  cairo_set_source_rgb(cr, 0.1, 0.65, 0.2);
  cairo_arc(cr, TX(P(0, root)), TY(P(0, root)), 5, 0, 2 * M_PI);
  cairo_fill(cr);
  cairo_set_source_rgb(cr, 0.85, 0.15, 0.1);
  cairo_arc(cr, TX(P(frames - 1, root)), TY(P(frames - 1, root)), 5, 0, 2 * M_PI);
  cairo_fill(cr);
  // A 1 m scale bar when it fits, else 10 cm.
  const double bar_cm = 100 * ts <= H - 2 * margin ? 100 : 10;
  cairo_set_source_rgb(cr, 0.1, 0.1, 0.1);
  cairo_move_to(cr, x0 + margin, H - 12);
  cairo_line_to(cr, x0 + margin + bar_cm * ts, H - 12);
  cairo_stroke(cr);
  Text(cr, x0 + margin + bar_cm * ts + 6, H - 8, bar_cm == 100 ? "1 m" : "10 cm");
  Text(cr, x0 + 8, 16, absl::StrFormat("root path, top view (%d frames, %.1fs)", frames, frames * m.frame_time));

  cairo_surface_flush(surface.get());
  std::string png;
  const cairo_status_t st = cairo_surface_write_to_png_stream(surface.get(), &AppendToString, &png);
  if (st != CAIRO_STATUS_SUCCESS) return absl::InternalError(absl::StrCat("cairo: ", cairo_status_to_string(st)));
  return WriteTextFile(path, png);
}

}  // namespace walkgen
