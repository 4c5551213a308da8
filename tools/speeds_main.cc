// walkgen-speeds: measures how fast each (content, style) pair walks in the training clips
// and stores it in a model file, where the server reads it to give a path request without a
// length "a speed that suits the style". Thin: the model and dataset libraries do the work.
#include <cstdio>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/strings/str_format.h"
#include "base/flags.h"
#include "diffusion/motion_model.h"
#include "motion/dataset.h"

ABSL_FLAG(std::string, model, "models/walkgen.pt", "model file to read");
ABSL_FLAG(std::string, out, "", "where to write the model with its walk speeds (default: --model, in place)");
ABSL_FLAG(std::string, data, walkgen::kDefaultDataDir, "Bandai-Namco data folder");

int main(int argc, char** argv) {
  walkgen::InitFlagsUsage("walkgen-speeds [--model models/walkgen.pt] [--data DIR] [--out FILE]");
  absl::ParseCommandLine(argc, argv);
  const std::string model_path = absl::GetFlag(FLAGS_model);
  const std::string out = absl::GetFlag(FLAGS_out).empty() ? model_path : absl::GetFlag(FLAGS_out);
  absl::StatusOr<std::unique_ptr<walkgen::MotionModel>> model = walkgen::MotionModel::Load(model_path);
  if (!model.ok()) {
    std::fprintf(stderr, "walkgen-speeds: %s\n", std::string(model.status().message()).c_str());
    return 1;
  }
  absl::StatusOr<std::vector<walkgen::ClipInfo>> index = walkgen::IndexDataset(absl::GetFlag(FLAGS_data));
  if (!index.ok()) {
    std::fprintf(stderr, "walkgen-speeds: %s\n", std::string(index.status().message()).c_str());
    return 1;
  }
  std::vector<walkgen::ClipInfo> train;
  for (const walkgen::ClipInfo& c : *index)
    if (c.split == walkgen::Split::kTrain) train.push_back(c);
  absl::StatusOr<walkgen::LoadedDataset> data = walkgen::LoadDataset(train);
  if (!data.ok()) {
    std::fprintf(stderr, "walkgen-speeds: %s\n", std::string(data.status().message()).c_str());
    return 1;
  }
  const walkgen::ModelInfo& info = (*model)->info();
  const int C = static_cast<int>(info.contents.size()), S = static_cast<int>(info.styles.size());
  // Planar root speed (cm/frame), summed per pair, per content and overall.
  std::vector<double> sum(C * S, 0), n(C * S, 0), csum(C, 0), cn(C, 0);
  double all = 0, all_n = 0;
  for (const walkgen::ClipFeatures& clip : data->clips) {
    const int c = clip.info.content, s = clip.info.style;
    if (c < 0 || c >= C || s < 0 || s >= S) continue;
    for (int f = 0; f + 1 < clip.features.num_frames; ++f) {
      const float* row = clip.features.Row(f);
      const double v = std::hypot(row[1], row[2]);
      sum[c * S + s] += v;
      n[c * S + s] += 1;
      csum[c] += v;
      cn[c] += 1;
      all += v;
      all_n += 1;
    }
  }
  if (all_n == 0) {
    std::fprintf(stderr, "walkgen-speeds: no training frames\n");
    return 1;
  }
  // Pairs the data lacks (dataset-1 styles have 4 of the 6 contents): the style's pace
  // elsewhere, scaled by how this content's pace compares with the average.
  std::vector<double> speeds(C * S);
  for (int s = 0; s < S; ++s) {
    double ssum = 0, sn = 0, ratio_sum = 0;
    for (int c = 0; c < C; ++c)
      if (n[c * S + s] > 0) {
        ssum += sum[c * S + s];
        sn += n[c * S + s];
        ratio_sum += (csum[c] / cn[c]) * n[c * S + s];
      }
    for (int c = 0; c < C; ++c) {
      const double content_pace = cn[c] > 0 ? csum[c] / cn[c] : all / all_n;
      double v = all / all_n;
      if (n[c * S + s] > 0) v = sum[c * S + s] / n[c * S + s];
      else if (sn > 0) v = (ssum / sn) * content_pace / (ratio_sum / sn);
      speeds[c * S + s] = v;
    }
  }
  std::printf("cm/s      ");
  for (int c = 0; c < C; ++c) std::printf(" %15s", info.contents[c].c_str());
  std::printf("\n");
  for (int s = 0; s < S; ++s) {
    std::printf("%-14s", info.styles[s].c_str());
    for (int c = 0; c < C; ++c)
      std::printf(" %14.0f%s", speeds[c * S + s] * info.fps, n[c * S + s] > 0 ? " " : "*");
    std::printf("\n");
  }
  std::printf("(* no training clips for the pair: the style's pace scaled by the content's)\n");
  if (absl::Status st = (*model)->SetWalkSpeeds(speeds); !st.ok()) {
    std::fprintf(stderr, "walkgen-speeds: %s\n", std::string(st.message()).c_str());
    return 1;
  }
  if (absl::Status st = (*model)->Save(out); !st.ok()) {
    std::fprintf(stderr, "walkgen-speeds: %s\n", std::string(st.message()).c_str());
    return 1;
  }
  std::printf("wrote %s\n", out.c_str());
  return 0;
}
