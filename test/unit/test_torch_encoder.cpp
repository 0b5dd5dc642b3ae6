// The LibTorch EEG-Inception module against the runtime: random initialisation, BatchNorm
// statistics made non-trivial by training-mode forwards, export to the runtime's folder,
// outputs compared in eval mode; names, import and config checks.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <set>

#include "bla_drone/encoder/eeg_inception.h"
#include "bla_drone/train/eeg_inception.h"

namespace fs = std::filesystem;
using bla::encoder::EegInceptionConfig;

namespace {

class TorchEncoderTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("bla_torch_encoder_" + std::to_string(::getpid()) + "_" +
                                        ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    at::set_num_threads(2);
  }
  void TearDown() override { fs::remove_all(dir_); }
  fs::path dir_;
};

// Random init, then non-trivial BatchNorm: random gamma/beta and running statistics from a
// few training-mode forwards (momentum 0.1) on microvolt-scale noise.
bla::train::EegInception trained_looking_model(const EegInceptionConfig& cfg, int seed) {
  torch::manual_seed(seed);
  bla::train::EegInception model(cfg);
  {
    torch::NoGradGuard no_grad;
    for (auto& p : model->named_parameters(true)) {
      if (p.key().find(".bn.weight") != std::string::npos) p.value().uniform_(0.7, 1.3);
      if (p.key().find(".bn.bias") != std::string::npos) p.value().uniform_(-0.2, 0.2);
    }
    model->train();
    for (int i = 0; i < 3; ++i) model->forward(20.0 * torch::randn({3, cfg.window_samples(), cfg.in_channels}));
  }
  model->eval();
  return model;
}

void compare_runtime(const EegInceptionConfig& cfg, const fs::path& dir, int windows) {
  auto model = trained_looking_model(cfg, 2025);
  // The running statistics really moved away from (0, 1).
  const auto state = bla::train::eeg_inception_state(model);
  const auto& var = state.at("inception.2.bn.running_var");
  double max_dev = 0;
  for (float v : var) max_dev = std::max(max_dev, std::abs(v - 1.0));
  EXPECT_GT(max_dev, 0.05);

  bla::train::export_eeg_inception(model, dir.string());
  const auto enc = bla::encoder::EegInceptionEncoder::load(dir.string(), 2);
  EXPECT_TRUE(enc.config() == cfg);

  torch::NoGradGuard no_grad;
  const torch::Tensor x = 20.0 * torch::randn({windows, cfg.window_samples(), cfg.in_channels});
  const auto out = model->forward(x);
  const torch::Tensor probs = torch::softmax(out.logits, 1).contiguous();
  const torch::Tensor tokens = out.tokens.contiguous();
  const int tok_n = cfg.patches * cfg.token_dim;
  double tok_diff = 0, tok_scale = 0, prob_diff = 0, logit_diff = 0;
  for (int w = 0; w < windows; ++w) {
    const torch::Tensor xw = x[w].contiguous();
    const auto r = enc.encode(xw.data_ptr<float>());
    for (int k = 0; k < tok_n; ++k) {
      const double ref = tokens[w].reshape({-1})[k].item<float>();
      tok_diff = std::max(tok_diff, std::abs(ref - r.tokens.data()[k]));
      tok_scale = std::max(tok_scale, std::abs(ref));
    }
    for (int k = 0; k < cfg.num_classes; ++k) {
      prob_diff = std::max(prob_diff, static_cast<double>(std::abs(probs[w][k].item<float>() - r.probabilities[k])));
      logit_diff = std::max(logit_diff, static_cast<double>(std::abs(out.logits[w][k].item<float>() - r.logits[k])));
    }
  }
  std::printf("%s (F = %d), %d windows: max |token diff| %.3g (token scale %.3g), max |logit diff| %.3g, "
              "max |prob diff| %.3g\n",
              cfg.preset.c_str(), cfg.filters, windows, tok_diff, tok_scale, logit_diff, prob_diff);
  EXPECT_LT(tok_diff, 1e-4 * std::max(1.0, tok_scale));
  EXPECT_LT(logit_diff, 1e-3);
  EXPECT_LT(prob_diff, 1e-4);
}

}  // namespace

