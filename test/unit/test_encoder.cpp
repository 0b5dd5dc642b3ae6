// EEG-Inception runtime against a naive direct-convolution reference written here (double,
// BatchNorm applied as written, not folded), plus the folder format and its error messages.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>
#include <set>

#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/filters.h"
#include "bla_drone/encoder/eeg_inception.h"

namespace fs = std::filesystem;
using bla::encoder::EegInceptionConfig;
using bla::encoder::EegInceptionEncoder;
using bla::encoder::TensorMap;

namespace {

using Mat = std::vector<std::vector<double>>;  // [channel][time]

// y[o][t] = b[o] + sum_c sum_i w[o][c][i] x[c][t + i - left], zero outside [0, T).
Mat conv1d(const Mat& x, const std::vector<float>& w, const std::vector<float>& b, int cout, int k) {
  const int cin = static_cast<int>(x.size()), T = static_cast<int>(x[0].size());
  const int left = (k - 1) / 2;  // PyTorch padding='same'
  Mat y(cout, std::vector<double>(T, 0.0));
  for (int o = 0; o < cout; ++o) {
    for (int t = 0; t < T; ++t) y[o][t] = b[o];
    for (int c = 0; c < cin; ++c)
      for (int i = 0; i < k; ++i) {
        const double wv = w[(static_cast<std::size_t>(o) * cin + c) * k + i];
        const int shift = i - left;
        const int t0 = std::max(0, -shift), t1 = std::min(T, T - shift);
        for (int t = t0; t < t1; ++t) y[o][t] += wv * x[c][t + shift];
      }
  }
  return y;
}

void batchnorm(Mat& y, const TensorMap& w, const std::string& p, double eps) {
  const auto &g = w.at(p + ".weight"), &b = w.at(p + ".bias");
  const auto &m = w.at(p + ".running_mean"), &v = w.at(p + ".running_var");
  for (std::size_t o = 0; o < y.size(); ++o)
    for (double& x : y[o]) x = (x - m[o]) / std::sqrt(static_cast<double>(v[o]) + eps) * g[o] + b[o];
}

void relu(Mat& y) {
  for (auto& row : y)
    for (double& x : row) x = std::max(0.0, x);
}

Mat maxpool(const Mat& x, int size) {
  const int T = static_cast<int>(x[0].size()), h = size / 2;
  Mat y(x.size(), std::vector<double>(T));
  for (std::size_t c = 0; c < x.size(); ++c)
    for (int t = 0; t < T; ++t) {
      double m = -INFINITY;
      for (int j = std::max(0, t - h); j <= std::min(T - 1, t + h); ++j) m = std::max(m, x[c][j]);
      y[c][t] = m;
    }
  return y;
}

Mat inception(const Mat& x, const TensorMap& w, const EegInceptionConfig& cfg, int i) {
  const std::string p = "inception." + std::to_string(i);
  const int F = cfg.filters;
  const Mat b = conv1d(x, w.at(p + ".bottleneck.weight"), w.at(p + ".bottleneck.bias"), F, 1);
  Mat out;
  for (std::size_t j = 0; j < cfg.kernel_sizes.size(); ++j) {
    const std::string q = p + ".convs." + std::to_string(j);
    const Mat y = conv1d(b, w.at(q + ".weight"), w.at(q + ".bias"), F, cfg.kernel_sizes[j]);
    out.insert(out.end(), y.begin(), y.end());
  }
  const Mat pc = conv1d(maxpool(x, cfg.pool_size), w.at(p + ".pool_conv.weight"), w.at(p + ".pool_conv.bias"), F, 1);
  out.insert(out.end(), pc.begin(), pc.end());
  batchnorm(out, w, p + ".bn", cfg.bn_eps);
  relu(out);
  return out;
}

struct Reference {
  std::vector<std::vector<double>> tokens;  // [patch][dim]
  std::vector<double> logits, probs;
};

Reference reference(const float* window, const TensorMap& w, const EegInceptionConfig& cfg) {
  const int C = cfg.in_channels, T = cfg.patch_samples, M = cfg.module_channels();
  Reference r;
  std::vector<double> flat;
  for (int p = 0; p < cfg.patches; ++p) {
    Mat x(C, std::vector<double>(T));
    for (int t = 0; t < T; ++t)
      for (int c = 0; c < C; ++c) x[c][t] = window[(static_cast<std::size_t>(p) * T + t) * C + c];
    for (int blk = 0; blk < cfg.blocks; ++blk) {
      Mat y = x;
      for (int m = 0; m < cfg.modules_per_block; ++m) y = inception(y, w, cfg, blk * cfg.modules_per_block + m);
      const std::string q = "residual." + std::to_string(blk);
      Mat s = conv1d(x, w.at(q + ".conv.weight"), w.at(q + ".conv.bias"), M, 1);
      batchnorm(s, w, q + ".bn", cfg.bn_eps);
      relu(s);
      for (int o = 0; o < M; ++o)
        for (int t = 0; t < T; ++t) y[o][t] += s[o][t];
      x = y;
    }
    const auto &pw = w.at("proj.weight"), &pb = w.at("proj.bias");
    std::vector<double> tok(cfg.token_dim);
    for (int d = 0; d < cfg.token_dim; ++d) {
      double acc = pb[d];
      for (int o = 0; o < M; ++o) {
        double mean = 0;
        for (int t = 0; t < T; ++t) mean += x[o][t];
        acc += pw[static_cast<std::size_t>(d) * M + o] * mean / T;
      }
      tok[d] = acc;
    }
    const auto &w1 = w.at("head.fc1.weight"), &b1 = w.at("head.fc1.bias");
    for (int h = 0; h < cfg.head_hidden; ++h) {
      double acc = b1[h];
      for (int d = 0; d < cfg.token_dim; ++d) acc += w1[static_cast<std::size_t>(h) * cfg.token_dim + d] * tok[d];
      flat.push_back(0.5 * acc * (1.0 + std::erf(acc / std::sqrt(2.0))));
    }
    r.tokens.push_back(tok);
  }
  const auto &w2 = w.at("head.fc2.weight"), &b2 = w.at("head.fc2.bias");
  double mx = -INFINITY;
  for (int k = 0; k < cfg.num_classes; ++k) {
    double acc = b2[k];
    for (std::size_t j = 0; j < flat.size(); ++j) acc += w2[k * flat.size() + j] * flat[j];
    r.logits.push_back(acc);
    mx = std::max(mx, acc);
  }
  double sum = 0;
  for (double l : r.logits) sum += std::exp(l - mx);
  for (double l : r.logits) r.probs.push_back(std::exp(l - mx) / sum);
  return r;
}

std::vector<float> random_windows(const EegInceptionConfig& cfg, int n, unsigned seed, float scale = 20.f) {
  std::mt19937 gen(seed);
  std::normal_distribution<float> g(0.f, scale);
  std::vector<float> v(static_cast<std::size_t>(n) * cfg.window_samples() * cfg.in_channels);
  for (auto& x : v) x = g(gen);
  return v;
}

struct Diff {
  double tokens = 0, logits = 0, probs = 0, token_scale = 0;
};

Diff compare(const bla::encoder::EncodeResult& got, const Reference& ref) {
  Diff d;
  for (std::size_t p = 0; p < ref.tokens.size(); ++p)
    for (std::size_t j = 0; j < ref.tokens[p].size(); ++j) {
      d.tokens = std::max(d.tokens, std::abs(got.tokens(p, j) - ref.tokens[p][j]));
      d.token_scale = std::max(d.token_scale, std::abs(ref.tokens[p][j]));
    }
  for (std::size_t k = 0; k < ref.logits.size(); ++k) {
    d.logits = std::max(d.logits, std::abs(got.logits[k] - ref.logits[k]));
    d.probs = std::max(d.probs, std::abs(got.probabilities[k] - ref.probs[k]));
  }
  return d;
}

class EncoderTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("bla_encoder_" + std::to_string(::getpid()) + "_" +
                                        ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  fs::path dir_;
};

template <typename Fn>
std::string error_of(Fn fn) {
  try {
    fn();
  } catch (const bla::Error& e) {  // the encoder's errors and the safetensors reader's
    return e.what();
  }
  return "(no error)";
}

}  // namespace

