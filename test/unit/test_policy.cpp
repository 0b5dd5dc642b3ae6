// The runtime BLA policy: folder format, projector, prompt assembly, constrained decoding,
// the cached instruction prefix, the tree decoder against the sequential one. (LibTorch
// agreement is in test_torch_bla_export.cpp.)
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>
#include <set>

#include "bla_drone/actions/instruction.h"
#include "bla_drone/policy/policy.h"
#include "bla_fixture.h"
#include "lm_test_util.h"

namespace fs = std::filesystem;
using namespace bla;

namespace {

std::string scratch(const std::string& name) {
  const auto dir = fs::temp_directory_path() / ("bla_policy_test_" + std::to_string(::getpid())) / name;
  fs::remove_all(dir);
  fs::create_directories(dir.parent_path());
  return dir.string();
}


const actions::Mapping kMapping = {actions::Action::Forward, actions::Action::Ascend,
                                   actions::Action::Hover, actions::Action::TurnLeft};

}  // namespace

TEST(Manifest, RoundTripsAndRejectsBadFields) {
  const auto dir = scratch("manifest");
  policy::BlaManifest m;
  m.layout = actions::PromptLayout::Paper;
  m.phrasing = actions::Phrasing::Canonical;
  m.training_json = R"({"seed": 5, "held_out_mappings": [1, 2]})";
  policy::write_manifest(dir, m);
  const auto back = policy::read_manifest(dir);
  EXPECT_EQ(back.layout, actions::PromptLayout::Paper);
  EXPECT_EQ(back.phrasing, actions::Phrasing::Canonical);
  EXPECT_EQ(back.act_tokens[2], "<ACT_2>");
  EXPECT_NE(back.training_json.find("held_out_mappings"), std::string::npos);

  std::ofstream(dir + "/bla.json") << R"({"model_type": "bla", "layout": "sideways"})";
  auto e = bla::test::error_of([&] { policy::read_manifest(dir); });
  EXPECT_CONTAINS(e, "bla.json");
  EXPECT_CONTAINS(e, "sideways");
  std::ofstream(dir + "/bla.json") << R"({"model_type": "qwen3"})";
  e = bla::test::error_of([&] { policy::read_manifest(dir); });
  EXPECT_CONTAINS(e, "model_type is 'qwen3'");
  e = bla::test::error_of([&] { policy::read_manifest(dir + "/nowhere"); });
  EXPECT_CONTAINS(e, "nowhere/bla.json");
}

// Counts are JSON integers in range: get<int>() took 4294967301 as 5, 5.7 as 5 and true as 1,
// and a count of 2^31 - 1 passed to be allocated when the policy was built. A free-form
// "training" object nested 100,000 deep crashed dump() (a stack overflow); it is refused.
TEST(Manifest, CountsMustBeIntegersInRangeAndNestingIsBounded) {
  const auto dir = scratch("manifest_counts");
  policy::write_manifest(dir, policy::BlaManifest{});
  const std::pair<const char*, const char*> cases[] = {
      {R"("brain_tokens": 4294967301)", "field brain_tokens = 4294967301 is outside 1..4096"},
      {R"("brain_tokens": 2147483647)", "field brain_tokens = 2147483647 is outside 1..4096"},
      {R"("token_dim": 5.7)", "field token_dim must be an integer, got number 5.7"},
      {R"("num_classes": true)", "field num_classes must be an integer, got boolean true"},
      {R"("format_version": 4294967297)", "field format_version = 4294967297 is outside"},
      {R"("brain_tokens": 0)", "field brain_tokens = 0 is outside 1..4096"},
  };
  for (const auto& [field, message] : cases) {
    std::ofstream(dir + "/bla.json", std::ios::trunc) << "{\"model_type\": \"bla\", " << field << "}";
    const auto e = bla::test::error_of([&] { policy::read_manifest(dir); });
    EXPECT_CONTAINS(e, dir + "/bla.json");
    EXPECT_CONTAINS(e, message);
  }
  std::ofstream(dir + "/bla.json", std::ios::trunc)
      << R"({"model_type": "bla", "training": )" << std::string(100000, '[') << std::string(100000, ']') << "}";
  const auto e = bla::test::error_of([&] { policy::read_manifest(dir); });
  EXPECT_CONTAINS(e, dir + "/bla.json: JSON nested more than 256 levels deep at byte");
  std::ofstream(dir + "/bla.json", std::ios::trunc) << R"({"model_type": "bla", "brain_tokens": 7, "training": [[1]]})";
  EXPECT_EQ(policy::read_manifest(dir).brain_tokens, 7);
}

