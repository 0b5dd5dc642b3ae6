// The LibTorch Qwen3 (bla_train, written from transformers' modeling_qwen3.py) on its own —
// HF parameter names, tied head, gradients, KV cache, save/load — and as the reference the
// runtime (bla::lm::Qwen3Model / Session) is tested against, on random checkpoints in HF
// layout: small shapes (head_dim != hidden / heads, GQA, tied and untied), Qwen3-0.6B shapes
// with fewer layers, and the runtime's bf16 / q8 storage against torch fp32.
#include <gtest/gtest.h>

#include <torch/nn/functional/loss.h>
#include <torch/types.h>
#include <torch/utils.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <map>
#include <random>
#include <string>
#include <unistd.h>
#include <vector>

#include "bla_drone/io/safetensors.h"
#include "bla_drone/lm/config.h"
#include "bla_drone/lm/kernels.h"
#include "bla_drone/lm/qwen3.h"
#include "bla_drone/train/qwen3.h"

namespace {

namespace fs = std::filesystem;
using bla::io::DType;
using bla::lm::Prompt;
using bla::lm::Qwen3Config;
using bla::lm::Qwen3Model;
using bla::lm::RuntimeOptions;
using bla::lm::Session;
using bla::lm::WeightFormat;
using bla::train::Qwen3ForCausalLM;
using bla::train::Qwen3ForwardOptions;
using bla::train::Qwen3KvCache;

class TempDir {
 public:
  explicit TempDir(const std::string& tag) {
    static int counter = 0;
    path_ = (fs::temp_directory_path() /
             ("bla_torch_qwen3_" + tag + "_" + std::to_string(::getpid()) + "_" + std::to_string(counter++)))
                .string();
    fs::remove_all(path_);
    fs::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path_, ec);
  }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

// hidden 64 with 4 heads of 32 (q/o width 128 != hidden), 2 kv heads, 3 layers.
Qwen3Config small_config(bool tied) {
  Qwen3Config c;
  c.vocab_size = 300;
  c.hidden_size = 64;
  c.intermediate_size = 160;
  c.num_hidden_layers = 3;
  c.num_attention_heads = 4;
  c.num_key_value_heads = 2;
  c.head_dim = 32;
  c.rope_theta = 10000.0;
  c.rms_norm_eps = 1e-6;
  c.max_position_embeddings = 512;
  c.tie_word_embeddings = tied;
  c.bos_token_id = -1;
  c.eos_token_ids = {299};
  c.torch_dtype = "float32";
  return c;
}

struct CheckpointFaults {
  std::string skip;       // tensor left out
  std::string bad_shape;  // tensor written with one extra row
};

// A random checkpoint in HF layout: linear and embedding weights N(0, 0.02), norm weights
// 1 + N(0, 0.1). Written as DIR/config.json + DIR/model.safetensors in `dtype`.
void write_random_checkpoint(const Qwen3Config& c, const std::string& dir, DType dtype, std::uint64_t seed,
                             const CheckpointFaults& faults = {}) {
  fs::create_directories(dir);
  Qwen3Config cfg = c;
  cfg.torch_dtype = dtype == DType::F32 ? "float32" : "bfloat16";
  bla::lm::save_qwen3_config(cfg, dir + "/config.json");
  torch::manual_seed(seed);
  std::vector<bla::io::TensorData> tensors;
  for (auto [name, shape] : bla::lm::expected_tensor_shapes(c)) {
    if (name == faults.skip) continue;
    if (name == faults.bad_shape) shape[0] += 1;
    torch::Tensor t = shape.size() == 1 ? 1.0 + 0.1 * torch::randn(shape) : 0.02 * torch::randn(shape);
    tensors.push_back(bla::io::TensorData::from_float(name, dtype, shape, t.data_ptr<float>(),
                                                      static_cast<std::size_t>(t.numel())));
  }
  bla::io::write_safetensors(dir + "/model.safetensors", tensors, {{"format", "pt"}});
}

// One stretch of a prompt: token ids, or caller embeddings [n, hidden] fp32.
struct Piece {
  std::vector<std::int32_t> ids;
  torch::Tensor rows;
};

Piece tokens(std::vector<std::int32_t> ids) { return Piece{std::move(ids), {}}; }
Piece embeddings(std::int64_t n, std::int64_t hidden, double std_dev) {
  return Piece{{}, std_dev * torch::randn({n, hidden})};
}

std::vector<std::int32_t> random_ids(std::int64_t n, std::int64_t vocab, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_int_distribution<std::int32_t> dist(0, static_cast<std::int32_t>(vocab - 1));
  std::vector<std::int32_t> ids(n);
  for (auto& id : ids) id = dist(rng);
  return ids;
}

std::int64_t pieces_length(const std::vector<Piece>& pieces) {
  std::int64_t n = 0;
  for (const auto& p : pieces) n += p.rows.defined() ? p.rows.size(0) : static_cast<std::int64_t>(p.ids.size());
  return n;
}

// The torch input for `pieces`: [1, T, hidden].
torch::Tensor torch_inputs(Qwen3ForCausalLM& m, const std::vector<Piece>& pieces) {
  std::vector<torch::Tensor> parts;
  for (const auto& p : pieces) {
    if (p.rows.defined()) {
      parts.push_back(p.rows.unsqueeze(0).to(m->dtype()));
    } else {
      std::vector<std::int64_t> ids(p.ids.begin(), p.ids.end());
      parts.push_back(m->embed(torch::tensor(ids, torch::kInt64).unsqueeze(0)));
    }
  }
  return torch::cat(parts, 1);
}

Prompt runtime_prompt(std::int64_t hidden, const std::vector<Piece>& pieces) {
  Prompt prompt(hidden);
  for (const auto& p : pieces) {
    if (p.rows.defined()) {
      auto rows = p.rows.contiguous();
      prompt.add_embeddings(rows.data_ptr<float>(), rows.size(0));
    } else {
      prompt.add_tokens(p.ids);
    }
  }
  return prompt;
}

// Logits of every position of `pieces` + `decode_ids`, by the torch module: [T, vocab] fp32.
torch::Tensor reference_logits(Qwen3ForCausalLM& m, std::vector<Piece> pieces,
                               const std::vector<std::int32_t>& decode_ids) {
  torch::NoGradGuard no_grad;
  if (!decode_ids.empty()) pieces.push_back(tokens(decode_ids));
  return m->forward(torch_inputs(m, pieces))[0].to(torch::kFloat32).contiguous();
}

// Runtime logits against reference rows.
struct Diff {
  double max_abs = 0;
  double scale = 0;  // max |reference logit|
  double sum_sq_diff = 0, sum_sq_ref = 0;
  std::int64_t rows = 0;
  std::int64_t argmax_same = 0;