TEST(EncoderConfig, PresetsAndTensorTable) {
  const auto paper = EegInceptionConfig::preset_config("paper");
  EXPECT_EQ(paper.filters, 48);
  EXPECT_EQ(paper.module_channels(), 288);
  EXPECT_EQ(paper.in_channels, bla::eeg::bci2a::kNumEegChannels);
  EXPECT_EQ(paper.window_samples(), bla::eeg::bci2a::kWindowSamples);
  EXPECT_EQ(paper.patch_samples, bla::eeg::bci2a::kPatchSamples);
  const auto compact = EegInceptionConfig::preset_config("compact");
  EXPECT_LT(compact.filters, 16);
  EXPECT_THROW(EegInceptionConfig::preset_config("huge"), bla::encoder::EncoderError);

  const auto specs = bla::encoder::eeg_inception_tensors(paper);
  // 6 modules x (2 + 5 x 2 + 2 + 4) + 2 residuals x 6 + proj 2 + head 4.
  EXPECT_EQ(specs.size(), 6u * 18 + 12 + 2 + 4);
  std::set<std::string> names;
  std::map<std::string, std::vector<std::int64_t>> shape;
  for (const auto& s : specs) {
    names.insert(s.name);
    shape[s.name] = s.shape;
  }
  EXPECT_EQ(names.size(), specs.size());
  EXPECT_EQ(shape.at("inception.0.bottleneck.weight"), (std::vector<std::int64_t>{48, 22, 1}));
  EXPECT_EQ(shape.at("inception.1.bottleneck.weight"), (std::vector<std::int64_t>{48, 288, 1}));
  EXPECT_EQ(shape.at("inception.5.convs.4.weight"), (std::vector<std::int64_t>{48, 48, 175}));
  EXPECT_EQ(shape.at("inception.3.pool_conv.weight"), (std::vector<std::int64_t>{48, 288, 1}));
  EXPECT_EQ(shape.at("residual.0.conv.weight"), (std::vector<std::int64_t>{288, 22, 1}));
  EXPECT_EQ(shape.at("residual.1.conv.weight"), (std::vector<std::int64_t>{288, 288, 1}));
  EXPECT_EQ(shape.at("residual.1.bn.running_var"), (std::vector<std::int64_t>{288}));
  EXPECT_EQ(shape.at("proj.weight"), (std::vector<std::int64_t>{128, 288}));
  EXPECT_EQ(shape.at("head.fc2.weight"), (std::vector<std::int64_t>{4, 80}));
}

