// Stage-2 (BLA) training on an easy synthetic subject: the loss falls, exact accuracy beats
// the chance of a random action, the same seed gives the same metrics, the split stays
// leak-free, bad inputs are named; and `bla train-bla` end to end writes a runtime folder.
#include <gtest/gtest.h>
#include <torch/torch.h>
#include <unistd.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "bla_drone/actions/instruction.h"
#include "bla_drone/common/paths.h"
#include "bla_drone/eeg/synthetic.h"
#include "bla_drone/io/safetensors.h"
#include "bla_drone/lm/config.h"
#include "bla_drone/train/bla_trainer.h"
#include "cli_runner.h"

namespace fs = std::filesystem;
using namespace bla::train;

namespace {

EncoderOptions compact_inception_options() {
  EncoderOptions o;
  o.inception_preset = "compact";
  return o;
}

const std::string kTokenizer = bla::common::models_dir() + "/tiny_tokenizer/tokenizer.json";

fs::path scratch() {
  static const fs::path d = fs::temp_directory_path() / ("bla_bla_trainer_" + std::to_string(::getpid()));
  fs::create_directories(d);
  return d;
}

// Subject 2 of the synthetic set is a strong responder (CSP+LDA T->E 0.88).
const std::string& data_dir() {
  static const std::string dir = [] {
    const fs::path d = scratch() / "data";
    bla::eeg::SynthFormats formats;
    formats.mat = false;
    bla::eeg::write_synthetic_dataset(d.string(), {2}, 2025, nullptr, formats);
    return d.string();
  }();
  return dir;
}

const SubjectData& subject2() {
  static const SubjectData data = load_subject(data_dir(), 2);
  return data;
}

const bla::lm::Tokenizer& tokenizer() {
  static const bla::lm::Tokenizer t = bla::lm::Tokenizer::from_file(kTokenizer);
  return t;
}

// A small Qwen3 (hidden 64, 2 layers) over the tiny tokenizer's vocabulary, so a test run
// takes seconds.
bla::lm::Qwen3Config small_lm_config() {
  bla::lm::Qwen3Config c = bla::lm::qwen3_tiny(3072);
  c.hidden_size = 64;
  c.intermediate_size = 128;
  c.num_hidden_layers = 2;
  c.num_attention_heads = 4;
  c.num_key_value_heads = 2;
  c.head_dim = 16;
  c.validate("small test LM");
  return c;
}

// A stage-1 CNN briefly pretrained on the split (the paper's stage 1), so that stage 2 starts
// from an encoder that already separates the classes.
std::shared_ptr<BrainEncoder> pretrained_cnn(const bla::eval::TrialSplit& split, int epochs) {
  torch::manual_seed(2025);
  EncoderOptions o;
  o.cnn_channels = 16;
  auto enc = make_encoder(EncoderArch::Cnn, o);
  EncoderTrainOptions opt;
  opt.epochs = epochs;
  opt.progress = false;
  train_encoder(*enc, subject2(), split, opt);
  return enc;
}

BlaModel small_model(std::shared_ptr<BrainEncoder> enc, std::uint64_t seed) {
  torch::manual_seed(seed);
  return BlaModel(std::move(enc), Qwen3ForCausalLM(small_lm_config()));
}

ActIds act_ids() { return act_token_ids(tokenizer(), kTokenizer); }

TEST(BlaTrainer, TokenizesExamplesOnceAndTargetsTheActTokens) {
  const auto ids = act_ids();
  EXPECT_EQ(ids, (ActIds{3003, 3004, 3005}));
  ExampleBuilder builder(tokenizer(), ids, bla::actions::PromptLayout::InstructionFirst);
  bla::eval::Sample s;
  s.mapping = 17;
  s.phrasing = bla::actions::Phrasing::Paper;
  s.target = bla::actions::action_tokens(bla::actions::Action::Ascend);
  const BlaExample a = builder.make(s);
  const BlaExample b = builder.make(s);
  EXPECT_EQ(builder.cached_texts(), 2u);  // before and after the brain tokens, once each
  EXPECT_EQ(a.before_brain, b.before_brain);
  // instruction_first: all the text comes before the brain tokens.
  ASSERT_FALSE(a.before_brain.empty());
  EXPECT_TRUE(a.after_brain.empty());
  ExampleBuilder paper(tokenizer(), ids, bla::actions::PromptLayout::Paper);
  const BlaExample c = paper.make(s);
  EXPECT_TRUE(c.before_brain.empty());
  EXPECT_FALSE(c.after_brain.empty());
  // Ascend = [neutral, neutral, positive].
  EXPECT_EQ(a.targets, (std::array<std::int64_t, 3>{3004, 3004, 3005}));
  const auto text = bla::actions::prompt_text(
      bla::actions::PromptLayout::InstructionFirst,
      bla::actions::render_instruction(bla::actions::mapping_at(17), bla::actions::Phrasing::Paper, 0));
  const auto expected = tokenizer().encode(text.before_brain, false);
  EXPECT_EQ(a.before_brain, std::vector<std::int64_t>(expected.begin(), expected.end()));
}

TEST(BlaTrainer, DistractorWordsAreVocabularyWordsOutsideTheLanguageAndTheHeldOutStyles) {
  using bla::actions::Phrasing;
  const auto all = distractor_words(tokenizer(), {});
  const auto strict = distractor_words(tokenizer(), {Phrasing::Verbose});
  EXPECT_GT(all.size(), 300u);
  EXPECT_LT(strict.size(), all.size());
  const auto has = [](const std::vector<std::string>& w, const std::string& x) {
    return std::find(w.begin(), w.end(), x) != w.end();
  };
  for (const auto& w : all) {
    EXPECT_FALSE(bla::actions::is_instruction_keyword(w)) << w;
    ASSERT_GE(w.size(), 2u);
    // Each is one token after a space, as it would be inside a sentence.
    EXPECT_EQ(tokenizer().encode(" " + w, false).size(), 1u) << w;
  }
  EXPECT_TRUE(has(all, "the"));
  EXPECT_TRUE(has(all, "when"));
  // The verbose frame ("When you imagine moving your left hand, the drone should ...").
  for (const char* w : {"when", "you", "your", "should", "the"}) EXPECT_FALSE(has(strict, w)) << w;
  EXPECT_FALSE(has(all, "left"));
  EXPECT_FALSE(has(all, "up"));
}

TEST(BlaTrainer, TrainingExamplesGetDistractorsAndTestExamplesNever) {
  ExampleBuilder builder(tokenizer(), act_ids(), bla::actions::PromptLayout::InstructionFirst);
  bla::eval::Sample s;
  s.mapping = 17;
  s.phrasing = bla::actions::Phrasing::Canonical;
  s.target = bla::actions::action_tokens(bla::actions::Action::Ascend);
  const BlaExample plain = builder.make(s);
  EXPECT_EQ(builder.make_training(s).before_brain, plain.before_brain);  // no distractors set
  builder.set_distractors(distractor_words(tokenizer(), {}), 0.5);
  std::size_t longer = 0;
  for (std::uint64_t seed = 0; seed < 20; ++seed) {
    s.phrasing_seed = seed;
    const BlaExample noisy = builder.make_training(s);
    EXPECT_EQ(noisy.targets, plain.targets);
    longer += noisy.before_brain.size() > plain.before_brain.size();
    EXPECT_EQ(builder.make(s).before_brain, plain.before_brain);
    EXPECT_EQ(builder.make_training(s).before_brain, noisy.before_brain);  // one text per seed
  }
  EXPECT_GE(longer, 18u);
  EXPECT_THROW(builder.set_distractors({}, 0.5), std::invalid_argument);
  EXPECT_THROW(builder.set_distractors({"data"}, 1.5), std::invalid_argument);
}

TEST(BlaTrainer, SharedWindowForwardEqualsTheModelsForward) {
  torch::manual_seed(8);
  auto model = small_model(make_encoder(EncoderArch::Cnn, {}), 9);
  model->eval();  // BatchNorm statistics would differ between 2 and 4 windows in train mode
  torch::NoGradGuard no_grad;
  const auto windows = torch::randn({2, 875, 22}) * 10.0;
  ExampleBuilder builder(tokenizer(), act_ids(), bla::actions::PromptLayout::Paper);
  std::vector<BlaExample> examples;
  for (std::uint16_t m : {3, 400, 3, 839}) {
    bla::eval::Sample s;
    s.mapping = m;
    s.target = bla::actions::action_tokens(bla::actions::mapping_at(m)[1]);
    examples.push_back(builder.make(s));
  }
  const std::vector<std::int64_t> rows{0, 1, 1, 0};
  const auto shared = bla_forward_shared(model, windows, rows, examples);
  const auto full = model->forward(windows.index_select(0, torch::tensor(rows)), examples);
  EXPECT_LT((shared.action_logits - full.action_logits).abs().max().item<float>(), 1e-4f);
  EXPECT_NEAR(shared.loss.item<double>(), full.loss.item<double>(), 1e-5);
  EXPECT_THROW(bla_forward_shared(model, windows, {0, 1}, examples), std::invalid_argument);
}

TEST(BlaTrainer, LearnsTheActionOfTheDecodedClass) {
  const auto& data = subject2();
  const auto split = bla::eval::split_trials(data.trials, bla::eval::Protocol::Session, 0.1, 0.1, 2025);
  // One training mapping in one phrasing: the action then depends on the brain signal only.
  // Reading the 840 mappings from the text takes far longer runs than a unit test.
  bla::eval::MappingSplit mappings;
  const std::uint16_t trained = 123;
  mappings.train_mappings = {trained};
  for (std::uint16_t m = 0; m < bla::actions::kNumMappings; ++m)
    if (m != trained) mappings.held_out_mappings.push_back(m);
  mappings.train_phrasings = {bla::actions::Phrasing::Paper};
  for (auto p : bla::actions::all_phrasings())
    if (p != bla::actions::Phrasing::Paper) mappings.held_out_phrasings.push_back(p);
  // Every training sample check_no_leak sees in train_bla comes from expand_training.
  EXPECT_NO_THROW(bla::eval::check_no_leak(split, bla::eval::expand_training(split.train, mappings, 2, 2026), mappings));
  auto model = small_model(pretrained_cnn(split, 3), 2025);
  BlaTrainOptions opt;
  opt.epochs = 4;
  opt.per_trial = 1;
  opt.lr = 2e-3;
  opt.progress = false;
  int calls = 0;
  opt.on_epoch = [&](int, double, double, double) { ++calls; };
  const auto r = train_bla(model, data, split, mappings, tokenizer(), act_ids(), bla::actions::PromptLayout::Paper, opt);
  ASSERT_EQ(r.epochs.size(), 4u);
  EXPECT_EQ(calls, 4);
  EXPECT_LT(r.epochs.back().train_loss, r.epochs.front().train_loss) << "training loss did not decrease";
  EXPECT_GT(r.windows_per_second, 0);
  EXPECT_EQ(r.samples_per_epoch, split.train.size());
  const auto decisions = evaluate_bla(model, data, split.test, mappings, tokenizer(), act_ids(),
                                      bla::actions::PromptLayout::Paper, 2, 2025);
  ASSERT_EQ(decisions.size(), split.test.size() * 2);
  const auto report = bla::eval::compute_report(decisions);
  ASSERT_GT(report.seen.n, 50u);
  // Session E trials with the trained mapping. A random one of the seven actions is right 1/7
  // of the time; the LM starts from random weights, so beating 1/7 by 0.06 means the run
  // learned to answer with the mapping's actions (about 64 steps here: that a constant
  // answer gives 1/4 is the first thing learned; the brain signal takes longer runs).
  std::cout << "seen: exact " << report.seen.exact_accuracy << ", token " << report.seen.token_accuracy
            << " (floor " << report.seen.token_floor << "), n " << report.seen.n << "; loss "
            << r.epochs.front().train_loss << " -> " << r.epochs.back().train_loss << std::endl;
  EXPECT_GT(report.seen.exact_accuracy, 1.0 / 7.0 + 0.06) << "exact accuracy on the trained mapping";
  EXPECT_GE(report.seen.token_accuracy, report.seen.token_floor);
  // Held-out mappings were never trained on: nothing to learn there beyond the action prior.
  EXPECT_GT(report.held_out_mappings.n, 0u);
}

TEST(BlaTrainer, SameSeedSameMetrics) {
  const auto& data = subject2();
  auto split = bla::eval::split_trials(data.trials, bla::eval::Protocol::Session, 0.1, 0.1, 7);
  // A short run: 48 training trials, 16 validation, 16 test.
  split.train.resize(48);
  split.validation.resize(16);
  split.test.resize(16);
  const auto mappings = bla::eval::split_mappings(0.1, {bla::actions::Phrasing::Verbose}, 7);
  const auto run = [&] {
    torch::manual_seed(11);
    auto model = small_model(make_encoder(EncoderArch::Cnn, {}), 12);
    BlaTrainOptions opt;
    opt.epochs = 2;
    opt.per_trial = 2;
    opt.seed = 7;
    opt.progress = false;
    auto r = train_bla(model, data, split, mappings, tokenizer(), act_ids(),
                       bla::actions::PromptLayout::Paper, opt);
    const auto m = bla::eval::compute_metrics(evaluate_bla(model, data, split.test, mappings, tokenizer(), act_ids(),
                                                           bla::actions::PromptLayout::Paper, 2, 7));
    return std::make_pair(r, m);
  };
  const auto [a, ma] = run();
  const auto [b, mb] = run();
  ASSERT_EQ(a.epochs.size(), b.epochs.size());
  for (std::size_t i = 0; i < a.epochs.size(); ++i) {
    EXPECT_EQ(a.epochs[i].train_loss, b.epochs[i].train_loss) << "epoch " << i + 1;
    EXPECT_EQ(a.epochs[i].validation_exact, b.epochs[i].validation_exact) << "epoch " << i + 1;
  }
  EXPECT_EQ(a.best_epoch, b.best_epoch);
  EXPECT_EQ(ma.exact_accuracy, mb.exact_accuracy);
  EXPECT_EQ(ma.action_confusion, mb.action_confusion);
}

TEST(BlaTrainer, LeakySplitsAreRefused) {
  const auto& data = subject2();
  auto split = bla::eval::split_trials(data.trials, bla::eval::Protocol::Session, 0.1, 0.1, 7);
  split.train.resize(8);
  split.validation.clear();
  split.test = {split.train.front()};  // a training trial in the test set
  const auto mappings = bla::eval::split_mappings(0.1, {}, 7);
  auto model = small_model(make_encoder(EncoderArch::Cnn, {}), 1);
  BlaTrainOptions opt;
  opt.epochs = 1;
  opt.progress = false;
  EXPECT_THROW(train_bla(model, data, split, mappings, tokenizer(), act_ids(), bla::actions::PromptLayout::Paper, opt),
               std::logic_error);
}

std::string message_of(const std::function<void()>& fn) {
  try {
    fn();
  } catch (const std::exception& e) {
    return e.what();
  }
  return "(no exception)";
}

TEST(BlaTrainer, BadInputsAreNamed) {
  // A missing encoder folder.
  const std::string missing = (scratch() / "no_such_encoder").string();
  auto msg = message_of([&] { load_stage1_encoder(missing, EncoderArch::Inception); });
  EXPECT_NE(msg.find(missing), std::string::npos) << msg;

  // An encoder of another architecture than asked for.
  torch::manual_seed(3);
  auto cnn = make_encoder(EncoderArch::Cnn, {});
  const std::string cnn_path = (scratch() / "encoder.safetensors").string();
  save_encoder_safetensors(*cnn, cnn_path, {{"arch", "cnn"}});
  EXPECT_NO_THROW(load_stage1_encoder(cnn_path, EncoderArch::Cnn));
  msg = message_of([&] { load_stage1_encoder(cnn_path, EncoderArch::Gru); });
  EXPECT_NE(msg.find(cnn_path), std::string::npos) << msg;
  EXPECT_NE(msg.find("cnn"), std::string::npos) << msg;
  auto inception = make_encoder(EncoderArch::Inception, compact_inception_options());
  const fs::path inc_dir = scratch() / "inception" / "A02" / "model";
  export_eeg_inception(*inception_network(*inception), inc_dir.string());
  EXPECT_NO_THROW(load_stage1_encoder(inc_dir.string(), EncoderArch::Inception));
  msg = message_of([&] { load_stage1_encoder(inc_dir.string(), EncoderArch::Lstm); });
  EXPECT_NE(msg.find("config.json"), std::string::npos) << msg;
  EXPECT_NE(msg.find("lstm"), std::string::npos) << msg;

  // A stage-1 run with another split.
  std::ofstream(inc_dir.parent_path() / "metrics.json") << R"({"protocol": "pooled", "subject": 2, "seed": 2025})";
  msg = message_of([&] { check_stage1_split(inc_dir.string(), bla::eval::Protocol::Session, 2, 2025); });
  EXPECT_NE(msg.find("split would differ"), std::string::npos) << msg;
  EXPECT_NE(msg.find("pooled"), std::string::npos) << msg;
  std::ofstream(inc_dir.parent_path() / "metrics.json") << R"({"protocol": "session", "subject": 2, "seed": 1})";
  msg = message_of([&] { check_stage1_split(inc_dir.string() + "/", bla::eval::Protocol::Session, 2, 2025); });
  EXPECT_NE(msg.find("seed 1"), std::string::npos) << msg;
  EXPECT_NO_THROW(check_stage1_split(inc_dir.string(), bla::eval::Protocol::Session, 2, 1));

  // A tokenizer without the ACT tokens.
  std::ifstream in(kTokenizer);
  std::stringstream text;
  text << in.rdbuf();
  std::string json = text.str();
  for (std::size_t p = json.find("<ACT_"); p != std::string::npos; p = json.find("<ACT_", p)) json.replace(p, 5, "<AXT_");
  const std::string bad_tok = (scratch() / "tokenizer_no_act.json").string();
  std::ofstream(bad_tok) << json;
  const auto bad = bla::lm::Tokenizer::from_file(bad_tok);
  msg = message_of([&] { act_token_ids(bad, bad_tok); });
  EXPECT_NE(msg.find(bad_tok), std::string::npos) << msg;
  EXPECT_NE(msg.find("<ACT_0>"), std::string::npos) << msg;

  // Only EEG-Inception encoders export to the runtime.
  auto model = small_model(cnn, 1);
  msg = message_of([&] { export_bla(model, (scratch() / "cnn_export").string(), kTokenizer, {}); });
  EXPECT_NE(msg.find("CNN"), std::string::npos) << msg;
}

TEST(BlaTrainerCli, TrainsAndExportsTheRuntimeFolder) {
  // A compact EEG-Inception "stage-1" folder as train-encoder writes it.
  torch::manual_seed(2025);
  auto enc = make_encoder(EncoderArch::Inception, compact_inception_options());
  const fs::path enc_dir = scratch() / "cli_stage1" / "inception" / "A02" / "model";
  export_eeg_inception(*inception_network(*enc), enc_dir.string());
  const fs::path out = scratch() / "cli_out";
  const std::string common = "--data " + data_dir() + " --subject 2 --encoder " + enc_dir.string();
  const auto r = bla::test::run_bla("train-bla " + common +
                                    " --lm tiny --epochs 1 --per-trial 1 --test-per-trial 1 --quiet --out " +
                                    out.string());
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("test ("), std::string::npos) << r.output;
  for (const char* f : {"bla.json", "README.md", "metrics.json", "log.csv", "projector.safetensors",
                        "encoder/config.json", "encoder/model.safetensors", "lm/config.json",
                        "lm/model.safetensors", "lm/tokenizer.json", "lm/tokenizer_config.json"})
    EXPECT_TRUE(fs::is_regular_file(out / f)) << f;
  const auto manifest = bla::policy::read_manifest(out.string());
  EXPECT_EQ(manifest.layout, bla::actions::PromptLayout::InstructionFirst);
  EXPECT_EQ(manifest.token_dim, 128);
  EXPECT_EQ(manifest.brain_tokens, 5);
  const auto training = nlohmann::json::parse(manifest.training_json);
  EXPECT_EQ(training.at("subject"), 2);
  EXPECT_EQ(training.at("protocol"), "session");
  EXPECT_EQ(training.at("held_out_mappings").size(), 84u);
  EXPECT_EQ(training.at("held_out_phrasings"), nlohmann::json::array({"verbose", "composed"}));
  EXPECT_EQ(training.at("train_phrasings").size(), 6u);
  EXPECT_EQ(training.at("distractor_rate"), 0.3);
  for (const char* key : {"data", "seed", "validation_fraction", "test_fraction", "held_out_mapping_fraction",
                          "per_trial", "test_per_trial", "epochs", "batch", "lr", "lm", "encoder", "metrics"})
    EXPECT_TRUE(training.contains(key)) << key;
  std::ifstream metrics_in(out / "metrics.json");
  const auto metrics = nlohmann::json::parse(metrics_in);
  EXPECT_TRUE(metrics.at("test").contains("held_out_phrasings"));
  EXPECT_GT(metrics.at("test").at("overall").at("n").get<int>(), 0);
  // The LM is bf16 by default and the projector f32.
  const auto lm_weights = bla::io::SafetensorsFile::open((out / "lm/model.safetensors").string());
  EXPECT_EQ(lm_weights.at("model.embed_tokens.weight").dtype, bla::io::DType::BF16);
  // The default brain input is the decoded class: the projector is its class embedding alone.
  EXPECT_EQ(manifest.brain_input, bla::policy::BrainInput::DecodedClass);
  const auto projector = bla::io::SafetensorsFile::open((out / "projector.safetensors").string());
  EXPECT_EQ(projector.at("class_embedding.weight").shape,
            (std::vector<std::int64_t>{bla::lm::qwen3_tiny().hidden_size, 4}));
  EXPECT_EQ(projector.size(), 1u);
  std::ifstream log(out / "log.csv");
  std::string header, line;
  std::getline(log, header);
  EXPECT_EQ(header, "epoch,train_loss,validation_exact,seconds");
  EXPECT_TRUE(static_cast<bool>(std::getline(log, line)));