  void add(const float* got, const torch::Tensor& want_row) {
    const float* want = want_row.data_ptr<float>();
    const std::int64_t n = want_row.numel();
    std::int64_t a_got = 0, a_want = 0;
    for (std::int64_t i = 0; i < n; ++i) {
      max_abs = std::max(max_abs, static_cast<double>(std::fabs(got[i] - want[i])));
      scale = std::max(scale, static_cast<double>(std::fabs(want[i])));
      sum_sq_diff += static_cast<double>(got[i] - want[i]) * (got[i] - want[i]);
      sum_sq_ref += static_cast<double>(want[i]) * want[i];
      if (got[i] > got[a_got]) a_got = i;
      if (want[i] > want[a_want]) a_want = i;
    }
    ++rows;
    if (a_got == a_want) ++argmax_same;
  }
  void add(const Diff& o) {
    max_abs = std::max(max_abs, o.max_abs);
    scale = std::max(scale, o.scale);
    sum_sq_diff += o.sum_sq_diff;
    sum_sq_ref += o.sum_sq_ref;
    rows += o.rows;
    argmax_same += o.argmax_same;
  }
  double relative() const { return scale > 0 ? max_abs / scale : max_abs; }
  // rms(diff) / rms(reference logits)
  double rms_relative() const { return sum_sq_ref > 0 ? std::sqrt(sum_sq_diff / sum_sq_ref) : 0.0; }
};

struct RuntimeRun {
  Diff prefill, decode;
  Diff all() const {
    Diff d = prefill;
    d.add(decode);
    return d;
  }
};

// Loads `dir` into the runtime, prefills `pieces` (every position's logits) and appends
// `decode_ids` one at a time, comparing with `ref` [prompt + decode, vocab].
RuntimeRun run_runtime(const std::string& dir, WeightFormat format, const std::vector<Piece>& pieces,
                       const std::vector<std::int32_t>& decode_ids, const torch::Tensor& ref) {
  RuntimeOptions opts;
  opts.format = format;
  opts.threads = 2;
  auto model = Qwen3Model::load(dir, opts);
  const std::int64_t V = model->config().vocab_size;
  Session session(model);
  const Prompt prompt = runtime_prompt(model->config().hidden_size, pieces);
  std::vector<float> all;
  const std::int64_t reused = session.prefill(prompt, &all);
  RuntimeRun run;
  EXPECT_EQ(reused, 0);
  const std::int64_t n = prompt.size();
  EXPECT_EQ(static_cast<std::int64_t>(all.size()), n * V);
  if (static_cast<std::int64_t>(all.size()) != n * V) return run;
  for (std::int64_t pos = 0; pos < n; ++pos) run.prefill.add(all.data() + pos * V, ref[pos]);
  // The last prefill row is also what logits() reports.
  const auto last = session.logits();
  EXPECT_EQ(static_cast<std::int64_t>(last.size()), V);
  for (std::int64_t i = 0; i < V && i < static_cast<std::int64_t>(last.size()); ++i) {
    EXPECT_EQ(last[i], all[(n - 1) * V + i]) << "logits() differs from the last prefill row at " << i;
  }
  for (std::size_t j = 0; j < decode_ids.size(); ++j) {
    session.append_token(decode_ids[j]);
    EXPECT_EQ(session.position(), n + static_cast<std::int64_t>(j) + 1);
    const auto lg = session.logits();
    EXPECT_EQ(static_cast<std::int64_t>(lg.size()), V);
    if (static_cast<std::int64_t>(lg.size()) == V) run.decode.add(lg.data(), ref[n + static_cast<std::int64_t>(j)]);
  }
  return run;
}

// Wall and process CPU time of each phase of a test, printed as it goes.
class Stopwatch {
 public:
  void lap(const std::string& what) {
    const auto wall = std::chrono::steady_clock::now();
    const std::clock_t cpu = std::clock();
    std::printf("[time] %s: %.2f s wall, %.2f s cpu\n", what.c_str(),
                std::chrono::duration<double>(wall - wall_).count(),
                static_cast<double>(cpu - cpu_) / CLOCKS_PER_SEC);
    wall_ = wall;
    cpu_ = cpu;
  }

