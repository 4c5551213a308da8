#include "formats/viewer.h"

#include <cairo.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <regex>

#include "gtest/gtest.h"
#include "motion/features.h"
#include "tests/formats/browser.h"
#include "tests/testing/motions.h"
#include "tests/testing/skeletons.h"
#include "tests/testing/test_util.h"

namespace walkgen::formats {
namespace {

ViewerWalk Walk(const std::string& name, int frames, bool contacts = true) {
  ViewerWalk w;
  w.name = name;
  w.clip.skeleton = testing::SyntheticSkeleton();
  w.clip.motion = testing::CurvedWalk(w.clip.skeleton, frames);
  if (contacts) {
    // Alternating feet, so the markers change as the walk plays.
    for (int f = 0; f < frames; ++f) {
      const bool left = (f / 15) % 2 == 0;
      w.contacts.insert(w.contacts.end(), {left ? 1.f : 0.f, left ? 1.f : 0.f, left ? 0.f : 1.f, left ? 0.f : 1.f});
    }
  }
  return w;
}

std::string DataJson(const std::string& html) {
  const std::string open = "<script type=\"application/json\" id=\"walkgen-data\">";
  const size_t a = html.find(open);
  const size_t b = html.find("</script>", a);
  return a == std::string::npos ? "" : html.substr(a + open.size(), b - a - open.size());
}

TEST(ViewerHtml, SelfContained) {
  absl::StatusOr<std::string> html = ViewerHtml({Walk("a.bvh", 30), Walk("b.json", 20, false)});
  ASSERT_OK(html);
  EXPECT_EQ(EmbeddedThreeRevision(), "111");
  EXPECT_NE(html->find("REVISION=\"111\""), std::string::npos);  // three.js itself
  EXPECT_NE(html->find("OrbitControls"), std::string::npos);
  EXPECT_NE(html->find("MIT License"), std::string::npos);  // its licence, credited
  // Nothing is fetched: no script src, no http(s) resource other than the credit link.
  EXPECT_EQ(html->find("<script src"), std::string::npos);
  EXPECT_EQ(html->find("@DATA@"), std::string::npos);
  const std::string data = DataJson(*html);
  EXPECT_NE(data.find("\"name\":\"a.bvh\""), std::string::npos);
  EXPECT_NE(data.find("\"frames\":30"), std::string::npos);
  EXPECT_NE(data.find("\"contacts\":null"), std::string::npos);  // b has none
}

TEST(ViewerHtml, NamesCannotCloseTheScript) {
  absl::StatusOr<std::string> html = ViewerHtml({Walk("</script><b>x", 5)});
  ASSERT_OK(html);
  const std::string data = DataJson(*html);
  EXPECT_EQ(data.find('<'), std::string::npos);
  EXPECT_NE(data.find("\\u003c/script\\u003e"), std::string::npos);
  ViewerOptions options;
  options.title = "<x> & y";
  EXPECT_NE(ViewerHtml({Walk("a", 2)}, options)->find("<title>&lt;x&gt; &amp; y</title>"), std::string::npos);
}

TEST(ViewerHtml, RefusesWhatItCannotShow) {
  EXPECT_STATUS(ViewerHtml({}), absl::StatusCode::kInvalidArgument, "no walks");
  ViewerWalk empty = Walk("empty.bvh", 3);
  empty.clip.motion.Resize(0, empty.clip.skeleton.NumJoints());
  empty.contacts.clear();
  EXPECT_STATUS(ViewerHtml({empty}), absl::StatusCode::kInvalidArgument, "empty.bvh: the clip has no frames");
  ViewerWalk nan = Walk("nan.bvh", 3);
  nan.clip.motion.T(1, 1).x = NAN;
  EXPECT_STATUS(ViewerHtml({nan}), absl::StatusCode::kInvalidArgument, "nan.bvh: frame 1");
  ViewerWalk bad = Walk("c.json", 3);
  bad.contacts.pop_back();
  EXPECT_STATUS(ViewerHtml({bad}), absl::StatusCode::kInvalidArgument, "c.json: 11 contact values for 3 frames");
  ViewerWalk inf = Walk("d.json", 3);
  inf.contacts[0] = INFINITY;
  EXPECT_STATUS(ViewerHtml({inf}), absl::StatusCode::kInvalidArgument, "non-finite foot contact");
}

// --- In a real browser -------------------------------------------------------------------

struct Image {
  int width = 0, height = 0;
  std::vector<uint32_t> argb;
};

Image LoadPng(const std::string& path) {
  Image img;
  cairo_surface_t* s = cairo_image_surface_create_from_png(path.c_str());
  if (cairo_surface_status(s) == CAIRO_STATUS_SUCCESS) {
    cairo_surface_flush(s);
    img.width = cairo_image_surface_get_width(s);
    img.height = cairo_image_surface_get_height(s);
    const int stride = cairo_image_surface_get_stride(s);
    const unsigned char* data = cairo_image_surface_get_data(s);
    for (int y = 0; y < img.height; ++y)
      for (int x = 0; x < img.width; ++x) img.argb.push_back(reinterpret_cast<const uint32_t*>(data + y * stride)[x]);
  }
  cairo_surface_destroy(s);
  return img;
}

// Pixels of the figure's limb colours (blue left, red right; shaded by the lights), in the
// canvas above the control bar. Nothing else on the page is that blue or that red: the
// background and grid are grey, the path green, the contact markers orange.
int FigurePixels(const Image& img) {
  int n = 0;
  for (int y = 60; y < img.height - 60; ++y) {
    for (int x = 0; x < img.width; ++x) {
      const uint32_t p = img.argb[static_cast<size_t>(y) * img.width + x];
      const int r = (p >> 16) & 255, g = (p >> 8) & 255, b = p & 255;
      const bool blue = b > 120 && b > r + 60 && b > g + 30;
      const bool red = r > 120 && r > g + 70 && r > b + 70 && g < 110;
      n += blue || red;
    }
  }
  return n;
}

int DifferentPixels(const Image& a, const Image& b) {
  if (a.width != b.width || a.height != b.height) return -1;
  int n = 0;
  for (int y = 60; y < a.height - 60; ++y) {
    for (int x = 0; x < a.width; ++x) {
      const size_t i = static_cast<size_t>(y) * a.width + x;
      int d = 0;
      for (int shift : {0, 8, 16}) d += std::abs(static_cast<int>((a.argb[i] >> shift) & 255) - static_cast<int>((b.argb[i] >> shift) & 255));
      n += d > 60;
    }
  }
  return n;
}

class ViewerInBrowser : public ::testing::Test {
 protected:
  void SetUp() override {
    chromium_ = testing::FindChromium();
    if (chromium_.empty())
      GTEST_SKIP() << "no Chromium found (apt-get install chromium, or set WALKGEN_CHROMIUM); browser test skipped";
    dir_ = std::filesystem::path(::testing::TempDir()) / ("viewer_" + std::string(::testing::UnitTest::GetInstance()->current_test_info()->name()));
    std::filesystem::remove_all(dir_);
    std::filesystem::create_directories(dir_);
    absl::StatusOr<std::string> html = ViewerHtml({Walk("first.bvh", 90), Walk("second.json", 60, false)});
    ASSERT_OK(html);
    page_ = (dir_ / "walks.html").string();
    std::ofstream(page_) << *html;
  }
  std::string Url(const std::string& query) const { return "file://" + page_ + query; }
  Image Screenshot(const std::string& query, const std::string& name, int budget_ms = 1500) {
    const std::string png = (dir_ / name).string();
    const testing::BrowserRun run = testing::RunChromium(chromium_, "--screenshot=" + png, Url(query),
                                                         (dir_ / ("profile-" + name)).string(), budget_ms);
    EXPECT_EQ(run.status, 0) << "chromium failed on " << Url(query);
    return LoadPng(png);
  }

