#include "bla_drone/policy/policy.h"

#include <map>
#include <Eigen/Core>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <sstream>

#include "bla_drone/common/files.h"
#include "bla_drone/common/paths.h"
#include "bla_drone/common/strings.h"
#include "bla_drone/io/safetensors.h"

namespace bla::policy {

namespace fs = std::filesystem;
using json = nlohmann::json;
using actions::kNumClasses;
using actions::kNumTokens;
using actions::kTokenValues;

namespace {

template <class T>
T field(const json& j, const char* name, const T& fallback, const std::string& where) {
  if (!j.contains(name)) return fallback;
  try {
    return j.at(name).get<T>();
  } catch (const json::exception&) {
    throw PolicyError(where + ": field " + name + " has the wrong type");
  }
}

// An integer field: a JSON integer (not 5.7, not true) in [lo, hi]. get<int>() would take
// 4294967301 as 5, 5.7 as 5 and true as 1.
int int_field(const json& j, const char* name, int fallback, int lo, int hi, const std::string& where) {
  if (!j.contains(name)) return fallback;
  const json& v = j.at(name);
  if (!v.is_number_integer())
    throw PolicyError(where + ": field " + name + " must be an integer, got " + v.type_name() +
                      (v.is_primitive() ? " " + v.dump() : std::string()));
  const bool huge = v.is_number_unsigned() && v.get<std::uint64_t>() > static_cast<std::uint64_t>(hi);
  if (huge || v.get<std::int64_t>() < lo || v.get<std::int64_t>() > hi)
    throw PolicyError(where + ": field " + name + " = " + v.dump() + " is outside " + std::to_string(lo) + ".." +
                      std::to_string(hi));
  return static_cast<int>(v.get<std::int64_t>());
}

}  // namespace

// ---------------------------------------------------------------------------- manifest

const char* to_string(BrainInput input) {
  switch (input) {
    case BrainInput::Tokens: return "tokens";
    case BrainInput::TokensAndProbabilities: return "tokens_and_probabilities";
    case BrainInput::TokensAndDecodedClass: return "tokens_and_decoded_class";
    case BrainInput::DecodedClass: return "decoded_class";
    case BrainInput::OracleClass: return "oracle_class";
  }
  return "?";
}

BrainInput brain_input_from_string(const std::string& name) {
  for (BrainInput b : {BrainInput::Tokens, BrainInput::TokensAndProbabilities, BrainInput::TokensAndDecodedClass,
                       BrainInput::DecodedClass, BrainInput::OracleClass})
    if (name == to_string(b)) return b;
  throw std::invalid_argument("unknown brain input '" + name +
                              "' (tokens, tokens_and_probabilities, tokens_and_decoded_class, decoded_class, "
                              "oracle_class)");
}

std::string manifest_json(const BlaManifest& m) {
  json j;
  j["model_type"] = "bla";
  j["format_version"] = m.format_version;
  j["layout"] = actions::to_string(m.layout);
  j["phrasing"] = actions::to_string(m.phrasing);
  j["act_tokens"] = m.act_tokens;
  j["brain_tokens"] = m.brain_tokens;
  j["token_dim"] = m.token_dim;
  j["brain_input"] = to_string(m.brain_input);
  j["num_classes"] = m.num_classes;
  j["encoder"] = m.encoder;
  j["lm"] = m.lm;
  j["projector"] = m.projector;
  j["training"] = json::parse(m.training_json.empty() ? std::string("{}") : m.training_json);
  return j.dump(2) + "\n";
}

void write_manifest(const std::string& dir, const BlaManifest& manifest) {
  fs::create_directories(dir);
  const std::string path = (fs::path(dir) / "bla.json").string();
  bla::common::write_file<PolicyError>(path, manifest_json(manifest));
}

BlaManifest read_manifest(const std::string& dir) {
  const std::string path = (fs::path(dir) / "bla.json").string();
  const std::string text = bla::common::read_file<PolicyError>(path, "is this a BLA model folder?");
  // "training" is free-form and dumped again below: dump() recurses once per level.
  if (const std::size_t deep = bla::common::json_nesting_beyond(text); deep != std::string::npos)
    throw PolicyError(path + ": JSON nested more than " + std::to_string(bla::common::kMaxJsonNesting) +
                      " levels deep at byte " + std::to_string(deep));
  json j;
  try {
    j = json::parse(text);
  } catch (const json::parse_error& e) {
    throw PolicyError(path + ": not valid JSON (" + e.what() + ")");
  }
  if (!j.is_object()) throw PolicyError(path + ": expected a JSON object");
  BlaManifest m;
  const auto type = field<std::string>(j, "model_type", "", path);
  if (type != "bla") throw PolicyError(path + ": model_type is '" + type + "', expected 'bla'");
  m.format_version = int_field(j, "format_version", 1, 0, 1 << 20, path);
  if (m.format_version != 1)
    throw PolicyError(path + ": format_version " + std::to_string(m.format_version) + " is not supported (1)");
  try {
    m.layout = actions::prompt_layout_from_string(field<std::string>(j, "layout", "instruction_first", path));
    m.phrasing = actions::phrasing_from_string(field<std::string>(j, "phrasing", "paper", path));
  } catch (const std::invalid_argument& e) {
    throw PolicyError(path + ": " + e.what());
  }
  const auto acts = field<std::vector<std::string>>(j, "act_tokens",
                                                    {m.act_tokens.begin(), m.act_tokens.end()}, path);
  if (acts.size() != static_cast<std::size_t>(kTokenValues))
    throw PolicyError(path + ": act_tokens must list 3 tokens, got " + std::to_string(acts.size()));
  for (int k = 0; k < kTokenValues; ++k) m.act_tokens[static_cast<std::size_t>(k)] = acts[static_cast<std::size_t>(k)];
  // Bounds far above any model's (5 tokens of 128, 4 classes), so that a corrupt count is an
  // error here rather than a huge allocation when the policy is built.
  m.brain_tokens = int_field(j, "brain_tokens", 5, 1, 4096, path);
  m.token_dim = int_field(j, "token_dim", 128, 1, 65536, path);
  m.num_classes = int_field(j, "num_classes", 4, 1, 1024, path);
  try {
    m.brain_input = brain_input_from_string(field<std::string>(j, "brain_input", "tokens", path));
  } catch (const std::invalid_argument& e) {
    throw PolicyError(path + ": " + e.what());
  }
  m.encoder = field<std::string>(j, "encoder", m.encoder, path);
  m.lm = field<std::string>(j, "lm", m.lm, path);
  m.projector = field<std::string>(j, "projector", m.projector, path);
  m.training_json = j.contains("training") ? j["training"].dump() : "{}";
  return m;
}

bool reads_tokens(BrainInput input) {
  return input == BrainInput::Tokens || input == BrainInput::TokensAndProbabilities ||
         input == BrainInput::TokensAndDecodedClass;
}

bool reads_decoded_class(BrainInput input) {
  return input == BrainInput::TokensAndDecodedClass || input == BrainInput::DecodedClass;
}

// ---------------------------------------------------------------------------- projector

std::vector<std::pair<std::string, std::vector<std::int64_t>>> projector_tensors(int token_dim, int hidden,
                                                                                BrainInput input, int classes) {
  const std::int64_t d = token_dim, h = hidden;
  if (!reads_tokens(input)) return {{"class_embedding.weight", {h, classes}}};
  std::vector<std::pair<std::string, std::vector<std::int64_t>>> out = {
      {"norm.weight", {d}}, {"norm.bias", {d}}, {"fc1.weight", {h, d}},
      {"fc1.bias", {h}},    {"fc2.weight", {h, h}}, {"fc2.bias", {h}}};
  if (input != BrainInput::Tokens) out.push_back({"class_embedding.weight", {h, classes}});
  return out;
}

Projector Projector::load(const std::string& path, int token_dim, int hidden, BrainInput input, int classes) {
  const auto weights = io::ModelWeights::open(path);
  Projector p;
  p.token_dim_ = token_dim;
  p.hidden_ = hidden;
  p.classes_ = classes;
  p.input_ = input;
  const std::map<std::string, std::vector<float>*> targets = {
      {"norm.weight", &p.norm_weight_}, {"norm.bias", &p.norm_bias_},   {"fc1.weight", &p.fc1_weight_},
      {"fc1.bias", &p.fc1_bias_},       {"fc2.weight", &p.fc2_weight_}, {"fc2.bias", &p.fc2_bias_},
      {"class_embedding.weight", &p.class_embedding_}};
  for (const auto& [name, shape] : projector_tensors(token_dim, hidden, input, classes))
    *targets.at(name) = io::to_float(weights.require(name, shape));
  return p;
}

void Projector::apply(const float* tokens, int n, float* out, const float* probabilities) const {
  if (uses_probabilities() && !probabilities)
    throw PolicyError("projector: this model reads the encoder's class probabilities, and none were given");
  using Mat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  using Vec = Eigen::Map<const Eigen::VectorXf>;
  // The class term (hidden), the same for every row: class_embedding x (the probabilities, or
  // the one-hot row of their argmax).
  Eigen::VectorXf class_term = Eigen::VectorXf::Zero(hidden_);
  if (uses_probabilities()) {
    Eigen::VectorXf class_row = Vec(probabilities, classes_);  // (classes)
    if (reads_decoded_class(input_)) {
      Eigen::Index decoded = 0;
      class_row.maxCoeff(&decoded);  // the first of equal maxima, as torch's argmax
      class_row.setZero();
      class_row[decoded] = 1.0f;
    }
    class_term.noalias() = Eigen::Map<const Mat>(class_embedding_.data(), hidden_, classes_) * class_row;
  }
  if (!reads_tokens(input_)) {
    for (int t = 0; t < n; ++t) Eigen::Map<Eigen::VectorXf>(out + static_cast<std::ptrdiff_t>(t) * hidden_, hidden_) = class_term;
    return;
  }
  const Eigen::Map<const Mat> w1(fc1_weight_.data(), hidden_, token_dim_);
  const Eigen::Map<const Mat> w2(fc2_weight_.data(), hidden_, hidden_);
  Eigen::VectorXf normed(token_dim_), mid(hidden_);
  for (int t = 0; t < n; ++t) {
    const Vec x(tokens + static_cast<std::ptrdiff_t>(t) * token_dim_, token_dim_);
    // LayerNorm in double for the statistics (128 values: cheap, and matches torch closely).
    double mean = 0, var = 0;
    for (int i = 0; i < token_dim_; ++i) mean += x[i];
    mean /= token_dim_;
    for (int i = 0; i < token_dim_; ++i) var += (x[i] - mean) * (x[i] - mean);
    var /= token_dim_;
    const double inv = 1.0 / std::sqrt(var + layer_norm_eps);
    for (int i = 0; i < token_dim_; ++i)
      normed[i] = static_cast<float>((x[i] - mean) * inv) * norm_weight_[static_cast<std::size_t>(i)] +
                  norm_bias_[static_cast<std::size_t>(i)];
    mid.noalias() = w1 * normed;
    for (int i = 0; i < hidden_; ++i) {
      const float v = mid[i] + fc1_bias_[static_cast<std::size_t>(i)];
      mid[i] = 0.5f * v * (1.0f + std::erf(v * 0.70710678118654752f));  // exact GELU
    }
    Eigen::Map<Eigen::VectorXf> y(out + static_cast<std::ptrdiff_t>(t) * hidden_, hidden_);
    y.noalias() = w2 * mid;
    y += Vec(fc2_bias_.data(), hidden_) + class_term;
  }
}

// ---------------------------------------------------------------------------- policy

struct BlaPolicy::Impl {
  std::string dir;
  BlaManifest manifest;
  PolicyOptions options;
  std::optional<lm::Tokenizer> tokenizer;
  std::shared_ptr<const lm::Qwen3Model> model;
  std::unique_ptr<lm::Session> session;
  Projector projector;
  std::array<std::int32_t, kTokenValues> act_ids{};

