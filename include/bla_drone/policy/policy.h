// The BLA policy at run time: brain tokens (5 x 128, from the encoder) -> projector -> the
// Qwen3 runtime with the instruction prompt -> three constrained ACT tokens. No LibTorch.
//
// An exported BLA model is a folder (written by `bla train-bla`, read here):
//   bla.json               the manifest below
//   encoder/               EEG-Inception runtime folder (config.json + model.safetensors)
//   lm/                    Qwen3 folder: config.json, model.safetensors, tokenizer.json
//   projector.safetensors  norm.{weight,bias} [token_dim], fc1.weight [hidden, token_dim],
//                          fc1.bias [hidden], fc2.weight [hidden, hidden], fc2.bias [hidden]
//   README.md              the model card
// bla.json: {"model_type": "bla", "format_version": 1, "layout": "instruction_first",
//   "phrasing": "paper", "act_tokens": ["<ACT_0>", "<ACT_1>", "<ACT_2>"],
//   "brain_tokens": 5, "token_dim": 128, "encoder": "encoder", "lm": "lm",
//   "projector": "projector.safetensors", "brain_input": "tokens_and_probabilities",
//   "training": {...}}   ("training" is free-form: data, subject, protocol, seed, the split,
//   the held-out mappings and phrasings).
// brain_input says what the LM reads at the brain positions: the projected tokens
// ("tokens", the default of older folders), or the projected tokens plus the class embedding
// of the encoder head's probabilities ("tokens_and_probabilities": projector.safetensors then
// also holds class_embedding.weight [hidden, 4]). "oracle_class" marks a training diagnostic
// that read the true class instead of the EEG; the runtime refuses it.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "bla_drone/actions/actions.h"
#include "bla_drone/actions/prompt.h"
#include "bla_drone/common/error.h"
#include "bla_drone/encoder/eeg_inception.h"
#include "bla_drone/lm/qwen3.h"
#include "bla_drone/lm/tokenizer.h"

