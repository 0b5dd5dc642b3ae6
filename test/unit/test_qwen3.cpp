// The Qwen3 runtime (qwen3.h) against an independent double-precision reference written
// here (naive loops, full recomputation, no cache), plus KV cache, prefix reuse, embedding
// splicing, bf16/q8 accuracy, allowed-token logits, file and prompt errors, threading, and
// candidate-tree decoding against sequential decoding.
#include <gtest/gtest.h>

#include "lm_test_util.h"
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <random>
#include <string>
#include <vector>

#include "bla_drone/io/safetensors.h"
#include "bla_drone/lm/config.h"
#include "bla_drone/lm/qwen3.h"

namespace fs = std::filesystem;
using namespace bla::io;
using namespace bla::lm;

namespace {

using bla::test::error_of;

Qwen3Config tiny_config(std::int64_t vocab, std::int64_t hidden, std::int64_t ff, std::int64_t layers,
                        std::int64_t heads, std::int64_t kv, std::int64_t head_dim, bool tied) {
  Qwen3Config c;
  c.vocab_size = vocab;
  c.hidden_size = hidden;
  c.intermediate_size = ff;
  c.num_hidden_layers = layers;
  c.num_attention_heads = heads;
  c.num_key_value_heads = kv;
  c.head_dim = head_dim;
  c.rope_theta = 10000.0;
  c.rms_norm_eps = 1e-6;
  c.max_position_embeddings = 512;
  c.tie_word_embeddings = tied;
  c.bos_token_id = -1;
  c.eos_token_ids = {1};
  c.torch_dtype = "float32";
  return c;
}

// head_dim 24 != hidden/heads = 16, 2 query heads per kv head, tied head.
Qwen3Config config_a() { return tiny_config(128, 64, 96, 2, 4, 2, 24, true); }
// Multi-head (kv == heads), untied head, 3 layers, a vocabulary that is no multiple of 8.
Qwen3Config config_b() { return tiny_config(100, 64, 128, 3, 4, 4, 16, false); }

// A model's weights in fp32, by HF name.
struct TinyModel {
  Qwen3Config config;
  std::map<std::string, std::vector<float>> w;
  const std::vector<float>& at(const std::string& n) const { return w.at(n); }
};

// Embeddings N(0,1), linear layers N(0, 1/in) so activations stay O(1), norm weights
// 1 + 0.2 N(0,1) so a runtime that ignored them would fail.
TinyModel random_model(const Qwen3Config& c, unsigned seed) {
  TinyModel m;
  m.config = c;
  std::mt19937 rng(seed);
  std::normal_distribution<float> nd(0.0f, 1.0f);
  for (const auto& [name, shape] : expected_tensor_shapes(c)) {
    std::int64_t numel = 1;
    for (auto d : shape) numel *= d;
    std::vector<float> v(static_cast<std::size_t>(numel));
    if (shape.size() == 1) {
      for (auto& x : v) x = 1.0f + 0.2f * nd(rng);
    } else if (name == "model.embed_tokens.weight") {
      for (auto& x : v) x = nd(rng);
    } else {
      const float s = 1.0f / std::sqrt(static_cast<float>(shape[1]));
      for (auto& x : v) x = s * nd(rng);
    }
    m.w[name] = std::move(v);
  }
  return m;
}

// Rounds every weight as a file of `dtype` stores it (the reference then uses the rounded
// values).
TinyModel rounded(const TinyModel& m, DType dtype) {
  TinyModel r = m;
  for (auto& [name, v] : r.w)
    for (auto& x : v) x = dtype == DType::BF16 ? bf16_to_float(float_to_bf16(x))
                          : dtype == DType::F16 ? f16_to_float(float_to_f16(x)) : x;
  return r;
}

std::vector<TensorData> tensors_of(const TinyModel& m, DType dtype) {
  std::vector<TensorData> out;
  for (const auto& [name, shape] : expected_tensor_shapes(m.config))
    out.push_back(TensorData::from_float(name, dtype, shape, m.at(name)));
  return out;
}

void write_model(const TinyModel& m, const fs::path& dir, DType dtype = DType::F32,
                 std::size_t shard_bytes = 0) {
  fs::create_directories(dir);
  save_qwen3_config(m.config, (dir / "config.json").string());
  if (shard_bytes > 0) {
    write_sharded_safetensors(dir.string(), tensors_of(m, dtype), shard_bytes);
  } else {
    write_safetensors((dir / "model.safetensors").string(), tensors_of(m, dtype));
  }
}

// ---------------------------------------------------------------- reference (double)

using Mat = std::vector<double>;  // row-major

// y[n, rows] = x[n, cols] * W^T, W [rows, cols] fp32.
Mat linear(const std::vector<float>& W, std::int64_t rows, std::int64_t cols, const Mat& x,
           std::int64_t n) {
  Mat y(static_cast<std::size_t>(n * rows), 0.0);
  for (std::int64_t t = 0; t < n; ++t)
    for (std::int64_t r = 0; r < rows; ++r) {
      double s = 0;
      for (std::int64_t k = 0; k < cols; ++k) s += static_cast<double>(W[r * cols + k]) * x[t * cols + k];
      y[t * rows + r] = s;
    }
  return y;
}

void ref_rmsnorm(double* x, std::int64_t w, const std::vector<float>& weight, double eps) {
  double ss = 0;
  for (std::int64_t i = 0; i < w; ++i) ss += x[i] * x[i];
  const double inv = 1.0 / std::sqrt(ss / w + eps);
  for (std::int64_t i = 0; i < w; ++i) x[i] = x[i] * inv * weight[i];
}

// Logits [n, vocab] of every position of `p`, recomputing the whole sequence.
Mat reference_logits(const TinyModel& m, const Prompt& p) {
  const Qwen3Config& c = m.config;
  const std::int64_t n = p.size(), H = c.hidden_size, nh = c.num_attention_heads,
                     kvh = c.num_key_value_heads, hd = c.head_dim, ff = c.intermediate_size,
                     V = c.vocab_size;
  Mat x(static_cast<std::size_t>(n * H));
  const auto& E = m.at("model.embed_tokens.weight");
  for (std::int64_t t = 0; t < n; ++t)
    for (std::int64_t i = 0; i < H; ++i)
      x[t * H + i] = p.is_embedding(t) ? p.embedding(t)[i] : E[p.token(t) * H + i];
  for (std::int64_t l = 0; l < c.num_hidden_layers; ++l) {
    const std::string pre = "model.layers." + std::to_string(l) + ".";
    Mat xn = x;
    for (std::int64_t t = 0; t < n; ++t) ref_rmsnorm(&xn[t * H], H, m.at(pre + "input_layernorm.weight"), c.rms_norm_eps);
    Mat q = linear(m.at(pre + "self_attn.q_proj.weight"), nh * hd, H, xn, n);
    Mat k = linear(m.at(pre + "self_attn.k_proj.weight"), kvh * hd, H, xn, n);
    Mat v = linear(m.at(pre + "self_attn.v_proj.weight"), kvh * hd, H, xn, n);
    auto norm_rope = [&](Mat& a, std::int64_t heads, const std::vector<float>& w) {
      for (std::int64_t t = 0; t < n; ++t)
        for (std::int64_t h = 0; h < heads; ++h) {
          double* r = &a[(t * heads + h) * hd];
          ref_rmsnorm(r, hd, w, c.rms_norm_eps);
          std::vector<double> o(r, r + hd);
          for (std::int64_t i = 0; i < hd / 2; ++i) {
            const double ang = t * std::pow(c.rope_theta, -2.0 * i / hd);
            o[i] = r[i] * std::cos(ang) - r[i + hd / 2] * std::sin(ang);
            o[i + hd / 2] = r[i + hd / 2] * std::cos(ang) + r[i] * std::sin(ang);
          }
          std::copy(o.begin(), o.end(), r);
        }
    };
    norm_rope(q, nh, m.at(pre + "self_attn.q_norm.weight"));
    norm_rope(k, kvh, m.at(pre + "self_attn.k_norm.weight"));
    Mat att(static_cast<std::size_t>(n * nh * hd), 0.0);
    for (std::int64_t h = 0; h < nh; ++h) {
      const std::int64_t g = h / (nh / kvh);
      for (std::int64_t t = 0; t < n; ++t) {
        std::vector<double> s(static_cast<std::size_t>(t + 1));
        double mx = -1e300, sum = 0;
        for (std::int64_t j = 0; j <= t; ++j) {
          double d = 0;
          for (std::int64_t i = 0; i < hd; ++i) d += q[(t * nh + h) * hd + i] * k[(j * kvh + g) * hd + i];
          s[j] = d / std::sqrt(static_cast<double>(hd));
          mx = std::max(mx, s[j]);
        }
        for (auto& e : s) sum += (e = std::exp(e - mx));
        for (std::int64_t j = 0; j <= t; ++j)
          for (std::int64_t i = 0; i < hd; ++i) att[(t * nh + h) * hd + i] += s[j] / sum * v[(j * kvh + g) * hd + i];
      }
    }
    Mat o = linear(m.at(pre + "self_attn.o_proj.weight"), H, nh * hd, att, n);
    for (std::size_t i = 0; i < x.size(); ++i) x[i] += o[i];
    xn = x;
    for (std::int64_t t = 0; t < n; ++t) ref_rmsnorm(&xn[t * H], H, m.at(pre + "post_attention_layernorm.weight"), c.rms_norm_eps);
    Mat g = linear(m.at(pre + "mlp.gate_proj.weight"), ff, H, xn, n);
    Mat u = linear(m.at(pre + "mlp.up_proj.weight"), ff, H, xn, n);
    for (std::size_t i = 0; i < g.size(); ++i) g[i] = g[i] / (1.0 + std::exp(-g[i])) * u[i];
    Mat d = linear(m.at(pre + "mlp.down_proj.weight"), H, ff, g, n);
    for (std::size_t i = 0; i < x.size(); ++i) x[i] += d[i];
  }
  for (std::int64_t t = 0; t < n; ++t) ref_rmsnorm(&x[t * H], H, m.at("model.norm.weight"), c.rms_norm_eps);
  const auto& head = c.tie_word_embeddings ? E : m.at("lm_head.weight");
  return linear(head, V, H, x, n);
}

// max |a - b| over [rows of b], relative to max(1, max |b|).
double max_rel_diff(const float* a, const double* b, std::size_t count) {
  double d = 0, scale = 1;
  for (std::size_t i = 0; i < count; ++i) {
    d = std::max(d, std::abs(a[i] - b[i]));
    scale = std::max(scale, std::abs(b[i]));
  }
  return d / scale;
}

double max_rel_diff(const std::vector<float>& a, const std::vector<float>& b) {
  EXPECT_EQ(a.size(), b.size());
  double d = 0, scale = 1;
  for (std::size_t i = 0; i < std::min(a.size(), b.size()); ++i) {
    d = std::max(d, static_cast<double>(std::abs(a[i] - b[i])));
    scale = std::max(scale, static_cast<double>(std::abs(b[i])));
  }
  return d / scale;
}

std::vector<float> random_rows(std::int64_t rows, std::int64_t hidden, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> nd(0.0f, 1.0f);
  std::vector<float> v(static_cast<std::size_t>(rows * hidden));
  for (auto& x : v) x = nd(rng);
  return v;
}

std::vector<std::int32_t> random_ids(std::size_t n, std::int64_t vocab, std::mt19937& rng) {
  std::uniform_int_distribution<std::int32_t> d(0, static_cast<std::int32_t>(vocab - 1));
  std::vector<std::int32_t> ids(n);
  for (auto& i : ids) i = d(rng);
  return ids;
}

// A mixed prompt: 3 tokens, 2 embedding rows, 2 tokens.
Prompt mixed_prompt(const Qwen3Config& c, unsigned seed) {
  std::mt19937 rng(seed);
  Prompt p(c.hidden_size);
  p.add_tokens(random_ids(3, c.vocab_size, rng));
  const auto rows = random_rows(2, c.hidden_size, seed + 1);
  p.add_embeddings(rows.data(), 2);
  p.add_tokens(random_ids(2, c.vocab_size, rng));
  return p;
}

class Qwen3Test : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("bla_qwen3_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  fs::path dir_;
};

// Runtime fp32 vs the double reference: every prefill position (all_logits) and 3 decode
// steps. Measured: max |diff| <= 4.1e-7 of max(1, max |logit|); asserted below 1e-5.
void check_against_reference(const TinyModel& ref, const fs::path& dir, double tol) {
  RuntimeOptions opt;
  opt.threads = 2;
  auto model = Qwen3Model::load(dir.string(), opt);
  Session s(model);
  Prompt p = mixed_prompt(ref.config, 7);
  std::vector<float> all;
  EXPECT_EQ(s.prefill(p, &all), 0);
  const Mat want = reference_logits(ref, p);
  const std::size_t V = static_cast<std::size_t>(ref.config.vocab_size);
  ASSERT_EQ(all.size(), want.size());
  double worst = 0;
  for (std::int64_t t = 0; t < p.size(); ++t) {
    const double d = max_rel_diff(all.data() + t * V, want.data() + t * V, V);
    worst = std::max(worst, d);
    EXPECT_LT(d, tol) << "position " << t;
  }
  const std::vector<float> last = s.logits();
  EXPECT_LT(max_rel_diff(last.data(), want.data() + (p.size() - 1) * V, V), tol);
  EXPECT_EQ(last, std::vector<float>(all.end() - static_cast<long>(V), all.end()));  // same row
  for (std::int32_t tok : {5, 17, 3}) {
    s.append_token(tok);
    p.add_token(tok);
    const Mat w2 = reference_logits(ref, p);
    const double d = max_rel_diff(s.logits().data(), w2.data() + (p.size() - 1) * V, V);
    worst = std::max(worst, d);
    EXPECT_LT(d, tol) << "decode at position " << p.size() - 1;
  }
  EXPECT_EQ(s.position(), p.size());
  std::printf("runtime fp32 vs double reference: max |diff| / max(1, max |logit|) = %.2e\n", worst);
}

}  // namespace

