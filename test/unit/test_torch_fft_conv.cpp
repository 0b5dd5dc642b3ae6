// The trainer's fast temporal operations (channels-last) against LibTorch's direct ones, in
// double precision:
// the frequency-domain 'same' convolution bank and the sliding maximum give the same values
// and the same gradients as Conv1d(padding='same') and MaxPool1d, and both agree with
// central finite differences; a whole EEG-Inception gives the same logits and parameter
// gradients either way.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include "bla_drone/train/eeg_inception.h"
#include "bla_drone/train/fft_conv.h"

using namespace bla::train;

namespace {

const auto kDouble = torch::TensorOptions().dtype(torch::kFloat64);

double max_abs(const torch::Tensor& t) { return t.abs().max().item<double>(); }

// The trainer's channels-last forms, called on (N, C, T) tensors as the references take them.
torch::Tensor spectral_bank(const torch::Tensor& x, const std::vector<torch::Tensor>& w, const std::vector<torch::Tensor>& b) {
  return same_conv_bank_channels_last(x.transpose(1, 2).contiguous(), w, b).transpose(1, 2);
}
torch::Tensor sliding_max(const torch::Tensor& x, std::int64_t k) {
  return sliding_max_channels_last(x.transpose(1, 2).contiguous(), k).transpose(1, 2);
}

// The reference: LibTorch's direct convolutions, concatenated.
torch::Tensor direct_bank(const torch::Tensor& x, const std::vector<torch::Tensor>& w, const std::vector<torch::Tensor>& b) {
  std::vector<torch::Tensor> parts;
  for (std::size_t k = 0; k < w.size(); ++k)
    parts.push_back(torch::nn::functional::conv1d(
        x, w[k], torch::nn::functional::Conv1dFuncOptions().bias(b[k]).padding(torch::kSame)));
  return torch::cat(parts, 1);
}

TEST(SpectralConv, LengthsAreFftFriendlyAndWrapFree) {
  EXPECT_EQ(fft_friendly_length(262), 270);
  EXPECT_EQ(fft_friendly_length(256), 256);
  EXPECT_EQ(fft_friendly_length(7), 8);
  EXPECT_EQ(same_conv_length(175, {25, 51, 75, 125, 175}), 175 + 87);
  EXPECT_EQ(same_conv_length(10, {41}), 41);  // a kernel longer than the signal
}

TEST(SpectralConv, ValuesAndGradientsEqualDirectConvolution) {
  torch::manual_seed(11);
  // Odd and even lengths, length 1, longer than the signal (T = 37).
  const std::vector<int64_t> lengths{25, 8, 1, 37, 51};
  const int64_t N = 3, I = 4, O = 2, T = 37;
  const auto x = torch::randn({N, I, T}, kDouble).requires_grad_(true);
  std::vector<torch::Tensor> w, b;
  for (int64_t K : lengths) {
    w.push_back(torch::randn({O, I, K}, kDouble).requires_grad_(true));
    b.push_back(torch::randn({O}, kDouble).requires_grad_(true));
  }
  const auto upstream = torch::randn({N, O * static_cast<int64_t>(lengths.size()), T}, kDouble);
  const auto grads = [&](const torch::Tensor& y) {
    std::vector<torch::Tensor> inputs{x};
    inputs.insert(inputs.end(), w.begin(), w.end());
    inputs.insert(inputs.end(), b.begin(), b.end());
    return torch::autograd::grad({(y * upstream).sum()}, inputs);
  };
  const auto fast = spectral_bank(x, w, b);
  const auto ref = direct_bank(x, w, b);
  ASSERT_EQ(fast.sizes(), ref.sizes());
  EXPECT_LT(max_abs(fast - ref), 1e-10 * max_abs(ref));
  const auto g_fast = grads(fast);
  const auto g_ref = grads(ref);
  for (std::size_t i = 0; i < g_ref.size(); ++i)
    EXPECT_LT(max_abs(g_fast[i] - g_ref[i]), 1e-10 * (1 + max_abs(g_ref[i]))) << "gradient " << i;
  // A deliberately wrong reference (one sample of shift) is far off: the check has teeth.
  const auto shifted = torch::roll(ref, {1}, {2});
  EXPECT_GT(max_abs(fast - shifted), 1e-2);
}

TEST(SpectralConv, GradientMatchesFiniteDifferences) {
  torch::manual_seed(12);
  const auto x = torch::randn({2, 3, 20}, kDouble).requires_grad_(true);
  const auto w = torch::randn({2, 3, 9}, kDouble).requires_grad_(true);
  const auto b = torch::randn({2}, kDouble).requires_grad_(true);
  const auto weights = torch::randn({2, 2, 20}, kDouble);
  const auto loss = [&](const torch::Tensor& xx, const torch::Tensor& ww) {
    return (spectral_bank(xx, {ww}, {b}).pow(2) * weights).sum();
  };
  const auto g = torch::autograd::grad({loss(x, w)}, {x, w});
  torch::NoGradGuard no_grad;
  const double h = 1e-6;
  for (int trial = 0; trial < 12; ++trial) {
    const bool on_x = trial % 2 == 0;
    const torch::Tensor& p = on_x ? x : w;
    const int64_t flat = (trial * 7919) % p.numel();
    auto plus = p.detach().clone(), minus = p.detach().clone();
    plus.view(-1)[flat] += h;
    minus.view(-1)[flat] -= h;
    const double numeric = on_x ? (loss(plus, w) - loss(minus, w)).item<double>() / (2 * h)
                                : (loss(x, plus) - loss(x, minus)).item<double>() / (2 * h);
    const double analytic = g[on_x ? 0 : 1].reshape(-1)[flat].item<double>();
    EXPECT_NEAR(analytic, numeric, 1e-6 * (1 + std::abs(numeric))) << (on_x ? "x" : "w") << "[" << flat << "]";
  }
}

TEST(SlidingMax, ValuesAndGradientsEqualMaxPool) {
  torch::manual_seed(13);
  for (int64_t k : {1, 3, 25, 41}) {
    const auto x = torch::randn({2, 5, 30}, kDouble).requires_grad_(true);
    const auto fast = sliding_max(x, k);
    const auto ref = torch::max_pool1d(x, {k}, {1}, {(k - 1) / 2});
    ASSERT_EQ(fast.sizes(), ref.sizes()) << "k " << k;
    EXPECT_EQ(max_abs(fast - ref), 0) << "k " << k;
    const auto up = torch::randn(ref.sizes(), kDouble);
    const auto g_fast = torch::autograd::grad({(fast * up).sum()}, {x})[0];
    const auto g_ref = torch::autograd::grad({(ref * up).sum()}, {x})[0];
    EXPECT_LT(max_abs(g_fast - g_ref), 1e-12) << "k " << k;
  }
  // Ties go to the first maximum, as in MaxPool1d.
  const auto flat = torch::ones({1, 1, 6}, kDouble).requires_grad_(true);
  const auto g = torch::autograd::grad({sliding_max(flat, 3).sum()}, {flat})[0];
  const auto g_ref = torch::autograd::grad({torch::max_pool1d(flat, {3}, {1}, {1}).sum()}, {flat})[0];
  EXPECT_TRUE(torch::equal(g, g_ref)) << g << g_ref;
  // Many ties, windows across block boundaries of every phase: the same first maxima.
  for (int64_t k : {3, 5, 7, 25}) {
    const auto steps = torch::randint(0, 3, {3, 4, 61}, kDouble).requires_grad_(true);
    const auto up = torch::randn({3, 4, 61}, kDouble);
    const auto g_fast = torch::autograd::grad({(sliding_max(steps, k) * up).sum()}, {steps})[0];
    const auto g_pool = torch::autograd::grad({(torch::max_pool1d(steps, {k}, {1}, {(k - 1) / 2}) * up).sum()}, {steps})[0];
    EXPECT_LT(max_abs(g_fast - g_pool), 1e-12) << "k " << k;
  }
  EXPECT_THROW(sliding_max(flat, 4), c10::Error);
}

TEST(SpectralConv, EegInceptionIsTheSameFunctionBothWays) {
  auto config = bla::encoder::EegInceptionConfig::preset_config("compact");
  config.filters = 3;  // small, same structure
  torch::manual_seed(14);
  EegInception fast(config, TemporalConv::Fft);
  EegInception direct(config, TemporalConv::Direct);
  set_eeg_inception_state(direct, eeg_inception_state(fast));
  fast->to(torch::kFloat64);
  direct->to(torch::kFloat64);
  fast->train();
  direct->train();
  const auto x = torch::randn({2, 875, 22}, kDouble) * 10;
  const auto a = fast->forward(x).logits;
  const auto b = direct->forward(x).logits;
  EXPECT_LT(max_abs(a - b), 1e-9 * (1 + max_abs(b)));
  a.sum().backward();
  b.sum().backward();
  const auto pf = fast->named_parameters(), pd = direct->named_parameters();
  ASSERT_EQ(pf.size(), pd.size());
  for (const auto& item : pf) {
    const auto& gd = pd[item.key()].grad();
    EXPECT_LT(max_abs(item.value().grad() - gd), 1e-8 * (1 + max_abs(gd))) << item.key();
  }
}

}  // namespace
