// A BLA model folder with seeded random weights in the exported format (bla/policy.h), for
// tests of the runtime policy and of the nodes: the compact EEG-Inception encoder, a small
// Qwen3 LM with the tiny preset's tokenizer, a projector and the manifest.
#pragma once

#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include "bla_drone/common/paths.h"
#include "bla_drone/encoder/eeg_inception.h"
#include "bla_drone/io/safetensors.h"
#include "bla_drone/lm/config.h"
#include "bla_drone/policy/policy.h"

namespace bla::test {

struct BlaFixtureOptions {
  std::int64_t hidden = 64;
  std::int64_t layers = 2;
  actions::PromptLayout layout = actions::PromptLayout::InstructionFirst;
  std::uint64_t seed = 7;
  float weight_scale = 0.08f;
  policy::BrainInput brain_input = policy::BrainInput::Tokens;
};

inline lm::Qwen3Config fixture_lm_config(const BlaFixtureOptions& o) {
  auto c = lm::qwen3_tiny(3072);
  c.hidden_size = o.hidden;
  c.intermediate_size = 2 * o.hidden;
  c.num_hidden_layers = o.layers;
  c.num_attention_heads = 4;
  c.num_key_value_heads = 2;
  c.head_dim = 16;
  return c;
}

// Seeded N(0, scale) brain tokens, (5, 128) row-major, as the encoder would give them.
inline std::vector<float> random_tokens(std::uint64_t seed, float scale = 1.0f) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> n(0.0f, scale);
  std::vector<float> t(5 * 128);
  for (auto& x : t) x = n(rng);
  return t;
}

// Writes the folder and returns its path.
inline std::string write_random_bla(const std::string& dir, const BlaFixtureOptions& o = {}) {
  namespace fs = std::filesystem;
  fs::create_directories(dir);
  std::mt19937_64 rng(o.seed);
  std::normal_distribution<float> normal(0.0f, 1.0f);
  auto random_values = [&](std::int64_t n, float scale, float offset) {
    std::vector<float> v(static_cast<std::size_t>(n));
    for (auto& x : v) x = offset + scale * normal(rng);
    return v;
  };
  const auto enc_config = encoder::EegInceptionConfig::preset_config("compact");
  encoder::save_eeg_inception((fs::path(dir) / "encoder").string(), enc_config,
                              encoder::random_eeg_inception_weights(enc_config, o.seed));
  const auto config = fixture_lm_config(o);
  const fs::path lm_dir = fs::path(dir) / "lm";
  fs::create_directories(lm_dir);
  lm::save_qwen3_config(config, (lm_dir / "config.json").string());
  std::vector<io::TensorData> tensors;
  for (const auto& [name, shape] : lm::expected_tensor_shapes(config)) {
    const bool norm = name.find("norm") != std::string::npos;
    tensors.push_back(io::TensorData::from_float(
        name, io::DType::F32, shape,
        random_values(io::shape_numel(shape, name), norm ? 0.1f : o.weight_scale, norm ? 1.0f : 0.0f)));
  }
  io::write_safetensors((lm_dir / "model.safetensors").string(), tensors);
  fs::copy_file(bla::common::models_dir() + "/tiny_tokenizer/tokenizer.json", lm_dir / "tokenizer.json",
                fs::copy_options::overwrite_existing);
  std::vector<io::TensorData> proj;
  for (const auto& [name, shape] :
       policy::projector_tensors(128, static_cast<int>(config.hidden_size), o.brain_input)) {
    const bool norm = name.rfind("norm.", 0) == 0;
    const bool weight = name.find("weight") != std::string::npos;
    proj.push_back(io::TensorData::from_float(
        name, io::DType::F32, shape,
        random_values(io::shape_numel(shape, name), norm ? 0.1f : (weight ? 0.1f : 0.02f),
                      norm && weight ? 1.0f : 0.0f)));
  }
  io::write_safetensors((fs::path(dir) / "projector.safetensors").string(), proj);
  policy::BlaManifest m;
  m.layout = o.layout;
  m.brain_input = o.brain_input;
  m.training_json = R"({"note": "random weights for tests"})";
  policy::write_manifest(dir, m);
  return dir;
}

}  // namespace bla::test