TEST(Prompt, TokensEmbeddingsAndSameAt) {
  Prompt a(4), b(4);
  const float rows[8] = {1, 2, 3, 4, 5, 6, 7, 8};
  a.add_token(3).add_embeddings(rows, 2).add_tokens({9, 0});
  b.add_token(3).add_embeddings(rows, 1);
  float other[4] = {5, 6, 7, 8.5f};
  b.add_embeddings(other, 1).add_token(9);
  ASSERT_EQ(a.size(), 5);
  EXPECT_FALSE(a.is_embedding(0));
  EXPECT_TRUE(a.is_embedding(2));
  EXPECT_EQ(a.token(2), -1);
  EXPECT_EQ(a.token(4), 0);
  EXPECT_EQ(a.embedding(0), nullptr);
  EXPECT_EQ(a.embedding(2)[3], 8.0f);
  EXPECT_TRUE(a.same_at(0, b, 0));
  EXPECT_TRUE(a.same_at(1, b, 1));
  EXPECT_FALSE(a.same_at(2, b, 2));  // one value differs
  EXPECT_TRUE(a.same_at(3, b, 3));
  EXPECT_FALSE(a.same_at(0, b, 1));  // token vs embedding
  EXPECT_CONTAINS(error_of([&] { a.add_token(-2); }), "negative");
  EXPECT_CONTAINS(error_of([] { Prompt bad(0); }), "hidden_size");
}

