// Stage 2a on cached brain tokens: the shared-prefix loss equals the loss of the whole
// prompts (values and gradients), cached decoding with a KV cache equals decoding through the
// encoder, the encoder stays untouched by training, the oracle-class diagnostic learns a
// class -> action table, and the CLI writes the shared multi-subject layout.
#include <gtest/gtest.h>
#include <torch/torch.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "bla_drone/common/paths.h"
#include "bla_drone/eeg/synthetic.h"
#include "bla_drone/lm/config.h"
#include "bla_drone/policy/policy.h"
#include "bla_drone/train/brain_cache.h"
#include "cli_runner.h"

namespace fs = std::filesystem;
using namespace bla::train;

namespace {

const std::string kTokenizer = bla::common::models_dir() + "/tiny_tokenizer/tokenizer.json";

const bla::lm::Tokenizer& tokenizer() {
  static const bla::lm::Tokenizer t = bla::lm::Tokenizer::from_file(kTokenizer);
  return t;
}

ActIds act_ids() { return act_token_ids(tokenizer(), kTokenizer); }

fs::path scratch() {
  static const fs::path d = fs::temp_directory_path() / ("bla_brain_cache_" + std::to_string(::getpid()));
  fs::create_directories(d);
  return d;
}

// n random windows with balanced labels, all of session T of subject 1.
SubjectData random_subject(int n) {
  torch::manual_seed(3);
  SubjectData data;
  data.subject = 1;
  data.windows = torch::randn({n, 875, 22}) * 15.0;  // (n, 875, 22)
  for (int i = 0; i < n; ++i) {
    const bla::eval::TrialId id{1, 'T', i, i % 4};
    data.row[id] = i;
    data.trials.push_back(id);
  }
  return data;
}

BlaModel small_model(bla::policy::BrainInput input, std::uint64_t seed) {
  torch::manual_seed(seed);
  bla::lm::Qwen3Config c = bla::lm::qwen3_tiny(3072);
  c.hidden_size = 64;
  c.intermediate_size = 128;
  c.num_attention_heads = 4;
  c.num_key_value_heads = 2;
  c.head_dim = 16;
  c.validate("small test LM");
  EncoderOptions o;
  o.cnn_channels = 8;
  BlaModel model(make_encoder(EncoderArch::Cnn, o), Qwen3ForCausalLM(c));
  model->brain_input = input;
  return model;
}

std::vector<bla::eval::Sample> samples_of(const std::vector<bla::eval::TrialId>& trials, std::uint16_t mapping,
                                          bla::actions::Phrasing phrasing, std::uint64_t seed) {
  std::vector<bla::eval::Sample> out;
  for (const auto& t : trials) {
    bla::eval::Sample s;
    s.trial = t;
    s.mapping = mapping;
    s.phrasing = phrasing;
    s.phrasing_seed = seed;
    s.target = bla::actions::action_tokens(bla::actions::mapping_at(mapping)[static_cast<std::size_t>(t.label)]);
    out.push_back(s);
  }
  return out;
}

TEST(BrainCache, CachesEveryTrialOnceAndRefusesUnknownOnes) {
  const auto data = random_subject(12);
  auto model = small_model(bla::policy::BrainInput::TokensAndProbabilities, 1);
  const auto cache = cache_brain_tokens(*model->encoder, data, data.trials);
  ASSERT_EQ(cache.size(), 12);
  EXPECT_EQ(cache.tokens.sizes(), (std::vector<std::int64_t>{12, 5, 128}));
  EXPECT_EQ(cache.logits.sizes(), (std::vector<std::int64_t>{12, 4}));
  EXPECT_EQ(cache.labels[5].item<std::int64_t>(), 1);
  // The rows are the encoder's eval-mode output.
  model->encoder->eval();
  torch::NoGradGuard no_grad;
  const auto direct = model->encoder->forward(data.windows.slice(0, 3, 4));
  EXPECT_LT((direct.tokens[0] - cache.tokens[3]).abs().max().item<float>(), 1e-5f);
  const bla::eval::TrialId unknown{1, 'E', 0, 0};
  try {
    cache.rows({unknown});
    FAIL() << "no throw";
  } catch (const std::out_of_range& e) {
    EXPECT_NE(std::string(e.what()).find("A01E trial 0"), std::string::npos) << e.what();
  }
  BrainCache twice = cache;
  EXPECT_THROW(twice.append(cache), std::invalid_argument);
}

TEST(BrainCache, SharedPrefixLossEqualsTheWholePromptLoss) {
  const auto data = random_subject(8);
  auto model = small_model(bla::policy::BrainInput::TokensAndProbabilities, 2);
  const auto cache = cache_brain_tokens(*model->encoder, data, data.trials);
  ExampleBuilder builder(tokenizer(), act_ids(), bla::actions::PromptLayout::InstructionFirst);
  // Two groups of one prefix length (two mappings whose canonical texts have as many
  // tokens), four trials each.
  const std::vector<bla::eval::TrialId> first(data.trials.begin(), data.trials.begin() + 4),
      second(data.trials.begin() + 4, data.trials.end());
  const auto a = samples_of(first, 17, bla::actions::Phrasing::Canonical, 0);
  const auto length_a = builder.make(a.front()).before_brain.size();
  std::uint16_t other = 18;
  while (builder.make(samples_of(second, other, bla::actions::Phrasing::Canonical, 0).front()).before_brain.size() !=
         length_a)
    ++other;
  const auto b = samples_of(second, other, bla::actions::Phrasing::Canonical, 0);
  std::vector<BlaExample> examples;
  std::vector<bla::eval::TrialId> trials;
  std::vector<std::int64_t> group_of;
  for (const auto* g : {&a, &b})
    for (const auto& s : *g) {
      examples.push_back(builder.make(s));
      trials.push_back(s.trial);
      group_of.push_back(g == &a ? 0 : 1);
    }
  ASSERT_EQ(examples[0].before_brain.size(), examples[4].before_brain.size());
  ASSERT_NE(examples[0].before_brain, examples[4].before_brain);
  const auto rows = cache.rows(trials);
  const auto temperature = torch::tensor(std::vector<float>{1, 2, 1, 3, 1, 1, 2, 1});

  model->train();
  model->zero_grad();
  const auto whole = cached_loss(model, cache, rows, examples, act_ids(), temperature);
  whole.backward();
  std::vector<torch::Tensor> whole_grads;
  for (const auto& p : model->lm->parameters()) whole_grads.push_back(p.grad().clone());
  const auto class_grad = model->projector->class_embedding->weight.grad().clone();
  model->zero_grad();
  const auto shared = shared_prefix_loss(model, cache, group_of, rows, examples, act_ids(), temperature);
  shared.backward();
  EXPECT_NEAR(shared.item<double>(), whole.item<double>(), 1e-5);
  const auto params = model->lm->parameters();
  for (std::size_t i = 0; i < params.size(); ++i) {
    const auto scale = std::max(1e-6f, whole_grads[i].abs().max().item<float>());
    EXPECT_LT((params[i].grad() - whole_grads[i]).abs().max().item<float>() / scale, 1e-3f) << "LM parameter " << i;
  }
  EXPECT_LT((model->projector->class_embedding->weight.grad() - class_grad).abs().max().item<float>(), 1e-5f);
  EXPECT_GT(class_grad.abs().max().item<float>(), 0.0f);  // the probabilities reach the loss

  // Prefixes of two lengths cannot share one pass.
  auto mixed = examples;
  mixed[5].before_brain.push_back(42);
  EXPECT_THROW(shared_prefix_loss(model, cache, group_of, rows, mixed, act_ids()), std::invalid_argument);
}

TEST(BrainCache, ExamplesThatReadOneClassRowRunOnceWeightedAndLoseNothing) {
  // With the decoded class as the brain input, two trials of one group decoded alike with one
  // target are the same sequence: it runs once with weight 2. Loss and gradients must equal
  // those of every copy run.
  const auto data = random_subject(8);
  auto model = small_model(bla::policy::BrainInput::DecodedClass, 6);
  const auto cache = cache_brain_tokens(*model->encoder, data, data.trials);
  ExampleBuilder builder(tokenizer(), act_ids(), bla::actions::PromptLayout::InstructionFirst);
  // Trial 0 twice in group 0 and trial 1 twice in group 1 are duplicates for sure; trials 4
  // and 5 share those labels and are duplicates too where the encoder decodes them alike.
  const std::vector<bla::eval::TrialId> trials{data.trials[0], data.trials[4], data.trials[0], data.trials[1],
                                               data.trials[5], data.trials[1], data.trials[2], data.trials[3]};
  const auto samples = samples_of(trials, 211, bla::actions::Phrasing::Terse, 0);
  std::vector<BlaExample> examples;
  for (const auto& s : samples) examples.push_back(builder.make(s));
  const std::vector<std::int64_t> group_of{0, 0, 0, 0, 1, 1, 1, 1};
  const auto rows = cache.rows(trials);

  model->train();
  model->zero_grad();
  const auto whole = cached_loss(model, cache, rows, examples, act_ids());
  whole.backward();
  std::vector<torch::Tensor> whole_grads;
  for (const auto& p : model->parameters())
    whole_grads.push_back(p.grad().defined() ? p.grad().clone() : torch::zeros_like(p));
  model->zero_grad();
  const auto shared = shared_prefix_loss(model, cache, group_of, rows, examples, act_ids());
  shared.backward();
  EXPECT_NEAR(shared.item<double>(), whole.item<double>(), 1e-5);
  const auto params = model->parameters();
  double largest = 0;
  for (std::size_t i = 0; i < params.size(); ++i) {
    const auto grad = params[i].grad().defined() ? params[i].grad() : torch::zeros_like(params[i]);
    const auto scale = std::max(1e-6f, whole_grads[i].abs().max().item<float>());
    EXPECT_LT((grad - whole_grads[i]).abs().max().item<float>() / scale, 1e-3f) << "parameter " << i;
    largest = std::max(largest, whole_grads[i].abs().max().item<double>());
  }
  EXPECT_GT(largest, 0.0);
}

TEST(BrainCache, TwoReplicasTrainAsOneModelOnTheWholeBatch) {
  const auto data = random_subject(48);
  bla::eval::TrialSplit split;
  split.train.assign(data.trials.begin(), data.trials.begin() + 40);
  split.validation.assign(data.trials.begin() + 40, data.trials.end());
  const auto mappings = bla::eval::split_mappings(0.1, {bla::actions::Phrasing::Verbose}, 4);
  std::vector<std::vector<float>> losses;
  std::vector<std::vector<torch::Tensor>> weights;
  for (int replicas : {1, 2}) {
    auto model = small_model(bla::policy::BrainInput::TokensAndProbabilities, 7);
    const auto cache = cache_brain_tokens(*model->encoder, data, data.trials);
    BlaTrainOptions opt;
    opt.epochs = 2;
    opt.per_trial = 4;
    opt.batch = 16;
    opt.lr = 1e-3;
    opt.threads = 2;
    opt.replicas = replicas;
    opt.max_temperature = 2;
    opt.progress = false;
    const auto r = train_bla_cached(model, cache, split, mappings, tokenizer(), act_ids(),
                                    bla::actions::PromptLayout::InstructionFirst, opt);
    losses.emplace_back();
    for (const auto& e : r.epochs) losses.back().push_back(static_cast<float>(e.train_loss));
    weights.emplace_back();
    for (const auto& p : model->lm->parameters()) weights.back().push_back(p.detach().clone());
    for (const auto& p : model->projector->parameters()) weights.back().push_back(p.detach().clone());
  }
  ASSERT_EQ(losses[0].size(), 2u);
  for (std::size_t e = 0; e < 2; ++e) EXPECT_NEAR(losses[1][e], losses[0][e], 1e-4 * losses[0][e]) << "epoch " << e;
  ASSERT_EQ(weights[0].size(), weights[1].size());
  for (std::size_t i = 0; i < weights[0].size(); ++i)
    EXPECT_LT((weights[1][i] - weights[0][i]).abs().max().item<float>(), 1e-4f) << "parameter " << i;
}

TEST(BrainCache, RoutingErrorCountsMisreadInstructionsPerStyle) {
  using bla::actions::Phrasing;
  const std::uint16_t mapping = 300;
  const auto& table = bla::actions::mapping_at(mapping);
  std::vector<bla::eval::Sample> samples;
  std::vector<bla::eval::Decision> decisions;
  const auto add = [&](Phrasing style, int decoded, int answered_class) {
    bla::eval::Sample s;
    s.mapping = mapping;
    s.phrasing = style;
    samples.push_back(s);
    bla::eval::Decision d;
    d.mapping = mapping;
    d.true_class = 0;
    d.decoded_class = decoded;
    d.predicted = bla::actions::action_tokens(table[static_cast<std::size_t>(answered_class)]);
    decisions.push_back(d);
  };
  // free: 1 of 4 misread (the action of another class than the decoded one); terse: none;
  // the true class does not count, only the decoded one.
  add(Phrasing::Free, 1, 1);
  add(Phrasing::Free, 2, 2);
  add(Phrasing::Free, 3, 0);
  add(Phrasing::Free, 0, 0);
  add(Phrasing::Terse, 2, 2);
  add(Phrasing::Verbose, 1, 0);  // not among the styles asked for
  const auto error = routing_error_by_style(samples, decisions, {Phrasing::Free, Phrasing::Terse, Phrasing::Paper});
  ASSERT_EQ(error.size(), 3u);
  EXPECT_DOUBLE_EQ(error[0], 0.25);
  EXPECT_DOUBLE_EQ(error[1], 0.0);
  EXPECT_DOUBLE_EQ(error[2], 0.0);  // no samples
}

TEST(BrainCache, CachedDecodingEqualsDecodingThroughTheEncoder) {
  const auto data = random_subject(8);
  auto model = small_model(bla::policy::BrainInput::TokensAndProbabilities, 3);
  const auto cache = cache_brain_tokens(*model->encoder, data, data.trials);
  ExampleBuilder builder(tokenizer(), act_ids(), bla::actions::PromptLayout::InstructionFirst);
  const auto mappings = bla::eval::split_mappings(0.1, {bla::actions::Phrasing::Verbose}, 4);
  const auto samples = bla::eval::expand_test(data.trials, mappings, 6, 4);  // prompts of many lengths
  const auto cached = decide_bla_cached(model, cache, samples, builder, act_ids());
  const auto direct = decide_bla(model, data, samples, builder, act_ids());
  ASSERT_EQ(cached.size(), direct.size());
  int same = 0;
  for (std::size_t i = 0; i < cached.size(); ++i) {
    same += cached[i].predicted == direct[i].predicted;
    EXPECT_EQ(cached[i].decoded_class, direct[i].decoded_class);
    EXPECT_EQ(cached[i].mapping, samples[i].mapping);
  }
  EXPECT_EQ(same, static_cast<int>(cached.size()));
}

TEST(BrainCache, TheOracleLearnsTheClassToActionTableAndTheEncoderStaysFrozen) {
  const auto data = random_subject(64);
  auto model = small_model(bla::policy::BrainInput::OracleClass, 5);
  const auto cache = cache_brain_tokens(*model->encoder, data, data.trials);
  bla::eval::TrialSplit split;
  split.train.assign(data.trials.begin(), data.trials.begin() + 48);
  split.validation.assign(data.trials.begin() + 48, data.trials.begin() + 56);
  split.test.assign(data.trials.begin() + 56, data.trials.end());
  // One mapping in one phrasing: the action depends on the class alone.
  bla::eval::MappingSplit mappings;
  mappings.train_mappings = {123};
  for (std::uint16_t m = 0; m < bla::actions::kNumMappings; ++m)
    if (m != 123) mappings.held_out_mappings.push_back(m);
  mappings.train_phrasings = {bla::actions::Phrasing::Paper};
  for (auto p : bla::actions::all_phrasings())
    if (p != bla::actions::Phrasing::Paper) mappings.held_out_phrasings.push_back(p);
  std::vector<torch::Tensor> encoder_before;
  for (const auto& p : model->encoder->parameters()) encoder_before.push_back(p.detach().clone());
  BlaTrainOptions opt;
  opt.epochs = 6;
  opt.per_trial = 4;
  opt.batch = 16;
  opt.lr = 3e-3;
  opt.progress = false;
  const auto r = train_bla_cached(model, cache, split, mappings, tokenizer(), act_ids(),
                                  bla::actions::PromptLayout::InstructionFirst, opt);
  ASSERT_EQ(r.epochs.size(), 6u);
  EXPECT_EQ(r.samples_per_epoch, 48u * 4u);
  EXPECT_LT(r.epochs.back().train_loss, 0.5 * r.epochs.front().train_loss);
  const auto encoder_after = model->encoder->parameters();
  for (std::size_t i = 0; i < encoder_before.size(); ++i)
    EXPECT_TRUE(torch::equal(encoder_before[i], encoder_after[i])) << "encoder parameter " << i << " changed";
  ExampleBuilder builder(tokenizer(), act_ids(), bla::actions::PromptLayout::InstructionFirst);
  const auto decisions =
      decide_bla_cached(model, cache, samples_of(split.test, 123, bla::actions::Phrasing::Paper, 0), builder, act_ids());
  const auto m = bla::eval::compute_metrics(decisions);
  // The true class is given: the trained mapping is answered right (chance 1/7).
  EXPECT_GE(m.exact_accuracy, 0.9) << "oracle exact accuracy on the trained mapping";
}

TEST(BrainCache, GroupsShareOneInstructionAndShowEveryTrialPerTrialTimes) {
  const auto data = random_subject(10);
  const auto mappings = bla::eval::split_mappings(0.1, {bla::actions::Phrasing::Verbose}, 9);
  const auto groups = bla::eval::expand_training_groups(data.trials, mappings, 3, 4, 9);
  std::map<bla::eval::TrialId, int> seen;
  for (const auto& g : groups) {
    ASSERT_FALSE(g.empty());
    EXPECT_LE(g.size(), 4u);
    for (const auto& s : g) {
      ++seen[s.trial];
      EXPECT_EQ(s.mapping, g.front().mapping);
      EXPECT_EQ(s.phrasing, g.front().phrasing);
      EXPECT_EQ(s.phrasing_seed, g.front().phrasing_seed);
      EXPECT_FALSE(s.held_out_mapping);
      EXPECT_FALSE(s.held_out_phrasing);
    }
  }
  EXPECT_EQ(groups.size(), 9u);  // 3 rounds of 10 trials in groups of 4, 4, 2
  for (const auto& t : data.trials) EXPECT_EQ(seen[t], 3);
  EXPECT_EQ(bla::eval::expand_training_groups(data.trials, mappings, 3, 4, 9).front().front().mapping,
            groups.front().front().mapping);  // deterministic
}

TEST(BrainCache, TheRuntimeRefusesAnOracleFolder) {
  const auto data = random_subject(8);
  auto model = small_model(bla::policy::BrainInput::OracleClass, 6);
  torch::manual_seed(6);
  EncoderOptions o;
  o.inception_preset = "compact";
  auto inception = make_encoder(EncoderArch::Inception, o);
  const fs::path dir = scratch() / "oracle";
  bla::policy::BlaManifest manifest;
  manifest.training_json = R"({"note": "oracle test"})";
  BlaModel exported(inception, model->lm);
  exported->brain_input = bla::policy::BrainInput::OracleClass;
  export_bla(exported, dir.string(), kTokenizer, manifest, bla::io::DType::F32);
  EXPECT_EQ(bla::policy::read_manifest(dir.string()).brain_input, bla::policy::BrainInput::OracleClass);
  try {
    bla::policy::BlaPolicy::load(dir.string());
    FAIL() << "an oracle folder loaded as a policy";
  } catch (const bla::policy::PolicyError& e) {
    EXPECT_NE(std::string(e.what()).find("oracle_class is a training diagnostic"), std::string::npos) << e.what();
  }
}

TEST(BrainCacheCli, SeveralSubjectsShareOneLmAndEachFolderLoads) {
  const fs::path data = scratch() / "data";
  bla::eeg::SynthFormats formats;
  formats.mat = false;
  bla::eeg::write_synthetic_dataset(data.string(), {2, 3}, 2025, nullptr, formats);
  // Compact EEG-Inception "stage-1" folders as train-encoder writes them, one per subject.
  for (int s : {2, 3}) {
    torch::manual_seed(2025 + s);
    EncoderOptions o;
    o.inception_preset = "compact";
    auto enc = make_encoder(EncoderArch::Inception, o);
    export_eeg_inception(*inception_network(*enc),
                         (scratch() / "stage1" / "inception" / ("A0" + std::to_string(s)) / "model").string());
  }
  const fs::path out = scratch() / "shared";
  const auto r = bla::test::run_bla("train-bla --data " + data.string() + " --subjects 2,3 --encoder '" +
                                    (scratch() / "stage1" / "inception" / "A0{s}" / "model").string() +
                                    "' --epochs 2 --curriculum 1 --per-trial 1 --test-per-trial 1 --lm-layers 1 "
                                    "--quiet --out " + out.string());
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("A03: head"), std::string::npos) << r.output;
  for (const char* f : {"lm/config.json", "lm/model.safetensors", "lm/tokenizer.json", "projector.safetensors",
                        "README.md", "metrics.json", "A02/bla.json", "A02/encoder/config.json", "A03/bla.json"})
    EXPECT_TRUE(fs::is_regular_file(out / f)) << f;
  const auto manifest = bla::policy::read_manifest((out / "A03").string());
  EXPECT_EQ(manifest.lm, "../lm");
  EXPECT_EQ(manifest.projector, "../projector.safetensors");
  EXPECT_EQ(manifest.brain_input, bla::policy::BrainInput::DecodedClass);
  EXPECT_EQ(nlohmann::json::parse(manifest.training_json).at("subject"), 3);
  auto policy = bla::policy::BlaPolicy::load((out / "A03").string());
  EXPECT_TRUE(policy.uses_probabilities());
  std::ifstream in(out / "metrics.json");
  const auto metrics = nlohmann::json::parse(in);
  ASSERT_EQ(metrics.at("per_subject").size(), 2u);
  // Stage 2a leaves the encoder head as stage 1 left it.
  for (const auto& s : metrics.at("per_subject"))
    EXPECT_EQ(s.at("head_accuracy_stage1").get<double>(), s.at("head_accuracy_after").get<double>());
  // One encoder for several subjects is refused with the reason.
  const auto bad = bla::test::run_bla("train-bla --data " + data.string() + " --subjects 2,3 --encoder " +
                                      (scratch() / "stage1" / "inception" / "A02" / "model").string() + " --out " +
                                      (scratch() / "bad").string());
  EXPECT_NE(bad.status, 0);
  EXPECT_NE(bad.output.find("{s}"), std::string::npos) << bad.output;
}

}  // namespace
