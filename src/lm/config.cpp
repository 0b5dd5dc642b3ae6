#include "bla_drone/lm/config.h"

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "bla_drone/common/files.h"
#include "bla_drone/common/strings.h"

namespace bla::lm {

// The weight-file types of bla::io, used throughout this file.
using io::ModelWeights;
using io::shape_numel;

using json = nlohmann::json;

namespace {

[[noreturn]] void field_error(const std::string& source, const std::string& field, const std::string& msg) {
  throw LmError(source + ": field " + field + ": " + msg);
}

std::string type_of(const json& v) { return v.is_null() ? "null" : std::string(v.type_name()) + " " + v.dump(); }

// Optional fields: absent or null keep the default (transformers treats null as unset).
bool present(const json& j, const char* field) { return j.contains(field) && !j[field].is_null(); }

std::int64_t get_int(const json& j, const std::string& src, const char* field, bool required,
                     std::int64_t fallback) {
  if (!present(j, field)) {
    if (required) field_error(src, field, j.contains(field) ? "is null, expected an integer" : "missing");
    return fallback;
  }
  const json& v = j[field];
  if (!v.is_number_integer()) field_error(src, field, "expected an integer, got " + type_of(v));
  // Beyond int64 (nlohmann would wrap it to a negative number).
  if (v.is_number_unsigned() && v.get<std::uint64_t>() > static_cast<std::uint64_t>(INT64_MAX))
    field_error(src, field, v.dump() + " is too large");
  return v.get<std::int64_t>();
}

double get_double(const json& j, const std::string& src, const char* field, double fallback) {
  if (!present(j, field)) return fallback;
  const json& v = j[field];
  if (!v.is_number()) field_error(src, field, "expected a number, got " + type_of(v));
  return v.get<double>();
}

bool get_bool(const json& j, const std::string& src, const char* field, bool fallback) {
  if (!present(j, field)) return fallback;
  const json& v = j[field];
  if (!v.is_boolean()) field_error(src, field, "expected true or false, got " + type_of(v));
  return v.get<bool>();
}

std::string get_string(const json& j, const std::string& src, const char* field, const std::string& fallback) {
  if (!present(j, field)) return fallback;
  const json& v = j[field];
  if (!v.is_string()) field_error(src, field, "expected a string, got " + type_of(v));
  return v.get<std::string>();
}

}  // namespace

void Qwen3Config::validate(const std::string& src) const {
  const std::pair<const char*, std::int64_t> positive[] = {
      {"vocab_size", vocab_size},
      {"hidden_size", hidden_size},
      {"intermediate_size", intermediate_size},
      {"num_hidden_layers", num_hidden_layers},
      {"num_attention_heads", num_attention_heads},
      {"num_key_value_heads", num_key_value_heads},
      {"head_dim", head_dim},
      {"max_position_embeddings", max_position_embeddings}};
  for (const auto& [name, v] : positive) {
    if (v <= 0) field_error(src, name, "must be positive, got " + std::to_string(v));
  }
  // Upper bounds far above any published model (Qwen3: vocabulary 151,936, hidden 5,120, 64
  // layers, context 40,960), so that sizes multiplied together stay far from int64 overflow
  // and a corrupt number is an error here, not an allocation of terabytes later.
  const std::pair<const char*, std::pair<std::int64_t, std::int64_t>> bounded[] = {
      {"vocab_size", {vocab_size, 1 << 24}},
      {"hidden_size", {hidden_size, 1 << 17}},
      {"intermediate_size", {intermediate_size, 1 << 20}},
      {"num_hidden_layers", {num_hidden_layers, 4096}},
      {"num_attention_heads", {num_attention_heads, 4096}},
      {"num_key_value_heads", {num_key_value_heads, 4096}},
      {"head_dim", {head_dim, 1 << 14}},
      {"max_position_embeddings", {max_position_embeddings, 1 << 24}}};
  for (const auto& [name, value_max] : bounded) {
    if (value_max.first > value_max.second)
      field_error(src, name, std::to_string(value_max.first) + " is above the limit of " + std::to_string(value_max.second));
  }
  if (num_attention_heads % num_key_value_heads != 0) {
    // Grouped-query attention shares each KV head among a whole number of query heads.
    field_error(src, "num_key_value_heads",
                "num_attention_heads " + std::to_string(num_attention_heads) + " is not a multiple of " +
                    std::to_string(num_key_value_heads));
  }
  // Rotate-half RoPE pairs dim i with i + head_dim/2.
  if (head_dim % 2 != 0) field_error(src, "head_dim", "must be even for RoPE, got " + std::to_string(head_dim));
  if (!(rope_theta > 0)) field_error(src, "rope_theta", "must be positive");
  if (!(rms_norm_eps > 0)) field_error(src, "rms_norm_eps", "must be positive");
  if (hidden_act != "silu") field_error(src, "hidden_act", "\"" + hidden_act + "\" is not supported (only \"silu\")");
  if (model_type != "qwen3") field_error(src, "model_type", "\"" + model_type + "\" is not \"qwen3\"");
  if (bos_token_id < -1 || bos_token_id >= vocab_size) {
    field_error(src, "bos_token_id", std::to_string(bos_token_id) + " is outside the vocabulary of " +
                                         std::to_string(vocab_size));
  }
  for (std::int64_t id : eos_token_ids) {
    if (id < 0 || id >= vocab_size) {
      field_error(src, "eos_token_id", std::to_string(id) + " is outside the vocabulary of " +
                                           std::to_string(vocab_size));
    }
  }
}

Qwen3Config parse_qwen3_config(const std::string& text, const std::string& src) {
  if (const std::size_t deep = bla::common::json_nesting_beyond(text); deep != std::string::npos)
    throw LmError(src + ": JSON nested more than " + std::to_string(bla::common::kMaxJsonNesting) +
                  " levels deep at byte " + std::to_string(deep));
  json j;
  try {
    j = json::parse(text);
  } catch (const json::exception& e) {
    throw LmError(src + ": malformed JSON: " + e.what());
  }
  if (!j.is_object()) throw LmError(src + ": not a JSON object");

  Qwen3Config c;
  c.vocab_size = get_int(j, src, "vocab_size", true, 0);
  c.hidden_size = get_int(j, src, "hidden_size", true, 0);
  c.intermediate_size = get_int(j, src, "intermediate_size", true, 0);
  c.num_hidden_layers = get_int(j, src, "num_hidden_layers", true, 0);
  c.num_attention_heads = get_int(j, src, "num_attention_heads", true, 0);
  c.num_key_value_heads = get_int(j, src, "num_key_value_heads", false, c.num_attention_heads);
  if (present(j, "head_dim")) {
    c.head_dim = get_int(j, src, "head_dim", true, 0);
  } else {
    // Only the fallback transformers uses when the field is absent; Qwen3 files state it.
    if (c.num_attention_heads <= 0) field_error(src, "num_attention_heads", "must be positive");
    if (c.hidden_size % c.num_attention_heads != 0) {
      field_error(src, "head_dim", "absent and hidden_size is not a multiple of num_attention_heads");
    }
    c.head_dim = c.hidden_size / c.num_attention_heads;
  }
  c.rope_theta = get_double(j, src, "rope_theta", 10000.0);
  c.rms_norm_eps = get_double(j, src, "rms_norm_eps", 1e-6);
  c.max_position_embeddings = get_int(j, src, "max_position_embeddings", false, 32768);
  c.tie_word_embeddings = get_bool(j, src, "tie_word_embeddings", false);
  c.bos_token_id = get_int(j, src, "bos_token_id", false, -1);
  if (present(j, "eos_token_id")) {
    const json& e = j["eos_token_id"];
    if (e.is_number_integer()) {
      c.eos_token_ids = {e.get<std::int64_t>()};
    } else if (e.is_array()) {
      for (const json& v : e) {
        if (!v.is_number_integer()) field_error(src, "eos_token_id", "list holds " + type_of(v));
        c.eos_token_ids.push_back(v.get<std::int64_t>());
      }
    } else {
      field_error(src, "eos_token_id", "expected an integer or a list of integers, got " + type_of(e));
    }
  }
  c.hidden_act = get_string(j, src, "hidden_act", "silu");
  c.torch_dtype = get_string(j, src, "torch_dtype", "bfloat16");
  c.model_type = get_string(j, src, "model_type", "qwen3");
  if (present(j, "architectures")) {
    const json& a = j["architectures"];
    if (!a.is_array()) field_error(src, "architectures", "expected a list of strings, got " + type_of(a));
    c.architectures.clear();
    for (const json& v : a) {
      if (!v.is_string()) field_error(src, "architectures", "list holds " + type_of(v));
      c.architectures.push_back(v.get<std::string>());
    }
  }
  // Features this runtime does not implement: refuse rather than compute something else.
  if (present(j, "rope_scaling")) {
    field_error(src, "rope_scaling", j["rope_scaling"].dump() + " is not supported (only null)");
  }
  if (get_bool(j, src, "attention_bias", false)) field_error(src, "attention_bias", "true is not supported");
  if (get_bool(j, src, "use_sliding_window", false)) {
    field_error(src, "use_sliding_window", "true is not supported");
  }
  c.validate(src);
  return c;
}

Qwen3Config load_qwen3_config(const std::string& path) {
  return parse_qwen3_config(bla::common::read_file<LmError>(path), path);
}

std::string qwen3_config_to_json(const Qwen3Config& c) {
  json j;
  j["architectures"] = c.architectures;
  j["attention_bias"] = false;
  j["attention_dropout"] = 0.0;
  j["bos_token_id"] = c.bos_token_id >= 0 ? json(c.bos_token_id) : json(nullptr);
  if (c.eos_token_ids.size() == 1) {
    j["eos_token_id"] = c.eos_token_ids[0];
  } else if (c.eos_token_ids.empty()) {
    j["eos_token_id"] = nullptr;
  } else {
    j["eos_token_id"] = c.eos_token_ids;
  }
  j["head_dim"] = c.head_dim;
  j["hidden_act"] = c.hidden_act;
  j["hidden_size"] = c.hidden_size;
  j["initializer_range"] = 0.02;
  j["intermediate_size"] = c.intermediate_size;
  j["max_position_embeddings"] = c.max_position_embeddings;
  j["max_window_layers"] = c.num_hidden_layers;
  j["model_type"] = c.model_type;
  j["num_attention_heads"] = c.num_attention_heads;
  j["num_hidden_layers"] = c.num_hidden_layers;
  j["num_key_value_heads"] = c.num_key_value_heads;
  j["rms_norm_eps"] = c.rms_norm_eps;
  j["rope_scaling"] = nullptr;
  j["rope_theta"] = c.rope_theta;
  j["sliding_window"] = nullptr;
  j["tie_word_embeddings"] = c.tie_word_embeddings;
  j["torch_dtype"] = c.torch_dtype;
  j["use_cache"] = true;
  j["use_sliding_window"] = false;
  j["vocab_size"] = c.vocab_size;
  return j.dump(2) + "\n";
}

void save_qwen3_config(const Qwen3Config& config, const std::string& path) {
  config.validate(path);
  bla::common::write_file<LmError>(path, qwen3_config_to_json(config));
}

Qwen3Config qwen3_0_6b() {
  Qwen3Config c;
  c.vocab_size = 151936;
  c.hidden_size = 1024;
  c.intermediate_size = 3072;
  c.num_hidden_layers = 28;
  c.num_attention_heads = 16;
  c.num_key_value_heads = 8;
  c.head_dim = 128;
  c.rope_theta = 1000000.0;
  c.rms_norm_eps = 1e-6;
  c.max_position_embeddings = 40960;
  c.tie_word_embeddings = true;
  c.bos_token_id = 151643;
  c.eos_token_ids = {151645};
  c.hidden_act = "silu";
  c.torch_dtype = "bfloat16";
  c.model_type = "qwen3";
  c.architectures = {"Qwen3ForCausalLM"};
  return c;
}

Qwen3Config qwen3_tiny(std::int64_t vocab_size) {
  Qwen3Config c = qwen3_0_6b();
  c.vocab_size = vocab_size;
  c.hidden_size = 128;
  c.intermediate_size = 256;
  c.num_hidden_layers = 2;
  c.num_attention_heads = 4;
  c.num_key_value_heads = 2;
  c.head_dim = 32;
  c.max_position_embeddings = 1024;
  c.bos_token_id = -1;
  c.eos_token_ids = {};
  c.torch_dtype = "float32";
  c.validate("qwen3_tiny");
  return c;
}

std::vector<std::pair<std::string, std::vector<std::int64_t>>> expected_tensor_shapes(const Qwen3Config& c) {
  const std::int64_t h = c.hidden_size, q = c.num_attention_heads * c.head_dim,
                     kv = c.num_key_value_heads * c.head_dim, ff = c.intermediate_size;
  std::vector<std::pair<std::string, std::vector<std::int64_t>>> out;
  out.push_back({"model.embed_tokens.weight", {c.vocab_size, h}});
  for (std::int64_t l = 0; l < c.num_hidden_layers; ++l) {
    const std::string p = "model.layers." + std::to_string(l) + ".";
    out.push_back({p + "input_layernorm.weight", {h}});
    out.push_back({p + "self_attn.q_proj.weight", {q, h}});
    out.push_back({p + "self_attn.k_proj.weight", {kv, h}});
    out.push_back({p + "self_attn.v_proj.weight", {kv, h}});
    out.push_back({p + "self_attn.o_proj.weight", {h, q}});
    out.push_back({p + "self_attn.q_norm.weight", {c.head_dim}});  // per head, shared by all heads
    out.push_back({p + "self_attn.k_norm.weight", {c.head_dim}});
    out.push_back({p + "post_attention_layernorm.weight", {h}});
    out.push_back({p + "mlp.gate_proj.weight", {ff, h}});
    out.push_back({p + "mlp.up_proj.weight", {ff, h}});
    out.push_back({p + "mlp.down_proj.weight", {h, ff}});
  }
  out.push_back({"model.norm.weight", {h}});
  if (!c.tie_word_embeddings) out.push_back({"lm_head.weight", {c.vocab_size, h}});
  return out;
}

std::int64_t parameter_count(const Qwen3Config& config) {
  std::int64_t n = 0;
  for (const auto& [name, shape] : expected_tensor_shapes(config)) n += shape_numel(shape, name);
  return n;
}

void check_weights(const Qwen3Config& config, const ModelWeights& weights) {
  for (const auto& [name, shape] : expected_tensor_shapes(config)) weights.require(name, shape);
}

}  // namespace bla::lm