TEST_F(Qwen3Test, MatchesDoubleReferenceTiedGqaHeadDim) {
  const TinyModel m = random_model(config_a(), 1);
  write_model(m, dir_ / "a");
  check_against_reference(m, dir_ / "a", 1e-5);
}

TEST_F(Qwen3Test, MatchesDoubleReferenceUntied) {
  const TinyModel m = random_model(config_b(), 2);
  write_model(m, dir_ / "b");
  check_against_reference(m, dir_ / "b", 1e-5);
}

TEST_F(Qwen3Test, MatchesDoubleReferenceSharded) {
  const TinyModel m = random_model(config_a(), 3);
  write_model(m, dir_ / "s", DType::F32, 40000);  // ~ one shard per few tensors
  ASSERT_TRUE(fs::exists(dir_ / "s" / "model.safetensors.index.json"));
  EXPECT_GT(ModelWeights::open((dir_ / "s").string()).num_files(), 3u);
  check_against_reference(m, dir_ / "s", 1e-5);
}

TEST_F(Qwen3Test, Bf16AndF16FilesMatchReferenceOfRoundedWeights) {
  const TinyModel m = random_model(config_b(), 4);
  for (DType dt : {DType::BF16, DType::F16}) {
    const fs::path d = dir_ / to_string(dt);
    write_model(m, d, dt);
    check_against_reference(rounded(m, dt), d, 1e-5);
  }
}

TEST_F(Qwen3Test, KvCacheEqualsFullRecomputation) {
  for (const Qwen3Config& c : {config_a(), config_b()}) {
    const TinyModel m = random_model(c, 5);
    const fs::path d = dir_ / std::to_string(c.vocab_size);
    write_model(m, d);
    for (WeightFormat f : {WeightFormat::F32, WeightFormat::Q8}) {
      RuntimeOptions opt;
      opt.format = f;
      auto model = Qwen3Model::load(d.string(), opt);
      std::mt19937 rng(11);
      const auto ids = random_ids(14, c.vocab_size, rng);
      Session inc(model);
      Prompt p(c.hidden_size);
      p.add_tokens(std::vector<std::int32_t>(ids.begin(), ids.begin() + 9));
      inc.prefill(p);
      for (std::size_t i = 9; i < ids.size(); ++i) {
        inc.append_token(ids[i]);
        p.add_token(ids[i]);
        Session full(model);
        full.set_prefix_reuse(false);
        full.prefill(p);
        EXPECT_LT(max_rel_diff(inc.logits(), full.logits()), 1e-5)
            << to_string(f) << " step " << i;
      }
    }
  }
}

// The cache starts with room for 64 positions and doubles: decode steps and a reusing
// prefill that cross 64 and 128 must keep the earlier keys and values.
TEST_F(Qwen3Test, CacheGrowthKeepsEarlierPositions) {
  const TinyModel m = random_model(config_a(), 15);
  write_model(m, dir_ / "a");
  auto model = Qwen3Model::load((dir_ / "a").string());
  std::mt19937 rng(3);
  const auto ids = random_ids(150, m.config.vocab_size, rng);
  Session s(model);
  Prompt p(m.config.hidden_size);
  p.add_tokens(std::vector<std::int32_t>(ids.begin(), ids.begin() + 60));
  s.prefill(p);
  for (std::size_t i = 60; i < 70; ++i) {
    s.append_token(ids[i]);
    p.add_token(ids[i]);
  }
  Session full(model);
  full.prefill(p);
  EXPECT_LT(max_rel_diff(s.logits(), full.logits()), 1e-5);
  Prompt longer(m.config.hidden_size);
  longer.add_tokens(ids);
  EXPECT_EQ(s.prefill(longer), 70);
  Session full2(model);
  full2.prefill(longer);
  EXPECT_LT(max_rel_diff(s.logits(), full2.logits()), 1e-5);
  EXPECT_EQ(s.position(), 150);
}

TEST_F(Qwen3Test, PrefixReuseEqualsNoReuse) {
  const TinyModel m = random_model(config_a(), 6);
  write_model(m, dir_ / "a");
  auto model = Qwen3Model::load((dir_ / "a").string());
  Session s(model);
  Session fresh(model);
  fresh.set_prefix_reuse(false);
  auto same_as_fresh = [&](const Prompt& p) {
    s.prefill(p);  // recomputes only the tail
    EXPECT_EQ(fresh.prefill(p), 0);
    const std::vector<float> fl = fresh.logits();
    EXPECT_LT(max_rel_diff(s.logits(), fl), 1e-5);
    EXPECT_EQ(s.position(), p.size());
  };
  const Qwen3Config& c = m.config;
  const auto rows = random_rows(3, c.hidden_size, 9);
  Prompt p(c.hidden_size);
  p.add_tokens({1, 2, 3, 4}).add_embeddings(rows.data(), 3).add_tokens({5, 6, 7});  // 10
  EXPECT_EQ(s.prefill(p), 0);
  same_as_fresh(p);
  EXPECT_EQ(s.prefill(p), 9);  // identical prompt: all but the last position reused
  Prompt longer = p;
  longer.add_tokens({8, 9});
  EXPECT_EQ(s.prefill(longer), 10);
  same_as_fresh(longer);
  // A token changed at position 2.
  Prompt tok(c.hidden_size);
  tok.add_tokens({1, 2, 30, 4}).add_embeddings(rows.data(), 3).add_tokens({5, 6, 7});
  EXPECT_EQ(s.prefill(tok), 2);
  same_as_fresh(tok);
  // One value of the second embedding row (position 5) changed.
  s.prefill(p);
  auto rows2 = rows;
  rows2[static_cast<std::size_t>(c.hidden_size + 7)] += 1e-3f;
  Prompt emb(c.hidden_size);
  emb.add_tokens({1, 2, 3, 4}).add_embeddings(rows2.data(), 3).add_tokens({5, 6, 7});
  EXPECT_EQ(s.prefill(emb), 5);
  same_as_fresh(emb);
  // A shorter prompt that is a prefix of the cache: truncated, last position recomputed.
  Prompt shorter(c.hidden_size);
  shorter.add_tokens({1, 2, 3, 4}).add_embeddings(rows2.data(), 2);
  EXPECT_EQ(s.prefill(shorter), 5);
  same_as_fresh(shorter);
  // generate() then the prompt plus the generated tokens: the appended ones are reused.
  Session::Generation g = s.generate(p, 3);
  EXPECT_EQ(g.reused_positions, 5);  // `shorter` has rows2, whose first row equals rows'
  EXPECT_EQ(s.position(), p.size() + 2);  // the last choice is not appended
  Prompt cont = p;
  cont.add_tokens(g.tokens);
  EXPECT_EQ(s.prefill(cont), p.size() + 2);
  same_as_fresh(cont);
  // Reuse off: nothing reused.
  s.set_prefix_reuse(false);
  EXPECT_EQ(s.prefill(cont), 0);
  s.reset();
  EXPECT_EQ(s.position(), 0);
  s.set_prefix_reuse(true);
  EXPECT_EQ(s.prefill(cont), 0);
}

