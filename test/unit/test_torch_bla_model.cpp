// The BLA training model: the loss sees the three action tokens only, padding changes
// nothing, and a few steps of AdamW learn a brain-dependent target.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include "bla_drone/lm/config.h"
#include "bla_drone/train/bla_model.h"

namespace {

using namespace bla::train;

bla::lm::Qwen3Config tiny_config() {
  bla::lm::Qwen3Config c;
  c.vocab_size = 64;
  c.hidden_size = 32;
  c.intermediate_size = 64;
  c.num_hidden_layers = 2;
  c.num_attention_heads = 4;
  c.num_key_value_heads = 2;
  c.head_dim = 16;
  c.rope_theta = 10000;
  c.tie_word_embeddings = true;
  c.max_position_embeddings = 256;
  c.eos_token_ids = {1};
  return c;
}

BlaModel make_model() {
  EncoderOptions o;
  auto enc = make_encoder(EncoderArch::Cnn, o);
  return BlaModel(enc, Qwen3ForCausalLM(tiny_config()));
}

TEST(BlaModel, ShapesAndPaddingInvariance) {
  torch::manual_seed(3);
  auto model = make_model();
  model->eval();
  torch::NoGradGuard no_grad;
  const auto windows = torch::randn({2, 875, 22}) * 10.0;
  BlaExample a{{5, 6, 7}, {8, 9}, {61, 62, 63}};
  BlaExample b{{5}, {8, 9, 10, 11, 12, 13}, {62, 62, 61}};
  const auto both = model->forward(windows, {a, b});
  ASSERT_EQ(both.action_logits.sizes(), (std::vector<int64_t>{2, 3, 64}));
  ASSERT_EQ(both.class_logits.sizes(), (std::vector<int64_t>{2, 4}));
  // Example a alone (no padding) gives the same logits as a padded in the batch with b.
  const auto alone = model->forward(windows.slice(0, 0, 1), {a});
  EXPECT_LT((alone.action_logits[0] - both.action_logits[0]).abs().max().item<float>(), 1e-4f);
  EXPECT_THROW(model->forward(windows, {a}), std::invalid_argument);
}

TEST(BlaModel, LossIsOnActionTokensAndTrainingLearnsTheBrainSignal) {
  torch::manual_seed(4);
  auto model = make_model();
  // Target depends only on the EEG: strong positive vs negative offsets in the windows.
  const int n = 16;
  auto windows = torch::randn({n, 875, 22});
  std::vector<BlaExample> examples;
  for (int i = 0; i < n; ++i) {
    const bool up = i % 2 == 0;
    windows[i] += up ? 30.0 : -30.0;
    examples.push_back({{5, 6}, {8, 9}, {up ? 63 : 61, 62, up ? 61 : 63}});
  }
  torch::optim::AdamW opt(model->parameters(), torch::optim::AdamWOptions(3e-3));
  model->train();
  double first = 0, last = 0;
  for (int step = 0; step < 40; ++step) {
    opt.zero_grad();
    const auto out = model->forward(windows, examples);
    out.loss.backward();
    opt.step();
    if (step == 0) first = out.loss.item<double>();
    last = out.loss.item<double>();
  }
  EXPECT_LT(last, first * 0.3) << "first " << first << " last " << last;
  model->eval();
  torch::NoGradGuard no_grad;
  const auto out = model->forward(windows, examples);
  const auto pred = out.action_logits.argmax(2);  // (n, 3)
  int correct = 0;
  for (int i = 0; i < n; ++i)
    for (int k = 0; k < 3; ++k) correct += pred[i][k].item<int64_t>() == examples[i].targets[k];
  EXPECT_GE(correct, 3 * n - 2);
}

}  // namespace
