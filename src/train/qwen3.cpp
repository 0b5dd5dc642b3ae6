// LibTorch Qwen3 (see the header): written from transformers' modeling_qwen3.py, eager path.
#include "bla_drone/train/qwen3.h"

#include <torch/nn/functional/activation.h>
#include <torch/nn/functional/embedding.h>
#include <torch/nn/functional/linear.h>
#include <torch/utils.h>

#include <algorithm>
#include <filesystem>
#include <limits>
#include <map>

namespace bla::train {

namespace {

using bla::lm::Qwen3Config;

std::vector<std::int64_t> sizes_of(const torch::Tensor& t) {
  return std::vector<std::int64_t>(t.sizes().begin(), t.sizes().end());
}

// rotate_half of transformers: dim i pairs with i + d/2; [x1, x2] -> [-x2, x1].
torch::Tensor rotate_half(const torch::Tensor& x) {
  const std::int64_t half = x.size(-1) / 2;
  auto x1 = x.narrow(-1, 0, half);
  auto x2 = x.narrow(-1, half, half);
  return torch::cat({-x2, x1}, -1);
}

// The most negative finite value of a floating dtype (transformers fills masked scores with
// torch.finfo(dtype).min).
double lowest_of(torch::Dtype dtype) {
  switch (dtype) {
    case torch::kFloat32: return std::numeric_limits<float>::lowest();
    case torch::kFloat64: return std::numeric_limits<double>::lowest();
    case torch::kBFloat16: return -3.3895313892515355e38;  // -(2 - 2^-7) * 2^127
    case torch::kFloat16: return -65504.0;
    default: throw Qwen3Error("Qwen3 attention: unsupported dtype for scores");
  }
}

}  // namespace

// ------------------------------------------------------------------------------ KV cache

void Qwen3KvCache::clear() { length_ = 0; }

void Qwen3KvCache::truncate(std::int64_t length) {
  if (length < 0 || length > length_) {
    throw Qwen3Error("Qwen3KvCache::truncate: length " + std::to_string(length) +
                     " outside [0, " + std::to_string(length_) + "]");
  }
  length_ = length;
}

std::pair<torch::Tensor, torch::Tensor> Qwen3KvCache::update(std::int64_t layer,
                                                             const torch::Tensor& k,
                                                             const torch::Tensor& v) {
  if (layer < 0) throw Qwen3Error("Qwen3KvCache::update: negative layer");
  if (k.dim() != 4 || !k.sizes().equals(v.sizes())) {
    throw Qwen3Error("Qwen3KvCache::update: layer " + std::to_string(layer) + ": k " +
                     bla::io::shape_to_string(sizes_of(k)) + " and v " +
                     bla::io::shape_to_string(sizes_of(v)) +
                     " must both be [batch, kv_heads, t, head_dim]");
  }
  if (static_cast<std::size_t>(layer) >= keys_.size()) {
    keys_.resize(layer + 1);
    values_.resize(layer + 1);
  }
  torch::Tensor& K = keys_[layer];
  torch::Tensor& V = values_[layer];
  if (differentiable_) {
    // K, V hold exactly length_ positions here.
    if (K.defined() && length_ > 0) {
      K = torch::cat({K.narrow(2, 0, length_), k}, 2);
      V = torch::cat({V.narrow(2, 0, length_), v}, 2);
    } else {
      K = k;
      V = v;
    }
    return {K, V};
  }
  const std::int64_t t = k.size(2);
  const std::int64_t need = length_ + t;
  const bool same_layout = K.defined() && K.size(0) == k.size(0) && K.size(1) == k.size(1) &&
                           K.size(3) == k.size(3) && K.scalar_type() == k.scalar_type();
  if (K.defined() && !same_layout && length_ > 0) {
    throw Qwen3Error("Qwen3KvCache::update: layer " + std::to_string(layer) + ": new keys " +
                     bla::io::shape_to_string(sizes_of(k)) + " do not match the cached " +
                     bla::io::shape_to_string(sizes_of(K)) + " (batch, heads, head_dim, dtype)");
  }
  if (!same_layout || K.size(2) < need) {
    const std::int64_t old_cap = same_layout ? K.size(2) : 0;
    const std::int64_t cap = std::max({need, reserve_, 2 * old_cap});
    // [batch, kv_heads, cap, head_dim]
    auto NK = torch::empty({k.size(0), k.size(1), cap, k.size(3)}, k.options());
    auto NV = torch::empty({v.size(0), v.size(1), cap, v.size(3)}, v.options());
    if (same_layout && length_ > 0) {
      NK.narrow(2, 0, length_).copy_(K.narrow(2, 0, length_));
      NV.narrow(2, 0, length_).copy_(V.narrow(2, 0, length_));
    }
    K = NK;
    V = NV;
  }
  K.narrow(2, length_, t).copy_(k);
  V.narrow(2, length_, t).copy_(v);
  return {K.narrow(2, 0, need), V.narrow(2, 0, need)};
}

void Qwen3KvCache::advance(std::int64_t t) { length_ += t; }

void Qwen3KvCache::select_batch(const torch::Tensor& rows) {
  for (std::size_t l = 0; l < keys_.size(); ++l) {
    if (!keys_[l].defined()) continue;
    keys_[l] = keys_[l].narrow(2, 0, length_).index_select(0, rows);
    values_[l] = values_[l].narrow(2, 0, length_).index_select(0, rows);
  }
}

// ------------------------------------------------------------------------------ modules

torch::Tensor qwen3_linear(const torch::Tensor& x, const torch::Tensor& w) {
  if (x.dim() >= 1 && x.numel() == x.size(-1) && x.scalar_type() == torch::kFloat32 &&
      w.scalar_type() == torch::kFloat32) {
    auto sizes = x.sizes().vec();
    sizes.back() = w.size(0);
    return torch::mv(w, x.reshape({-1})).view(sizes);  // [..., out]
  }
  return torch::nn::functional::linear(x, w);
}

Qwen3LinearImpl::Qwen3LinearImpl(std::int64_t in_features, std::int64_t out_features, torch::Dtype dtype) {
  weight = register_parameter("weight", torch::empty({out_features, in_features}, dtype));  // [out, in]
}

torch::Tensor Qwen3LinearImpl::forward(const torch::Tensor& x) { return qwen3_linear(x, weight); }

Qwen3EmbeddingImpl::Qwen3EmbeddingImpl(std::int64_t num_embeddings, std::int64_t dim, torch::Dtype dtype) {
  weight = register_parameter("weight", torch::empty({num_embeddings, dim}, dtype));  // [vocab, dim]
}

torch::Tensor Qwen3EmbeddingImpl::forward(const torch::Tensor& ids) {
  return torch::nn::functional::embedding(ids, weight);
}

Qwen3RMSNormImpl::Qwen3RMSNormImpl(std::int64_t dim, double eps_, torch::Dtype dtype) : eps(eps_) {
  weight = register_parameter("weight", torch::ones({dim}, dtype));  // [dim]
}

torch::Tensor Qwen3RMSNormImpl::forward(const torch::Tensor& x) {
  const auto input_dtype = x.scalar_type();
  auto h = x.to(torch::kFloat32);
  auto variance = h.pow(2).mean(-1, /*keepdim=*/true);  // [..., 1]
  h = h * torch::rsqrt(variance + eps);
  return weight * h.to(input_dtype);
}

Qwen3AttentionImpl::Qwen3AttentionImpl(const Qwen3Config& c, torch::Dtype dtype)
    : num_heads(c.num_attention_heads), num_kv_heads(c.num_key_value_heads), head_dim(c.head_dim) {
  q_proj = register_module("q_proj", Qwen3Linear(c.hidden_size, num_heads * head_dim, dtype));
  k_proj = register_module("k_proj", Qwen3Linear(c.hidden_size, num_kv_heads * head_dim, dtype));
  v_proj = register_module("v_proj", Qwen3Linear(c.hidden_size, num_kv_heads * head_dim, dtype));
  o_proj = register_module("o_proj", Qwen3Linear(num_heads * head_dim, c.hidden_size, dtype));
  q_norm = register_module("q_norm", Qwen3RMSNorm(head_dim, c.rms_norm_eps, dtype));
  k_norm = register_module("k_norm", Qwen3RMSNorm(head_dim, c.rms_norm_eps, dtype));
}

torch::Tensor Qwen3AttentionImpl::forward(const torch::Tensor& x, const torch::Tensor& cos,
                                          const torch::Tensor& sin, const torch::Tensor& allowed,
                                          Qwen3KvCache* cache, std::int64_t layer) {
  const std::int64_t B = x.size(0), T = x.size(1);
  // Projections, per-head norms, then [B, heads, T, head_dim].
  auto q = q_norm(q_proj(x).view({B, T, num_heads, head_dim})).transpose(1, 2);
  auto k = k_norm(k_proj(x).view({B, T, num_kv_heads, head_dim})).transpose(1, 2);
  auto v = v_proj(x).view({B, T, num_kv_heads, head_dim}).transpose(1, 2);
  // RoPE; cos/sin [T, head_dim] broadcast over batch and heads.
  q = q * cos + rotate_half(q) * sin;
  k = k * cos + rotate_half(k) * sin;
  if (cache != nullptr) std::tie(k, v) = cache->update(layer, k, v);
  const std::int64_t S = k.size(2);
  // repeat_kv: query head h reads kv head h / n_rep. [B, heads, S, head_dim]
  const std::int64_t n_rep = num_heads / num_kv_heads;
  if (n_rep > 1) {
    k = k.unsqueeze(2).expand({B, num_kv_heads, n_rep, S, head_dim}).reshape({B, num_heads, S, head_dim});
    v = v.unsqueeze(2).expand({B, num_kv_heads, n_rep, S, head_dim}).reshape({B, num_heads, S, head_dim});
  }
  const double scaling = 1.0 / std::sqrt(static_cast<double>(head_dim));
  auto scores = torch::matmul(q, k.transpose(2, 3)) * scaling;  // [B, heads, T, S]
  if (allowed.defined()) scores = scores.masked_fill(allowed.logical_not(), lowest_of(scores.scalar_type()));
  auto probs = torch::softmax(scores, -1, torch::kFloat32).to(q.scalar_type());
  auto out = torch::matmul(probs, v);  // [B, heads, T, head_dim]
  out = out.transpose(1, 2).contiguous().view({B, T, num_heads * head_dim});
  return o_proj(out);  // [B, T, hidden]
}

Qwen3MLPImpl::Qwen3MLPImpl(const Qwen3Config& c, torch::Dtype dtype) {
  gate_proj = register_module("gate_proj", Qwen3Linear(c.hidden_size, c.intermediate_size, dtype));
  up_proj = register_module("up_proj", Qwen3Linear(c.hidden_size, c.intermediate_size, dtype));
  down_proj = register_module("down_proj", Qwen3Linear(c.intermediate_size, c.hidden_size, dtype));
}

torch::Tensor Qwen3MLPImpl::forward(const torch::Tensor& x) {
  return down_proj(torch::nn::functional::silu(gate_proj(x)) * up_proj(x));
}

Qwen3DecoderLayerImpl::Qwen3DecoderLayerImpl(const Qwen3Config& c, torch::Dtype dtype) {
  // Registration order = transformers' parameter order.
  self_attn = register_module("self_attn", Qwen3Attention(c, dtype));
  mlp = register_module("mlp", Qwen3MLP(c, dtype));
  input_layernorm = register_module("input_layernorm", Qwen3RMSNorm(c.hidden_size, c.rms_norm_eps, dtype));
  post_attention_layernorm =
      register_module("post_attention_layernorm", Qwen3RMSNorm(c.hidden_size, c.rms_norm_eps, dtype));
}

torch::Tensor Qwen3DecoderLayerImpl::forward(const torch::Tensor& x, const torch::Tensor& cos,
                                             const torch::Tensor& sin, const torch::Tensor& allowed,
                                             Qwen3KvCache* cache, std::int64_t layer) {
  auto h = x + self_attn(input_layernorm(x), cos, sin, allowed, cache, layer);
  return h + mlp(post_attention_layernorm(h));
}

Qwen3BackboneImpl::Qwen3BackboneImpl(const Qwen3Config& c, torch::Dtype dtype) {
  embed_tokens = register_module("embed_tokens", Qwen3Embedding(c.vocab_size, c.hidden_size, dtype));
  layers = register_module("layers", torch::nn::ModuleList());
  for (std::int64_t i = 0; i < c.num_hidden_layers; ++i) {
    layer_list.emplace_back(c, dtype);
    layers->push_back(layer_list.back());
  }
  norm = register_module("norm", Qwen3RMSNorm(c.hidden_size, c.rms_norm_eps, dtype));
}

Qwen3ForCausalLMImpl::Qwen3ForCausalLMImpl(const Qwen3Config& config, torch::Dtype dtype, bool initialize)
    : config_(config) {
  config_.validate("Qwen3ForCausalLM config");
  if (dtype != torch::kFloat32 && dtype != torch::kBFloat16) {
    throw Qwen3Error("Qwen3ForCausalLM: dtype must be float32 or bfloat16");
  }
  model = register_module("model", Qwen3Backbone(config_, dtype));
  if (!config_.tie_word_embeddings) {
    lm_head = register_module("lm_head", Qwen3Linear(config_.hidden_size, config_.vocab_size, dtype));
  }
  // transformers' _init_weights: N(0, initializer_range = 0.02) for linear and embedding
  // weights; the norms already hold ones.
  if (initialize) {
    torch::NoGradGuard no_grad;
    for (auto& p : named_parameters()) {
      if (p.value().dim() == 2) p.value().normal_(0.0, 0.02);
    }
  }
  // inv_freq = 1 / theta^(arange(0, d, 2) / d), fp32. [head_dim / 2]
  auto exponent = torch::arange(0, config_.head_dim, 2, torch::kInt64).to(torch::kFloat32) /
                  static_cast<double>(config_.head_dim);
  inv_freq_ = torch::reciprocal(torch::pow(config_.rope_theta, exponent));
}

torch::Dtype Qwen3ForCausalLMImpl::dtype() const {
  return model->embed_tokens->weight.scalar_type();
}

torch::Tensor Qwen3ForCausalLMImpl::head_weight() const {
  return lm_head ? lm_head->weight : model->embed_tokens->weight;
}

torch::Tensor Qwen3ForCausalLMImpl::embed(const torch::Tensor& ids) {
  if (ids.dim() != 2) {
    throw Qwen3Error("Qwen3ForCausalLM::embed: ids must be [batch, T], got " +
                     bla::io::shape_to_string(sizes_of(ids)));
  }
  if (ids.numel() > 0) {
    const auto lo = ids.min().item<std::int64_t>(), hi = ids.max().item<std::int64_t>();
    if (lo < 0 || hi >= config_.vocab_size) {
      throw Qwen3Error("Qwen3ForCausalLM::embed: token id " + std::to_string(lo < 0 ? lo : hi) +
                       " outside the vocabulary [0, " + std::to_string(config_.vocab_size) + ")");
    }
  }
  return model->embed_tokens(ids.to(torch::kInt64));  // [B, T, hidden]
}

std::pair<torch::Tensor, torch::Tensor> Qwen3ForCausalLMImpl::rope(const torch::Tensor& positions,
                                                                   torch::Dtype dtype) const {
  // freqs [T, head_dim / 2] = position x inv_freq in fp32 (a K=1 product, as transformers'
  // matmul of the expanded tensors); emb = [freqs, freqs] for the rotate-half layout.
  auto freqs = positions.to(torch::kFloat32).unsqueeze(1) * inv_freq_.unsqueeze(0);
  auto emb = torch::cat({freqs, freqs}, -1);  // [T, head_dim]
  return {emb.cos().to(dtype), emb.sin().to(dtype)};
}

torch::Tensor Qwen3ForCausalLMImpl::forward_hidden(const torch::Tensor& inputs_embeds,
                                                   const Qwen3ForwardOptions& options) {
  if (inputs_embeds.dim() != 3 || inputs_embeds.size(2) != config_.hidden_size) {
    throw Qwen3Error("Qwen3ForCausalLM::forward: inputs_embeds must be [batch, T, " +
                     std::to_string(config_.hidden_size) + "], got " +
                     bla::io::shape_to_string(sizes_of(inputs_embeds)));
  }
  const std::int64_t B = inputs_embeds.size(0), T = inputs_embeds.size(1);
  if (T == 0) throw Qwen3Error("Qwen3ForCausalLM::forward: empty sequence (T = 0)");
  Qwen3KvCache* cache = options.cache;
  const std::int64_t past = cache ? cache->length() : 0;
  const std::int64_t start = cache ? past : options.start_position;
  const std::int64_t S = past + T;
  if (start < 0) throw Qwen3Error("Qwen3ForCausalLM::forward: negative start_position");

  auto x = inputs_embeds.to(dtype());
  auto positions = torch::arange(start, start + T, torch::kInt64);  // [T]
  auto [cos, sin] = rope(positions, dtype());

  // allowed [1 or B, 1, T, S]: key s is visible to query t when s <= past + t (and, with a
  // mask, not padding). A single new query with no mask sees everything: no mask needed.
  torch::Tensor allowed;
  if (T > 1 || options.attention_mask.defined()) {
    auto key_idx = torch::arange(S, torch::kInt64).unsqueeze(0);           // [1, S]
    auto query_idx = torch::arange(T, torch::kInt64).unsqueeze(1) + past;  // [T, 1]
    allowed = (key_idx <= query_idx).view({1, 1, T, S});
    if (options.attention_mask.defined()) {
      const auto& m = options.attention_mask;
      if (m.dim() != 2 || m.size(0) != B || m.size(1) != S) {
        throw Qwen3Error("Qwen3ForCausalLM::forward: attention_mask must be [" + std::to_string(B) +
                         ", " + std::to_string(S) + "] (batch, past + T), got " +
                         bla::io::shape_to_string(sizes_of(m)));
      }
      allowed = allowed.logical_and(m.to(torch::kBool).view({B, 1, 1, S}));
    }
  }
  for (std::int64_t i = 0; i < config_.num_hidden_layers; ++i) {
    x = model->layer_list[i](x, cos, sin, allowed, cache, i);
  }
  if (cache) cache->advance(T);
  return model->norm(x);  // [B, T, hidden]
}

torch::Tensor Qwen3ForCausalLMImpl::head(const torch::Tensor& hidden) {
  return qwen3_linear(hidden.to(dtype()), head_weight());
}

torch::Tensor Qwen3ForCausalLMImpl::forward(const torch::Tensor& inputs_embeds,
                                            const Qwen3ForwardOptions& options) {
  auto h = forward_hidden(inputs_embeds, options);
  const std::int64_t T = h.size(1);
  if (options.logits_to_keep > 0 && options.logits_to_keep < T) {
    h = h.narrow(1, T - options.logits_to_keep, options.logits_to_keep);
  }
  return head(h);  // [B, T', vocab]
}

void Qwen3ForCausalLMImpl::load_weights(const bla::io::ModelWeights& weights) {
  bla::lm::check_weights(config_, weights);
  torch::NoGradGuard no_grad;
  for (auto& item : named_parameters()) {
    const std::string& name = item.key();
    torch::Tensor& param = item.value();
    const auto& view = weights.require(name, sizes_of(param));
    if (view.dtype != bla::io::DType::F32 && view.dtype != bla::io::DType::F16 &&
        view.dtype != bla::io::DType::BF16) {
      throw Qwen3Error(view.file + ": tensor " + name + " has dtype " + bla::io::to_string(view.dtype) +
                       ", expected F32, F16 or BF16");
    }
    if (param.scalar_type() == torch::kFloat32 && param.is_contiguous()) {
      bla::io::to_float(view, param.data_ptr<float>());
    } else {
      auto tmp = torch::empty(param.sizes(), torch::kFloat32);
      bla::io::to_float(view, tmp.data_ptr<float>());
      param.copy_(tmp);
    }
  }
}

void Qwen3ForCausalLMImpl::save_pretrained(const std::string& dir, bla::io::DType dtype) const {
  if (dtype != bla::io::DType::F32 && dtype != bla::io::DType::F16 && dtype != bla::io::DType::BF16) {
    throw Qwen3Error(dir + ": cannot save weights as " + std::string(bla::io::to_string(dtype)) +
                     " (F32, F16 or BF16)");
  }
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) throw Qwen3Error(dir + ": cannot create the folder: " + ec.message());
  Qwen3Config cfg = config_;
  cfg.torch_dtype = dtype == bla::io::DType::F32 ? "float32"
                    : dtype == bla::io::DType::F16 ? "float16" : "bfloat16";
  bla::lm::save_qwen3_config(cfg, dir + "/config.json");
  std::vector<bla::io::TensorData> tensors;
  for (const auto& item : named_parameters()) {
    auto t = item.value().detach().to(torch::kFloat32).contiguous();
    tensors.push_back(bla::io::TensorData::from_float(item.key(), dtype, sizes_of(t), t.data_ptr<float>(),
                                                      static_cast<std::size_t>(t.numel())));
  }
  bla::io::write_safetensors(dir + "/model.safetensors", tensors, {{"format", "pt"}});
}

Qwen3ForCausalLM load_qwen3(const std::string& dir, torch::Dtype dtype) {
  if (dtype != torch::kFloat32 && dtype != torch::kBFloat16) {
    throw Qwen3Error(dir + ": load_qwen3: dtype must be float32 or bfloat16");
  }
  const auto config = bla::lm::load_qwen3_config(dir + "/config.json");
  const auto weights = bla::io::ModelWeights::open(dir);
  Qwen3ForCausalLM m(config, dtype, /*initialize=*/false);
  m->load_weights(weights);
  m->eval();
  return m;
}

}  // namespace bla::train