TEST(EncoderConfig, JsonRoundTripAndFieldErrors) {
  auto c = EegInceptionConfig::preset_config("compact");
  const auto back = bla::encoder::parse_eeg_inception_config(bla::encoder::eeg_inception_config_json(c), "x.json");
  EXPECT_TRUE(back == c);
  EXPECT_EQ(back.preset, "compact");
  const std::string e1 = error_of([] { bla::encoder::parse_eeg_inception_config("{\"filters\": -3}", "a/config.json"); });
  EXPECT_NE(e1.find("a/config.json"), std::string::npos) << e1;
  EXPECT_NE(e1.find("filters"), std::string::npos) << e1;
  const std::string e2 = error_of([] { bla::encoder::parse_eeg_inception_config("{\"pool_size\": 24}", "b.json"); });
  EXPECT_NE(e2.find("pool_size"), std::string::npos) << e2;
  const std::string e3 = error_of([] { bla::encoder::parse_eeg_inception_config("{\"kernel_sizes\": \"x\"}", "c.json"); });
  EXPECT_NE(e3.find("kernel_sizes"), std::string::npos) << e3;
  const std::string e4 = error_of([] { bla::encoder::parse_eeg_inception_config("{\"model_type\": \"qwen3\"}", "d.json"); });
  EXPECT_NE(e4.find("model_type"), std::string::npos) << e4;
  const std::string e5 = error_of([] { bla::encoder::parse_eeg_inception_config("{nope", "e.json"); });
  EXPECT_NE(e5.find("e.json"), std::string::npos) << e5;
}