TEST_F(TorchEncoderTest, NamesAreTheSharedTable) {
  const auto cfg = EegInceptionConfig::preset_config("compact");
  bla::train::EegInception model(cfg);
  std::set<std::string> module_names, table;
  for (const auto& p : model->named_parameters(true)) module_names.insert(p.key());
  for (const auto& b : model->named_buffers(true))
    if (b.key().find("num_batches_tracked") == std::string::npos) module_names.insert(b.key());
  for (const auto& s : bla::encoder::eeg_inception_tensors(cfg)) table.insert(s.name);
  EXPECT_EQ(module_names, table);
  const auto state = bla::train::eeg_inception_state(model);
  EXPECT_EQ(state.size(), table.size());
}

TEST_F(TorchEncoderTest, CompactMatchesRuntimeInEvalMode) {
  compare_runtime(EegInceptionConfig::preset_config("compact"), dir_ / "compact", 4);
}

TEST_F(TorchEncoderTest, PaperMatchesRuntimeInEvalMode) {
  compare_runtime(EegInceptionConfig::preset_config("paper"), dir_ / "paper", 2);
}

TEST_F(TorchEncoderTest, ImportRestoresExportedWeightsAndChecksConfig) {
  const auto cfg = EegInceptionConfig::preset_config("compact");
  auto a = trained_looking_model(cfg, 1);
  bla::train::export_eeg_inception(a, (dir_ / "a").string());
  auto b = bla::train::load_eeg_inception((dir_ / "a").string());
  b->eval();
  const auto sa = bla::train::eeg_inception_state(a), sb = bla::train::eeg_inception_state(b);
  EXPECT_EQ(sa, sb);
  torch::NoGradGuard no_grad;
  const torch::Tensor x = 20.0 * torch::randn({2, cfg.window_samples(), cfg.in_channels});
  EXPECT_TRUE(torch::equal(a->forward(x).logits, b->forward(x).logits));

  bla::train::EegInception paper(EegInceptionConfig::preset_config("paper"));
  try {
    bla::train::import_eeg_inception(paper, (dir_ / "a").string());
    FAIL() << "import of a compact folder into a paper module succeeded";
  } catch (const bla::encoder::EncoderError& e) {
    EXPECT_NE(std::string(e.what()).find("filters"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("config.json"), std::string::npos) << e.what();
  }
}

TEST_F(TorchEncoderTest, TrainingModeLearns) {
  // A narrow network (F = 4, one module per block) keeps this quick; the layers are the same.
  auto cfg = EegInceptionConfig::preset_config("compact");
  cfg.filters = 4;
  cfg.modules_per_block = 1;
  torch::manual_seed(3);
  bla::train::EegInception model(cfg);
  model->train();
  torch::optim::AdamW opt(model->parameters(), torch::optim::AdamWOptions(3e-3));
  const torch::Tensor x = 20.0 * torch::randn({4, cfg.window_samples(), cfg.in_channels});
  const torch::Tensor y = torch::arange(4);
  double first = 0, last = 0;
  for (int step = 0; step < 8; ++step) {
    opt.zero_grad();
    const auto loss = torch::nn::functional::cross_entropy(model->forward(x).logits, y);
    loss.backward();
    opt.step();
    if (step == 0) first = loss.item<double>();
    last = loss.item<double>();
  }
  EXPECT_LT(last, first);  // it starts fitting 4 windows
  // BatchNorm counted the training batches.
  const auto buffers = model->named_buffers(true);
  EXPECT_EQ(buffers["inception.0.bn.num_batches_tracked"].item<std::int64_t>(), 8);
}