TEST_F(Qwen3Test, SplicedEmbeddingsEqualTheirTokens) {
  const TinyModel m = random_model(config_b(), 7);
  write_model(m, dir_ / "b");
  auto model = Qwen3Model::load((dir_ / "b").string());
  const Qwen3Config& c = m.config;
  const std::int64_t H = c.hidden_size;
  const std::vector<std::int32_t> ids = {4, 8, 15, 16, 23, 42, 7, 9};
  const auto& E = m.at("model.embed_tokens.weight");
  // Replace [at, at + 2) by the embedding rows of those tokens (start, middle, end).
  for (std::size_t at : {std::size_t{0}, std::size_t{3}, ids.size() - 2}) {
    Prompt tokens(H), spliced(H);
    tokens.add_tokens(ids);
    spliced.add_tokens(std::vector<std::int32_t>(ids.begin(), ids.begin() + static_cast<long>(at)));
    std::vector<float> rows;
    for (std::size_t k = at; k < at + 2; ++k)
      rows.insert(rows.end(), E.begin() + ids[k] * H, E.begin() + (ids[k] + 1) * H);
    spliced.add_embeddings(rows.data(), 2);
    spliced.add_tokens(std::vector<std::int32_t>(ids.begin() + static_cast<long>(at) + 2, ids.end()));
    Session a(model), b(model);
    std::vector<float> la, lb;
    a.prefill(tokens, &la);
    b.prefill(spliced, &lb);
    EXPECT_EQ(la, lb) << "splice at " << at;  // same floats in, same arithmetic: bit-identical
    a.append_token(11);
    b.append_token(11);
    EXPECT_EQ(a.logits(), b.logits());
  }
}

// bf16 and q8 storage vs fp32 over 60 random prompts (1-16 positions, 3 decode steps each).
// Measured on this model (240 cases): bf16 max |diff| = 0.0025 of the fp32 logit range,
// q8 0.0115; argmax agreement 100% for both. The asserted bounds leave about 2x margin.
TEST_F(Qwen3Test, Bf16AndQ8CloseToF32) {
  const Qwen3Config c = tiny_config(256, 128, 256, 2, 4, 2, 32, true);
  const TinyModel m = random_model(c, 8);
  write_model(m, dir_ / "m");
  std::map<WeightFormat, std::shared_ptr<const Qwen3Model>> models;
  for (WeightFormat f : {WeightFormat::F32, WeightFormat::BF16, WeightFormat::Q8}) {
    RuntimeOptions opt;
    opt.format = f;
    models[f] = Qwen3Model::load((dir_ / "m").string(), opt);
  }
  EXPECT_LT(models[WeightFormat::BF16]->weight_bytes(), models[WeightFormat::F32]->weight_bytes() * 0.55);
  EXPECT_LT(models[WeightFormat::Q8]->weight_bytes(), models[WeightFormat::F32]->weight_bytes() * 0.32);
  std::mt19937 rng(21);
  std::map<WeightFormat, double> worst;
  std::map<WeightFormat, int> agree;
  int cases = 0;
  for (int trial = 0; trial < 60; ++trial) {
    Prompt p(c.hidden_size);
    p.add_tokens(random_ids(1 + rng() % 16, c.vocab_size, rng));
    std::map<WeightFormat, std::unique_ptr<Session>> s;
    for (auto& [f, mdl] : models) {
      s[f] = std::make_unique<Session>(mdl);
      s[f]->prefill(p);
    }
    for (int step = 0; step < 4; ++step) {
      const std::vector<float> ref = s[WeightFormat::F32]->logits();
      const auto ref_arg = std::max_element(ref.begin(), ref.end()) - ref.begin();
      const auto [lo, hi] = std::minmax_element(ref.begin(), ref.end());
      const double range = *hi - *lo;
      for (WeightFormat f : {WeightFormat::BF16, WeightFormat::Q8}) {
        const std::vector<float> l = s[f]->logits();
        double d = 0;
        for (std::size_t i = 0; i < l.size(); ++i) d = std::max(d, static_cast<double>(std::abs(l[i] - ref[i])));
        worst[f] = std::max(worst[f], d / range);
        agree[f] += (std::max_element(l.begin(), l.end()) - l.begin()) == ref_arg;
      }
      ++cases;
      const std::int32_t next = static_cast<std::int32_t>(ref_arg);  // all follow the fp32 choice
      for (auto& [f, ss] : s) ss->append_token(next);
    }
  }
  const double bf16_agree = static_cast<double>(agree[WeightFormat::BF16]) / cases;
  const double q8_agree = static_cast<double>(agree[WeightFormat::Q8]) / cases;
  std::printf("bf16: max |diff| / logit range %.4f, argmax agreement %.3f\n", worst[WeightFormat::BF16], bf16_agree);
  std::printf("q8:   max |diff| / logit range %.4f, argmax agreement %.3f (%d cases)\n", worst[WeightFormat::Q8], q8_agree, cases);
  EXPECT_LT(worst[WeightFormat::BF16], 0.006);
  EXPECT_LT(worst[WeightFormat::Q8], 0.025);
  EXPECT_GE(bf16_agree, 0.97);
  EXPECT_GE(q8_agree, 0.97);
}

