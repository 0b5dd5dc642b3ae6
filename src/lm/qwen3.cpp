// Qwen3 inference: prompt, model loading and the session's batched forward pass (qwen3.h).
#include "bla_drone/lm/qwen3.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <exception>
#include <filesystem>
#include <limits>
#include <string>
#include <utility>

#if defined(__AVX2__) && defined(__FMA__)
#include <immintrin.h>
#endif

namespace bla::lm {

// The weight-file types of bla::io, used throughout this file.
using io::DType;
using io::ModelWeights;
using io::TensorView;
using io::to_float;

// ------------------------------------------------------------------ prompt

Prompt::Prompt(std::int64_t hidden_size) : hidden_size_(hidden_size) {
  if (hidden_size <= 0)
    throw LmError("Prompt: hidden_size must be positive, got " + std::to_string(hidden_size));
}

Prompt& Prompt::add_token(std::int32_t id) {
  // Negative values are the embedding markers, so a negative id cannot be stored.
  if (id < 0) throw LmError("Prompt: token id " + std::to_string(id) + " is negative");
  ids_.push_back(id);
  return *this;
}

Prompt& Prompt::add_tokens(const std::vector<std::int32_t>& ids) {
  for (std::int32_t id : ids)
    if (id < 0) throw LmError("Prompt: token id " + std::to_string(id) + " is negative");
  ids_.insert(ids_.end(), ids.begin(), ids.end());
  return *this;
}

Prompt& Prompt::add_embeddings(const float* rows, std::int64_t count) {
  if (count < 0) throw LmError("Prompt: negative embedding count " + std::to_string(count));
  if (count == 0) return *this;
  if (!rows) throw LmError("Prompt: null embedding rows");
  const std::int64_t have = static_cast<std::int64_t>(embeddings_.size()) / hidden_size_;
  if (have + count > std::numeric_limits<std::int32_t>::max())
    throw LmError("Prompt: too many embedding rows");
  for (std::int64_t k = 0; k < count; ++k) ids_.push_back(static_cast<std::int32_t>(-1 - (have + k)));
  embeddings_.insert(embeddings_.end(), rows, rows + count * hidden_size_);
  return *this;
}

const float* Prompt::embedding(std::int64_t pos) const {
  const std::int32_t v = ids_[pos];
  if (v >= 0) return nullptr;
  return embeddings_.data() + static_cast<std::size_t>(-1 - static_cast<std::int64_t>(v)) *
                                  static_cast<std::size_t>(hidden_size_);
}

bool Prompt::same_at(std::int64_t pos, const Prompt& other, std::int64_t other_pos) const {
  const bool emb = is_embedding(pos);
  if (emb != other.is_embedding(other_pos)) return false;
  if (!emb) return ids_[pos] == other.ids_[other_pos];
  if (hidden_size_ != other.hidden_size_) return false;
  // Bit-identical rows (memcmp): -0.0 and 0.0 differ, NaN rows equal themselves; both keep
  // the cache exact rather than "numerically equal".
  return std::memcmp(embedding(pos), other.embedding(other_pos),
                     static_cast<std::size_t>(hidden_size_) * sizeof(float)) == 0;
}

// ------------------------------------------------------------------ model

struct Qwen3Model::Impl {
  struct Layer {
    std::vector<float> input_norm, post_norm;  // [hidden]
    std::vector<float> q_norm, k_norm;         // [head_dim], shared by all heads
    // q, k and v are stacked into one matrix, and gate and up into another: a decode step
    // then issues 2 products instead of 5 (fewer pool dispatches, more rows per thread).
    // Rows quantize independently, so stacking changes no value.
    PackedMatrix qkv;   // [heads*hd + 2*kv*hd, h]: q_proj rows, then k_proj, then v_proj
    PackedMatrix o;     // [h, heads*hd]
    PackedMatrix gate_up;  // [2*ff, h]: gate_proj rows, then up_proj
    PackedMatrix down;  // [h, ff]
  };
  Qwen3Config config;
  RuntimeOptions options;
  std::int64_t capacity = 0;
  PackedMatrix embed;  // [vocab, hidden]
  std::vector<Layer> layers;
  std::vector<float> final_norm;  // [hidden]
  bool tied = false;
  PackedMatrix lm_head;   // [vocab, hidden], empty when tied
  std::vector<float> inv_freq;  // [head_dim / 2], fp32 exactly as HF computes it
  std::size_t bytes = 0;

