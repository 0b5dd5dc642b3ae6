// A LibTorch implementation of the Qwen3 causal LM, written from the Hugging Face definition
// (transformers' modeling_qwen3.py, facts in shared/reference/qwen3.md) and independent of
// the runtime in src/lm. It is (1) the reference the runtime is tested against, (2) the
// "LibTorch eager" engine of `bla bench lm`, and (3) the trainable LM of the BLA training code.
//
// Module tree and parameter names are those of transformers' Qwen3ForCausalLM, so that
// named_parameters() lists exactly the checkpoint's tensor names:
//   model.embed_tokens.weight                                  [vocab, hidden]
//   model.layers.N.self_attn.{q,k,v,o}_proj.weight             [out, in]
//   model.layers.N.self_attn.{q,k}_norm.weight                 [head_dim]
//   model.layers.N.mlp.{gate,up,down}_proj.weight              [out, in]
//   model.layers.N.{input,post_attention}_layernorm.weight     [hidden]
//   model.norm.weight                                          [hidden]
//   lm_head.weight                                             [vocab, hidden], untied only
// With tie_word_embeddings the head is embed_tokens.weight itself (one tensor, trained once,
// listed once — as transformers' named_parameters() does with its duplicate removal).
//
// Numerics follow transformers (eager attention): RMSNorm in fp32 then cast back and scaled
// by the weight in the model dtype; rotate-half RoPE with inv_freq = 1 / theta^(arange(0, d,
// 2) / d) and freqs = position x inv_freq in fp32, cos/sin cast to the model dtype; q_norm and
// k_norm per head before RoPE; grouped-query attention by repeating the kv heads; scores in
// the model dtype, causal softmax in fp32, cast back; SwiGLU MLP.
#pragma once

#include <torch/nn/module.h>
#include <torch/nn/modules/container/modulelist.h>
#include <torch/nn/pimpl.h>
#include <torch/types.h>

#include <cstdint>
#include <string>
#include <vector>

#include "bla_drone/io/safetensors.h"
#include "bla_drone/lm/config.h"

namespace bla::train {

// Errors of this module (bad shapes, a checkpoint that does not fit, a cache misuse). The
// message names the file, tensor or argument at fault.
class Qwen3Error : public bla::lm::LmError {
 public:
  using bla::lm::LmError::LmError;
};

// Key/value cache for eager decoding: per layer the keys (after k_norm and RoPE) and values
// of every position seen so far, [batch, kv_heads, capacity, head_dim] in the model dtype;
// positions [0, length()) are valid. Storage grows by doubling; truncate() keeps a prefix
// (e.g. an instruction reused by several decisions). Meant for inference (NoGradGuard).
class Qwen3KvCache {
 public:
  Qwen3KvCache() = default;
  // Preallocates `capacity` positions on first use (it still grows past it when needed).
  explicit Qwen3KvCache(std::int64_t capacity) : reserve_(capacity) {}

  std::int64_t length() const { return length_; }
  std::int64_t num_layers() const { return static_cast<std::int64_t>(keys_.size()); }
  void clear();                     // length 0, storage kept
  void truncate(std::int64_t length);  // keeps positions [0, length); throws if longer than held

  // Used by the attention of layer `layer`: writes k, v [batch, kv_heads, t, head_dim] at
  // positions [length(), length() + t) and returns views of positions [0, length() + t).
  std::pair<torch::Tensor, torch::Tensor> update(std::int64_t layer, const torch::Tensor& k,
                                                 const torch::Tensor& v);
  // Called once per forward after every layer has been updated with t new positions.
  void advance(std::int64_t t);

  // Training: update() concatenates instead of writing into preallocated storage, so that
  // gradients flow from later positions into the cached keys and values (a shared prefix
  // computed once for several continuations).
  void set_differentiable(bool on) { differentiable_ = on; }
  // Keeps batch rows `rows` (int64 [N], repeats allowed) of every layer: row i of the new
  // batch is old row rows[i] (one prefix continued by several suffixes).
  void select_batch(const torch::Tensor& rows);