TEST(Projector, MatchesADoublePrecisionReference) {
  const auto dir = bla::test::write_random_bla(scratch("projector"));
  const auto p = policy::Projector::load(dir + "/projector.safetensors", 128, 64);
  const auto w = io::ModelWeights::open(dir + "/projector.safetensors");
  auto get = [&](const char* n) { return io::to_float(w.at(n)); };
  const auto g = get("norm.weight"), b = get("norm.bias"), w1 = get("fc1.weight"), b1 = get("fc1.bias"),
             w2 = get("fc2.weight"), b2 = get("fc2.bias");
  const auto tokens = bla::test::random_tokens(3, 20.0f);  // microvolt-scale inputs
  std::vector<float> out(5 * 64);
  p.apply(tokens.data(), 5, out.data());
  double max_diff = 0;
  for (int t = 0; t < 5; ++t) {
    const float* x = tokens.data() + t * 128;
    double mean = 0, var = 0;
    for (int i = 0; i < 128; ++i) mean += x[i];
    mean /= 128;
    for (int i = 0; i < 128; ++i) var += (x[i] - mean) * (x[i] - mean);
    var /= 128;
    std::vector<double> n(128), h(64);
    for (int i = 0; i < 128; ++i) n[i] = (x[i] - mean) / std::sqrt(var + 1e-5) * g[i] + b[i];
    for (int o = 0; o < 64; ++o) {
      double s = b1[o];
      for (int i = 0; i < 128; ++i) s += w1[o * 128 + i] * n[i];
      h[o] = 0.5 * s * (1 + std::erf(s / std::sqrt(2.0)));
    }
    for (int o = 0; o < 64; ++o) {
      double s = b2[o];
      for (int i = 0; i < 64; ++i) s += w2[o * 64 + i] * h[i];
      max_diff = std::max(max_diff, std::abs(s - out[t * 64 + o]));
    }
  }
  EXPECT_LT(max_diff, 1e-5);
  // A projector whose hidden size is not the LM's is named.
  auto e = bla::test::error_of([&] { policy::Projector::load(dir + "/projector.safetensors", 128, 96); });
  EXPECT_CONTAINS(e, "fc1.weight");
}

TEST(BlaPolicy, DecisionIsTheGreedyChoiceOfTheLmOverTheActTokens) {
  const auto dir = bla::test::write_random_bla(scratch("greedy"));
  auto policy = policy::BlaPolicy::load(dir);
  EXPECT_EQ(policy.act_ids()[0], 3003);
  EXPECT_EQ(policy.act_ids()[2], 3005);
  policy.set_mapping(kMapping);
  EXPECT_NE(policy.instruction().find("Left-hand imagery: fly forward"), std::string::npos);
  const auto tokens = bla::test::random_tokens(11);
  const auto d = policy.decide(tokens.data());

  // The same prompt through a fresh Session, choosing by hand.
  auto session = lm::Session(lm::Qwen3Model::load(dir + "/lm"));
  session.prefill(policy.build_prompt(tokens.data()));
  const std::vector<std::int32_t> acts(policy.act_ids().begin(), policy.act_ids().end());
  for (int step = 0; step < 3; ++step) {
    const auto l = session.logits(acts);
    const int best = static_cast<int>(std::max_element(l.begin(), l.end()) - l.begin());
    EXPECT_EQ(d.tokens[step], best) << "step " << step;
    for (int v = 0; v < 3; ++v) EXPECT_NEAR(d.step_logits[step][v], l[v], 1e-4f);
    session.append_token(acts[best]);
  }
  EXPECT_EQ(d.mapping_index, actions::mapping_index(kMapping));
  EXPECT_GT(d.policy_ms, 0.0);
  if (d.action) {
    EXPECT_EQ(actions::action_tokens(*d.action), d.tokens);
  } else {
    EXPECT_EQ(d.matched_class, -1);
  }
}