// A small network with odd and even kernel lengths, two patches: every layer and the
// padding rule against the naive reference, single and batched.
TEST(EncoderRuntime, MatchesNaiveReferenceOnOddAndEvenKernels) {
  EegInceptionConfig cfg;
  cfg.preset = "tiny";
  cfg.in_channels = 3;
  cfg.filters = 4;
  cfg.kernel_sizes = {2, 5, 8, 31};
  cfg.pool_size = 5;
  cfg.patch_samples = 24;
  cfg.patches = 3;
  cfg.token_dim = 6;
  cfg.head_hidden = 5;
  cfg.modules_per_block = 2;
  cfg.blocks = 2;
  const TensorMap w = bla::encoder::random_eeg_inception_weights(cfg, 11);
  const auto enc = EegInceptionEncoder::from_tensors(cfg, w);
  const int n = 7;  // more than one internal chunk of windows
  const auto windows = random_windows(cfg, n, 3);
  std::vector<float> tokens(static_cast<std::size_t>(n) * cfg.patches * cfg.token_dim), probs(n * cfg.num_classes);
  enc.encode_batch(windows.data(), n, tokens.data(), probs.data());
  for (int i = 0; i < n; ++i) {
    const float* win = windows.data() + static_cast<std::size_t>(i) * cfg.window_samples() * cfg.in_channels;
    const Reference ref = reference(win, w, cfg);
    const auto got = enc.encode(win);
    const Diff d = compare(got, ref);
    EXPECT_LT(d.tokens, 2e-5 * std::max(1.0, d.token_scale)) << "window " << i;
    EXPECT_LT(d.logits, 1e-4) << "window " << i;
    EXPECT_LT(d.probs, 1e-5) << "window " << i;
    for (int k = 0; k < cfg.patches * cfg.token_dim; ++k)
      EXPECT_NEAR(tokens[static_cast<std::size_t>(i) * cfg.patches * cfg.token_dim + k], got.tokens.data()[k],
                  1e-5 * std::max(1.0, d.token_scale));
    double sum = 0;
    for (int k = 0; k < cfg.num_classes; ++k) sum += got.probabilities[k];
    EXPECT_NEAR(sum, 1.0, 1e-5);
    int best = 0;
    for (int k = 1; k < cfg.num_classes; ++k)
      if (ref.probs[k] > ref.probs[best]) best = k;
    EXPECT_EQ(got.predicted_class, best);
  }
}

TEST(EncoderRuntime, CompactPresetMatchesReference) {
  const auto cfg = EegInceptionConfig::preset_config("compact");
  const TensorMap w = bla::encoder::random_eeg_inception_weights(cfg, 5);
  const auto enc = EegInceptionEncoder::from_tensors(cfg, w, 2);
  const auto window = random_windows(cfg, 1, 8);
  const Diff d = compare(enc.encode(window.data()), reference(window.data(), w, cfg));
  std::printf("compact: max |token diff| %.3g (token scale %.3g), logits %.3g, probs %.3g\n", d.tokens,
              d.token_scale, d.logits, d.probs);
  EXPECT_LT(d.tokens, 2e-5 * std::max(1.0, d.token_scale));
  EXPECT_LT(d.probs, 1e-5);
}

// The thread team can be resized after it has run: new workers wait for the next run (they
// used to take the finished one for new and call an empty function), and every size gives
// the same tokens.
TEST(EncoderRuntime, ResizingTheThreadsAfterAnEncodeKeepsTheResult) {
  const auto cfg = EegInceptionConfig::preset_config("compact");
  const TensorMap w = bla::encoder::random_eeg_inception_weights(cfg, 7);
  auto enc = EegInceptionEncoder::from_tensors(cfg, w, 2);
  const auto window = random_windows(cfg, 1, 9);
  const auto first = enc.encode(window.data());
  for (int threads : {3, 1, 2, 4, 2}) {
    enc.set_threads(threads);
    EXPECT_EQ(enc.threads(), threads);
    for (int again = 0; again < 3; ++again) {
      const auto got = enc.encode(window.data());
      ASSERT_EQ(got.tokens.size(), first.tokens.size());
      const double diff = (got.tokens - first.tokens).cwiseAbs().maxCoeff();
      EXPECT_LT(diff, 1e-5) << threads << " threads, encode " << again;
    }
  }
}