TEST_F(Qwen3Test, AllowedLogitsAndGreedyChoice) {
  Qwen3Config c = config_b();
  TinyModel m = random_model(c, 9);
  // lm_head rows 3 and 7 equal b, rows 11 and 12 equal -b, the rest 0: the maximum is a tie
  // between two rows whatever the hidden state (unless h.b == 0 exactly).
  auto& head = m.w.at("lm_head.weight");
  std::fill(head.begin(), head.end(), 0.0f);
  const auto b = random_rows(1, c.hidden_size, 3);
  for (std::int64_t i = 0; i < c.hidden_size; ++i) {
    head[3 * c.hidden_size + i] = head[7 * c.hidden_size + i] = b[i];
    head[11 * c.hidden_size + i] = head[12 * c.hidden_size + i] = -b[i];
  }
  write_model(m, dir_ / "b");
  const TinyModel normal = random_model(config_a(), 10);
  write_model(normal, dir_ / "a");

  {  // logits(allowed) == logits() at those ids; generate picks only allowed ids.
    auto model = Qwen3Model::load((dir_ / "a").string());
    Session s(model);
    Prompt p = mixed_prompt(normal.config, 3);
    s.prefill(p);
    const std::vector<float> all = s.logits();
    const std::vector<std::int32_t> allowed = {90, 2, 64, 127, 2};
    const std::vector<float> part = s.logits(allowed);
    ASSERT_EQ(part.size(), allowed.size());
    for (std::size_t j = 0; j < allowed.size(); ++j) EXPECT_NEAR(part[j], all[allowed[j]], 1e-5f * std::max(1.0f, std::abs(all[allowed[j]])));
    EXPECT_TRUE(s.logits(std::vector<std::int32_t>{}).empty());
    Session::Generation g = s.generate(p, 5, allowed, true);
    ASSERT_EQ(g.tokens.size(), 5u);
    ASSERT_EQ(g.step_logits.size(), 5u);
    for (std::size_t k = 0; k < 5; ++k) {
      EXPECT_NE(std::find(allowed.begin(), allowed.end(), g.tokens[k]), allowed.end());
      const auto& l = g.step_logits[k];
      ASSERT_EQ(l.size(), allowed.size());
      const auto best = std::max_element(l.begin(), l.end()) - l.begin();
      EXPECT_EQ(g.tokens[k], allowed[static_cast<std::size_t>(best)]);
    }
    // The same steps by hand with the full vocabulary.
    Session h(model);
    Session::Generation unconstrained = h.generate(p, 4);
    Session r(model);
    Prompt q = p;
    for (int k = 0; k < 4; ++k) {
      r.prefill(q);
      const auto l = r.logits();
      const auto best = static_cast<std::int32_t>(std::max_element(l.begin(), l.end()) - l.begin());
      EXPECT_EQ(unconstrained.tokens[static_cast<std::size_t>(k)], best);
      q.add_token(best);
    }
    EXPECT_TRUE(unconstrained.step_logits.empty());
    EXPECT_CONTAINS(error_of([&] { s.logits({0, 128}); }), "128");
    EXPECT_CONTAINS(error_of([&] { s.generate(p, 1, {-1}); }), "-1");
  }
  {  // Ties take the lowest id, in the full vocabulary and in an allowed list given high-first.
    auto model = Qwen3Model::load((dir_ / "b").string());
    Session s(model);
    Prompt p(c.hidden_size);
    p.add_tokens({1, 2, 3});
    s.prefill(p);
    const auto l = s.logits();
    ASSERT_EQ(l[3], l[7]);
    ASSERT_EQ(l[11], l[12]);
    ASSERT_NE(l[3], 0.0f);
    const std::int32_t want = l[3] > 0 ? 3 : 11;
    EXPECT_EQ(s.generate(p, 1).tokens.at(0), want);
    EXPECT_EQ(s.generate(p, 1, {12, 11, 7, 3}).tokens.at(0), want);
    EXPECT_EQ(s.generate(p, 1, {50, 40, 30}).tokens.at(0), 30);  // all 0: lowest id
  }
}

TEST_F(Qwen3Test, BadFilesNameFileAndTensor) {
  const TinyModel m = random_model(config_a(), 11);
  const auto tensors = tensors_of(m, DType::F32);
  auto write_with = [&](const std::string& name, const std::vector<TensorData>& ts) {
    const fs::path d = dir_ / name;
    fs::create_directories(d);
    save_qwen3_config(m.config, (d / "config.json").string());
    write_safetensors((d / "model.safetensors").string(), ts);
    return d;
  };
  {  // truncated file
    const fs::path d = write_with("trunc", tensors);
    const auto file = d / "model.safetensors";
    fs::resize_file(file, fs::file_size(file) - 100);
    const std::string e = error_of([&] { Qwen3Model::load(d.string()); });
    EXPECT_CONTAINS(e, "model.safetensors");
  }
  {  // missing tensor
    auto ts = tensors;
    ts.erase(std::remove_if(ts.begin(), ts.end(), [](const TensorData& t) {
               return t.name == "model.layers.1.mlp.up_proj.weight";
             }), ts.end());
    const fs::path d = write_with("missing", ts);
    const std::string e = error_of([&] { Qwen3Model::load(d.string()); });
    EXPECT_CONTAINS(e, "model.layers.1.mlp.up_proj.weight");
    EXPECT_CONTAINS(e, "missing");
    EXPECT_CONTAINS(e, d.string());
  }
  {  // wrong shape
    auto ts = tensors;
    for (auto& t : ts)
      if (t.name == "model.layers.0.self_attn.k_proj.weight") {
        std::vector<float> v(47 * 64, 0.5f);
        t = TensorData::from_float(t.name, DType::F32, {47, 64}, v);
      }
    const fs::path d = write_with("shape", ts);
    const std::string e = error_of([&] { Qwen3Model::load(d.string()); });
    EXPECT_CONTAINS(e, "model.layers.0.self_attn.k_proj.weight");
    EXPECT_CONTAINS(e, "[47, 64]");
    EXPECT_CONTAINS(e, "model.safetensors");
  }
  for (const std::string name : {"model.layers.0.mlp.gate_proj.weight", "model.norm.weight"}) {
    // integer dtype on a linear layer and on a norm weight
    auto ts = tensors;
    for (auto& t : ts)
      if (t.name == name) {
        std::int64_t numel = 1;
        for (auto dd : t.shape) numel *= dd;
        t = TensorData::from_bytes(t.name, DType::I32, t.shape,
                                   std::vector<std::uint8_t>(static_cast<std::size_t>(numel) * 4, 0));
      }
    const fs::path d = write_with("i32_" + std::to_string(name.size()), ts);
    const std::string e = error_of([&] { Qwen3Model::load(d.string()); });
    EXPECT_CONTAINS(e, name);
    EXPECT_CONTAINS(e, "I32");
    EXPECT_CONTAINS(e, "model.safetensors");
  }
  {  // bad config.json: a field of the wrong type, and a missing file
    const fs::path d = write_with("config", tensors);
    std::ofstream(d / "config.json") << "{\"model_type\": \"qwen3\", \"vocab_size\": 128, "
                                        "\"hidden_size\": \"sixty-four\"}";
    const std::string e = error_of([&] { Qwen3Model::load(d.string()); });
    EXPECT_CONTAINS(e, "config.json");
    EXPECT_CONTAINS(e, "hidden_size");
    fs::remove(d / "config.json");
    EXPECT_CONTAINS(error_of([&] { Qwen3Model::load(d.string()); }), "config.json");
    EXPECT_CONTAINS(error_of([&] { Qwen3Model::load((dir_ / "nowhere").string()); }), "nowhere");
  }
  {  // Q8 needs widths that are multiples of 32
    Qwen3Config c = tiny_config(40, 48, 64, 1, 2, 1, 24, true);
    const TinyModel odd = random_model(c, 12);
    write_model(odd, dir_ / "odd");
    RuntimeOptions opt;
    opt.format = WeightFormat::Q8;
    const std::string e = error_of([&] { Qwen3Model::load((dir_ / "odd").string(), opt); });
    EXPECT_CONTAINS(e, "model.safetensors");
    EXPECT_CONTAINS(e, "tensor");
    EXPECT_NO_THROW(Qwen3Model::load((dir_ / "odd").string()));  // fp32 accepts them
  }
}