// A random BLA folder reading `input` (weights scaled down so the logits stay moderate), and
// its policy loaded with kMapping set.
std::pair<std::string, policy::BlaPolicy> random_policy(const std::string& name, policy::BrainInput input) {
  bla::test::BlaFixtureOptions o;
  o.brain_input = input;
  o.weight_scale = 0.3f;
  const auto dir = bla::test::write_random_bla(scratch(name), o);
  EXPECT_EQ(policy::read_manifest(dir).brain_input, input);
  auto policy = policy::BlaPolicy::load(dir);
  EXPECT_TRUE(policy.uses_probabilities());
  policy.set_mapping(kMapping);
  return {dir, std::move(policy)};
}

TEST(BlaPolicy, ClassProbabilitiesReachTheLmThroughTheClassEmbedding) {
  auto [dir, policy] = random_policy("probabilities", policy::BrainInput::TokensAndProbabilities);
  const auto tokens = bla::test::random_tokens(4);
  auto e = bla::test::error_of([&] { policy.decide(tokens.data()); });
  EXPECT_CONTAINS(e, "class probabilities");
  // Each brain row is the token projection plus class_embedding.weight x p.
  const auto w = io::ModelWeights::open(dir + "/projector.safetensors");
  const auto wc = io::to_float(w.at("class_embedding.weight"));  // (64, 4)
  const std::vector<float> p = {0.7f, 0.1f, 0.1f, 0.1f}, q = {0.1f, 0.1f, 0.1f, 0.7f};
  std::vector<float> with_p(5 * 64), with_q(5 * 64);
  policy.projector().apply(tokens.data(), 5, with_p.data(), p.data());
  policy.projector().apply(tokens.data(), 5, with_q.data(), q.data());
  double max_diff = 0;
  for (int t = 0; t < 5; ++t)
    for (int o2 = 0; o2 < 64; ++o2) {
      double want = 0;
      for (int c = 0; c < 4; ++c) want += wc[o2 * 4 + c] * (p[c] - q[c]);
      max_diff = std::max(max_diff, std::abs((with_p[t * 64 + o2] - with_q[t * 64 + o2]) - want));
    }
  EXPECT_LT(max_diff, 1e-5);
  const auto a = policy.decide(tokens.data(), p.data());
  const auto b = policy.decide(tokens.data(), q.data());
  bool differ = false;
  for (int k = 0; k < 3; ++k)
    for (int v = 0; v < 3; ++v) differ = differ || a.step_logits[k][v] != b.step_logits[k][v];
  EXPECT_TRUE(differ) << "the probabilities did not change the LM's logits";
  // A brain input the runtime does not know is named.
  std::ofstream(dir + "/bla.json") << R"({"model_type": "bla", "brain_input": "telepathy"})";
  e = bla::test::error_of([&] { policy::read_manifest(dir); });
  EXPECT_CONTAINS(e, "telepathy");
}

// The decoded-class input reads only the argmax of the probabilities: two vectors with the
// same largest class give the same rows, and each row is the token projection plus that
// class's column of class_embedding.weight.
TEST(BlaPolicy, DecodedClassInputUsesTheArgmaxOfTheProbabilities) {
  auto [dir, policy] = random_policy("decoded", policy::BrainInput::TokensAndDecodedClass);
  const auto tokens = bla::test::random_tokens(6);
  const auto w = io::ModelWeights::open(dir + "/projector.safetensors");
  const auto wc = io::to_float(w.at("class_embedding.weight"));  // (64, 4)
  const std::vector<float> sure = {0.02f, 0.9f, 0.04f, 0.04f}, unsure = {0.3f, 0.34f, 0.2f, 0.16f},
                           other = {0.3f, 0.2f, 0.16f, 0.34f}, none = {0, 0, 0, 0};
  std::vector<float> rows_sure(5 * 64), rows_unsure(5 * 64), rows_other(5 * 64), rows_tokens(5 * 64);
  policy.projector().apply(tokens.data(), 5, rows_sure.data(), sure.data());
  policy.projector().apply(tokens.data(), 5, rows_unsure.data(), unsure.data());
  policy.projector().apply(tokens.data(), 5, rows_other.data(), other.data());
  // All-zero probabilities: argmax 0, so the rows carry class 0's column.
  policy.projector().apply(tokens.data(), 5, rows_tokens.data(), none.data());
  double same = 0, column = 0;
  for (int t = 0; t < 5; ++t)
    for (int h = 0; h < 64; ++h) {
      const auto i = static_cast<std::size_t>(t * 64 + h);
      same = std::max(same, static_cast<double>(std::abs(rows_sure[i] - rows_unsure[i])));
      // other - tokens-with-class-0 = column 3 - column 0.
      column = std::max(column, std::abs(static_cast<double>(rows_other[i] - rows_tokens[i]) -
                                         (wc[static_cast<std::size_t>(h * 4 + 3)] - wc[static_cast<std::size_t>(h * 4)])));
    }
  EXPECT_EQ(same, 0.0) << "two probability vectors with the same argmax gave different rows";
  EXPECT_LT(column, 1e-5);
  const auto a = policy.decide(tokens.data(), sure.data());
  const auto b = policy.decide(tokens.data(), unsure.data());
  // Equal up to the order of the sums: the second decision reuses the first one's KV cache.
  for (int k = 0; k < 3; ++k)
    for (int v = 0; v < 3; ++v) EXPECT_NEAR(a.step_logits[k][v], b.step_logits[k][v], 1e-5f);
}