  std::string chromium_;
  std::filesystem::path dir_;
  std::string page_;
};

TEST_F(ViewerInBrowser, RunsWithoutErrors) {
  const testing::BrowserRun run = testing::RunChromium(chromium_, "--dump-dom", Url("?frame=10"), (dir_ / "profile").string());
  ASSERT_EQ(run.status, 0);
  std::smatch m;
  ASSERT_TRUE(std::regex_search(run.out, m, std::regex("<body[^>]*>"))) << run.out.substr(0, 500);
  const std::string body = m.str();
  EXPECT_NE(body.find("data-ready=\"1\""), std::string::npos) << body;  // drew a frame
  EXPECT_NE(body.find("data-errors=\"\""), std::string::npos) << body;  // and saw no error
  EXPECT_NE(body.find("data-frame=\"10\""), std::string::npos) << body;
}

TEST_F(ViewerInBrowser, DrawsTheFiguresAndTimeMovesThem) {
  const Image start = Screenshot("?frame=0", "start.png");
  const Image later = Screenshot("?frame=45", "later.png");
  ASSERT_GT(start.width, 0);
  EXPECT_EQ(start.width, 800);
  EXPECT_GT(FigurePixels(start), 300) << "no figure-coloured pixels in " << (dir_ / "start.png");
  EXPECT_GT(FigurePixels(later), 300);
  EXPECT_GT(DifferentPixels(start, later), 300) << "frame 45 looks like frame 0";
}

TEST_F(ViewerInBrowser, PlaysOnItsOwn) {
  // Playing from frame 0 for 1.5 s of (virtual) time must leave a different picture from
  // frame 0 held still.
  const Image still = Screenshot("?paused=1", "still.png");
  const Image played = Screenshot("", "played.png", 1500);
  EXPECT_GT(FigurePixels(played), 300);
  EXPECT_GT(DifferentPixels(still, played), 300) << "the page did not advance while playing";
}

}  // namespace
}  // namespace walkgen::formats