TEST(EncoderRuntime, PaperPresetMatchesReferenceOneWindow) {
  const auto cfg = EegInceptionConfig::preset_config("paper");
  const TensorMap w = bla::encoder::random_eeg_inception_weights(cfg, 2025);
  const auto enc = EegInceptionEncoder::from_tensors(cfg, w, 2);
  const auto window = random_windows(cfg, 1, 9);
  const auto got = enc.encode(window.data());
  const Diff d = compare(got, reference(window.data(), w, cfg));
  std::printf("paper: max |token diff| %.3g (token scale %.3g), logits %.3g, probs %.3g\n", d.tokens, d.token_scale,
              d.logits, d.probs);
  EXPECT_LT(d.tokens, 5e-5 * std::max(1.0, d.token_scale));
  EXPECT_LT(d.probs, 2e-5);
  // One thread gives the same numbers up to float rounding.
  auto one = EegInceptionEncoder::from_tensors(cfg, w, 1);
  const auto got1 = one.encode(window.data());
  EXPECT_LT((got1.tokens - got.tokens).cwiseAbs().maxCoeff(), 1e-5 * std::max(1.0, d.token_scale));
}

TEST_F(EncoderTest, FolderRoundTripInEveryDtype) {
  const auto cfg = EegInceptionConfig::preset_config("compact");
  const TensorMap w = bla::encoder::random_eeg_inception_weights(cfg, 1);
  const auto direct = EegInceptionEncoder::from_tensors(cfg, w);
  const auto window = random_windows(cfg, 1, 4);
  const auto expected = direct.encode(window.data());
  for (auto dtype : {bla::io::DType::F32, bla::io::DType::F16, bla::io::DType::BF16}) {
    const fs::path d = dir_ / bla::io::to_string(dtype);
    bla::encoder::save_eeg_inception(d.string(), cfg, w, dtype);
    ASSERT_TRUE(fs::exists(d / "config.json"));
    ASSERT_TRUE(fs::exists(d / "model.safetensors"));
    const auto loaded = EegInceptionEncoder::load(d.string());
    EXPECT_TRUE(loaded.config() == cfg);
    const auto got = loaded.encode(window.data());
    const double scale = std::max(1.0f, expected.tokens.cwiseAbs().maxCoeff());
    const double tol = dtype == bla::io::DType::F32 ? 1e-6 : dtype == bla::io::DType::F16 ? 2e-2 : 1e-1;
    EXPECT_LT((got.tokens - expected.tokens).cwiseAbs().maxCoeff(), tol * scale) << bla::io::to_string(dtype);
  }
}