 private:
  std::int64_t reserve_ = 0;
  std::int64_t length_ = 0;
  bool differentiable_ = false;
  std::vector<torch::Tensor> keys_, values_;  // [batch, kv_heads, capacity, head_dim]
};

// A bias-free linear layer, weight [out, in] (nn.Linear(bias=False)). Own module rather than
// torch::nn::Linear so that building a model to load a checkpoint into does not spend seconds
// on an initialisation that is overwritten, and so that one-row inputs (decoding) go through
// gemv: LibTorch 1.13 sends a 1-row fp32 matmul to sgemm, about 4x slower than sgemv here.
class Qwen3LinearImpl : public torch::nn::Module {
 public:
  Qwen3LinearImpl(std::int64_t in_features, std::int64_t out_features, torch::Dtype dtype);
  torch::Tensor forward(const torch::Tensor& x);  // [..., in] -> [..., out]
  torch::Tensor weight;
};
TORCH_MODULE(Qwen3Linear);

// nn.Embedding without padding: weight [vocab, hidden]; forward(ids) gathers rows.
class Qwen3EmbeddingImpl : public torch::nn::Module {
 public:
  Qwen3EmbeddingImpl(std::int64_t num_embeddings, std::int64_t dim, torch::Dtype dtype);
  torch::Tensor forward(const torch::Tensor& ids);  // [...] int64 -> [..., dim]
  torch::Tensor weight;
};
TORCH_MODULE(Qwen3Embedding);

// x @ w.T for x [..., in], w [out, in]: gemv for a single fp32 row, linear otherwise.
torch::Tensor qwen3_linear(const torch::Tensor& x, const torch::Tensor& w);

// x * rsqrt(mean(x^2) + eps) in fp32, cast back to x's dtype, times weight ([dim]).
class Qwen3RMSNormImpl : public torch::nn::Module {
 public:
  Qwen3RMSNormImpl(std::int64_t dim, double eps, torch::Dtype dtype = torch::kFloat32);
  torch::Tensor forward(const torch::Tensor& x);
  torch::Tensor weight;
  double eps;
};
TORCH_MODULE(Qwen3RMSNorm);

class Qwen3AttentionImpl : public torch::nn::Module {
 public:
  Qwen3AttentionImpl(const bla::lm::Qwen3Config& config, torch::Dtype dtype);
  // x [B, T, hidden]; cos, sin [T, head_dim] in x's dtype; allowed [B or 1, 1, T, S] bool
  // (true where query t may attend key s), S = past + T. Returns [B, T, hidden].
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& cos, const torch::Tensor& sin,
                        const torch::Tensor& allowed, Qwen3KvCache* cache, std::int64_t layer);

  Qwen3Linear q_proj{nullptr}, k_proj{nullptr}, v_proj{nullptr}, o_proj{nullptr};
  Qwen3RMSNorm q_norm{nullptr}, k_norm{nullptr};
  std::int64_t num_heads, num_kv_heads, head_dim;
};
TORCH_MODULE(Qwen3Attention);

class Qwen3MLPImpl : public torch::nn::Module {
 public:
  Qwen3MLPImpl(const bla::lm::Qwen3Config& config, torch::Dtype dtype);
  torch::Tensor forward(const torch::Tensor& x);  // down(silu(gate(x)) * up(x))
  Qwen3Linear gate_proj{nullptr}, up_proj{nullptr}, down_proj{nullptr};
};
TORCH_MODULE(Qwen3MLP);

class Qwen3DecoderLayerImpl : public torch::nn::Module {
 public:
  Qwen3DecoderLayerImpl(const bla::lm::Qwen3Config& config, torch::Dtype dtype);
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& cos, const torch::Tensor& sin,
                        const torch::Tensor& allowed, Qwen3KvCache* cache, std::int64_t layer);
  Qwen3Attention self_attn{nullptr};
  Qwen3MLP mlp{nullptr};
  Qwen3RMSNorm input_layernorm{nullptr}, post_attention_layernorm{nullptr};
};
TORCH_MODULE(Qwen3DecoderLayer);

// transformers' Qwen3Model: embeddings, the decoder layers and the final norm (no head).
class Qwen3BackboneImpl : public torch::nn::Module {
 public:
  Qwen3BackboneImpl(const bla::lm::Qwen3Config& config, torch::Dtype dtype);
  Qwen3Embedding embed_tokens{nullptr};
  torch::nn::ModuleList layers{nullptr};
  std::vector<Qwen3DecoderLayer> layer_list;  // the same modules as `layers`, typed
  Qwen3RMSNorm norm{nullptr};
};
TORCH_MODULE(Qwen3Backbone);