 private:
  std::chrono::steady_clock::time_point wall_ = std::chrono::steady_clock::now();
  std::clock_t cpu_ = std::clock();
};

// Diff of two logit tables [T, vocab] fp32.
Diff diff_of(const torch::Tensor& got, const torch::Tensor& want) {
  Diff d;
  const auto g = got.to(torch::kFloat32).contiguous();
  for (std::int64_t t = 0; t < want.size(0); ++t) d.add(g[t].data_ptr<float>(), want[t]);
  return d;
}

// The GGML Q8_0 round trip of every 2-D weight (the runtime's q8 storage, kernels.h): blocks
// of kQ8Block inputs, d = max|w| / 127, q = roundf(w * (1 / d)), stored scale fp16(d).
// A plain loop: one pass over the weights, no temporaries.
void quantize_weights_q8_0(Qwen3ForCausalLM& m) {
  torch::NoGradGuard no_grad;
  for (auto& p : m->named_parameters()) {
    torch::Tensor& w = p.value();
    if (w.dim() != 2) continue;
    ASSERT_TRUE(w.is_contiguous() && w.scalar_type() == torch::kFloat32 && w.size(1) % bla::lm::kQ8Block == 0);
    float* x = w.data_ptr<float>();
    const std::int64_t blocks = w.numel() / bla::lm::kQ8Block;
    for (std::int64_t b = 0; b < blocks; ++b, x += bla::lm::kQ8Block) {
      float amax = 0.0f;
      for (int j = 0; j < bla::lm::kQ8Block; ++j) amax = std::max(amax, std::fabs(x[j]));
      const float d = amax / 127.0f;
      const float id = d != 0.0f ? 1.0f / d : 0.0f;
      const float stored = bla::io::f16_to_float(bla::io::float_to_f16(d));
      for (int j = 0; j < bla::lm::kQ8Block; ++j) x[j] = std::round(x[j] * id) * stored;
    }
  }
}

void report(const std::string& what, const Diff& d) {
  std::printf("[%s] max|diff| %.3g (max|logit| %.3g, ratio %.3g; rms ratio %.3g), argmax agrees %lld/%lld\n",
              what.c_str(), d.max_abs, d.scale, d.relative(), d.rms_relative(), static_cast<long long>(d.argmax_same),
              static_cast<long long>(d.rows));
}

// ------------------------------------------------------------------------------ torch module

TEST(TorchQwen3, ParametersCarryTheHuggingFaceNamesAndShapes) {
  for (bool tied : {true, false}) {
    const auto c = small_config(tied);
    Qwen3ForCausalLM m(c);
    std::map<std::string, std::vector<std::int64_t>> expected;
    for (const auto& [name, shape] : bla::lm::expected_tensor_shapes(c)) expected[name] = shape;
    std::map<std::string, std::vector<std::int64_t>> got;
    std::vector<std::string> order;
    std::int64_t count = 0;
    for (const auto& p : m->named_parameters()) {
      got[p.key()] = std::vector<std::int64_t>(p.value().sizes().begin(), p.value().sizes().end());
      order.push_back(p.key());
      EXPECT_TRUE(p.value().requires_grad()) << p.key();
      count += p.value().numel();
    }
    EXPECT_EQ(got, expected) << (tied ? "tied" : "untied");
    EXPECT_EQ(count, bla::lm::parameter_count(c));
    // transformers' order within a layer.
    ASSERT_GE(order.size(), 12u);
    EXPECT_EQ(order[0], "model.embed_tokens.weight");
    EXPECT_EQ(order[1], "model.layers.0.self_attn.q_proj.weight");
    EXPECT_EQ(order[5], "model.layers.0.self_attn.q_norm.weight");
    EXPECT_EQ(order[7], "model.layers.0.mlp.gate_proj.weight");
    EXPECT_EQ(order[10], "model.layers.0.input_layernorm.weight");
    EXPECT_EQ(order[11], "model.layers.0.post_attention_layernorm.weight");
    EXPECT_EQ(order.back(), tied ? "model.norm.weight" : "lm_head.weight");
    if (tied) {
      EXPECT_FALSE(m->lm_head);
      EXPECT_TRUE(m->head_weight().is_same(m->model->embed_tokens->weight));
    } else {
      EXPECT_FALSE(m->head_weight().is_same(m->model->embed_tokens->weight));
    }
    // transformers' init: N(0, 0.02) weights, unit norms.
    const double sd = m->model->layer_list[0]->mlp->up_proj->weight.std().item<double>();
    EXPECT_NEAR(sd, 0.02, 0.002);
    EXPECT_TRUE(torch::equal(m->model->norm->weight, torch::ones({c.hidden_size})));
  }
}

TEST(TorchQwen3, TiedHeadGradientIsTheSumOfBothUses) {
  // A tied model and an untied one holding the same numbers: the tied embedding's gradient
  // is the untied embedding's gradient plus the untied lm_head's.
  Qwen3ForCausalLM tied(small_config(true));
  Qwen3ForCausalLM untied(small_config(false));
  {
    torch::NoGradGuard no_grad;
    auto src = tied->named_parameters();
    for (auto& p : untied->named_parameters()) {
      if (p.key() == "lm_head.weight") {
        p.value().copy_(tied->model->embed_tokens->weight);
      } else {
        p.value().copy_(src[p.key()]);
      }
    }
  }
  auto ids = torch::randint(0, 300, {2, 9}, torch::kInt64);
  auto loss_of = [&](Qwen3ForCausalLM& m) {
    auto logits = m->forward(m->embed(ids));  // [2, 9, 300]
    auto l = logits.narrow(1, 0, 8).reshape({-1, 300});
    auto target = ids.narrow(1, 1, 8).reshape({-1});
    return torch::nn::functional::cross_entropy(l, target);
  };
  auto lt = loss_of(tied);
  auto lu = loss_of(untied);
  EXPECT_NEAR(lt.item<double>(), lu.item<double>(), 1e-6);
  lt.backward();
  lu.backward();
  for (const auto& p : tied->named_parameters()) {
    ASSERT_TRUE(p.value().grad().defined()) << p.key();
    EXPECT_GT(p.value().grad().abs().sum().item<double>(), 0.0) << p.key();
    EXPECT_TRUE(torch::isfinite(p.value().grad()).all().item<bool>()) << p.key();
  }
  auto expected = untied->model->embed_tokens->weight.grad() + untied->lm_head->weight.grad();
  auto got = tied->model->embed_tokens->weight.grad();
  EXPECT_LT((got - expected).abs().max().item<double>(), 1e-6 * (1.0 + expected.abs().max().item<double>()));
}

TEST(TorchQwen3, KvCacheDecodingMatchesTheFullSequence) {
  torch::NoGradGuard no_grad;
  torch::manual_seed(3);
  Qwen3ForCausalLM m(small_config(false));
  {
    // Norm weights away from 1 so that every parameter shapes the result.
    for (auto& p : m->named_parameters()) {
      if (p.value().dim() == 1) p.value().copy_(1.0 + 0.1 * torch::randn(p.value().sizes()));
    }
  }
  auto ids = torch::randint(0, 300, {1, 12}, torch::kInt64);
  auto full = m->forward(m->embed(ids));  // [1, 12, 300]
  const double scale = full.abs().max().item<double>();

  Qwen3KvCache cache(4);  // small reserve: the storage has to grow
  Qwen3ForwardOptions opt;
  opt.cache = &cache;
  auto first = m->forward(m->embed(ids.narrow(1, 0, 7)), opt);  // [1, 7, 300]
  EXPECT_EQ(cache.length(), 7);
  double worst = (first - full.narrow(1, 0, 7)).abs().max().item<double>();
  for (std::int64_t t = 7; t < 12; ++t) {
    auto step = m->forward(m->embed(ids.narrow(1, t, 1)), opt);  // [1, 1, 300]
    worst = std::max(worst, (step[0][0] - full[0][t]).abs().max().item<double>());
  }
  EXPECT_EQ(cache.length(), 12);
  // Keep 5 positions and recompute the rest in one pass (the bench's cached decision).
  cache.truncate(5);
  opt.logits_to_keep = 1;
  auto tail = m->forward(m->embed(ids.narrow(1, 5, 7)), opt);  // [1, 1, 300]
  ASSERT_EQ(tail.size(1), 1);
  worst = std::max(worst, (tail[0][0] - full[0][11]).abs().max().item<double>());
  std::printf("[torch cache vs full] max|diff| %.3g (logit scale %.3g)\n", worst, scale);
  EXPECT_LT(worst, 1e-5 * scale);
  EXPECT_THROW(cache.truncate(13), bla::train::Qwen3Error);

  // RoPE makes attention depend on position differences only: the same 4 tokens placed at
  // positions 9..12 (start_position, no cache) give the logits of positions 0..3.
  Qwen3ForwardOptions shifted;
  shifted.start_position = 9;
  auto moved = m->forward(m->embed(ids.narrow(1, 0, 4)), shifted);
  const double shift_diff = (moved[0] - full[0].narrow(0, 0, 4)).abs().max().item<double>();
  std::printf("[torch RoPE shift 0 -> 9] max|diff| %.3g\n", shift_diff);
  EXPECT_LT(shift_diff, 1e-4 * scale);
}

TEST(TorchQwen3, BatchRowsAndAttentionMask) {
  torch::NoGradGuard no_grad;
  torch::manual_seed(4);
  Qwen3ForCausalLM m(small_config(true));
  auto ids = torch::randint(0, 300, {2, 6}, torch::kInt64);
  auto both = m->forward(m->embed(ids));
  auto row0 = m->forward(m->embed(ids.narrow(0, 0, 1)));
  auto row1 = m->forward(m->embed(ids.narrow(0, 1, 1)));
  const double scale = both.abs().max().item<double>();
  EXPECT_LT((both[0] - row0[0]).abs().max().item<double>(), 1e-5 * scale);
  EXPECT_LT((both[1] - row1[0]).abs().max().item<double>(), 1e-5 * scale);
  Qwen3ForwardOptions masked;
  masked.attention_mask = torch::ones({2, 6}, torch::kInt64);
  EXPECT_TRUE(torch::allclose(m->forward(m->embed(ids), masked), both));
  // Right padding of row 1 after 4 positions: its first 4 outputs do not change.
  masked.attention_mask[1].narrow(0, 4, 2).zero_();
  auto padded = m->forward(m->embed(ids), masked);
  EXPECT_LT((padded[1].narrow(0, 0, 4) - both[1].narrow(0, 0, 4)).abs().max().item<double>(), 1e-5 * scale);
  // Hiding position 0 from row 0 changes its later outputs.
  masked.attention_mask[0][0] = 0;
  auto hidden0 = m->forward(m->embed(ids), masked);
  EXPECT_GT((hidden0[0][5] - both[0][5]).abs().max().item<double>(), 1e-4 * scale);
  masked.attention_mask = torch::ones({2, 5}, torch::kInt64);
  EXPECT_THROW(m->forward(m->embed(ids), masked), bla::train::Qwen3Error);
  EXPECT_THROW(m->forward(torch::zeros({1, 3, 65})), bla::train::Qwen3Error);
  EXPECT_THROW(m->embed(torch::full({1, 2}, 300, torch::kInt64)), bla::train::Qwen3Error);
}

TEST(TorchQwen3, SavePretrainedRoundTrips) {
  torch::NoGradGuard no_grad;
  torch::manual_seed(5);
  Qwen3ForCausalLM m(small_config(false));
  for (auto& p : m->named_parameters()) {
    if (p.value().dim() == 1) p.value().copy_(1.0 + 0.1 * torch::randn(p.value().sizes()));
  }
  auto ids = torch::randint(0, 300, {1, 8}, torch::kInt64);
  auto want = m->forward(m->embed(ids));
  TempDir f32("save_f32");
  m->save_pretrained(f32.path(), DType::F32);
  auto back = bla::train::load_qwen3(f32.path(), torch::kFloat32);
  EXPECT_TRUE(torch::equal(back->forward(back->embed(ids)), want));
  EXPECT_FALSE(back->config().tie_word_embeddings);

  // BF16 files hold the weights rounded to bf16; loading them as bf16 is exact.
  TempDir bf16("save_bf16");
  m->save_pretrained(bf16.path(), DType::BF16);
  auto b = bla::train::load_qwen3(bf16.path(), torch::kBFloat16);
  EXPECT_EQ(b->dtype(), torch::kBFloat16);
  auto params = m->named_parameters();
  for (const auto& p : b->named_parameters()) {
    EXPECT_TRUE(torch::equal(p.value(), params[p.key()].to(torch::kBFloat16))) << p.key();
  }
  const auto w = bla::io::ModelWeights::open(bf16.path());
  EXPECT_EQ(w.at("model.norm.weight").dtype, DType::BF16);
  EXPECT_EQ(w.size(), static_cast<std::size_t>(m->named_parameters().size()));
  // The bf16 model runs and stays near fp32 (bf16 keeps ~3 significant digits).
  auto lb = b->forward(b->embed(ids)).to(torch::kFloat32);
  const double scale = want.abs().max().item<double>();
  const double d = (lb - want).abs().max().item<double>();
  std::printf("[torch bf16 module vs fp32] max|diff| %.3g (logit scale %.3g)\n", d, scale);
  EXPECT_LT(d, 0.1 * scale);
  EXPECT_GT(d, 0.0);
}

TEST(TorchQwen3, LoadErrorsNameTheTensor) {
  const auto c = small_config(false);
  {
    TempDir dir("missing");
    write_random_checkpoint(c, dir.path(), DType::F32, 1, {"model.layers.1.mlp.up_proj.weight", ""});
    try {
      bla::train::load_qwen3(dir.path());
      FAIL() << "a missing tensor must throw";
    } catch (const bla::Error& e) {  // LmError or the weight file's IoError
      EXPECT_NE(std::string(e.what()).find("model.layers.1.mlp.up_proj.weight"), std::string::npos) << e.what();
    }
  }
  {
    TempDir dir("shape");
    write_random_checkpoint(c, dir.path(), DType::F32, 1, {"", "lm_head.weight"});
    try {
      bla::train::load_qwen3(dir.path());
      FAIL() << "a wrong shape must throw";
    } catch (const bla::Error& e) {  // LmError or the weight file's IoError
      EXPECT_NE(std::string(e.what()).find("lm_head.weight"), std::string::npos) << e.what();
    }
  }
  {
    // A tied model that also stores lm_head.weight loads (the tie wins, as in transformers).
    TempDir dir("extra_head");
    write_random_checkpoint(c, dir.path(), DType::F32, 2);
    Qwen3Config tied = c;
    tied.tie_word_embeddings = true;
    bla::lm::save_qwen3_config(tied, dir.path() + "/config.json");
    auto m = bla::train::load_qwen3(dir.path());
    const auto w = bla::io::ModelWeights::open(dir.path());
    auto embed = torch::from_blob(bla::io::to_float(w.at("model.embed_tokens.weight")).data(), {300, 64}).clone();
    EXPECT_TRUE(torch::equal(m->head_weight(), embed));
  }
}

// ------------------------------------------------------------------------------ runtime vs torch

// Small shapes, fp32 runtime: every prefill position, decode steps, spliced embeddings, and
// the runtime's prefix reuse on a second prompt.
TEST(RuntimeVsTorch, SmallShapesFp32) {
  for (bool tied : {true, false}) {
    const auto c = small_config(tied);
    const std::string tag = tied ? "tied" : "untied";
    TempDir dir("small_" + tag);
    write_random_checkpoint(c, dir.path(), DType::F32, tied ? 11 : 12);
    auto m = bla::train::load_qwen3(dir.path(), torch::kFloat32);
    torch::manual_seed(21);

    // (a) tokens only: 9-token prompt, 4 decode steps.
    const std::vector<Piece> plain = {tokens(random_ids(9, c.vocab_size, 31))};
    const auto dec = random_ids(4, c.vocab_size, 32);
    const auto ref_plain = reference_logits(m, plain, dec);
    const auto run_plain = run_runtime(dir.path(), WeightFormat::F32, plain, dec, ref_plain);
    report("small " + tag + " f32 tokens: prefill", run_plain.prefill);
    report("small " + tag + " f32 tokens: decode", run_plain.decode);

    // (b) 5 embedding rows spliced between tokens, as the brain tokens are.
    const std::vector<Piece> spliced = {tokens(random_ids(6, c.vocab_size, 33)), embeddings(5, c.hidden_size, 0.05),
                                        tokens(random_ids(4, c.vocab_size, 34))};
    const auto ref_spliced = reference_logits(m, spliced, dec);
    const auto run_spliced = run_runtime(dir.path(), WeightFormat::F32, spliced, dec, ref_spliced);
    report("small " + tag + " f32 spliced: prefill", run_spliced.prefill);
    report("small " + tag + " f32 spliced: decode", run_spliced.decode);

    for (const auto& d : {run_plain.all(), run_spliced.all()}) {
      EXPECT_GT(d.rows, 0);
      EXPECT_LT(d.max_abs, 1e-4 * d.scale) << tag;
      EXPECT_EQ(d.argmax_same, d.rows) << tag;
    }

    // (c) prefix reuse: a session that holds the spliced prompt gets a prompt that shares
    // its first 8 positions (tokens and embeddings) and ends differently.
    std::vector<Piece> second = {spliced[0], Piece{{}, spliced[1].rows.narrow(0, 0, 2)},
                                 Piece{{}, 0.05 * torch::randn({2, c.hidden_size})},
                                 tokens(random_ids(3, c.vocab_size, 35))};
    const auto ref_second = reference_logits(m, second, {});
    RuntimeOptions opts;
    opts.threads = 2;
    auto model = Qwen3Model::load(dir.path(), opts);
    Session session(model);
    session.prefill(runtime_prompt(c.hidden_size, spliced));
    std::vector<float> all;
    const std::int64_t reused = session.prefill(runtime_prompt(c.hidden_size, second), &all);
    EXPECT_EQ(reused, 8) << tag;
    const std::int64_t n = pieces_length(second);
    ASSERT_EQ(static_cast<std::int64_t>(all.size()), (n - reused) * c.vocab_size);
    Diff d;
    for (std::int64_t pos = reused; pos < n; ++pos) d.add(all.data() + (pos - reused) * c.vocab_size, ref_second[pos]);
    report("small " + tag + " f32 prefix reuse", d);
    EXPECT_LT(d.max_abs, 1e-4 * d.scale);
    EXPECT_EQ(d.argmax_same, d.rows);
  }
}

// The runtime's bf16 and 8-bit storage against torch fp32 on the same (fp32) checkpoint.
TEST(RuntimeVsTorch, SmallShapesBf16AndQ8) {
  const auto c = small_config(true);
  TempDir dir("small_lossy");
  write_random_checkpoint(c, dir.path(), DType::F32, 13);
  auto m = bla::train::load_qwen3(dir.path(), torch::kFloat32);
  torch::manual_seed(22);
  const std::vector<Piece> spliced = {tokens(random_ids(8, c.vocab_size, 41)), embeddings(5, c.hidden_size, 0.05),
                                      tokens(random_ids(4, c.vocab_size, 42))};
  const auto dec = random_ids(4, c.vocab_size, 43);
  const auto ref = reference_logits(m, spliced, dec);
  // Bounds: bf16 rounds every weight by up to 2^-9 relative, q8 by up to half a step of
  // max|block| / 127; both stay well under 5% of the logit range at these shapes.
  for (auto [format, name, bound] : {std::tuple{WeightFormat::BF16, "bf16", 0.05},
                                     std::tuple{WeightFormat::Q8, "q8", 0.05}}) {
    const auto run = run_runtime(dir.path(), format, spliced, dec, ref);
    const Diff d = run.all();
    report(std::string("small tied ") + name + " vs torch f32", d);
    EXPECT_GT(d.max_abs, 0.0) << name << ": lossy storage should change something";
    EXPECT_LT(d.max_abs, bound * d.scale) << name;
    EXPECT_GE(d.argmax_same * 10, d.rows * 8) << name << ": argmax should agree at >= 80% of positions";
  }
}

// Qwen3-0.6B shapes (hidden 1024, 16 heads, 8 kv heads, head_dim 128, intermediate 3072,
// vocab 151936, tied) with random weights. 4 of the 28 layers, to keep the test small: the
// layers are identical in shape, so more of them test nothing new, and 28 would write 1.2 GB
// of BF16 and load 2.4 GB in F32 twice. Weights are written in BF16 and loaded as fp32 by
// both; prefill of 20 positions (12 tokens, 5 embeddings, 3 tokens) + 3 decode steps.
TEST(RuntimeVsTorch, Qwen3_0_6B_ShapesFourLayers) {
  Stopwatch clock;
  Qwen3Config c = bla::lm::qwen3_0_6b();
  c.num_hidden_layers = 4;
  TempDir dir("0_6b");
  write_random_checkpoint(c, dir.path(), DType::BF16, 17);
  clock.lap("write checkpoint (BF16, 436 MB)");
  torch::manual_seed(23);
  std::vector<Piece> prompt = {tokens(random_ids(12, 151669, 51)), embeddings(5, c.hidden_size, 0.05),
                               tokens(random_ids(3, 151669, 52))};
  const auto dec = random_ids(3, 151669, 53);
  torch::Tensor ref, ref_q8w;
  {
    auto m = bla::train::load_qwen3(dir.path(), torch::kFloat32);
    clock.lap("torch load");
    ref = reference_logits(m, prompt, dec);  // [23, 151936]
    clock.lap("torch forward, 23 positions");
    // The same weights after the Q8_0 round trip, activations in fp32: what the runtime's q8
    // would give without its 8-bit activations.
    quantize_weights_q8_0(m);
    ref_q8w = reference_logits(m, prompt, dec);
    clock.lap("torch with Q8_0-rounded weights");
  }

  const auto f32 = run_runtime(dir.path(), WeightFormat::F32, prompt, dec, ref);
  clock.lap("runtime f32 load + run");
  report("0.6B shapes (4 layers) f32: prefill", f32.prefill);
  report("0.6B shapes (4 layers) f32: decode", f32.decode);
  const Diff d32 = f32.all();
  EXPECT_EQ(d32.rows, 23);
  EXPECT_LT(d32.max_abs, 1e-4 * d32.scale);
  EXPECT_EQ(d32.argmax_same, d32.rows);

  // The file is BF16, so the runtime's bf16 storage holds the same weights: only the
  // arithmetic differs. q8 requantizes them.
  for (auto [format, name, bound] : {std::tuple{WeightFormat::BF16, "bf16", 1e-3},
                                     std::tuple{WeightFormat::Q8, "q8", 0.05}}) {
    const Diff d = run_runtime(dir.path(), format, prompt, dec, ref).all();
    clock.lap(std::string("runtime ") + name + " load + run");
    report(std::string("0.6B shapes (4 layers) ") + name + " vs torch f32", d);
    EXPECT_LT(d.max_abs, bound * d.scale) << name;
    EXPECT_GE(d.argmax_same * 10, d.rows * 8) << name;
  }
  // Where the q8 difference comes from: the weight rounding alone (torch with Q8_0-rounded
  // weights vs torch), and the rest (runtime q8 vs torch with the same rounded weights: its
  // 8-bit activations). Each part is smaller than the whole; the activation part is of the
  // same order as the weight part (8 bits per 32 values either way), not 10x it.
  const Diff weights_only = diff_of(ref_q8w, ref);
  report("0.6B shapes (4 layers) torch Q8_0 weights vs torch f32", weights_only);
  const Diff rest = run_runtime(dir.path(), WeightFormat::Q8, prompt, dec, ref_q8w).all();
  report("0.6B shapes (4 layers) runtime q8 vs torch Q8_0 weights", rest);
  EXPECT_GT(weights_only.max_abs, 0.0);
  EXPECT_LT(rest.rms_relative(), 10.0 * weights_only.rms_relative());
}

}  // namespace