TEST_F(EncoderTest, BadFilesNameFileAndTensor) {
  const auto cfg = EegInceptionConfig::preset_config("compact");
  TensorMap w = bla::encoder::random_eeg_inception_weights(cfg, 1);
  const std::string good = (dir_ / "good").string();
  bla::encoder::save_eeg_inception(good, cfg, w);

  // No folder / no config.json.
  std::string e = error_of([&] { EegInceptionEncoder::load((dir_ / "absent").string()); });
  EXPECT_NE(e.find("absent"), std::string::npos) << e;
  fs::create_directories(dir_ / "noconfig");
  fs::copy_file(fs::path(good) / "model.safetensors", dir_ / "noconfig" / "model.safetensors");
  e = error_of([&] { EegInceptionEncoder::load((dir_ / "noconfig").string()); });
  EXPECT_NE(e.find("config.json"), std::string::npos) << e;

  // A tensor missing from model.safetensors.
  {
    const fs::path d = dir_ / "missing";
    fs::create_directories(d);
    fs::copy_file(fs::path(good) / "config.json", d / "config.json");
    std::vector<bla::io::TensorData> data;
    for (const auto& s : bla::encoder::eeg_inception_tensors(cfg))
      if (s.name != "inception.2.convs.3.weight")
        data.push_back(bla::io::TensorData::from_float(s.name, bla::io::DType::F32, s.shape, w.at(s.name)));
    bla::io::write_safetensors((d / "model.safetensors").string(), data);
    e = error_of([&] { EegInceptionEncoder::load(d.string()); });
    EXPECT_NE(e.find("inception.2.convs.3.weight"), std::string::npos) << e;
    EXPECT_NE(e.find("model.safetensors"), std::string::npos) << e;
  }
  // Weights of another width than config.json says: the first tensor's shape is reported.
  {
    const fs::path d = dir_ / "wrongconfig";
    auto other = cfg;
    other.filters = 8;
    bla::encoder::save_eeg_inception(d.string(), other, bla::encoder::random_eeg_inception_weights(other, 2));
    std::ofstream(d / "config.json") << bla::encoder::eeg_inception_config_json(cfg);
    e = error_of([&] { EegInceptionEncoder::load(d.string()); });
    EXPECT_NE(e.find("model.safetensors"), std::string::npos) << e;
    // 6F = 48 in the file, 72 in the config (the first BatchNorm is read first).
    EXPECT_NE(e.find("has shape [48], expected [72]"), std::string::npos) << e;
  }
  // A tensor the config does not have (one module more in the file).
  {
    const fs::path d = dir_ / "extra";
    auto bigger = cfg;
    bigger.modules_per_block = 4;
    bla::encoder::save_eeg_inception(d.string(), bigger, bla::encoder::random_eeg_inception_weights(bigger, 2));
    std::ofstream(d / "config.json") << bla::encoder::eeg_inception_config_json(cfg);
    e = error_of([&] { EegInceptionEncoder::load(d.string()); });
    EXPECT_NE(e.find("unexpected tensor"), std::string::npos) << e;
  }
  // An integer tensor.
  {
    const fs::path d = dir_ / "int";
    fs::create_directories(d);
    fs::copy_file(fs::path(good) / "config.json", d / "config.json");
    std::vector<bla::io::TensorData> data;
    for (const auto& s : bla::encoder::eeg_inception_tensors(cfg)) {
      if (s.name == "proj.bias") {
        data.push_back(bla::io::TensorData::from_bytes(s.name, bla::io::DType::I32, s.shape,
                                                       std::vector<std::uint8_t>(4 * s.shape[0], 0)));
      } else {
        data.push_back(bla::io::TensorData::from_float(s.name, bla::io::DType::F32, s.shape, w.at(s.name)));
      }
    }
    bla::io::write_safetensors((d / "model.safetensors").string(), data);
    e = error_of([&] { EegInceptionEncoder::load(d.string()); });
    EXPECT_NE(e.find("proj.bias"), std::string::npos) << e;
    EXPECT_NE(e.find("I32"), std::string::npos) << e;
  }
  // A truncated safetensors file.
  {
    const fs::path d = dir_ / "trunc";
    fs::create_directories(d);
    fs::copy_file(fs::path(good) / "config.json", d / "config.json");
    const auto size = fs::file_size(fs::path(good) / "model.safetensors");
    fs::copy_file(fs::path(good) / "model.safetensors", d / "model.safetensors");
    fs::resize_file(d / "model.safetensors", size / 2);
    e = error_of([&] { EegInceptionEncoder::load(d.string()); });
    EXPECT_NE(e.find("model.safetensors"), std::string::npos) << e;
  }
  // The writer checks too.
  w.erase("head.fc1.bias");
  e = error_of([&] { bla::encoder::save_eeg_inception((dir_ / "w").string(), cfg, w); });
  EXPECT_NE(e.find("head.fc1.bias"), std::string::npos) << e;
  // Wrong window shape.
  const auto enc = EegInceptionEncoder::load(good);
  e = error_of([&] { enc.encode(bla::encoder::RowMatrix::Zero(875, 21)); });
  EXPECT_NE(e.find("875 x 22"), std::string::npos) << e;
}