struct Qwen3ForwardOptions {
  // When given, positions start at cache->length(), the keys/values of the new positions are
  // appended and attention covers the cached ones too.
  Qwen3KvCache* cache = nullptr;
  // First position when no cache is given (positions run start .. start + T - 1).
  std::int64_t start_position = 0;
  // Optional [B, past + T] (1/true = attend, 0 = padding), as transformers' attention_mask.
  // A query whose every key is masked gets a uniform softmax, as in transformers.
  torch::Tensor attention_mask;
  // Logits of the last `logits_to_keep` positions only (0: every position), as transformers.
  std::int64_t logits_to_keep = 0;
};

// transformers' Qwen3ForCausalLM.
class Qwen3ForCausalLMImpl : public torch::nn::Module {
 public:
  // Parameters in `dtype` (kFloat32 or kBFloat16; to() converts later), initialised as
  // transformers' _init_weights (linear and embedding weights N(0, 0.02), norm weights 1)
  // unless `initialize` is false (then uninitialised: for loading a checkpoint into).
  explicit Qwen3ForCausalLMImpl(const bla::lm::Qwen3Config& config, torch::Dtype dtype = torch::kFloat32,
                                bool initialize = true);

  const bla::lm::Qwen3Config& config() const { return config_; }
  torch::Dtype dtype() const;  // of the parameters

  // ids [B, T] int64 -> [B, T, hidden] in the model dtype (rows of embed_tokens).
  torch::Tensor embed(const torch::Tensor& ids);
  // inputs_embeds [B, T, hidden] (cast to the model dtype) -> the final normed hidden states
  // [B, T, hidden]. Throws Qwen3Error on a shape mismatch.
  torch::Tensor forward_hidden(const torch::Tensor& inputs_embeds,
                               const Qwen3ForwardOptions& options = {});
  // hidden [..., hidden] -> logits [..., vocab] (model dtype) with lm_head or, when tied,
  // embed_tokens.weight.
  torch::Tensor head(const torch::Tensor& hidden);
  // inputs_embeds [B, T, hidden] -> logits [B, T', vocab], T' = T or logits_to_keep.
  torch::Tensor forward(const torch::Tensor& inputs_embeds, const Qwen3ForwardOptions& options = {});
  // The head's weight [vocab, hidden]: lm_head.weight, or embed_tokens.weight when tied.
  torch::Tensor head_weight() const;

  // Copies every tensor from `weights` (F32/F16/BF16, converted to the model dtype). Checks
  // the tensor list first (bla::lm::check_weights); a stored lm_head.weight of a tied model
  // is ignored, as transformers does. Throws LmError / Qwen3Error naming file and tensor.
  void load_weights(const bla::io::ModelWeights& weights);
  // Writes DIR/config.json and DIR/model.safetensors (every named parameter in `dtype`:
  // F32, F16 or BF16; lm_head.weight omitted when tied). Creates DIR if needed.
  void save_pretrained(const std::string& dir, bla::io::DType dtype = bla::io::DType::BF16) const;

  Qwen3Backbone model{nullptr};
  Qwen3Linear lm_head{nullptr};  // null when tie_word_embeddings

 private:
  // RoPE tables for `positions` [T] int64: cos, sin [T, head_dim], in `dtype`.
  std::pair<torch::Tensor, torch::Tensor> rope(const torch::Tensor& positions,
                                               torch::Dtype dtype) const;

  bla::lm::Qwen3Config config_;
  // [head_dim / 2] fp32. transformers keeps it as a non-persistent buffer; here it is a plain
  // member so that to(kBFloat16) cannot round it (it stays fp32 whatever the model dtype).
  torch::Tensor inv_freq_;
};
TORCH_MODULE(Qwen3ForCausalLM);

// Reads DIR/config.json and the weights in DIR, builds the module in `dtype` (kFloat32 or
// kBFloat16) and loads the weights. Throws LmError naming the file at fault.
Qwen3ForCausalLM load_qwen3(const std::string& dir, torch::Dtype dtype = torch::kFloat32);

}  // namespace bla::train