TEST_F(Qwen3Test, PromptErrors) {
  const TinyModel m = random_model(config_a(), 13);
  write_model(m, dir_ / "a");
  RuntimeOptions opt;
  opt.max_context = 12;
  auto model = Qwen3Model::load((dir_ / "a").string(), opt);
  Session s(model);
  EXPECT_EQ(s.capacity(), 12);
  EXPECT_CONTAINS(error_of([&] { s.logits(); }), "no positions");
  EXPECT_CONTAINS(error_of([&] { s.prefill(Prompt(64)); }), "empty");
  Prompt big(64);
  big.add_tokens(std::vector<std::int32_t>(13, 1));
  EXPECT_CONTAINS(error_of([&] { s.prefill(big); }), "13");
  Prompt oov(64);
  oov.add_tokens({1, 2, 128});
  const std::string e = error_of([&] { s.prefill(oov); });
  EXPECT_CONTAINS(e, "128");
  EXPECT_CONTAINS(e, "position 2");
  Prompt wide(32);
  wide.add_token(1);
  EXPECT_CONTAINS(error_of([&] { s.prefill(wide); }), "hidden size 32");
  // A failed prefill leaves the cache as it was.
  Prompt ok(64);
  ok.add_tokens(std::vector<std::int32_t>(12, 2));
  s.prefill(ok);
  EXPECT_EQ(s.position(), 12);
  EXPECT_CONTAINS(error_of([&] { s.prefill(oov); }), "outside");
  EXPECT_EQ(s.position(), 12);
  EXPECT_CONTAINS(error_of([&] { s.append_token(3); }), "full");
  EXPECT_CONTAINS(error_of([&] { s.append_token(128); }), "128");
  RuntimeOptions neg;
  neg.max_context = -1;
  EXPECT_CONTAINS(error_of([&] { Qwen3Model::load((dir_ / "a").string(), neg); }), "max_context");
  EXPECT_EQ(Session(Qwen3Model::load((dir_ / "a").string())).capacity(), 512);  // min(512, 4096)
}

TEST_F(Qwen3Test, ThreadsChangeNothingButSpeed) {
  const TinyModel m = random_model(config_a(), 14);
  write_model(m, dir_ / "a");
  for (WeightFormat f : {WeightFormat::F32, WeightFormat::BF16, WeightFormat::Q8}) {
    RuntimeOptions o1, o2;
    o1.format = o2.format = f;
    o1.threads = 1;
    o2.threads = 2;
    Session s1(Qwen3Model::load((dir_ / "a").string(), o1));
    Session s2(Qwen3Model::load((dir_ / "a").string(), o2));
    const Prompt p = mixed_prompt(m.config, 5);
    std::vector<float> a1, a2;
    s1.prefill(p, &a1);
    s2.prefill(p, &a2);
    EXPECT_LT(max_rel_diff(a1, a2), 1e-5) << to_string(f);
    for (std::int32_t t : {9, 99}) {
      s1.append_token(t);
      s2.append_token(t);
      EXPECT_LT(max_rel_diff(s1.logits(), s2.logits()), 1e-5) << to_string(f);
    }
  }
}

// ---------------------------------------------------------------- candidate-tree decoding

namespace {

using TreeNode = Session::TreeNode;

// A tree of `count` nodes with tokens drawn from `tokens`; each node hangs under the prompt
// or a random earlier node, so depths, sibling sets and subtrees vary.
std::vector<TreeNode> random_tree(int count, const std::vector<std::int32_t>& tokens, std::mt19937& rng) {
  std::vector<TreeNode> nodes;
  for (int j = 0; j < count; ++j) {
    TreeNode node;
    node.token = tokens[rng() % tokens.size()];
    const int pick = static_cast<int>(rng() % static_cast<unsigned>(j + 1));  // j: under the prompt
    node.parent = pick == j ? Session::kPromptParent : pick;
    nodes.push_back(node);
  }
  return nodes;
}

// The BLA tree over three action ids: each first value (nodes 0..2), then each first value
// followed by each second value (nodes 3 + 3 * v + w).
std::vector<TreeNode> full_action_tree(const std::vector<std::int32_t>& acts) {
  std::vector<TreeNode> nodes;
  for (std::int32_t a : acts) nodes.push_back({a, Session::kPromptParent});
  for (std::int32_t v = 0; v < 3; ++v)
    for (std::int32_t b : acts) nodes.push_back({b, v});
  return nodes;
}

// The tokens from the tree's top down to `node`, itself last.
std::vector<std::int32_t> path_to(const std::vector<TreeNode>& nodes, std::int32_t node) {
  std::vector<std::int32_t> path;
  for (std::int32_t j = node; j != Session::kPromptParent; j = nodes[static_cast<std::size_t>(j)].parent)
    path.insert(path.begin(), nodes[static_cast<std::size_t>(j)].token);
  return path;
}

// Logits over `allowed` (the vocabulary when empty) after prefill(prompt) and decode steps
// of `path`, on a fresh session: the sequential decoder the tree replaces.
std::vector<float> sequential_logits(const std::shared_ptr<const Qwen3Model>& model, const Prompt& prompt,
                                     const std::vector<std::int32_t>& path, const std::vector<std::int32_t>& allowed) {
  Session s(model);
  s.prefill(prompt);
  for (std::int32_t t : path) s.append_token(t);
  return allowed.empty() ? s.logits() : s.logits(allowed);
}

std::vector<float> row_of(const Session::TreeLogits& t, const float* row) {
  return std::vector<float>(row, row + t.width);
}

// Greedy over `row` as generate() chooses: the largest logit, ties to the lowest id.
std::int32_t greedy(const std::vector<float>& row, const std::vector<std::int32_t>& allowed) {
  std::size_t best = 0;
  for (std::size_t j = 1; j < row.size(); ++j)
    if (row[j] > row[best] || (row[j] == row[best] && allowed[j] < allowed[best])) best = j;
  return allowed[best];
}

// A prompt sharing `instruction` as its prefix, then 1..4 random embedding rows, then 0..2
// random tokens (the BLA layout, with varying lengths).
Prompt windowed_prompt(const Qwen3Config& c, const std::vector<std::int32_t>& instruction, std::mt19937& rng) {
  Prompt p(c.hidden_size);
  p.add_tokens(instruction);
  const std::int64_t rows = 1 + static_cast<std::int64_t>(rng() % 4);
  const auto brain = random_rows(rows, c.hidden_size, static_cast<unsigned>(rng()));
  p.add_embeddings(brain.data(), rows);
  p.add_tokens(random_ids(rng() % 3, c.vocab_size, rng));
  return p;
}

}  // namespace

