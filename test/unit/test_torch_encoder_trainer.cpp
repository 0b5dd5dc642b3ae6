// Stage-1 training on an easy synthetic subject: beats chance by a margin, the loss falls,
// the same seed gives the same metrics, checkpoints round-trip, bad inputs are named.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>

#include "bla_drone/eeg/dataset.h"
#include "bla_drone/eeg/synthetic.h"
#include "bla_drone/encoder/eeg_inception.h"
#include "bla_drone/io/safetensors.h"
#include "bla_drone/train/encoder_trainer.h"

namespace fs = std::filesystem;
using namespace bla::train;

namespace {

// Subject 2 of the synthetic set is a strong responder (CSP+LDA T->E 0.88).
const std::string& data_dir() {
  static const std::string dir = [] {
    const fs::path d = fs::temp_directory_path() / ("bla_trainer_" + std::to_string(::getpid()));
    bla::eeg::SynthFormats formats;
    formats.mat = false;
    bla::eeg::write_synthetic_dataset(d.string(), {2}, 2025, nullptr, formats);
    return d.string();
  }();
  return dir;
}

EncoderTrainResult train_once(const SubjectData& data, const bla::eval::TrialSplit& split, double* first_loss) {
  torch::manual_seed(2025);
  EncoderOptions o;
  o.cnn_channels = 16;
  auto model = make_encoder(EncoderArch::Cnn, o);
  EncoderTrainOptions opt;
  opt.epochs = 4;
  opt.batch = 16;
  opt.progress = false;
  auto r = train_encoder(*model, data, split, opt);
  if (first_loss) *first_loss = r.epochs.front().train_loss;
  return r;
}

TEST(EncoderTrainer, LearnsAnEasySubjectRepeatably) {
  SubjectData data = load_subject(data_dir(), 2);
  ASSERT_EQ(data.windows.sizes(), (std::vector<int64_t>{static_cast<int64_t>(data.trials.size()), 875, 22}));
  EXPECT_GT(data.trials.size(), 500u);  // two sessions of 288, minus rejected trials
  const auto split = bla::eval::split_trials(data.trials, bla::eval::Protocol::Session, 0.1, 0.1, 2025);
  // Band-pass and per-channel scale (fitted on the training trials): on raw microvolts a
  // 4-epoch CNN mostly fits the 1/f background.
  InputOptions inputs;
  inputs.band_low_hz = 8;
  inputs.band_high_hz = 30;
  inputs.standardize = true;
  prepare_inputs(data, split, inputs);
  double first = 0;
  const auto a = train_once(data, split, &first);
  EXPECT_LT(a.epochs.back().train_loss, first) << "training loss did not decrease";
  // Chance is 0.25; a CNN on this subject reaches well above it within 4 epochs.
  EXPECT_GT(a.test_accuracy, 0.40) << "session E accuracy";
  int total = 0;
  for (const auto& row : a.test_confusion)
    for (int v : row) total += v;
  EXPECT_EQ(total, static_cast<int>(split.test.size()));
  const auto b = train_once(data, split, nullptr);
  EXPECT_EQ(a.test_accuracy, b.test_accuracy);
  EXPECT_EQ(a.epochs.back().train_loss, b.epochs.back().train_loss);
  EXPECT_GT(a.windows_per_second, 0);
}

// The default recipe on EEG-Inception (compact): band-pass, Euclidean alignment of each
// session (E on its unlabelled trials), per-channel standardisation, crops, label smoothing,
// cosine schedule. A short fixed run beats chance by a wide margin on session E, and the
// exported folder, run by the inference runtime re-centred on E's raw trials, decides as the
// trainer did.
TEST(EncoderTrainer, EegInceptionRecipeBeatsChanceAndTheRuntimeAgrees) {
  SubjectData data = load_subject(data_dir(), 2, 25);
  const auto split = bla::eval::split_trials(data.trials, bla::eval::Protocol::Session, 0.1, 0.1, 2025);
  InputOptions inputs;
  inputs.band_low_hz = 8;
  inputs.band_high_hz = 30;
  inputs.align = true;
  inputs.standardize = true;
  prepare_inputs(data, split, inputs);
  ASSERT_EQ(data.widened.size(1), 875 + 50);
  // A crop at shift 0 is the prepared window; a shifted one is the same signal moved.
  EXPECT_TRUE(torch::allclose(training_crop(data, 0, 0), data.windows[0]));
  EXPECT_THROW(training_crop(data, 0, 26), std::invalid_argument);
  torch::manual_seed(2025);
  EncoderOptions o;
  o.inception_preset = "compact";
  record_inputs(data, o);
  auto model = make_encoder(EncoderArch::Inception, o);
  EncoderTrainOptions opt;
  opt.epochs = 4;
  opt.crop = 25;
  opt.label_smoothing = 0.1;
  opt.cosine = true;
  opt.progress = false;
  const auto r = train_encoder(*model, data, split, opt);
  EXPECT_GT(r.test_accuracy, 0.45) << "session E accuracy (chance 0.25)";

  const std::string dir = (fs::temp_directory_path() / ("bla_recipe_" + std::to_string(::getpid()))).string();
  export_eeg_inception(*inception_network(*model), dir);
  auto runtime = bla::encoder::EegInceptionEncoder::load(dir);
  ASSERT_TRUE(runtime.config().has_input_alignment());
  EXPECT_EQ(runtime.config().input_scale.size(), 22u);
  const auto e = bla::eeg::load_session_windows(data_dir(), 2, 'E');
  runtime.set_session_reference(bla::encoder::session_reference(runtime.config(), e.windows));
  std::vector<int> trainer_predicted;
  encoder_accuracy(*model, data, split.test, &trainer_predicted);
  std::map<int, int> by_trial;
  for (std::size_t i = 0; i < split.test.size(); ++i) by_trial[split.test[i].index] = trainer_predicted[i];
  int same = 0, total = 0;
  for (std::size_t i = 0; i < e.windows.size(); ++i) {
    const auto it = by_trial.find(e.trial_index[i]);
    if (it == by_trial.end()) continue;
    ++total;
    same += runtime.encode(e.windows[i]).predicted_class == it->second;
  }
  EXPECT_EQ(total, static_cast<int>(split.test.size()));
  EXPECT_GE(same, total - 2) << "runtime and trainer disagree on " << total - same << " of " << total << " trials";
  fs::remove_all(dir);
}

TEST(EncoderTrainer, CheckpointsRoundTripAndOtherArchitecturesAreRejected) {
  torch::manual_seed(5);
  auto cnn = make_encoder(EncoderArch::Cnn, {});
  const std::string path = (fs::temp_directory_path() / "bla_cnn_ckpt.safetensors").string();
  save_encoder_safetensors(*cnn, path, {{"arch", "cnn"}});
  torch::manual_seed(6);
  auto other = make_encoder(EncoderArch::Cnn, {});
  load_encoder_safetensors(*other, path);
  cnn->eval();
  other->eval();
  const auto x = torch::randn({2, 875, 22});
  EXPECT_TRUE(torch::equal(cnn->forward(x).logits, other->forward(x).logits));
  auto gru = make_encoder(EncoderArch::Gru, {});
  try {
    load_encoder_safetensors(*gru, path);
    ADD_FAILURE() << "a CNN checkpoint loaded into a GRU";
  } catch (const bla::io::IoError& e) {
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
  }
}

TEST(EncoderTrainer, MissingDataIsNamed) {
  try {
    load_subject("/nonexistent/bla", 1);
    ADD_FAILURE();
  } catch (const std::exception& e) {
    EXPECT_NE(std::string(e.what()).find("A01T"), std::string::npos) << e.what();
  }
}

}  // namespace