  const PackedMatrix& head() const { return tied ? embed : lm_head; }
};

namespace {

bool is_float_dtype(DType d) { return d == DType::F32 || d == DType::F16 || d == DType::BF16; }

void require_float_dtype(const TensorView& t) {
  if (!is_float_dtype(t.dtype))
    throw LmError(t.file + ": tensor " + t.name + " has dtype " + to_string(t.dtype) +
                  ", expected F32, F16 or BF16");
}

std::vector<float> load_vector(const TensorView& t) {
  require_float_dtype(t);
  return to_float(t);
}

}  // namespace

Qwen3Model::Qwen3Model(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Qwen3Model::~Qwen3Model() = default;

const Qwen3Config& Qwen3Model::config() const { return impl_->config; }
const RuntimeOptions& Qwen3Model::options() const { return impl_->options; }
std::size_t Qwen3Model::weight_bytes() const { return impl_->bytes; }
std::size_t Qwen3Model::layer_weight_bytes() const {
  std::size_t bytes = 0;
  for (const auto& L : impl_->layers) bytes += L.qkv.bytes() + L.o.bytes() + L.gate_up.bytes() + L.down.bytes();
  return bytes;
}

std::shared_ptr<const Qwen3Model> Qwen3Model::load(const std::string& dir,
                                                   const RuntimeOptions& options) {
  namespace fs = std::filesystem;
  const fs::path root(dir);
  if (!fs::is_directory(root)) throw LmError(dir + ": not a model folder");
  const Qwen3Config config = load_qwen3_config((root / "config.json").string());
  const ModelWeights weights = ModelWeights::open(dir);
  return from_weights(config, weights, options);
}

std::shared_ptr<const Qwen3Model> Qwen3Model::from_weights(const Qwen3Config& config,
                                                           const ModelWeights& weights,
                                                           const RuntimeOptions& options) {
  config.validate(weights.source() + " (config)");
  if (options.max_context < 0)
    throw LmError("RuntimeOptions: max_context must be >= 0, got " +
                  std::to_string(options.max_context));
  check_weights(config, weights);

  auto impl = std::make_unique<Impl>();
  impl->config = config;
  impl->options = options;
  impl->capacity = options.max_context > 0
                       ? options.max_context
                       : std::min<std::int64_t>(config.max_position_embeddings, 4096);
  impl->tied = config.tie_word_embeddings;
  const WeightFormat fmt = options.format;

  // Check every dtype first so the message names the first bad tensor in model order,
  // whatever the conversion threads do.
  for (const auto& [name, shape] : expected_tensor_shapes(config)) require_float_dtype(weights.at(name));

  // The matrices are converted on a pool (options.threads); each job writes its own
  // PackedMatrix, so the jobs share nothing.
  struct Job {
    std::vector<const TensorView*> parts;  // stacked by rows, in this order
    PackedMatrix* out;
  };
  std::vector<Job> jobs;
  impl->layers.resize(static_cast<std::size_t>(config.num_hidden_layers));
  jobs.push_back({{&weights.at("model.embed_tokens.weight")}, &impl->embed});
  for (std::int64_t l = 0; l < config.num_hidden_layers; ++l) {
    const std::string p = "model.layers." + std::to_string(l) + ".";
    Impl::Layer& L = impl->layers[static_cast<std::size_t>(l)];
    L.input_norm = load_vector(weights.at(p + "input_layernorm.weight"));
    L.post_norm = load_vector(weights.at(p + "post_attention_layernorm.weight"));
    L.q_norm = load_vector(weights.at(p + "self_attn.q_norm.weight"));
    L.k_norm = load_vector(weights.at(p + "self_attn.k_norm.weight"));
    jobs.push_back({{&weights.at(p + "self_attn.q_proj.weight"), &weights.at(p + "self_attn.k_proj.weight"),
                     &weights.at(p + "self_attn.v_proj.weight")},
                    &L.qkv});
    jobs.push_back({{&weights.at(p + "self_attn.o_proj.weight")}, &L.o});
    jobs.push_back({{&weights.at(p + "mlp.gate_proj.weight"), &weights.at(p + "mlp.up_proj.weight")}, &L.gate_up});
    jobs.push_back({{&weights.at(p + "mlp.down_proj.weight")}, &L.down});
  }
  impl->final_norm = load_vector(weights.at("model.norm.weight"));
  if (!impl->tied) jobs.push_back({{&weights.at("lm_head.weight")}, &impl->lm_head});

  // Q8 stores blocks of kQ8Block input columns; say which tensor does not fit, in model order.
  if (fmt == WeightFormat::Q8)
    for (const Job& job : jobs)
      for (const TensorView* t : job.parts)
        if (t->shape[1] % kQ8Block != 0)
          throw LmError(t->file + ": tensor " + t->name + " has " + std::to_string(t->shape[1]) +
                        " columns; q8 storage needs a multiple of " + std::to_string(kQ8Block));

  ThreadPool pool(options.threads);
  pool.parallel_for(static_cast<std::int64_t>(jobs.size()), 1, [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t j = b; j < e; ++j) {
      const Job& job = jobs[static_cast<std::size_t>(j)];
      const TensorView& t = *job.parts.front();
      try {
        if (job.parts.size() == 1) {
          *job.out = PackedMatrix::from_tensor(t, fmt);  // converts in slices, no fp32 copy
          continue;
        }
        const std::int64_t cols = t.shape[1];
        std::int64_t rows = 0;
        for (const TensorView* part : job.parts) rows += part->shape[0];
        std::vector<float> stacked(static_cast<std::size_t>(rows * cols));  // [sum of rows, cols]
        std::size_t at = 0;
        for (const TensorView* part : job.parts) {
          to_float(*part, stacked.data() + at);
          at += static_cast<std::size_t>(part->numel());
        }
        *job.out = PackedMatrix::from_float(stacked.data(), rows, cols, fmt);
      } catch (const LmError& err) {
        const std::string m = err.what();
        if (m.find(t.name) != std::string::npos) throw;
        throw LmError(t.file + ": tensor " + t.name + ": " + m);
      }
    }
  });

  std::size_t bytes = impl->embed.bytes() + impl->lm_head.bytes() + impl->final_norm.size() * 4;
  for (const auto& L : impl->layers) {
    bytes += L.qkv.bytes() + L.o.bytes() + L.gate_up.bytes() + L.down.bytes();
    bytes += (L.input_norm.size() + L.post_norm.size() + L.q_norm.size() + L.k_norm.size()) * 4;
  }
  impl->bytes = bytes;

  // inv_freq = 1 / theta^(2i / head_dim), every step in fp32 as transformers'
  // _compute_default_rope_parameters does (arange -> float, / dim, pow, reciprocal).
  const std::int64_t half = config.head_dim / 2;
  impl->inv_freq.resize(static_cast<std::size_t>(half));
  const float theta = static_cast<float>(config.rope_theta);
  for (std::int64_t i = 0; i < half; ++i) {
    const float expo = static_cast<float>(2 * i) / static_cast<float>(config.head_dim);
    impl->inv_freq[static_cast<std::size_t>(i)] = 1.0f / std::pow(theta, expo);
  }
  return std::shared_ptr<const Qwen3Model>(new Qwen3Model(std::move(impl)));
}

// ------------------------------------------------------------------ numeric helpers

namespace {

float dot(const float* a, const float* b, std::int64_t n) {
  std::int64_t i = 0;
  float s = 0.0f;
#if defined(__AVX2__) && defined(__FMA__)
  __m256 acc0 = _mm256_setzero_ps(), acc1 = _mm256_setzero_ps();
  for (; i + 16 <= n; i += 16) {
    acc0 = _mm256_fmadd_ps(_mm256_loadu_ps(a + i), _mm256_loadu_ps(b + i), acc0);
    acc1 = _mm256_fmadd_ps(_mm256_loadu_ps(a + i + 8), _mm256_loadu_ps(b + i + 8), acc1);
  }
  for (; i + 8 <= n; i += 8) acc0 = _mm256_fmadd_ps(_mm256_loadu_ps(a + i), _mm256_loadu_ps(b + i), acc0);
  acc0 = _mm256_add_ps(acc0, acc1);
  __m128 lo = _mm_add_ps(_mm256_castps256_ps128(acc0), _mm256_extractf128_ps(acc0, 1));
  lo = _mm_add_ps(lo, _mm_movehl_ps(lo, lo));
  lo = _mm_add_ss(lo, _mm_shuffle_ps(lo, lo, 1));
  s = _mm_cvtss_f32(lo);
#endif
  for (; i < n; ++i) s += a[i] * b[i];
  return s;
}

// RMSNorm of `rows` rows of width `w` (HF Qwen3RMSNorm in fp32): y = (x * rsqrt(mean(x^2) +
// eps)) * weight. The mean of squares is accumulated in double, which only removes
// summation-order noise; the scaling itself is fp32 as in HF.
void rmsnorm(const float* x, std::int64_t rows, std::int64_t w, const float* weight, double eps,
             float* y) {
  for (std::int64_t r = 0; r < rows; ++r) {
    const float* xr = x + r * w;
    float* yr = y + r * w;
    double ss = 0.0;
    for (std::int64_t i = 0; i < w; ++i) ss += static_cast<double>(xr[i]) * xr[i];
    const float var = static_cast<float>(ss / static_cast<double>(w));
    const float inv = 1.0f / std::sqrt(var + static_cast<float>(eps));
    for (std::int64_t i = 0; i < w; ++i) yr[i] = weight[i] * (xr[i] * inv);
  }
}

#if defined(__AVX2__) && defined(__FMA__)
// e^x for 8 floats: x = k ln2 + r with |r| <= ln2 / 2 (ln2 in two parts, so r is exact),
// e^r by the degree-6 minimax polynomial of Cephes' expf, times 2^k through the exponent
// bits; within 1 ulp of the correctly rounded value over [-87.3, 88.7] (every 97th float
// there checked against double exp). Inputs are clamped to that range: far below, e^x is
// then 1e-38 instead of 0, which no softmax or SiLU here tells apart. (The libm call per
// value made the softmax and SiLU exponentials a tenth of a one-pass decision.)
inline __m256 exp8(__m256 x) {
  x = _mm256_min_ps(_mm256_max_ps(x, _mm256_set1_ps(-87.3365447f)), _mm256_set1_ps(88.7228391f));
  const __m256 k = _mm256_round_ps(_mm256_mul_ps(x, _mm256_set1_ps(1.44269504088896341f)),
                                   _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m256 r = _mm256_fnmadd_ps(k, _mm256_set1_ps(0.693359375f), x);
  r = _mm256_fnmadd_ps(k, _mm256_set1_ps(-2.12194440e-4f), r);
  __m256 p = _mm256_set1_ps(1.9875691500e-4f);
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.3981999507e-3f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(8.3334519073e-3f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(4.1665795894e-2f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.6666665459e-1f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(5.0000001201e-1f));
  p = _mm256_fmadd_ps(p, _mm256_mul_ps(r, r), _mm256_add_ps(r, _mm256_set1_ps(1.0f)));
  // 2^k: k + 127 into the exponent field (k in [-126, 128]; 2^128 would overflow, so the
  // scaling goes in two halves).
  const __m256i ki = _mm256_cvtps_epi32(k);
  const __m256i half = _mm256_srai_epi32(ki, 1);
  const __m256 s1 = _mm256_castsi256_ps(_mm256_slli_epi32(_mm256_add_epi32(half, _mm256_set1_epi32(127)), 23));
  const __m256 s2 = _mm256_castsi256_ps(
      _mm256_slli_epi32(_mm256_add_epi32(_mm256_sub_epi32(ki, half), _mm256_set1_epi32(127)), 23));
  return _mm256_mul_ps(_mm256_mul_ps(p, s1), s2);
}
#endif

// s[j] = e^(s[j] - shift) for j < count; returns their sum.
float exp_shifted(float* s, std::int64_t count, float shift) {
  std::int64_t j = 0;
  float sum = 0.0f;
#if defined(__AVX2__) && defined(__FMA__)
  __m256 acc = _mm256_setzero_ps();
  for (; j + 8 <= count; j += 8) {
    const __m256 e = exp8(_mm256_sub_ps(_mm256_loadu_ps(s + j), _mm256_set1_ps(shift)));
    _mm256_storeu_ps(s + j, e);
    acc = _mm256_add_ps(acc, e);
  }
  alignas(32) float lanes[8];
  _mm256_store_ps(lanes, acc);
  for (float v : lanes) sum += v;
#endif
  for (; j < count; ++j) {
    s[j] = std::exp(s[j] - shift);
    sum += s[j];
  }
  return sum;
}

// out[j] = silu(g[j]) * u[j] = g / (1 + e^-g) * u for j < count.
void silu_mul(const float* g, const float* u, float* out, std::int64_t count) {
  std::int64_t j = 0;
#if defined(__AVX2__) && defined(__FMA__)
  const __m256 one = _mm256_set1_ps(1.0f), zero = _mm256_setzero_ps();
  for (; j + 8 <= count; j += 8) {
    const __m256 gv = _mm256_loadu_ps(g + j);
    const __m256 d = _mm256_add_ps(one, exp8(_mm256_sub_ps(zero, gv)));
    _mm256_storeu_ps(out + j, _mm256_mul_ps(_mm256_div_ps(gv, d), _mm256_loadu_ps(u + j)));
  }
#endif
  for (; j < count; ++j) out[j] = g[j] / (1.0f + std::exp(-g[j])) * u[j];
}

// out[hd] = sum over j < count of w[j] * (row slot(j) of v, hd floats), the terms added in
// order of j with one fma each (as the plain loop compiles), 64 dimensions at a time held
// in registers: the plain loop stored and reloaded out[] for every term, which made this
// sum the larger part of attention.
template <class Slot>
void weighted_values(const float* w, std::int64_t count, Slot slot, const float* v, std::int64_t hd, float* out) {
  std::int64_t d0 = 0;
#if defined(__AVX2__) && defined(__FMA__)
  for (; d0 + 64 <= hd; d0 += 64) {
    __m256 acc[8];
    for (int k = 0; k < 8; ++k) acc[k] = _mm256_setzero_ps();
    for (std::int64_t j = 0; j < count; ++j) {
      const __m256 wj = _mm256_set1_ps(w[j]);
      const float* vj = v + slot(j) * hd + d0;
      for (int k = 0; k < 8; ++k) acc[k] = _mm256_fmadd_ps(wj, _mm256_loadu_ps(vj + 8 * k), acc[k]);
    }
    for (int k = 0; k < 8; ++k) _mm256_storeu_ps(out + d0 + 8 * k, acc[k]);
  }
#endif
  if (d0 == hd) return;
  std::fill(out + d0, out + hd, 0.0f);
  for (std::int64_t j = 0; j < count; ++j) {
    const float* vj = v + slot(j) * hd;
    for (std::int64_t d = d0; d < hd; ++d) out[d] = std::fma(w[j], vj[d], out[d]);
  }
}

// Rotate-half RoPE on one head vector v[hd]: dim i pairs with i + hd/2.
void rope(float* v, std::int64_t half, const float* cos_t, const float* sin_t) {
  for (std::int64_t i = 0; i < half; ++i) {
    const float a = v[i], b = v[i + half];
    v[i] = a * cos_t[i] - b * sin_t[i];
    v[i + half] = b * cos_t[i] + a * sin_t[i];
  }
}

}  // namespace

// ------------------------------------------------------------------ session

struct Session::State {
  std::shared_ptr<const Qwen3Model> model;
  const Qwen3Model::Impl* m = nullptr;
  ThreadPool pool;
  std::int64_t capacity = 0;
  std::int64_t pos = 0;    // positions held
  std::int64_t alloc = 0;  // positions allocated in each cache tensor
  Prompt held;             // what the cache holds, held.size() == pos
  bool reuse = true;
  // Per layer [kv_heads, alloc, head_dim]: one head's keys are contiguous over positions,
  // which is how attention reads them.
  std::vector<std::vector<float>> k_cache, v_cache;
  std::vector<float> last_hidden;  // [hidden], final-norm state of position pos - 1
  // [vocab] logits of position pos - 1 once computed (by an all_logits prefill or logits()),
  // so logits() is exactly the last all_logits row and repeated calls cost nothing.
  std::vector<float> last_logits;
  bool have_last_logits = false;
  // Scratch, sized for the largest batch seen.
  std::vector<float> x, xn, qkv, att, tmp, gu, act, cos_t, sin_t;

  State(std::shared_ptr<const Qwen3Model> mdl)
      : model(std::move(mdl)),
        m(&model->impl()),
        pool(model->options().threads),
        capacity(m->capacity),
        held(m->config.hidden_size),
        k_cache(static_cast<std::size_t>(m->config.num_hidden_layers)),
        v_cache(static_cast<std::size_t>(m->config.num_hidden_layers)) {}

  void clear() {
    pos = 0;
    have_last_logits = false;
    held = Prompt(m->config.hidden_size);
  }

  void ensure_alloc(std::int64_t need) {
    if (need <= alloc) return;
    const std::int64_t grown = std::min(capacity, std::max({need, alloc * 2, std::int64_t{64}}));
    const std::int64_t kvh = m->config.num_key_value_heads, hd = m->config.head_dim;
    for (auto* caches : {&k_cache, &v_cache}) {
      for (auto& c : *caches) {
        std::vector<float> next(static_cast<std::size_t>(kvh * grown * hd));  // [kvh, grown, hd]
        for (std::int64_t g = 0; g < kvh && pos > 0; ++g)
          std::memcpy(next.data() + g * grown * hd, c.data() + g * alloc * hd,
                      static_cast<std::size_t>(pos * hd) * sizeof(float));
        c.swap(next);
      }
    }
    alloc = grown;
  }

  // Computes positions [start, start + n) of `p` (start == pos: the cache holds the ones
  // before), writes their keys/values and leaves the final-norm state of the last one in
  // last_hidden. all_logits (optional) receives [n, vocab].
  //
  // With tree nodes (start + n == p.size()), the nodes are computed in the same batch: node
  // i writes its keys/values to cache slot start + n + i (past what the cache will hold, so
  // they are dropped when pos stays p.size()), attends to every prompt slot plus the slots
  // of its ancestors and itself, and is rotated at position p.size() + depth - 1.
  // tree_hidden then receives [1 + nodes, hidden]: the final-norm states of the prompt's
  // last position and of every node.
  void forward(const Prompt& p, std::int64_t start, std::int64_t n, std::vector<float>* all_logits,
               const std::vector<Session::TreeNode>& nodes = {});
  std::vector<float> tree_hidden;
  // The number of positions of `prompt` the cache can keep (prefix reuse); at most
  // prompt.size() - 1 so the last position is always recomputed. Checks the prompt first
  // (`who` names the caller in the message).
  std::int64_t reusable_prefix(const Prompt& prompt, const char* who) const;
};

void Session::State::forward(const Prompt& p, std::int64_t start, std::int64_t n,
                             std::vector<float>* all_logits, const std::vector<Session::TreeNode>& nodes) {
  const Qwen3Config& c = m->config;
  const std::int64_t H = c.hidden_size, nh = c.num_attention_heads, kvh = c.num_key_value_heads,
                     hd = c.head_dim, ff = c.intermediate_size, half = hd / 2;
  const std::int64_t qw = nh * hd, kw = kvh * hd, qkvw = qw + 2 * kw;
  const std::int64_t group = nh / kvh;
  const double eps = c.rms_norm_eps;
  have_last_logits = false;
  auto sz = [](std::int64_t v) { return static_cast<std::size_t>(v); };

  // The batch: n prompt positions, then the tree nodes. Row r is stored in cache slot
  // start + r either way; a node's slot is not its RoPE position.
  const std::int64_t tree_n = static_cast<std::int64_t>(nodes.size());
  const std::int64_t rows = n + tree_n;
  const std::int64_t prompt_end = start + n;  // == p.size() whenever there are nodes
  // Per node, its depth and its path from the tree's root: node indices, root first, the
  // node itself last (paths[path_begin[j] .. + depth[j]]), which is also the order of their
  // cache slots, so attention sums over keys in the order a sequential decoder appends them.
  std::vector<std::int64_t> depth(sz(tree_n)), path_begin(sz(tree_n));
  std::vector<std::int32_t> paths;
  for (std::int64_t j = 0; j < tree_n; ++j) {
    const std::int32_t parent = nodes[sz(j)].parent;
    path_begin[sz(j)] = static_cast<std::int64_t>(paths.size());
    depth[sz(j)] = 1;
    if (parent != Session::kPromptParent) {
      depth[sz(j)] = depth[sz(parent)] + 1;
      for (std::int64_t k = 0; k < depth[sz(parent)]; ++k) {
        const std::int32_t ancestor = paths[sz(path_begin[sz(parent)] + k)];
        paths.push_back(ancestor);
      }
    }
    paths.push_back(static_cast<std::int32_t>(j));
  }

  ensure_alloc(start + rows);
  x.resize(sz(rows * H));     // [rows, H] residual stream
  xn.resize(sz(rows * H));    // [rows, H] normed
  qkv.resize(sz(rows * qkvw));  // [rows, nh*hd | kvh*hd | kvh*hd]: q, k, v of each row
  att.resize(sz(rows * qw));    // [rows, nh*hd]
  tmp.resize(sz(rows * H));     // [rows, H]
  gu.resize(sz(rows * 2 * ff)); // [rows, ff | ff]: gate, up
  act.resize(sz(rows * ff));    // [rows, ff]
  cos_t.resize(sz(rows * half));  // [rows, hd/2]
  sin_t.resize(sz(rows * half));

  for (std::int64_t i = 0; i < rows; ++i) {
    float* xi = x.data() + i * H;
    if (i >= n) {
      m->embed.row_to_float(nodes[sz(i - n)].token, xi);
    } else if (const float* e = p.embedding(start + i)) {
      std::memcpy(xi, e, sz(H) * sizeof(float));
    } else {
      m->embed.row_to_float(p.token(start + i), xi);
    }
    // HF: freqs = inv_freq (fp32) x position (fp32), then cos/sin of the fp32 angle.
    const std::int64_t position = i < n ? start + i : prompt_end + depth[sz(i - n)] - 1;
    const float fp = static_cast<float>(position);
    for (std::int64_t d = 0; d < half; ++d) {
      const float ang = fp * m->inv_freq[sz(d)];
      cos_t[sz(i * half + d)] = std::cos(ang);
      sin_t[sz(i * half + d)] = std::sin(ang);
    }
  }

  const float scale = static_cast<float>(1.0 / std::sqrt(static_cast<double>(hd)));
  const std::int64_t total = start + rows;  // slots a query may read, at most

  // x += tmp (when `add`), then xn = rmsnorm(x) with `weight`, rows split over the pool.
  auto add_and_norm = [&](bool add, const float* weight) {
    pool.parallel_for(rows, 4, [&](std::int64_t rb, std::int64_t re) {
      if (add)
        for (std::int64_t i = rb * H; i < re * H; ++i) x[sz(i)] += tmp[sz(i)];
      rmsnorm(x.data() + rb * H, re - rb, H, weight, eps, xn.data() + rb * H);
    });
  };

  for (std::size_t l = 0; l < m->layers.size(); ++l) {
    const Qwen3Model::Impl::Layer& L = m->layers[l];
    add_and_norm(l > 0, L.input_norm.data());  // (the previous layer's MLP output added here)
    matmul(L.qkv, xn.data(), rows, qkv.data(), pool);

    // q_norm / k_norm over each head's hd values, then RoPE (both per position); rows split
    // over the pool (at a one-pass decision's 17 rows this and the SiLU below were a tenth
    // of the pass on one thread while the others waited).
    float* kc = k_cache[l].data();
    float* vc = v_cache[l].data();
    pool.parallel_for(rows, 1, [&](std::int64_t rb, std::int64_t re) {
      for (std::int64_t i = rb; i < re; ++i) {
        const float* ct = cos_t.data() + i * half;
        const float* st = sin_t.data() + i * half;
        for (std::int64_t h = 0; h < nh; ++h) {
          float* qh = qkv.data() + i * qkvw + h * hd;
          rmsnorm(qh, 1, hd, L.q_norm.data(), eps, qh);
          rope(qh, half, ct, st);
        }
        for (std::int64_t g = 0; g < kvh; ++g) {
          float* kh = qkv.data() + i * qkvw + qw + g * hd;
          rmsnorm(kh, 1, hd, L.k_norm.data(), eps, kh);
          rope(kh, half, ct, st);
          std::memcpy(kc + (g * alloc + start + i) * hd, kh, sz(hd) * sizeof(float));
          std::memcpy(vc + (g * alloc + start + i) * hd, qkv.data() + i * qkvw + qw + kw + g * hd,
                      sz(hd) * sizeof(float));
        }
      }
    });

    // Causal attention: work item = (query head h, new row i), h-major so that a chunk's
    // items share kv heads. Prompt row i sees cached + new keys up to slot start + i; node
    // row i sees every prompt slot, then the slots of its path (ancestors, itself).
    const std::int64_t items = nh * rows;
    const std::int64_t cost = std::max<std::int64_t>(1, total * hd);
    // A decode step over a short context (16 heads x 64 keys x 128) is ~30 us of work:
    // cheaper inline than dispatched.
    const std::int64_t grain = std::max<std::int64_t>(1, 262144 / cost);
    pool.parallel_for(items, grain, [&](std::int64_t b, std::int64_t e) {
      std::vector<float> s(sz(total));  // scores of one query
      for (std::int64_t it = b; it < e; ++it) {
        const std::int64_t h = it / rows, i = it % rows;
        const std::int64_t g = h / group;
        const float* qh = qkv.data() + i * qkvw + h * hd;
        const float* kg = kc + g * alloc * hd;
        const float* vg = vc + g * alloc * hd;
        // Slots [0, t), then path_n node slots prompt_end + path[k].
        const std::int64_t t = i < n ? start + i + 1 : prompt_end;
        const std::int64_t path_n = i < n ? 0 : depth[sz(i - n)];
        const std::int32_t* path = i < n ? nullptr : paths.data() + path_begin[sz(i - n)];
        auto slot = [&](std::int64_t j) { return j < t ? j : prompt_end + path[j - t]; };
        const std::int64_t seen = t + path_n;
        float mx = -std::numeric_limits<float>::infinity();
        for (std::int64_t j = 0; j < seen; ++j) {
          s[sz(j)] = dot(qh, kg + slot(j) * hd, hd) * scale;
          mx = std::max(mx, s[sz(j)]);
        }
        const float inv = 1.0f / exp_shifted(s.data(), seen, mx);
        for (std::int64_t j = 0; j < seen; ++j) s[sz(j)] *= inv;
        weighted_values(s.data(), seen, slot, vg, hd, att.data() + i * qw + h * hd);
      }
    });

    matmul(L.o, att.data(), rows, tmp.data(), pool);
    add_and_norm(true, L.post_norm.data());
    matmul(L.gate_up, xn.data(), rows, gu.data(), pool);
    pool.parallel_for(rows, 1, [&](std::int64_t rb, std::int64_t re) {
      for (std::int64_t i = rb; i < re; ++i) {
        const float* gi = gu.data() + i * 2 * ff;
        const float* ui = gi + ff;
        float* ai = act.data() + i * ff;
        silu_mul(gi, ui, ai, ff);  // silu(gate) * up
      }
    });
    matmul(L.down, act.data(), rows, tmp.data(), pool);
  }
  if (!m->layers.empty())
    for (std::int64_t i = 0; i < rows * H; ++i) x[sz(i)] += tmp[sz(i)];  // the last layer's MLP output

  last_hidden.resize(sz(H));
  if (tree_n > 0) {
    // Rows n - 1 .. rows - 1 are contiguous: the prompt's last position, then the nodes.
    tree_hidden.resize(sz((1 + tree_n) * H));  // [1 + nodes, H]
    rmsnorm(x.data() + (n - 1) * H, 1 + tree_n, H, m->final_norm.data(), eps, tree_hidden.data());
    std::memcpy(last_hidden.data(), tree_hidden.data(), sz(H) * sizeof(float));
  }
  if (all_logits) {
    rmsnorm(x.data(), n, H, m->final_norm.data(), eps, xn.data());
    all_logits->assign(sz(n * c.vocab_size), 0.0f);  // [n, vocab]
    matmul(m->head(), xn.data(), n, all_logits->data(), pool);
    std::memcpy(last_hidden.data(), xn.data() + (n - 1) * H, sz(H) * sizeof(float));
    last_logits.assign(all_logits->end() - c.vocab_size, all_logits->end());
    have_last_logits = true;
  } else if (tree_n == 0) {
    rmsnorm(x.data() + (n - 1) * H, 1, H, m->final_norm.data(), eps, last_hidden.data());
  }
}

Session::Session(std::shared_ptr<const Qwen3Model> model) {
  if (!model) throw LmError("Session: null model");
  state_ = std::make_unique<State>(std::move(model));
}

Session::~Session() = default;

std::int64_t Session::State::reusable_prefix(const Prompt& prompt, const char* who) const {
  const Qwen3Config& c = m->config;
  const std::string at = std::string(who) + ": ";
  const std::int64_t n = prompt.size();
  if (n == 0) throw LmError(at + "empty prompt");
  if (prompt.hidden_size() != c.hidden_size)
    throw LmError(at + "prompt hidden size " + std::to_string(prompt.hidden_size()) +
                  " differs from the model's hidden_size " + std::to_string(c.hidden_size));
  if (n > capacity)
    throw LmError(at + "prompt of " + std::to_string(n) + " positions exceeds the context of " +
                  std::to_string(capacity));
  for (std::int64_t i = 0; i < n; ++i) {
    const std::int32_t id = prompt.token(i);
    if (!prompt.is_embedding(i) && id >= c.vocab_size)
      throw LmError(at + "token id " + std::to_string(id) + " at position " + std::to_string(i) +
                    " is outside the vocabulary (vocab_size " + std::to_string(c.vocab_size) + ")");
  }
  std::int64_t keep = 0;
  if (reuse) {
    const std::int64_t lim = std::min(pos, n);
    while (keep < lim && held.same_at(keep, prompt, keep)) ++keep;
    keep = std::min(keep, n - 1);  // the last position is always recomputed
  }
  return keep;
}

std::int64_t Session::prefill(const Prompt& prompt, std::vector<float>* all_logits) {
  State& s = *state_;
  const std::int64_t n = prompt.size();
  const std::int64_t keep = s.reusable_prefix(prompt, "prefill");
  s.pos = keep;
  try {
    s.forward(prompt, keep, n - keep, all_logits);
  } catch (...) {
    s.clear();
    throw;
  }
  s.held = prompt;
  s.pos = n;
  return keep;
}

void Session::append_token(std::int32_t id) {
  State& s = *state_;
  const Qwen3Config& c = s.m->config;
  if (id < 0 || id >= c.vocab_size)
    throw LmError("append_token: token id " + std::to_string(id) +
                  " is outside the vocabulary (vocab_size " + std::to_string(c.vocab_size) + ")");
  if (s.pos >= s.capacity)
    throw LmError("append_token: the context of " + std::to_string(s.capacity) +
                  " positions is full");
  s.held.add_token(id);
  try {
    s.forward(s.held, s.pos, 1, nullptr);
  } catch (...) {
    s.clear();
    throw;
  }
  s.pos += 1;
}

std::vector<float> Session::logits() const {
  State& s = *state_;
  if (s.pos == 0) throw LmError("logits: the session holds no positions (prefill first)");
  if (!s.have_last_logits) {
    s.last_logits.resize(static_cast<std::size_t>(s.m->config.vocab_size));
    matmul(s.m->head(), s.last_hidden.data(), 1, s.last_logits.data(), s.pool);
    s.have_last_logits = true;
  }
  return s.last_logits;
}

std::vector<float> Session::logits(const std::vector<std::int32_t>& allowed) const {
  State& s = *state_;
  if (s.pos == 0) throw LmError("logits: the session holds no positions (prefill first)");
  for (std::int32_t id : allowed)
    if (id < 0 || id >= s.m->config.vocab_size)
      throw LmError("logits: allowed token id " + std::to_string(id) +
                    " is outside the vocabulary (vocab_size " +
                    std::to_string(s.m->config.vocab_size) + ")");
  std::vector<float> out(allowed.size());
  if (allowed.empty()) return out;
  matmul_rows(s.m->head(), allowed, s.last_hidden.data(), 1, out.data(), s.pool);
  return out;
}

Session::Generation Session::generate(const Prompt& prompt, int steps,
                                      const std::vector<std::int32_t>& allowed, bool keep_logits) {
  const std::int64_t vocab = state_->m->config.vocab_size;
  if (steps < 0) throw LmError("generate: steps must be >= 0, got " + std::to_string(steps));
  for (std::int32_t id : allowed)
    if (id < 0 || id >= vocab)
      throw LmError("generate: allowed token id " + std::to_string(id) +
                    " is outside the vocabulary (vocab_size " + std::to_string(vocab) + ")");
  Generation gen;
  gen.reused_positions = prefill(prompt);
  for (int step = 0; step < steps; ++step) {
    std::vector<float> lg = allowed.empty() ? logits() : logits(allowed);
    // Greedy; ties (and NaNs, which never win a comparison) go to the lowest token id.
    std::size_t best = 0;
    auto id_of = [&](std::size_t j) { return allowed.empty() ? static_cast<std::int32_t>(j) : allowed[j]; };
    for (std::size_t j = 1; j < lg.size(); ++j) {
      if (lg[j] > lg[best] || (lg[j] == lg[best] && id_of(j) < id_of(best)) ||
          (std::isnan(lg[best]) && !std::isnan(lg[j])))
        best = j;
    }
    const std::int32_t tok = id_of(best);
    gen.tokens.push_back(tok);
    if (keep_logits) gen.step_logits.push_back(std::move(lg));
    // The last choice is not appended: nothing reads its state, and a decode step is as
    // costly as the whole choice.
    if (step + 1 < steps) append_token(tok);
  }
  return gen;
}

Session::TreeLogits Session::prefill_tree(const Prompt& prompt, const std::vector<TreeNode>& nodes,
                                          const std::vector<std::int32_t>& allowed) {
  State& s = *state_;
  const std::int64_t vocab = s.m->config.vocab_size;
  const std::int64_t n = prompt.size();
  const std::int64_t keep = s.reusable_prefix(prompt, "prefill_tree");
  const std::int64_t tree_n = static_cast<std::int64_t>(nodes.size());
  // Node keys sit in the slots after the prompt, so they need room in the cache too.
  if (n + tree_n > s.capacity)
    throw LmError("prefill_tree: prompt of " + std::to_string(n) + " positions plus " + std::to_string(tree_n) +
                  " tree nodes exceeds the context of " + std::to_string(s.capacity));
  for (std::int64_t j = 0; j < tree_n; ++j) {
    const TreeNode& node = nodes[static_cast<std::size_t>(j)];
    if (node.token < 0 || node.token >= vocab)
      throw LmError("prefill_tree: node " + std::to_string(j) + " has token id " + std::to_string(node.token) +
                    ", outside the vocabulary (vocab_size " + std::to_string(vocab) + ")");
    if (node.parent != kPromptParent && (node.parent < 0 || node.parent >= j))
      throw LmError("prefill_tree: node " + std::to_string(j) + " has parent " + std::to_string(node.parent) +
                    "; a parent is kPromptParent (-1) or an earlier node");
  }
  for (std::int32_t id : allowed)
    if (id < 0 || id >= vocab)
      throw LmError("prefill_tree: allowed token id " + std::to_string(id) +
                    " is outside the vocabulary (vocab_size " + std::to_string(vocab) + ")");

  TreeLogits out;
  out.reused_positions = keep;
  out.width = allowed.empty() ? vocab : static_cast<std::int64_t>(allowed.size());
  s.pos = keep;
  try {
    s.forward(prompt, keep, n - keep, nullptr, nodes);
  } catch (...) {
    s.clear();
    throw;
  }
  // The cache holds the prompt only: the node slots past pos are overwritten by whatever
  // comes next, and last_hidden is the prompt's last position, as after prefill(prompt).
  s.held = prompt;
  s.pos = n;
  const std::int64_t heads = 1 + tree_n;
  out.rows.assign(static_cast<std::size_t>(heads * out.width), 0.0f);  // [1 + nodes, width]
  const float* hidden = tree_n > 0 ? s.tree_hidden.data() : s.last_hidden.data();  // [1 + nodes, H]
  if (allowed.empty()) {
    matmul(s.m->head(), hidden, heads, out.rows.data(), s.pool);
  } else {
    matmul_rows(s.m->head(), allowed, hidden, heads, out.rows.data(), s.pool);
  }
  return out;
}

std::int64_t Session::position() const { return state_->pos; }
std::int64_t Session::capacity() const { return state_->capacity; }
void Session::reset() { state_->clear(); }
void Session::set_prefix_reuse(bool enabled) { state_->reuse = enabled; }
const Qwen3Model& Session::model() const { return *state_->model; }

}  // namespace bla::lm