// Over 12 random fp32 models (4 shapes: GQA, multi-head, untied, head_dim != hidden/heads,
// 1-3 layers), prompts of tokens and embeddings with a shared instruction prefix (so the
// tree pass reuses the cache), the BLA's 3 + 9 action tree and random trees of 10 nodes,
// logits over 3 ids or (every fourth window) the whole vocabulary: every tree row equals the sequential decoder's logits after that node's path, and the
// greedy walk over the 3 + 9 tree picks the tokens generate() picks. Measured: max
// |diff| 7.2e-7 of max(1, max |logit|) with the avx512-vnni kernels (their decode kernel
// sums in another order than the batched one), 0 with BLA_KERNEL_ISA=avx2; asserted below
// 1e-5.
TEST_F(Qwen3Test, TreeRowsEqualSequentialDecodingOverRandomModels) {
  const std::vector<Qwen3Config> shapes = {config_a(), config_b(), tiny_config(64, 32, 64, 1, 2, 1, 16, true),
                                           tiny_config(96, 64, 96, 2, 8, 2, 8, false)};
  std::mt19937 rng(31);
  double worst = 0;
  int rows_checked = 0, walks = 0;
  for (std::size_t shape = 0; shape < shapes.size(); ++shape) {
    for (unsigned seed = 0; seed < 3; ++seed) {
      const Qwen3Config& c = shapes[shape];
      const TinyModel m = random_model(c, 100 + 10 * static_cast<unsigned>(shape) + seed);
      const fs::path dir = dir_ / ("m" + std::to_string(shape) + "_" + std::to_string(seed));
      write_model(m, dir);
      RuntimeOptions opt;
      opt.threads = 1 + static_cast<int>(seed % 2);
      auto model = Qwen3Model::load(dir.string(), opt);
      Session tree_session(model), prefill_session(model);
      const auto instruction = random_ids(4 + rng() % 8, c.vocab_size, rng);
      for (int window = 0; window < 4; ++window) {
        const Prompt p = windowed_prompt(c, instruction, rng);
        std::vector<std::int32_t> acts = random_ids(3, c.vocab_size, rng);
        std::sort(acts.begin(), acts.end());
        // The BLA tree, then a random one; both through the same session, prefix reused.
        for (int kind = 0; kind < 2; ++kind) {
          const auto nodes = kind == 0 ? full_action_tree(acts) : random_tree(10, acts, rng);
          const std::vector<std::int32_t> allowed = window == 3 ? std::vector<std::int32_t>{} : acts;
          const Session::TreeLogits t = tree_session.prefill_tree(p, nodes, allowed);
          EXPECT_EQ(t.reused_positions, prefill_session.prefill(p));
          ASSERT_EQ(t.width, allowed.empty() ? c.vocab_size : 3);
          ASSERT_EQ(t.rows.size(), (1 + nodes.size()) * static_cast<std::size_t>(t.width));
          EXPECT_EQ(tree_session.position(), p.size());
          const double d0 = max_rel_diff(row_of(t, t.prompt_row()), sequential_logits(model, p, {}, allowed));
          EXPECT_LT(d0, 1e-5) << "prompt row";
          worst = std::max(worst, d0);
          for (std::size_t j = 0; j < nodes.size(); ++j) {
            const auto path = path_to(nodes, static_cast<std::int32_t>(j));
            const double d = max_rel_diff(row_of(t, t.node_row(j)), sequential_logits(model, p, path, allowed));
            EXPECT_LT(d, 1e-5) << "shape " << shape << " seed " << seed << " node " << j << " depth " << path.size();
            worst = std::max(worst, d);
            ++rows_checked;
          }
          if (kind == 0 && !allowed.empty()) {
            // The greedy walk: prompt row, then node v, then node 3 + 3 v + w.
            const std::int32_t a = greedy(row_of(t, t.prompt_row()), acts);
            const auto v = static_cast<std::size_t>(std::find(acts.begin(), acts.end(), a) - acts.begin());
            const std::int32_t b = greedy(row_of(t, t.node_row(v)), acts);
            const auto w = static_cast<std::size_t>(std::find(acts.begin(), acts.end(), b) - acts.begin());
            const std::int32_t e = greedy(row_of(t, t.node_row(3 + 3 * v + w)), acts);
            Session fresh(model);
            EXPECT_EQ(fresh.generate(p, 3, acts).tokens, (std::vector<std::int32_t>{a, b, e}));
            ++walks;
          }
        }
      }
    }
  }
  std::printf("tree vs sequential: %d node rows, %d greedy walks, max |diff| / max(1, max |logit|) = %.2e\n",
              rows_checked, walks, worst);
}

// An independent check of the tree pass: node rows against the double-precision reference
// recomputing prompt + path from scratch.
TEST_F(Qwen3Test, TreeRowsMatchDoubleReference) {
  const TinyModel m = random_model(config_a(), 41);
  write_model(m, dir_ / "a");
  auto model = Qwen3Model::load((dir_ / "a").string());
  Session s(model);
  const Prompt p = mixed_prompt(m.config, 42);
  std::mt19937 rng(43);
  const auto nodes = random_tree(8, {5, 17, 3, 90}, rng);
  const Session::TreeLogits t = s.prefill_tree(p, nodes);
  const std::size_t V = static_cast<std::size_t>(m.config.vocab_size);
  const Mat want = reference_logits(m, p);
  EXPECT_LT(max_rel_diff(t.prompt_row(), want.data() + (p.size() - 1) * static_cast<std::int64_t>(V), V), 1e-5);
  for (std::size_t j = 0; j < nodes.size(); ++j) {
    Prompt q = p;
    q.add_tokens(path_to(nodes, static_cast<std::int32_t>(j)));
    const Mat w = reference_logits(m, q);
    EXPECT_LT(max_rel_diff(t.node_row(j), w.data() + (q.size() - 1) * static_cast<std::int64_t>(V), V), 1e-5)
        << "node " << j;
  }
}

