// Inference for Qwen3-architecture causal language models (Hugging Face modeling_qwen3.py),
// with caller-supplied input embeddings at any position (the BLA brain tokens), a KV cache
// that reuses the longest cached prompt prefix, batched prefill, multi-threaded decode,
// logits for an allowed token subset only, and candidate-tree decoding (the logits of many
// continuations of a prompt in one batched pass).
//
// Forward pass (per shared/reference/qwen3.md): x = embed(ids) or the given embedding rows;
// per layer h = x + o(attn(rmsnorm(x))), x = h + down(silu(gate(n)) * up(n)), n = rmsnorm(h);
// q/k RMSNorm per head before rotate-half RoPE (fp32), grouped-query causal attention with
// scale 1/sqrt(head_dim), softmax in fp32; final rmsnorm, lm_head (tied or separate).
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "bla_drone/io/safetensors.h"
#include "bla_drone/lm/config.h"
#include "bla_drone/lm/error.h"
#include "bla_drone/lm/kernels.h"

namespace bla::lm {

struct RuntimeOptions {
  WeightFormat format = WeightFormat::F32;  // storage of the linear layers and embeddings
  int threads = 0;                          // per Session; <= 0: all hardware threads
  // KV cache capacity of a Session (positions); 0: min(config max_position_embeddings, 4096).
  std::int64_t max_context = 0;
};

// A prompt: one entry per position, either a token id or an input embedding of hidden_size
// floats supplied by the caller (copied). Positions run over the whole sequence, as in HF.
class Prompt {
 public:
  explicit Prompt(std::int64_t hidden_size);

  Prompt& add_token(std::int32_t id);
  Prompt& add_tokens(const std::vector<std::int32_t>& ids);
  // `rows` is [count, hidden_size] row-major.
  Prompt& add_embeddings(const float* rows, std::int64_t count);

  std::int64_t size() const { return static_cast<std::int64_t>(ids_.size()); }
  std::int64_t hidden_size() const { return hidden_size_; }
  bool is_embedding(std::int64_t pos) const { return ids_[pos] < 0; }
  std::int32_t token(std::int64_t pos) const { return ids_[pos] < 0 ? -1 : ids_[pos]; }  // -1 at embeddings
  const float* embedding(std::int64_t pos) const;                   // nullptr at tokens
  // Same token id, or bit-identical embedding rows.
  bool same_at(std::int64_t pos, const Prompt& other, std::int64_t other_pos) const;

 private:
  std::int64_t hidden_size_;
  std::vector<std::int32_t> ids_;         // -1 - k: the k-th embedding row
  std::vector<float> embeddings_;         // [rows, hidden_size]
};

// Immutable weights of one model in the runtime's format. Share it between Sessions.
class Qwen3Model {
 public:
  // `dir`: config.json plus model.safetensors or a sharded index. Throws LmError naming the
  // file and tensor at fault (missing tensor, wrong shape, unsupported dtype, ...).
  static std::shared_ptr<const Qwen3Model> load(const std::string& dir,
                                                const RuntimeOptions& options = {});
  static std::shared_ptr<const Qwen3Model> from_weights(const Qwen3Config& config,
                                                        const io::ModelWeights& weights,
                                                        const RuntimeOptions& options = {});
  ~Qwen3Model();

  const Qwen3Config& config() const;
  const RuntimeOptions& options() const;
  std::size_t weight_bytes() const;  // runtime storage of all weights
  // The decoder layers' linear weights: what every forward pass over new positions reads
  // (embedding rows and the head's allowed rows aside).
  std::size_t layer_weight_bytes() const;

  struct Impl;
  const Impl& impl() const { return *impl_; }