// decoded_class: the projector is the class embedding alone, every brain row is the decoded
// class's column, and the tokens do not matter.
TEST(BlaPolicy, DecodedClassAloneIgnoresTheTokens) {
  auto [dir, policy] = random_policy("decoded_only", policy::BrainInput::DecodedClass);
  const auto w = io::ModelWeights::open(dir + "/projector.safetensors");
  EXPECT_THROW(w.at("fc1.weight"), io::IoError);  // only class_embedding.weight is stored
  const auto wc = io::to_float(w.at("class_embedding.weight"));  // (64, 4)
  const std::vector<float> p = {0.1f, 0.2f, 0.6f, 0.1f};
  const auto a_tokens = bla::test::random_tokens(1), b_tokens = bla::test::random_tokens(2);
  std::vector<float> rows(5 * 64);
  policy.projector().apply(a_tokens.data(), 5, rows.data(), p.data());
  for (int t = 0; t < 5; ++t)
    for (int h = 0; h < 64; ++h)
      ASSERT_EQ(rows[static_cast<std::size_t>(t * 64 + h)], wc[static_cast<std::size_t>(h * 4 + 2)]);
  const auto a = policy.decide(a_tokens.data(), p.data());
  const auto b = policy.decide(b_tokens.data(), p.data());
  EXPECT_EQ(a.tokens, b.tokens);
  const std::vector<float> q = {0.1f, 0.2f, 0.1f, 0.6f};
  const auto c = policy.decide(a_tokens.data(), q.data());
  bool differ = false;
  for (int k = 0; k < 3; ++k)
    for (int v = 0; v < 3; ++v) differ = differ || std::abs(a.step_logits[k][v] - c.step_logits[k][v]) > 1e-4f;
  EXPECT_TRUE(differ) << "another decoded class did not change the LM's logits";
}

TEST(BlaPolicy, InstructionFirstReusesTheTextPrefixAndGivesTheSameDecisions) {
  const auto dir = bla::test::write_random_bla(scratch("prefix"));
  auto cached = policy::BlaPolicy::load(dir);
  cached.set_mapping(kMapping);
  const auto prompt_size = cached.build_prompt(bla::test::random_tokens(1).data()).size();
  std::int64_t text_prefix = 0;
  {
    const auto p = cached.build_prompt(bla::test::random_tokens(1).data());
    while (!p.is_embedding(text_prefix)) ++text_prefix;
  }
  EXPECT_GT(text_prefix, 40);          // the whole instruction sits before the brain tokens
  EXPECT_EQ(prompt_size, text_prefix + 5);  // nothing after them in this layout
  for (int w = 0; w < 4; ++w) {
    const auto t = bla::test::random_tokens(100 + w);
    const auto d = cached.decide(t.data());
    if (w > 0) {
      EXPECT_EQ(d.reused_positions, text_prefix);
    }
    auto fresh = policy::BlaPolicy::load(dir);
    fresh.set_mapping(kMapping);
    const auto ref = fresh.decide(t.data());
    EXPECT_EQ(ref.reused_positions, 0);
    EXPECT_EQ(d.tokens, ref.tokens);
    for (int s = 0; s < 3; ++s)
      for (int v = 0; v < 3; ++v) EXPECT_NEAR(d.step_logits[s][v], ref.step_logits[s][v], 1e-4f);
  }
  // A new mapping changes the text, so nothing of the old prefix past the header is reused.
  cached.set_mapping(actions::mapping_at(17));
  const auto d = cached.decide(bla::test::random_tokens(5).data());
  EXPECT_LT(d.reused_positions, text_prefix);
}

