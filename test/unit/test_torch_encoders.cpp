// The nine encoder families: one interface, the paper's shapes, patches encoded on their
// own, gradients reaching every parameter.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include "bla_drone/train/encoders.h"

namespace {

using namespace bla::train;

class EveryFamily : public ::testing::TestWithParam<EncoderArch> {};

EncoderOptions small_options() {
  EncoderOptions o;
  o.inception_preset = "compact";
  return o;
}

TEST_P(EveryFamily, ShapesPatchIndependenceAndGradients) {
  torch::manual_seed(2025);
  at::set_num_threads(2);
  auto enc = make_encoder(GetParam(), small_options());
  EXPECT_EQ(enc->arch(), GetParam());
  const auto windows = torch::randn({3, 875, 22}) * 20.0;  // microvolts
  enc->eval();
  torch::NoGradGuard no_grad;
  const EncoderOutput out = enc->forward(windows);
  ASSERT_EQ(out.tokens.sizes(), (std::vector<int64_t>{3, 5, 128}));
  ASSERT_EQ(out.logits.sizes(), (std::vector<int64_t>{3, 4}));
  EXPECT_TRUE(torch::isfinite(out.tokens).all().item<bool>());

  // Changing the samples of patch 2 (samples 350..524) changes token 2 and no other.
  auto changed = windows.clone();
  changed.slice(1, 350, 525) += torch::randn({3, 175, 22}) * 20.0;
  const auto out2 = enc->forward(changed);
  const auto diff = (out2.tokens - out.tokens).abs().amax({0, 2});  // (5)
  for (int p = 0; p < 5; ++p) {
    if (p == 2)
      EXPECT_GT(diff[p].item<float>(), 1e-4f) << to_string(GetParam());
    else
      EXPECT_LT(diff[p].item<float>(), 1e-5f) << to_string(GetParam()) << " patch " << p;
  }
  EXPECT_THROW(enc->forward(torch::randn({1, 800, 22})), c10::Error);
}

TEST_P(EveryFamily, GradientsReachEveryParameter) {
  torch::manual_seed(1);
  auto enc = make_encoder(GetParam(), small_options());
  enc->train();
  const auto out = enc->forward(torch::randn({4, 875, 22}) * 20.0);
  const auto loss = torch::nn::functional::cross_entropy(out.logits, torch::tensor({0, 1, 2, 3}));
  loss.backward();
  for (const auto& p : enc->named_parameters()) {
    ASSERT_TRUE(p.value().grad().defined()) << p.key();
    EXPECT_GT(p.value().grad().abs().sum().item<double>(), 0.0) << to_string(GetParam()) << " " << p.key();
  }
}

INSTANTIATE_TEST_SUITE_P(Families, EveryFamily, ::testing::ValuesIn(all_encoder_archs()),
                         [](const auto& info) { return std::string(to_string(info.param)); });

TEST(EncoderFamilies, NamesRoundTripAndInceptionIsExportable) {
  EXPECT_EQ(all_encoder_archs().size(), 9u);
  for (EncoderArch a : all_encoder_archs()) EXPECT_EQ(encoder_arch_from_string(to_string(a)), a);
  EXPECT_STREQ(display_name(EncoderArch::Inception), "EEG-Inception");
  try {
    encoder_arch_from_string("resnet");
    ADD_FAILURE();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("inception"), std::string::npos);
  }
  auto inc = make_encoder(EncoderArch::Inception, small_options());
  ASSERT_NE(inception_network(*inc), nullptr);
  EXPECT_EQ((*inception_network(*inc))->config().preset, "compact");
  auto cnn = make_encoder(EncoderArch::Cnn, small_options());
  EXPECT_EQ(inception_network(*cnn), nullptr);
}

}  // namespace