  // Bad input: one line naming the file, non-zero.
  const std::string missing = (scratch() / "missing_model").string();
  const auto bad = bla::test::run_bla("train-bla --data " + data_dir() + " --subject 2 --encoder " + missing +
                                      " --out " + (scratch() / "cli_bad").string());
  EXPECT_NE(bad.status, 0);
  EXPECT_EQ(bla::test::count_lines(bad.output), 1) << bad.output;
  EXPECT_NE(bad.output.find(missing), std::string::npos) << bad.output;
  const auto usage = bla::test::run_bla("train-bla " + common + " --lm-dtype f16 --out " + (scratch() / "x").string());
  EXPECT_NE(usage.status, 0);
  EXPECT_NE(usage.output.find("--lm-dtype"), std::string::npos) << usage.output;
  // Stage 2b trains the encoder through the LM, so a brain input without the tokens is refused.
  const auto finetune = bla::test::run_bla("train-bla " + common + " --finetune-encoder --brain-input decoded_class --out " +
                                           (scratch() / "x").string());
  EXPECT_NE(finetune.status, 0);
  EXPECT_NE(finetune.output.find("--brain-input"), std::string::npos) << finetune.output;
  const auto help = bla::test::run_bla("train-bla --help");
  EXPECT_EQ(help.status, 0);
  EXPECT_NE(help.output.find("--held-out-phrasings"), std::string::npos);
}

}  // namespace