TEST(EncoderRuntime, InputBandFiltersEachWindowBeforeTheNetwork) {
  auto cfg = EegInceptionConfig::preset_config("compact");
  const auto weights = bla::encoder::random_eeg_inception_weights(cfg, 5);
  auto banded = cfg;
  banded.input_band_low_hz = 8;
  banded.input_band_high_hz = 30;
  // The band is part of the config file.
  const auto back = bla::encoder::parse_eeg_inception_config(bla::encoder::eeg_inception_config_json(banded), "t");
  EXPECT_EQ(back.input_band_low_hz, 8);
  EXPECT_EQ(back.input_band_high_hz, 30);
  EXPECT_FALSE(back == cfg);
  const auto raw = EegInceptionEncoder::from_tensors(cfg, weights);
  const auto filtering = EegInceptionEncoder::from_tensors(banded, weights);
  std::mt19937 gen(3);
  std::normal_distribution<float> g(0.f, 20.f);
  std::vector<float> window(875 * 22);
  for (std::size_t i = 0; i < window.size(); ++i) window[i] = g(gen) + 50.0f * std::sin(0.01f * static_cast<float>(i / 22));
  // Encoding with the band == encoding the band-passed window without it.
  std::vector<float> filtered = window;
  bla::eeg::BandPass(8, 30, 250).apply_inplace(filtered.data(), 875, 22);
  const auto a = filtering.encode(window.data());
  const auto b = raw.encode(filtered.data());
  const auto c = raw.encode(window.data());
  EXPECT_LT((a.tokens - b.tokens).cwiseAbs().maxCoeff(), 1e-5f);
  EXPECT_GT((a.tokens - c.tokens).cwiseAbs().maxCoeff(), 1e-2f);  // the filter did something
  // A band the filter cannot make is refused with the field named.
  banded.input_band_low_hz = 40;
  try {
    banded.validate("cfg");
    ADD_FAILURE() << "validate accepted low >= high";
  } catch (const bla::encoder::EncoderError& e) {
    EXPECT_NE(std::string(e.what()).find("input_band_hz"), std::string::npos) << e.what();
  }
}

namespace {

// A random symmetric positive-definite (22, 22) matrix with a wide spread of eigenvalues.
Eigen::MatrixXd random_spd(unsigned seed) {
  std::mt19937 gen(seed);
  std::normal_distribution<double> g(0.0, 1.0);
  Eigen::MatrixXd m(22, 22);
  for (int i = 0; i < m.size(); ++i) m.data()[i] = g(gen);
  return m * m.transpose() + 0.1 * Eigen::MatrixXd::Identity(22, 22);
}

std::vector<double> row_major(const Eigen::MatrixXd& m) {
  const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> r = m;
  return std::vector<double>(r.data(), r.data() + r.size());
}

}  // namespace