namespace bla::policy {

// Errors of the policy layer (model folders, bla.json, inputs): PolicyError, naming the file
// or field at fault; the LM's own loaders raise their PolicyError.
class PolicyError : public bla::Error {
 public:
  using bla::Error::Error;
};

// What the LM reads at the brain positions (see the folder format above).
// TokensAndDecodedClass: each projected token plus the class embedding of the encoder's
// decoded class (the argmax of its probabilities, as a one-hot row), so the LM routes on a
// clean class signal however sure or unsure the encoder is on a new session. DecodedClass:
// that class embedding alone at every brain position (the tokens are not read): the LM is
// then an instruction router over the encoder's decision, and the projector holds only
// class_embedding.weight.
enum class BrainInput { Tokens, TokensAndProbabilities, TokensAndDecodedClass, DecodedClass, OracleClass };
// "tokens", "tokens_and_probabilities", "tokens_and_decoded_class", "decoded_class", "oracle_class"
const char* to_string(BrainInput input);
BrainInput brain_input_from_string(const std::string& name);  // throws std::invalid_argument
// Whether the LM's brain rows depend on the projected tokens (the token path of the projector
// exists), and whether the class row is the one-hot of the probabilities' argmax.
bool reads_tokens(BrainInput input);
bool reads_decoded_class(BrainInput input);

struct BlaManifest {
  int format_version = 1;
  actions::PromptLayout layout = actions::PromptLayout::InstructionFirst;
  // The phrasing the live policy renders a mapping in (one the model was trained on).
  actions::Phrasing phrasing = actions::Phrasing::Paper;
  std::array<std::string, actions::kTokenValues> act_tokens{"<ACT_0>", "<ACT_1>", "<ACT_2>"};
  int brain_tokens = 5;
  int token_dim = 128;
  BrainInput brain_input = BrainInput::Tokens;
  int num_classes = 4;                                 // rows of the class embedding's input
  std::string encoder = "encoder";                    // relative to the folder
  std::string lm = "lm";
  std::string projector = "projector.safetensors";
  std::string training_json = "{}";                   // the "training" object, as JSON text
};

// Throws PolicyError naming the file and field (missing file, wrong model_type, unknown layout
// or phrasing, a field of the wrong type).
BlaManifest read_manifest(const std::string& dir);
void write_manifest(const std::string& dir, const BlaManifest& manifest);
std::string manifest_json(const BlaManifest& manifest);

// The projector's tensor names and shapes for a brain input, defined once (the LibTorch
// Projector has the same names).
std::vector<std::pair<std::string, std::vector<std::int64_t>>> projector_tensors(
    int token_dim, int hidden, BrainInput input = BrainInput::Tokens, int classes = 4);

// LayerNorm(token_dim) -> Linear(token_dim, hidden) -> GELU (exact erf) -> Linear(hidden, hidden),
// plus class_embedding.weight (hidden, classes) times the class probabilities when the brain
// input has them.
class Projector {
 public:
  // `path`: projector.safetensors (F32/F16/BF16). Throws PolicyError naming file and tensor.
  static Projector load(const std::string& path, int token_dim, int hidden,
                        BrainInput input = BrainInput::Tokens, int classes = 4);
  BrainInput input() const { return input_; }
  int token_dim() const { return token_dim_; }
  int hidden() const { return hidden_; }
  int classes() const { return classes_; }
  bool uses_probabilities() const { return !class_embedding_.empty(); }
  // tokens (n, token_dim) row-major -> out (n, hidden) row-major; `probabilities` (classes)
  // is added through the class embedding to every row (required when uses_probabilities()):
  // as given, or for TokensAndDecodedClass as the one-hot row of its largest entry. For
  // DecodedClass every row is that class's embedding and `tokens` is not read.
  void apply(const float* tokens, int n, float* out, const float* probabilities = nullptr) const;
  double layer_norm_eps = 1e-5;  // torch's LayerNorm default

 private:
  int token_dim_ = 0, hidden_ = 0, classes_ = 0;
  BrainInput input_ = BrainInput::Tokens;
  std::vector<float> norm_weight_, norm_bias_, fc1_weight_, fc1_bias_, fc2_weight_, fc2_bias_;
  std::vector<float> class_embedding_;  // (hidden, classes) row-major; empty: tokens only
};

// How decide() computes the three action tokens. Tree: one batched pass over the new prompt
// positions plus every candidate prefix of the reachable triples (3 + 9 nodes, or at most
// 4 + 4 restricted to a mapping; lm::Session::prefill_tree), then the greedy walk over those
// logits. Sequential: prefill, then one decode step per chosen token (the reference). Both
// give the same decision (tokens, step logits up to rounding, action, matched class).
// Auto: Tree when the model's layer weights are too big to stay in the caches between passes
// (kTreeMinLayerBytes or more), else Sequential (see auto_decoder).
enum class Decoder { Tree, Sequential, Auto };
const char* to_string(Decoder decoder);  // "tree", "sequential", "auto"

// Why a size rule: the tree pass computes more rows than the sequential decoder's prefill +
// 2 steps (17 rows against 7 with 5 brain tokens) and saves two reads of the layer weights.
// Where the weights come from memory that wins (Qwen3-0.6B shapes, 440 MB of q8 layers,
// 2 threads on AMX: tree 157 ms against 247 ms sequential); where they stay in L2 it only
// adds row work (the bundled tiny model, 0.6 MB: tree 0.43 ms against 0.27 ms
// single-threaded, q8). The threshold lies between (not measured closer), above any L2 and
// most L3 slices.
constexpr std::size_t kTreeMinLayerBytes = std::size_t{64} << 20;
// The decoder Auto resolves to for a model whose layers hold `layer_weight_bytes`.
Decoder auto_decoder(std::size_t layer_weight_bytes);

struct PolicyOptions {
  bla::lm::WeightFormat format = bla::lm::WeightFormat::F32;
  int threads = 1;
  // Restrict decoding to the four token sequences of the active mapping (a trie over their
  // prefixes); otherwise any of the 27 ACT triples can come out.
  bool restrict_to_mapping = false;
  // Keep the KV cache of the prompt prefix shared by consecutive decisions (the instruction
  // in the instruction_first layout). Off: every decision computes its whole prompt.
  bool prefix_cache = true;
  Decoder decoder = Decoder::Auto;
};

struct PolicyDecision {
  actions::Tokens tokens{};
  std::optional<actions::Action> action;  // nothing: an unlisted triple
  int matched_class = -1;                 // the class whose mapped action equals `action`
  std::uint16_t mapping_index = 0;        // the mapping active for this decision
  // Logits of <ACT_0..2> at each of the three steps (restricted values are -inf).
  std::array<std::array<float, actions::kTokenValues>, actions::kNumTokens> step_logits{};
  std::int64_t reused_positions = 0;      // prompt positions taken from the cache
  double policy_ms = 0;                   // projector + LM
};

class BlaPolicy {
 public:
  // Loads DIR (the folder above); the encoder is not loaded (see load_encoder).
  static BlaPolicy load(const std::string& dir, const PolicyOptions& options = {});
  BlaPolicy(BlaPolicy&&) noexcept;
  BlaPolicy& operator=(BlaPolicy&&) noexcept;
  ~BlaPolicy();

