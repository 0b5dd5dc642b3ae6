// Hugging Face `config.json` for the Qwen3 architecture: load with strict checks, save,
// the published Qwen3-0.6B numbers, and the tensor list a checkpoint must hold.
#pragma once

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "bla_drone/io/safetensors.h"  // ModelWeights
#include "bla_drone/lm/error.h"

namespace bla::lm {

struct Qwen3Config {
  std::int64_t vocab_size = 0;
  std::int64_t hidden_size = 0;
  std::int64_t intermediate_size = 0;
  std::int64_t num_hidden_layers = 0;
  std::int64_t num_attention_heads = 0;
  std::int64_t num_key_value_heads = 0;
  std::int64_t head_dim = 0;  // explicit in Qwen3 (128 for 0.6B, not hidden/heads = 64)
  double rope_theta = 10000.0;
  double rms_norm_eps = 1e-6;
  std::int64_t max_position_embeddings = 32768;
  bool tie_word_embeddings = false;
  std::int64_t bos_token_id = -1;          // -1: none (null in the file)
  std::vector<std::int64_t> eos_token_ids;  // the file holds an int or a list
  std::string hidden_act = "silu";
  std::string torch_dtype = "bfloat16";
  std::string model_type = "qwen3";
  std::vector<std::string> architectures = {"Qwen3ForCausalLM"};

  // Throws LmError("<source>: field F: ...") when a value is out of range or the values
  // disagree (heads % kv_heads, odd head_dim, ids outside the vocabulary, act != silu).
  void validate(const std::string& source) const;
};

// Reads and validates a config.json. Missing optional fields take the transformers
// Qwen3Config defaults (num_key_value_heads = num_attention_heads, head_dim =
// hidden/heads, rope_theta 1e4, ...). Unsupported features are errors, not ignored:
// rope_scaling other than null, attention_bias true, use_sliding_window true.
// Every error names the file and the field.
Qwen3Config load_qwen3_config(const std::string& path);
Qwen3Config parse_qwen3_config(const std::string& json_text, const std::string& source);

// Writes a config.json transformers can load (validates first).
void save_qwen3_config(const Qwen3Config& config, const std::string& path);
std::string qwen3_config_to_json(const Qwen3Config& config);

// The published Qwen3-0.6B config (see shared/reference/qwen3.md).
Qwen3Config qwen3_0_6b();

// The "tiny" preset the bundled BLA model uses (trainable on a CPU in minutes): Qwen3's
// architecture at hidden 128, 2 layers, 4 query / 2 key-value heads of 32, MLP 256, tied
// embeddings, rope_theta 1e6; 0.68 M parameters with the 3,008-row vocabulary `bla
// train-bla` gives models/tiny_tokenizer (3,006 tokens rounded up to 64).
Qwen3Config qwen3_tiny(std::int64_t vocab_size = 3072);

// Every tensor a checkpoint of this config holds, in HF names and [out, in] shapes, in
// model order: embed_tokens, the layers, model.norm, then lm_head unless tied.
std::vector<std::pair<std::string, std::vector<std::int64_t>>> expected_tensor_shapes(
    const Qwen3Config& config);

// Sum of the elements of expected_tensor_shapes (a tied head counted once):
// 596,049,920 for qwen3_0_6b().
std::int64_t parameter_count(const Qwen3Config& config);

// Checks that `weights` holds every expected tensor with the expected shape (require()).
// Extra tensors are allowed: a tied model that also stores lm_head.weight loads in
// transformers (the tie overrides it), so it is not an error here either.
void check_weights(const Qwen3Config& config, const io::ModelWeights& weights);

}  // namespace bla::lm