 private:
  explicit Qwen3Model(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// One decoding stream: a KV cache, a thread pool and scratch buffers. Not thread-safe;
// several Sessions may share one model.
class Session {
 public:
  explicit Session(std::shared_ptr<const Qwen3Model> model);
  ~Session();
  Session(const Session&) = delete;
  Session& operator=(const Session&) = delete;

  // Makes the cache hold exactly `prompt`. With prefix reuse on (the default), the longest
  // prefix equal (Prompt::same_at) to what the cache holds is kept and only the rest is
  // computed, in one batched pass; at least the last position is always recomputed, so the
  // logits are those of `prompt`. Returns the number of reused positions. `all_logits`, when
  // given, receives [computed positions, vocab] logits (for tests). Throws LmError when the
  // prompt is empty, longer than the cache, holds an id outside the vocabulary, or its
  // hidden size differs from the model's.
  std::int64_t prefill(const Prompt& prompt, std::vector<float>* all_logits = nullptr);

  // Appends one token at the next position (a decode step). Throws LmError for an id
  // outside the vocabulary or a full cache.
  void append_token(std::int32_t id);

  // Logits at the last position: the whole vocabulary, or only `allowed` (same order; the
  // lm_head rows of other tokens are not computed). Throws LmError when the cache is empty
  // or an allowed id is outside the vocabulary.
  std::vector<float> logits() const;
  std::vector<float> logits(const std::vector<std::int32_t>& allowed) const;

  struct Generation {
    std::vector<std::int32_t> tokens;             // the chosen tokens, one per step
    std::vector<std::vector<float>> step_logits;  // logits each choice was made from
    std::int64_t reused_positions = 0;            // from prefill()
  };
  // prefill(prompt), then `steps` greedy choices (argmax over `allowed`, or over the whole
  // vocabulary when it is empty; ties take the lowest id), each appended before the next.
  // step_logits holds, per step, the logits over `allowed` (or the vocabulary) when
  // keep_logits is true. The last choice is not appended (nothing would read its keys), so
  // afterwards position() == prompt.size() + steps - 1 (steps >= 1); a later prefill of
  // prompt + tokens reuses all of that.
  Generation generate(const Prompt& prompt, int steps,
                      const std::vector<std::int32_t>& allowed = {}, bool keep_logits = false);

  // Candidate-tree decoding: the logits of several continuations of a prompt in one batched
  // pass. A node is a token placed after the prompt under a parent: the prompt's last
  // position (kPromptParent) or an earlier node. A node attends to the whole prompt, its
  // ancestors and itself (not to its siblings or their subtrees), at RoPE position
  // prompt.size() + depth - 1 (depth 1: a child of the prompt's last position), so its
  // logits are those a sequential decoder gets after appending its path.
  static constexpr std::int32_t kPromptParent = -1;
  struct TreeNode {
    std::int32_t token = 0;
    std::int32_t parent = kPromptParent;  // kPromptParent, or the index of an earlier node
  };
  struct TreeLogits {
    std::int64_t reused_positions = 0;  // prompt positions taken from the cache
    std::int64_t width = 0;             // allowed.size(), or the vocabulary when it is empty
    // [1 + nodes, width]: row 0 the prompt's last position, row 1 + i node i.
    std::vector<float> rows;
    const float* prompt_row() const { return rows.data(); }
    const float* node_row(std::size_t node) const {
      return rows.data() + (node + 1) * static_cast<std::size_t>(width);
    }
  };
  // Computes the prompt positions prefill(prompt) would (same prefix reuse) and every node,
  // in one pass through the layers, and returns logits over `allowed` (or the vocabulary).
  // Afterwards the cache holds exactly `prompt` (the nodes' keys and values are dropped), as
  // after prefill(prompt). Throws LmError for what prefill rejects, a node token outside the
  // vocabulary, a parent that is not an earlier node, or prompt + nodes beyond the cache.
  TreeLogits prefill_tree(const Prompt& prompt, const std::vector<TreeNode>& nodes,
                          const std::vector<std::int32_t>& allowed = {});

  std::int64_t position() const;  // positions held in the cache
  std::int64_t capacity() const;
  void reset();                   // empties the cache
  void set_prefix_reuse(bool enabled);

  const Qwen3Model& model() const;

  struct State;

 private:
  std::unique_ptr<State> state_;
};

}  // namespace bla::lm