// After a tree pass the cache holds the prompt and nothing of the nodes: logits(), a longer
// prefill, a prefill of the next window and a sequential generate() all behave as after
// prefill(prompt) (compared with a session that did exactly that, and with fresh ones).
TEST_F(Qwen3Test, TreeLeavesTheCacheHoldingThePromptOnly) {
  const TinyModel m = random_model(config_b(), 44);
  write_model(m, dir_ / "b");
  auto model = Qwen3Model::load((dir_ / "b").string());
  const Qwen3Config& c = m.config;
  std::mt19937 rng(45);
  const auto instruction = random_ids(9, c.vocab_size, rng);
  const std::vector<std::int32_t> acts = {20, 21, 22};
  const Prompt p = windowed_prompt(c, instruction, rng);
  const Prompt next = windowed_prompt(c, instruction, rng);
  auto tree_then = [&] {
    auto s = std::make_unique<Session>(model);
    s->prefill_tree(p, full_action_tree(acts), acts);
    return s;
  };
  auto plain_then = [&] {
    auto s = std::make_unique<Session>(model);
    s->prefill(p);
    return s;
  };
  {
    auto s = tree_then();
    EXPECT_EQ(s->position(), p.size());
    EXPECT_LT(max_rel_diff(s->logits(), sequential_logits(model, p, {}, {})), 1e-5);
  }
  {  // prompt + tokens: all of the prompt reused, the node slots recomputed as positions
    auto s = tree_then();
    Prompt longer = p;
    longer.add_tokens({21, 7, 22});
    EXPECT_EQ(s->prefill(longer), p.size());
    EXPECT_LT(max_rel_diff(s->logits(), sequential_logits(model, longer, {}, {})), 1e-5);
  }
  {  // the next window: the instruction prefix reused as after prefill(p)
    auto s = tree_then();
    auto r = plain_then();
    EXPECT_EQ(s->prefill(next), r->prefill(next));
    EXPECT_LT(max_rel_diff(s->logits(), r->logits()), 1e-5);
  }
  {  // a sequential decision afterwards equals one on a fresh session
    auto s = tree_then();
    Session fresh(model);
    const auto a = s->generate(next, 3, acts, true);
    const auto b = fresh.generate(next, 3, acts, true);
    EXPECT_EQ(a.tokens, b.tokens);
    for (std::size_t k = 0; k < 3; ++k) EXPECT_LT(max_rel_diff(a.step_logits[k], b.step_logits[k]), 1e-5);
    EXPECT_EQ(a.reused_positions, static_cast<std::int64_t>(instruction.size()));
  }
  {  // tree after tree, and the same prompt twice: all but its last position reused
    auto s = tree_then();
    const auto t = s->prefill_tree(p, full_action_tree(acts), acts);
    EXPECT_EQ(t.reused_positions, p.size() - 1);
    const auto u = s->prefill_tree(next, full_action_tree(acts), acts);
    EXPECT_EQ(u.reused_positions, static_cast<std::int64_t>(instruction.size()));
    Session fresh(model);
    const auto f = fresh.prefill_tree(next, full_action_tree(acts), acts);
    EXPECT_LT(max_rel_diff(u.rows, f.rows), 1e-5);
  }
  {  // no nodes: the prompt row alone, as logits(allowed)
    Session s(model);
    const auto t = s.prefill_tree(p, {}, acts);
    ASSERT_EQ(t.rows.size(), 3u);
    EXPECT_LT(max_rel_diff(t.rows, sequential_logits(model, p, {}, acts)), 1e-5);
  }
}

TEST_F(Qwen3Test, TreeErrors) {
  const TinyModel m = random_model(config_a(), 46);
  write_model(m, dir_ / "a");
  RuntimeOptions opt;
  opt.max_context = 12;
  Session s(Qwen3Model::load((dir_ / "a").string(), opt));
  Prompt p(m.config.hidden_size);
  p.add_tokens({1, 2, 3, 4, 5, 6, 7, 8});
  EXPECT_CONTAINS(error_of([&] { s.prefill_tree(p, {{3, -1}, {4, 1}}); }), "node 1 has parent 1");
  EXPECT_CONTAINS(error_of([&] { s.prefill_tree(p, {{3, -2}}); }), "parent -2");
  EXPECT_CONTAINS(error_of([&] { s.prefill_tree(p, {{128, -1}}); }), "token id 128");
  EXPECT_CONTAINS(error_of([&] { s.prefill_tree(p, {{1, -1}}, {0, 200}); }), "200");
  EXPECT_CONTAINS(error_of([&] { s.prefill_tree(p, full_action_tree({1, 2, 3})); }), "12 tree nodes");
  EXPECT_CONTAINS(error_of([&] { s.prefill_tree(Prompt(m.config.hidden_size), {}); }), "empty prompt");
  EXPECT_EQ(s.position(), 0);  // nothing ran
  EXPECT_EQ(s.prefill_tree(p, {{3, -1}, {4, 0}, {5, 0}, {6, 2}}).rows.size(), 5u * 128u);  // 8 + 4 fit
  EXPECT_EQ(s.position(), 8);
}

// bf16 and q8 storage: the tree pass batches rows the sequential decoder computes one at a
// time (matrix product vs matrix-vector kernels), so rows agree to rounding, not bits; the
// AVX-512 q8 decode kernel (n == 1) has its own activation layout, so q8 rows differ more.
// Measured over 30 prompts x 13 rows: max |diff| / logit range bf16 2.5e-7, q8 3.2e-3
// (avx512-vnni; both 0 with BLA_KERNEL_ISA=avx2); asserted below 1e-5 and 1e-2. Greedy walks equal generate() wherever each
// step's top two logits are further apart than twice that bound.
TEST_F(Qwen3Test, TreeMatchesSequentialInBf16AndQ8) {
  const Qwen3Config c = tiny_config(256, 128, 256, 2, 4, 2, 32, true);
  const TinyModel m = random_model(c, 47);
  write_model(m, dir_ / "m");
  std::mt19937 rng(48);
  for (WeightFormat f : {WeightFormat::BF16, WeightFormat::Q8}) {
    const double bound = f == WeightFormat::BF16 ? 1e-5 : 1e-2;  // of the logit range
    RuntimeOptions opt;
    opt.format = f;
    opt.threads = 2;
    auto model = Qwen3Model::load((dir_ / "m").string(), opt);
    Session s(model);
    const auto instruction = random_ids(10, c.vocab_size, rng);
    double worst = 0;
    int compared = 0;
    for (int trial = 0; trial < 30; ++trial) {
      const Prompt p = windowed_prompt(c, instruction, rng);
      std::vector<std::int32_t> acts = random_ids(3, c.vocab_size, rng);
      std::sort(acts.begin(), acts.end());
      const auto nodes = full_action_tree(acts);
      const auto t = s.prefill_tree(p, nodes, acts);
      const std::vector<float> full = sequential_logits(model, p, {}, {});
      const auto [lo, hi] = std::minmax_element(full.begin(), full.end());
      const double range = *hi - *lo;
      auto diff = [&](const float* row, const std::vector<float>& want) {
        double d = 0;
        for (std::size_t j = 0; j < want.size(); ++j) d = std::max(d, static_cast<double>(std::abs(row[j] - want[j])));
        return d / range;
      };
      worst = std::max(worst, diff(t.prompt_row(), sequential_logits(model, p, {}, acts)));
      for (std::size_t j = 0; j < nodes.size(); ++j)
        worst = std::max(worst, diff(t.node_row(j), sequential_logits(model, p, path_to(nodes, static_cast<std::int32_t>(j)), acts)));
      // The walk, where no step is close to a tie.
      const Session::Generation g = Session(model).generate(p, 3, acts, true);
      bool clear = true;
      for (const auto& l : g.step_logits) {
        std::vector<float> sorted = l;
        std::sort(sorted.begin(), sorted.end());
        clear = clear && sorted[2] - sorted[1] > 2 * bound * range;
      }
      if (!clear) continue;
      const std::int32_t a = greedy(row_of(t, t.prompt_row()), acts);
      const auto v = static_cast<std::size_t>(std::find(acts.begin(), acts.end(), a) - acts.begin());
      const std::int32_t b = greedy(row_of(t, t.node_row(v)), acts);
      const auto w = static_cast<std::size_t>(std::find(acts.begin(), acts.end(), b) - acts.begin());
      const std::int32_t e = greedy(row_of(t, t.node_row(3 + 3 * v + w)), acts);
      EXPECT_EQ(g.tokens, (std::vector<std::int32_t>{a, b, e})) << to_string(f) << " trial " << trial;
      ++compared;
    }
    std::printf("%s tree vs sequential: max |diff| / logit range %.2e, %d of 30 walks compared\n", to_string(f),
                worst, compared);
    EXPECT_LT(worst, bound) << to_string(f);
    EXPECT_GE(compared, 20) << to_string(f);
  }
}
