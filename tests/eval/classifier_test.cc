#include "eval/classifier.h"

#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>

#include "gtest/gtest.h"
#include "tests/testing/test_util.h"

namespace walkgen::eval {
namespace {

// A tiny problem: content is the sign of feature 0, style the level of feature 1 (under an
// oscillation with a random phase); the other features are noise.
std::vector<ClipFeatures> SyntheticClips(int per_class, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> noise(0.f, 0.3f);
  std::uniform_int_distribution<int> length(50, 90);
  std::vector<ClipFeatures> clips;
  for (int c = 0; c < 2; ++c)
    for (int s = 0; s < 3; ++s)
      for (int k = 0; k < per_class; ++k) {
        ClipFeatures cf;
        cf.info.content = c;
        cf.info.style = s;
        cf.info.name = "clip" + std::to_string(clips.size());
        Features& f = cf.features;
        f.dim = 6;
        f.num_frames = length(rng);
        f.data.resize(static_cast<size_t>(f.dim) * f.num_frames);
        const double phase = k * 0.7;
        for (int t = 0; t < f.num_frames; ++t) {
          float* row = f.Row(t);
          for (int d = 0; d < f.dim; ++d) row[d] = noise(rng);
          row[0] += c == 0 ? -1.f : 1.f;
          row[1] += static_cast<float>(1.5 * (s - 1) + 0.5 * std::sin(phase + t * 0.3));
        }
        clips.push_back(std::move(cf));
      }
  return clips;
}

ClassifierOptions Quick() {
  ClassifierOptions o;
  o.steps = 80;
  o.batch = 8;
  o.window_min = 30;
  o.window_max = 45;
  o.lr = 3e-3;
  o.log_every = 10;
  return o;
}

std::vector<int> Pool(const std::vector<ClipFeatures>& clips) {
  std::vector<int> pool(clips.size());
  for (size_t i = 0; i < clips.size(); ++i) pool[i] = static_cast<int>(i);
  return pool;
}

TEST(ClassifierTest, LearnsASyntheticProblemAndRoundTrips) {
  const std::vector<ClipFeatures> train = SyntheticClips(6, 1), test = SyntheticClips(4, 2);
  double last_loss = 1e9, first_loss = -1;
  absl::StatusOr<std::unique_ptr<MotionClassifier>> clf =
      MotionClassifier::Train(train, Pool(train), 2, 3, Quick(), [&](int step, double loss) {
        if (first_loss < 0) first_loss = loss;
        last_loss = loss;
      });
  ASSERT_OK(clf);
  EXPECT_LT(last_loss, first_loss);
  std::vector<const Features*> ptrs;
  for (const ClipFeatures& c : test) ptrs.push_back(&c.features);
  absl::StatusOr<std::vector<Classification>> out = (*clf)->Classify(ptrs);
  ASSERT_OK(out);
  ASSERT_EQ(out->size(), test.size());
  int content_ok = 0, style_ok = 0;
  for (size_t i = 0; i < test.size(); ++i) {
    content_ok += (*out)[i].content == test[i].info.content;
    style_ok += (*out)[i].style == test[i].info.style;
    EXPECT_EQ((*out)[i].embedding.size(), static_cast<size_t>(MotionClassifier::kEmbeddingDim));
  }
  EXPECT_GE(content_ok, static_cast<int>(test.size()) * 9 / 10);
  EXPECT_GE(style_ok, static_cast<int>(test.size()) * 8 / 10);

  const std::string path = (std::filesystem::temp_directory_path() / "walkgen_eval_classifier_test.pt").string();
  ASSERT_OK((*clf)->Save(path));
  absl::StatusOr<std::unique_ptr<MotionClassifier>> loaded = MotionClassifier::Load(path);
  ASSERT_OK(loaded);
  EXPECT_EQ((*loaded)->feature_dim(), 6);
  EXPECT_EQ((*loaded)->trained_steps(), 80);
  absl::StatusOr<std::vector<Classification>> again = (*loaded)->Classify(ptrs);
  ASSERT_OK(again);
  for (size_t i = 0; i < test.size(); ++i) {
    EXPECT_EQ((*again)[i].style, (*out)[i].style);
    for (int k = 0; k < MotionClassifier::kEmbeddingDim; ++k)
      EXPECT_NEAR((*again)[i].embedding[k], (*out)[i].embedding[k], 1e-5);
  }
  std::filesystem::remove(path);
}

TEST(ClassifierTest, TrainingIsDeterministic) {
  const std::vector<ClipFeatures> train = SyntheticClips(2, 3);
  ClassifierOptions o = Quick();
  o.steps = 5;
  auto a = MotionClassifier::Train(train, Pool(train), 2, 3, o);
  auto b = MotionClassifier::Train(train, Pool(train), 2, 3, o);
  ASSERT_OK(a);
  ASSERT_OK(b);
  std::vector<const Features*> ptrs = {&train[0].features, &train[5].features};
  auto ea = (*a)->Classify(ptrs), eb = (*b)->Classify(ptrs);
  ASSERT_OK(ea);
  ASSERT_OK(eb);
  for (size_t i = 0; i < ptrs.size(); ++i)
    for (int k = 0; k < MotionClassifier::kEmbeddingDim; ++k)
      EXPECT_FLOAT_EQ((*ea)[i].embedding[k], (*eb)[i].embedding[k]);
}

TEST(ClassifierTest, PaddingDoesNotChangeTheResult) {
  // A short motion classified alone and next to a long one (so it is padded) gives the same
  // embedding: masked convolutions and pooling ignore padding.
  const std::vector<ClipFeatures> train = SyntheticClips(2, 4);
  ClassifierOptions o = Quick();
  o.steps = 3;
  auto clf = MotionClassifier::Train(train, Pool(train), 2, 3, o);
  ASSERT_OK(clf);
  Features shorter = train[0].features;
  shorter.num_frames = 20;
  shorter.data.resize(20 * shorter.dim);
  auto alone = (*clf)->Classify({&shorter});
  auto padded = (*clf)->Classify({&train[1].features, &shorter});
  ASSERT_OK(alone);
  ASSERT_OK(padded);
  for (int k = 0; k < MotionClassifier::kEmbeddingDim; ++k)
    EXPECT_NEAR((*alone)[0].embedding[k], (*padded)[1].embedding[k], 1e-4);
}

TEST(ClassifierTest, TrainsOnTheCallersLabels) {
  // Labels of the caller's own, not the clips' ClipInfo ones: the style head learns the
  // reversed style order, and a cached key comes back from the file.
  const std::vector<ClipFeatures> train = SyntheticClips(6, 1), test = SyntheticClips(4, 2);
  const std::vector<int> pool = Pool(train);
  MotionClassifier::Labels labels;
  for (int i : pool) {
    labels.content.push_back(train[i].info.content);
    labels.style.push_back(2 - train[i].info.style);
  }
  auto clf = MotionClassifier::Train(train, pool, labels, 2, 3, Quick());
  ASSERT_OK(clf);
  std::vector<const Features*> ptrs;
  for (const ClipFeatures& c : test) ptrs.push_back(&c.features);
  auto out = (*clf)->Classify(ptrs);
  ASSERT_OK(out);
  int reversed = 0;
  for (size_t i = 0; i < test.size(); ++i) reversed += (*out)[i].style == 2 - test[i].info.style;
  EXPECT_GE(reversed, static_cast<int>(test.size()) * 8 / 10);

  const std::string path = (std::filesystem::temp_directory_path() / "walkgen_eval_classifier_key_test.pt").string();
  ASSERT_OK((*clf)->Save(path, "dataset-1 fold 2/5; clips a b c"));
  auto loaded = MotionClassifier::Load(path);
  ASSERT_OK(loaded);
  EXPECT_EQ((*loaded)->key(), "dataset-1 fold 2/5; clips a b c");
  ASSERT_OK((*clf)->Save(path));
  loaded = MotionClassifier::Load(path);
  ASSERT_OK(loaded);
  EXPECT_EQ((*loaded)->key(), "");
  std::filesystem::remove(path);

  MotionClassifier::Labels short_labels = labels;
  short_labels.style.pop_back();
  EXPECT_STATUS(MotionClassifier::Train(train, pool, short_labels, 2, 3, Quick()), absl::StatusCode::kInvalidArgument,
                "one content and one style label per pool clip");
  // The same clip twice with two labels.
  MotionClassifier::Labels twice{{train[0].info.content, train[0].info.content}, {0, 1}};
  EXPECT_STATUS(MotionClassifier::Train(train, {0, 0}, twice, 2, 3, Quick()), absl::StatusCode::kInvalidArgument,
                "two labels");
}

TEST(ClassifierTest, BadInput) {
  const std::vector<ClipFeatures> train = SyntheticClips(1, 5);
  EXPECT_STATUS(MotionClassifier::Train(train, {}, 2, 3, Quick()), absl::StatusCode::kInvalidArgument, "no training");
  EXPECT_STATUS(MotionClassifier::Train(train, Pool(train), 2, 2, Quick()), absl::StatusCode::kInvalidArgument,
                "labels out of range");
  ClassifierOptions bad = Quick();
  bad.window_max = 10;
  EXPECT_STATUS(MotionClassifier::Train(train, Pool(train), 2, 3, bad), absl::StatusCode::kInvalidArgument,
                "window_min");
  ClassifierOptions o = Quick();
  o.steps = 1;
  auto clf = MotionClassifier::Train(train, Pool(train), 2, 3, o);
  ASSERT_OK(clf);
  Features wrong;
  wrong.dim = 5;
  wrong.num_frames = 10;
  wrong.data.assign(50, 0.f);
  EXPECT_STATUS((*clf)->Classify({&wrong}), absl::StatusCode::kInvalidArgument, "dimension 5");

  EXPECT_STATUS(MotionClassifier::Load("/nonexistent/classifier.pt"), absl::StatusCode::kNotFound, "does not exist");
  const std::string junk = (std::filesystem::temp_directory_path() / "walkgen_eval_junk_classifier.pt").string();
  {
    std::ofstream f(junk);
    f << "not a classifier";
  }
  EXPECT_STATUS(MotionClassifier::Load(junk), absl::StatusCode::kInvalidArgument, "corrupt");
  std::filesystem::remove(junk);
}

}  // namespace
}  // namespace walkgen::eval