  bool has_mapping = false;
  actions::Mapping mapping{};
  std::uint16_t mapping_index = 0;
  std::string instruction;
  std::vector<std::int32_t> before_ids, after_ids;
  std::vector<float> projected;  // (brain_tokens, hidden)
};

BlaPolicy::BlaPolicy(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
BlaPolicy::BlaPolicy(BlaPolicy&&) noexcept = default;
BlaPolicy& BlaPolicy::operator=(BlaPolicy&&) noexcept = default;
BlaPolicy::~BlaPolicy() = default;

BlaPolicy BlaPolicy::load(const std::string& dir, const PolicyOptions& options) {
  auto impl = std::make_unique<Impl>();
  impl->dir = dir;
  impl->manifest = read_manifest(dir);
  impl->options = options;
  const auto& m = impl->manifest;
  if (m.brain_input == BrainInput::OracleClass)
    throw PolicyError((fs::path(dir) / "bla.json").string() +
                  ": brain_input oracle_class is a training diagnostic (the LM read the true class, not the "
                  "EEG); it is not a policy");
  const fs::path lm_dir = fs::path(dir) / m.lm;
  const std::string tokenizer_path = (lm_dir / "tokenizer.json").string();
  if (!fs::exists(tokenizer_path)) throw PolicyError(tokenizer_path + ": missing (the LM folder needs its tokenizer)");
  impl->tokenizer = lm::Tokenizer::from_file(tokenizer_path);
  lm::RuntimeOptions ro;
  ro.format = options.format;
  ro.threads = std::max(1, options.threads);
  impl->model = lm::Qwen3Model::load(lm_dir.string(), ro);
  const auto& config = impl->model->config();
  for (int k = 0; k < kTokenValues; ++k) {
    const auto& name = m.act_tokens[static_cast<std::size_t>(k)];
    const auto id = impl->tokenizer->token_id(name);
    if (!id) throw PolicyError(tokenizer_path + ": has no token " + name);
    if (*id < 0 || *id >= config.vocab_size)
      throw PolicyError(tokenizer_path + ": token " + name + " has id " + std::to_string(*id) +
                    ", outside the model's vocabulary of " + std::to_string(config.vocab_size));
    impl->act_ids[static_cast<std::size_t>(k)] = *id;
  }
  impl->projector = Projector::load((fs::path(dir) / m.projector).string(), m.token_dim,
                                    static_cast<int>(config.hidden_size), m.brain_input, m.num_classes);
  impl->session = std::make_unique<lm::Session>(impl->model);
  impl->session->set_prefix_reuse(options.prefix_cache);
  if (impl->options.decoder == Decoder::Auto) impl->options.decoder = auto_decoder(impl->model->layer_weight_bytes());
  impl->projected.resize(static_cast<std::size_t>(m.brain_tokens) * static_cast<std::size_t>(config.hidden_size));
  return BlaPolicy(std::move(impl));
}

const BlaManifest& BlaPolicy::manifest() const { return impl_->manifest; }
const lm::Tokenizer& BlaPolicy::tokenizer() const { return *impl_->tokenizer; }
const lm::Qwen3Model& BlaPolicy::lm() const { return *impl_->model; }
const Projector& BlaPolicy::projector() const { return impl_->projector; }
const std::array<std::int32_t, kTokenValues>& BlaPolicy::act_ids() const { return impl_->act_ids; }

void BlaPolicy::set_mapping(const actions::Mapping& mapping) {
  set_mapping(mapping, actions::render_instruction(mapping, impl_->manifest.phrasing, 0));
}

void BlaPolicy::set_mapping(const actions::Mapping& mapping, const std::string& instruction) {
  const auto index = actions::mapping_index(mapping);  // validates: four distinct actions
  const auto text = actions::prompt_text(impl_->manifest.layout, instruction);
  impl_->before_ids = impl_->tokenizer->encode(text.before_brain, /*parse_special=*/false);
  impl_->after_ids = impl_->tokenizer->encode(text.after_brain, /*parse_special=*/false);
  impl_->mapping = mapping;
  impl_->mapping_index = index;
  impl_->instruction = instruction;
  impl_->has_mapping = true;
}

const actions::Mapping& BlaPolicy::mapping() const { return impl_->mapping; }
const std::string& BlaPolicy::instruction() const { return impl_->instruction; }
void BlaPolicy::set_restrict_to_mapping(bool restrict) { impl_->options.restrict_to_mapping = restrict; }
bool BlaPolicy::restrict_to_mapping() const { return impl_->options.restrict_to_mapping; }

bool BlaPolicy::uses_probabilities() const { return impl_->projector.uses_probabilities(); }

lm::Prompt BlaPolicy::build_prompt(const float* brain_tokens, const float* class_probabilities) const {
  if (!impl_->has_mapping) throw PolicyError(impl_->dir + ": no mapping set (call set_mapping first)");
  if (uses_probabilities() && !class_probabilities)
    throw PolicyError(impl_->dir + ": this model reads the encoder's class probabilities with its brain tokens, and "
                               "none were given");
  const auto hidden = impl_->model->config().hidden_size;
  impl_->projector.apply(brain_tokens, impl_->manifest.brain_tokens, impl_->projected.data(), class_probabilities);
  lm::Prompt prompt(hidden);
  prompt.add_tokens(impl_->before_ids);
  prompt.add_embeddings(impl_->projected.data(), impl_->manifest.brain_tokens);
  prompt.add_tokens(impl_->after_ids);
  return prompt;
}

namespace {

// Whether the decoder may emit value v at `step` after `chosen` (the values of the steps
// before): any value when `reachable` is empty, else only one that continues a reachable
// triple.
bool continues_reachable(const std::vector<actions::Tokens>& reachable, const actions::Tokens& chosen, int step,
                         int v) {
  if (reachable.empty()) return true;
  for (const auto& t : reachable) {
    bool prefix = t[static_cast<std::size_t>(step)] == v;
    for (int k = 0; k < step && prefix; ++k) prefix = t[static_cast<std::size_t>(k)] == chosen[static_cast<std::size_t>(k)];
    if (prefix) return true;
  }
  return false;
}

// One greedy step, the same for both decoders: `logits` (3) are <ACT_0..2> at this step;
// `row` receives them with unreachable values masked (-inf), and the choice is the first of
// equal maxima among the reachable values.
int choose_step(const float* logits, const std::vector<actions::Tokens>& reachable, const actions::Tokens& chosen,
                int step, std::array<float, kTokenValues>& row) {
  constexpr float kMasked = -std::numeric_limits<float>::infinity();
  int best = -1;
  for (int v = 0; v < kTokenValues; ++v) {
    const bool ok = continues_reachable(reachable, chosen, step, v);
    row[static_cast<std::size_t>(v)] = ok ? logits[v] : kMasked;
    if (ok && (best < 0 || row[static_cast<std::size_t>(v)] > row[static_cast<std::size_t>(best)])) best = v;
  }
  return best;
}

}  // namespace

const char* to_string(Decoder decoder) {
  switch (decoder) {
    case Decoder::Tree: return "tree";
    case Decoder::Sequential: return "sequential";
    case Decoder::Auto: break;
  }
  return "auto";
}

Decoder auto_decoder(std::size_t layer_weight_bytes) {
  return layer_weight_bytes >= kTreeMinLayerBytes ? Decoder::Tree : Decoder::Sequential;
}

void BlaPolicy::set_decoder(Decoder decoder) {
  impl_->options.decoder = decoder == Decoder::Auto ? auto_decoder(impl_->model->layer_weight_bytes()) : decoder;
}
Decoder BlaPolicy::decoder() const { return impl_->options.decoder; }

PolicyDecision BlaPolicy::decide(const float* brain_tokens, const float* class_probabilities) {
  const auto start = std::chrono::steady_clock::now();
  auto& s = *impl_->session;
  PolicyDecision d;
  d.mapping_index = impl_->mapping_index;
  const lm::Prompt prompt = build_prompt(brain_tokens, class_probabilities);
  const std::vector<std::int32_t> allowed(impl_->act_ids.begin(), impl_->act_ids.end());
  // Token triples the decoder may still reach: all 27 (empty), or the four of the active mapping.
  std::vector<actions::Tokens> reachable;
  if (impl_->options.restrict_to_mapping)
    for (auto a : impl_->mapping) reachable.push_back(actions::action_tokens(a));

  if (impl_->options.decoder == Decoder::Sequential) {
    d.reused_positions = s.prefill(prompt);
    for (int step = 0; step < kNumTokens; ++step) {
      const auto logits = s.logits(allowed);  // (3): <ACT_0>, <ACT_1>, <ACT_2>
      const int best = choose_step(logits.data(), reachable, d.tokens, step, d.step_logits[static_cast<std::size_t>(step)]);
      d.tokens[static_cast<std::size_t>(step)] = static_cast<std::uint8_t>(best);
      // The last choice is not appended: nothing reads its keys, and the next decision's
      // prefill reuses the instruction prefix either way.
      if (step + 1 < kNumTokens) s.append_token(impl_->act_ids[static_cast<std::size_t>(best)]);
    }
  } else {
    static_assert(kNumTokens == 3, "the tree below holds the prefixes of length 1 and 2 of a triple");
    // The tree of every prefix the greedy walk can take before its last step: the first
    // token's values (depth 1), then each of those followed by the second token's values
    // (depth 2), kept only where they continue a reachable triple. node_of_first[v] and
    // node_of_pair[v][w] are node indices (-1: not in the tree).
    std::vector<lm::Session::TreeNode> nodes;
    std::array<int, kTokenValues> node_of_first;
    std::array<std::array<int, kTokenValues>, kTokenValues> node_of_pair;
    node_of_first.fill(-1);
    for (auto& r : node_of_pair) r.fill(-1);
    actions::Tokens path{};
    for (int v = 0; v < kTokenValues; ++v) {
      if (!continues_reachable(reachable, path, 0, v)) continue;
      node_of_first[static_cast<std::size_t>(v)] = static_cast<int>(nodes.size());
      nodes.push_back({impl_->act_ids[static_cast<std::size_t>(v)], lm::Session::kPromptParent});
    }
    for (int v = 0; v < kTokenValues; ++v) {
      const int parent = node_of_first[static_cast<std::size_t>(v)];
      if (parent < 0) continue;
      path[0] = static_cast<std::uint8_t>(v);
      for (int w = 0; w < kTokenValues; ++w) {
        if (!continues_reachable(reachable, path, 1, w)) continue;
        node_of_pair[static_cast<std::size_t>(v)][static_cast<std::size_t>(w)] = static_cast<int>(nodes.size());
        nodes.push_back({impl_->act_ids[static_cast<std::size_t>(w)], parent});
      }
    }
    const auto tree = s.prefill_tree(prompt, nodes, allowed);  // rows of (3) ACT logits
    d.reused_positions = tree.reused_positions;
    // The greedy walk: each step reads the row of the path chosen so far.
    const float* logits = tree.prompt_row();
    for (int step = 0; step < kNumTokens; ++step) {
      const int best = choose_step(logits, reachable, d.tokens, step, d.step_logits[static_cast<std::size_t>(step)]);
      d.tokens[static_cast<std::size_t>(step)] = static_cast<std::uint8_t>(best);
      // A reachable choice continues a reachable triple, so its node is in the tree.
      if (step == 0) logits = tree.node_row(static_cast<std::size_t>(node_of_first[static_cast<std::size_t>(best)]));
      if (step == 1)
        logits = tree.node_row(static_cast<std::size_t>(
            node_of_pair[static_cast<std::size_t>(d.tokens[0])][static_cast<std::size_t>(best)]));
    }
  }
  d.action = actions::action_from_tokens(d.tokens);
  if (d.action)
    for (int c = 0; c < kNumClasses; ++c)
      if (impl_->mapping[static_cast<std::size_t>(c)] == *d.action) d.matched_class = c;
  d.policy_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  return d;
}

std::string bundled_model_dir(int subject) {
  if (subject < 1 || subject > 9)
    throw std::invalid_argument("bundled models exist for subjects 1..9, not " + std::to_string(subject));
  return (fs::path(common::models_dir()) / "bla_tiny" / ("A0" + std::to_string(subject))).string();
}

encoder::EegInceptionEncoder load_encoder(const std::string& bla_dir, int threads) {
  const auto m = read_manifest(bla_dir);
  return encoder::EegInceptionEncoder::load((fs::path(bla_dir) / m.encoder).string(), threads);
}

}  // namespace bla::policy