TEST(BlaPolicy, RestrictedDecodingOnlyEmitsTheMappingsFourActions) {
  // Large weights make the unrestricted choice spread over many triples.
  bla::test::BlaFixtureOptions o;
  o.weight_scale = 0.5f;
  const auto dir = bla::test::write_random_bla(scratch("restrict"), o);
  auto policy = policy::BlaPolicy::load(dir);
  policy.set_mapping(kMapping);
  int unrestricted_outside = 0;
  for (int w = 0; w < 24; ++w) {
    const auto t = bla::test::random_tokens(200 + w, 3.0f);
    policy.set_restrict_to_mapping(false);
    const auto free = policy.decide(t.data());
    if (free.matched_class < 0) ++unrestricted_outside;
    policy.set_restrict_to_mapping(true);
    const auto d = policy.decide(t.data());
    ASSERT_TRUE(d.action.has_value());
    ASSERT_GE(d.matched_class, 0);
    EXPECT_EQ(kMapping[d.matched_class], *d.action);
    if (free.matched_class >= 0) {
      EXPECT_EQ(free.tokens, d.tokens);  // the trie keeps the greedy path
    }
  }
  EXPECT_GT(unrestricted_outside, 0) << "the check above would not have seen a difference";
}

namespace {

// Both decoders' decisions on the same window, field by field; step logits within `tol` of
// max(1, |logit|) (masked values are -inf in both).
void expect_same_decision(const policy::PolicyDecision& tree, const policy::PolicyDecision& seq, float tol,
                          const std::string& where) {
  EXPECT_EQ(tree.tokens, seq.tokens) << where;
  EXPECT_EQ(tree.action, seq.action) << where;
  EXPECT_EQ(tree.matched_class, seq.matched_class) << where;
  EXPECT_EQ(tree.mapping_index, seq.mapping_index) << where;
  EXPECT_EQ(tree.reused_positions, seq.reused_positions) << where;
  for (int k = 0; k < 3; ++k)
    for (int v = 0; v < 3; ++v) {
      const float a = tree.step_logits[k][v], b = seq.step_logits[k][v];
      if (std::isinf(b)) {
        EXPECT_EQ(a, b) << where << " step " << k << " value " << v;
      } else {
        EXPECT_NEAR(a, b, tol * std::max(1.0f, std::abs(b))) << where << " step " << k << " value " << v;
      }
    }
}

}  // namespace

// Over 6 random policies (three seeds, two weight scales; tokens and tokens + probabilities
// inputs), 16 windows each under random mappings, restricted and not: the tree decoder's
// decisions equal the sequential decoder's, through the same cached prefixes; and a
// sequential decision after tree ones equals a fresh policy's (the cache held the prompt).
// Auto picks by the layers' weight bytes: the fixtures' tiny models decode sequentially, a
// model of Qwen3-0.6B's layer size (440 MB in q8) by the tree.
TEST(BlaPolicy, AutoDecoderBySize) {
  EXPECT_EQ(policy::PolicyOptions{}.decoder, policy::Decoder::Auto);
  EXPECT_STREQ(policy::to_string(policy::Decoder::Auto), "auto");
  EXPECT_EQ(policy::auto_decoder(600u << 10), policy::Decoder::Sequential);
  EXPECT_EQ(policy::auto_decoder(policy::kTreeMinLayerBytes - 1), policy::Decoder::Sequential);
  EXPECT_EQ(policy::auto_decoder(policy::kTreeMinLayerBytes), policy::Decoder::Tree);
  EXPECT_EQ(policy::auto_decoder(std::size_t{440} << 20), policy::Decoder::Tree);
  bla::test::BlaFixtureOptions o;
  const auto dir = bla::test::write_random_bla(scratch("auto_decoder"), o);
  auto p = policy::BlaPolicy::load(dir);
  EXPECT_LT(p.lm().layer_weight_bytes(), policy::kTreeMinLayerBytes);
  EXPECT_EQ(p.decoder(), policy::Decoder::Sequential);
  p.set_decoder(policy::Decoder::Tree);
  EXPECT_EQ(p.decoder(), policy::Decoder::Tree);
  p.set_decoder(policy::Decoder::Auto);
  EXPECT_EQ(p.decoder(), policy::Decoder::Sequential);
}