TEST(EncoderRuntime, InputTransformIsAlignmentThenScaleAndReCentresOnASession) {
  auto cfg = EegInceptionConfig::preset_config("compact");
  const auto weights = bla::encoder::random_eeg_inception_weights(cfg, 6);
  auto aligned = cfg;
  const Eigen::MatrixXd trained = random_spd(1), session = random_spd(2);
  aligned.alignment_reference = row_major(trained);
  aligned.alignment_shrinkage = 0.1;
  for (int c = 0; c < 22; ++c) aligned.input_scale.push_back(0.5 + 0.05 * c);
  // Part of the config file, value for value.
  const auto back = bla::encoder::parse_eeg_inception_config(bla::encoder::eeg_inception_config_json(aligned), "t");
  EXPECT_TRUE(back == aligned);
  EXPECT_FALSE(back == cfg);
  // A = diag(s) ((1-a) R + a tr(R)/C I)^(-1/2): whitens the shrunk reference up to the scale.
  const Eigen::MatrixXd a = aligned.input_transform();
  const Eigen::VectorXd s = Eigen::Map<const Eigen::VectorXd>(aligned.input_scale.data(), 22);
  const Eigen::MatrixXd shrunk = 0.9 * trained + 0.1 * trained.trace() / 22 * Eigen::MatrixXd::Identity(22, 22);
  const Eigen::MatrixXd whitened = s.cwiseInverse().asDiagonal() * a * shrunk * a.transpose() * s.cwiseInverse().asDiagonal();
  EXPECT_LT((whitened - Eigen::MatrixXd::Identity(22, 22)).cwiseAbs().maxCoeff(), 1e-9);

  std::mt19937 gen(4);
  std::normal_distribution<float> g(0.f, 20.f);
  bla::encoder::RowMatrix window(875, 22);
  for (int i = 0; i < window.size(); ++i) window.data()[i] = g(gen);
  const auto plain = EegInceptionEncoder::from_tensors(cfg, weights);
  auto transforming = EegInceptionEncoder::from_tensors(aligned, weights);
  // Encoding with the transform == encoding the transformed window without it.
  const bla::encoder::RowMatrix moved = (window * a.transpose().cast<float>()).eval();
  EXPECT_LT((transforming.encode(window).tokens - plain.encode(moved).tokens).cwiseAbs().maxCoeff(), 1e-4f);
  // Re-centred on another session: that session's reference replaces the trained one.
  transforming.set_session_reference(session);
  const bla::encoder::RowMatrix moved2 = (window * aligned.input_transform(&session).transpose().cast<float>()).eval();
  EXPECT_LT((transforming.encode(window).tokens - plain.encode(moved2).tokens).cwiseAbs().maxCoeff(), 1e-4f);
  EXPECT_GT((transforming.encode(window).tokens - plain.encode(moved).tokens).cwiseAbs().maxCoeff(), 1e-3f);
  // Errors: no alignment to re-centre; wrong sizes named by field.
  auto unaligned = EegInceptionEncoder::from_tensors(cfg, weights);
  EXPECT_NE(error_of([&] { unaligned.set_session_reference(session); }).find("without input alignment"), std::string::npos);
  EXPECT_NE(error_of([&] { transforming.set_session_reference(Eigen::MatrixXd::Identity(3, 3)); }).find("3 x 3"),
            std::string::npos);
  EXPECT_NE(error_of([] { bla::encoder::parse_eeg_inception_config("{\"input_scale\": [1, 2]}", "s.json"); })
                .find("input_scale"),
            std::string::npos);
  EXPECT_NE(error_of([] {
              bla::encoder::parse_eeg_inception_config("{\"input_alignment\": {\"shrinkage\": 0.1, \"reference\": [[1]]}}",
                                                       "r.json");
            }).find("input_alignment.reference"),
            std::string::npos);
}

TEST(EncoderRuntime, OnlineAlignmentIsTheRunningMeanAfterItsMinimum) {
  auto cfg = EegInceptionConfig::preset_config("compact");
  cfg.input_band_low_hz = 8;
  cfg.input_band_high_hz = 30;
  bla::encoder::OnlineAlignment online(cfg, 3);
  std::mt19937 gen(9);
  std::normal_distribution<float> g(0.f, 10.f);
  std::vector<bla::encoder::RowMatrix> seen;
  for (int k = 0; k < 4; ++k) {
    bla::encoder::RowMatrix w(875, 22);
    for (int i = 0; i < w.size(); ++i) w.data()[i] = g(gen) * static_cast<float>(1 + k);
    seen.push_back(w);
    EXPECT_EQ(online.observe(w), k + 1 >= 3) << "window " << k;
  }
  const Eigen::MatrixXd offline = bla::encoder::session_reference(cfg, seen);
  EXPECT_LT((online.reference() - offline).cwiseAbs().maxCoeff(), 1e-9 * offline.cwiseAbs().maxCoeff());
  // The reference is of band-passed windows: far below the raw power of white noise.
  EXPECT_LT(offline.trace(), 0.5 * 22 * 100 * (1 + 4 + 9 + 16) / 4.0);
}