  const BlaManifest& manifest() const;
  const bla::lm::Tokenizer& tokenizer() const;
  const bla::lm::Qwen3Model& lm() const;
  const Projector& projector() const;
  // The ids of <ACT_0>, <ACT_1>, <ACT_2> in the tokenizer.
  const std::array<std::int32_t, actions::kTokenValues>& act_ids() const;

  // Sets the active mapping, rendered in the manifest's phrasing (or in `instruction` text
  // exactly, when given: evaluation of other phrasings). The text part of the prompt is
  // tokenized once here; with the instruction_first layout it is a cached prefix.
  void set_mapping(const actions::Mapping& mapping);
  void set_mapping(const actions::Mapping& mapping, const std::string& instruction);
  const actions::Mapping& mapping() const;
  const std::string& instruction() const;

  void set_restrict_to_mapping(bool restrict);
  bool restrict_to_mapping() const;
  // The decoder decide() uses: Auto (the default) resolves by auto_decoder on this model at
  // load and in set_decoder, so decoder() never returns Auto.
  void set_decoder(Decoder decoder);
  Decoder decoder() const;

  // brain_tokens: (brain_tokens, token_dim) row-major, the encoder's output;
  // class_probabilities: (4) the encoder head's softmax, required when the manifest's
  // brain_input reads them. Throws PolicyError when no mapping is set or the probabilities are
  // missing. Greedy over the ACT ids (or the mapping's trie), by the options' decoder.
  PolicyDecision decide(const float* brain_tokens, const float* class_probabilities = nullptr);
  // Whether decide() needs the class probabilities.
  bool uses_probabilities() const;

  // The prompt for these brain tokens (for tests and the LibTorch comparison): token ids and
  // projected embedding rows in order, as the LM reads them.
  bla::lm::Prompt build_prompt(const float* brain_tokens, const float* class_probabilities = nullptr) const;

  struct Impl;

 private:
  explicit BlaPolicy(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// The bundled policy of synthetic subject `subject` (1..9): models/bla_tiny/A0<s> (one LM and
// projector shared by the nine, each with its own encoder). Throws std::invalid_argument for
// another subject.
std::string bundled_model_dir(int subject = 1);

// DIR/<manifest.encoder>, the encoder the BLA model was fine-tuned with.
bla::encoder::EegInceptionEncoder load_encoder(const std::string& bla_dir, int threads = 1);

}  // namespace bla::policy