TEST(BlaPolicy, TreeDecoderGivesTheSequentialDecisions) {
  std::mt19937 rng(17);
  std::set<actions::Tokens> triples;
  int decisions = 0, restricted_changed = 0;
  for (std::uint64_t seed : {3u, 4u, 5u})
    for (float scale : {0.3f, 0.6f}) {
      bla::test::BlaFixtureOptions o;
      o.seed = seed;
      o.weight_scale = scale;
      o.brain_input = scale < 0.5f ? policy::BrainInput::Tokens : policy::BrainInput::TokensAndProbabilities;
      const auto dir = bla::test::write_random_bla(scratch("tree_" + std::to_string(seed) + "_" + std::to_string(scale)), o);
      policy::PolicyOptions tree_options, seq_options;
      tree_options.decoder = policy::Decoder::Tree;
      seq_options.decoder = policy::Decoder::Sequential;
      auto tree = policy::BlaPolicy::load(dir, tree_options);
      auto seq = policy::BlaPolicy::load(dir, seq_options);
      EXPECT_EQ(tree.decoder(), policy::Decoder::Tree);
      EXPECT_EQ(seq.decoder(), policy::Decoder::Sequential);
      std::uniform_real_distribution<float> u(0.0f, 1.0f);
      for (int w = 0; w < 16; ++w) {
        if (w % 4 == 0) {  // a new mapping every 4 windows: the text prefix changes, then is reused
          const auto mapping = actions::mapping_at(static_cast<std::uint16_t>(rng() % actions::kNumMappings));
          tree.set_mapping(mapping);
          seq.set_mapping(mapping);
        }
        const bool restrict = rng() % 2 == 0;
        tree.set_restrict_to_mapping(restrict);
        seq.set_restrict_to_mapping(restrict);
        const auto tokens = bla::test::random_tokens(1000 * seed + static_cast<std::uint64_t>(w), 3.0f);
        std::vector<float> probabilities = {u(rng), u(rng), u(rng), u(rng)};
        const float* p = tree.uses_probabilities() ? probabilities.data() : nullptr;
        const auto a = tree.decide(tokens.data(), p);
        const auto b = seq.decide(tokens.data(), p);
        expect_same_decision(a, b, 1e-5f, "seed " + std::to_string(seed) + " window " + std::to_string(w));
        triples.insert(a.tokens);
        ++decisions;
        if (restrict) {
          seq.set_restrict_to_mapping(false);
          restricted_changed += seq.decide(tokens.data(), p).tokens != b.tokens;
        }
      }
      // The tree policy's cache holds the last prompt only: a sequential decision now equals
      // a fresh policy's.
      tree.set_decoder(policy::Decoder::Sequential);
      auto fresh = policy::BlaPolicy::load(dir, seq_options);
      fresh.set_mapping(tree.mapping());
      fresh.set_restrict_to_mapping(false);
      tree.set_restrict_to_mapping(false);
      const auto tokens = bla::test::random_tokens(99);
      std::vector<float> probabilities = {0.1f, 0.2f, 0.3f, 0.4f};
      const float* p = tree.uses_probabilities() ? probabilities.data() : nullptr;
      auto after = tree.decide(tokens.data(), p);
      const auto ref = fresh.decide(tokens.data(), p);
      EXPECT_GT(after.reused_positions, 0);
      after.reused_positions = ref.reused_positions;  // a fresh policy reuses nothing
      expect_same_decision(after, ref, 1e-5f, "sequential after tree, seed " + std::to_string(seed));
    }
  std::printf("tree vs sequential policy: %d decisions, %zu distinct triples, %d restricted ones differ from free\n",
              decisions, triples.size(), restricted_changed);
  // The comparison saw varied decisions, and restriction changing them.
  EXPECT_GE(triples.size(), 6u);
  EXPECT_GT(restricted_changed, 0);
}

// bf16 and q8 policies: the tree decoder against the sequential one on the same format. The
// batched and the one-row kernels round differently (avx512-vnni; with BLA_KERNEL_ISA=avx2
// they agree bit for bit), so step logits agree to 1e-4 (measured: bf16 5.4e-7, q8 2.3e-6)
// and the decisions are compared where no step is within 1e-3 of a tie.
TEST(BlaPolicy, TreeDecoderMatchesSequentialInBf16AndQ8) {
  bla::test::BlaFixtureOptions o;
  o.weight_scale = 0.5f;
  const auto dir = bla::test::write_random_bla(scratch("tree_formats"), o);
  for (auto format : {lm::WeightFormat::BF16, lm::WeightFormat::Q8}) {
    policy::PolicyOptions tree_options, seq_options;
    tree_options.format = seq_options.format = format;
    tree_options.decoder = policy::Decoder::Tree;
    seq_options.decoder = policy::Decoder::Sequential;
    auto tree = policy::BlaPolicy::load(dir, tree_options);
    auto seq = policy::BlaPolicy::load(dir, seq_options);
    tree.set_mapping(kMapping);
    seq.set_mapping(kMapping);
    int compared = 0;
    float worst = 0;  // max |diff| of the first step's logits, over max(1, |logit|)
    for (int w = 0; w < 16; ++w) {
      tree.set_restrict_to_mapping(w % 2 == 1);
      seq.set_restrict_to_mapping(w % 2 == 1);
      const auto tokens = bla::test::random_tokens(300 + static_cast<std::uint64_t>(w), 3.0f);
      auto a = tree.decide(tokens.data());
      const auto b = seq.decide(tokens.data());
      bool clear = true;
      for (const auto& row : b.step_logits) {
        std::array<float, 3> sorted = row;
        std::sort(sorted.begin(), sorted.end());
        clear = clear && sorted[2] - sorted[1] > 1e-3f * std::max(1.0f, std::abs(sorted[2]));
      }
      const std::string where = std::string(lm::to_string(format)) + " window " + std::to_string(w);
      for (int k = 0; k < 3; ++k)
        worst = std::max(worst, std::abs(a.step_logits[0][k] - b.step_logits[0][k]) /
                                    std::max(1.0f, std::abs(b.step_logits[0][k])));
      if (!clear) {
        for (int k = 0; k < 3; ++k)  // only the first step is over the same prefix for sure
          EXPECT_NEAR(a.step_logits[0][k], b.step_logits[0][k], 1e-4f * std::max(1.0f, std::abs(b.step_logits[0][k])))
              << where;
        continue;
      }
      expect_same_decision(a, b, 1e-4f, where);
      ++compared;
    }
    std::printf("%s policy tree vs sequential: first-step logits max |diff| %.2e, %d of 16 decisions compared\n",
                lm::to_string(format), static_cast<double>(worst), compared);
    EXPECT_GE(compared, 12) << lm::to_string(format);
  }
}

TEST(BlaPolicy, ErrorsNameTheFileAtFault) {
  const auto dir = bla::test::write_random_bla(scratch("errors"));
  auto policy = policy::BlaPolicy::load(dir);
  auto e = bla::test::error_of([&] { policy.decide(bla::test::random_tokens(1).data()); });
  EXPECT_CONTAINS(e, "no mapping set");

  fs::remove(dir + "/projector.safetensors");
  e = bla::test::error_of([&] { policy::BlaPolicy::load(dir); });
  EXPECT_CONTAINS(e, "projector.safetensors");

  const auto dir2 = bla::test::write_random_bla(scratch("errors2"));
  // A tokenizer without the ACT tokens.
  fs::copy_file(std::string(BLA_TEST_DATA_DIR) + "/tokenizer/small_tokenizer.json", dir2 + "/lm/tokenizer.json",
                fs::copy_options::overwrite_existing);
  std::ifstream in(dir2 + "/lm/tokenizer.json");
  std::string text((std::istreambuf_iterator<char>(in)), {});
  for (auto pos = text.find("<ACT_1>"); pos != std::string::npos; pos = text.find("<ACT_1>"))
    text.replace(pos, 7, "<ACT_X>");
  std::ofstream(dir2 + "/lm/tokenizer.json") << text;
  e = bla::test::error_of([&] { policy::BlaPolicy::load(dir2); });
  EXPECT_CONTAINS(e, "has no token <ACT_1>");

  const auto enc = policy::load_encoder(dir);
  EXPECT_EQ(enc.config().preset, "compact");
}
