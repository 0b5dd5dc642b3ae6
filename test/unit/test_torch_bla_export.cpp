// The exported BLA folder in the runtime: bla::policy::BlaPolicy (no LibTorch) reproduces the
// LibTorch model's step logits for the three ACT tokens, teacher-forced on the runtime's own
// choices, and chooses the same tokens; the exported encoder gives the same brain tokens.
#include <gtest/gtest.h>
#include <torch/torch.h>
#include <unistd.h>

#include <filesystem>
#include <iostream>

#include "bla_drone/common/paths.h"
#include "bla_drone/lm/config.h"
#include "bla_drone/policy/policy.h"
#include "bla_drone/train/bla_trainer.h"

namespace fs = std::filesystem;
using namespace bla::train;

namespace {

const std::string kTokenizer = bla::common::models_dir() + "/tiny_tokenizer/tokenizer.json";

// A stand-in subject of random windows (labels cycling through the classes), all training.
SubjectData random_subject(int n, bla::eval::TrialSplit& split) {
  SubjectData data;
  data.subject = 1;
  torch::manual_seed(99);
  data.windows = torch::randn({n, 875, 22}) * 20.0;  // (n, 875, 22)
  for (int i = 0; i < n; ++i) {
    const bla::eval::TrialId id{1, 'T', i, i % 4};
    data.row[id] = i;
    data.trials.push_back(id);
    split.train.push_back(id);
  }
  return data;
}

struct Exported {
  fs::path dir;
  BlaModel model{nullptr};
  ActIds act{};
};

// The tiny preset with the compact EEG-Inception, a few AdamW steps away from its
// initialisation (so that the weights are not the symmetric ones), exported in `dtype`.
Exported& exported(bla::io::DType dtype,
                   bla::policy::BrainInput input = bla::policy::BrainInput::TokensAndDecodedClass) {
  static std::map<std::pair<bla::io::DType, bla::policy::BrainInput>, Exported> cache;
  auto it = cache.find({dtype, input});
  if (it != cache.end()) return it->second;
  Exported e;
  e.dir = fs::temp_directory_path() /
          ("bla_export_" + std::to_string(::getpid()) + "_" + bla::io::to_string(dtype) + "_" +
           bla::policy::to_string(input));
  const auto tokenizer = bla::lm::Tokenizer::from_file(kTokenizer);
  e.act = act_token_ids(tokenizer, kTokenizer);
  torch::manual_seed(2025);
  EncoderOptions eo;
  eo.inception_preset = "compact";
  auto encoder = make_encoder(EncoderArch::Inception, eo);
  e.model = BlaModel(encoder, make_bla_lm("tiny", tokenizer, e.act, 2025));
  // Tokens plus the class embedding of the head's decoded class (the default) or probabilities.
  e.model->brain_input = input;
  bla::eval::TrialSplit split;
  const auto data = random_subject(32, split);
  const auto mappings = bla::eval::split_mappings(0.1, {bla::actions::Phrasing::Verbose}, 2025);
  BlaTrainOptions opt;
  opt.epochs = 1;
  opt.per_trial = 2;
  opt.progress = false;
  train_bla(e.model, data, split, mappings, tokenizer, e.act, bla::actions::PromptLayout::InstructionFirst, opt);
  bla::policy::BlaManifest manifest;
  manifest.training_json = R"({"note": "export test"})";
  export_bla(e.model, e.dir.string(), kTokenizer, manifest, dtype);
  return cache.emplace(std::make_pair(dtype, input), std::move(e)).first->second;
}

struct Comparison {
  double max_rel_diff = 0;      // max |torch - runtime| / max(1, max |torch logit|)
  double max_token_diff = 0;    // encoder tokens
  int decisions = 0, agreeing = 0;
};

Comparison compare(Exported& e, int windows, const std::vector<std::uint16_t>& mappings) {
  Comparison c;
  bla::policy::PolicyOptions po;
  po.format = bla::lm::WeightFormat::F32;
  auto policy = bla::policy::BlaPolicy::load(e.dir.string(), po);
  const auto encoder = bla::policy::load_encoder(e.dir.string());
  const auto tokenizer = bla::lm::Tokenizer::from_file(kTokenizer);
  ExampleBuilder builder(tokenizer, e.act, policy.manifest().layout);
  e.model->eval();
  torch::NoGradGuard no_grad;
  torch::manual_seed(5);
  const auto x = torch::randn({windows, 875, 22}) * 20.0;  // (W, 875, 22)
  const auto act = torch::tensor(std::vector<std::int64_t>(e.act.begin(), e.act.end()), torch::kInt64);
  for (int w = 0; w < windows; ++w) {
    const auto window = x[w].contiguous();
    const auto enc = encoder.encode(window.data_ptr<float>());
    const auto torch_tokens = e.model->encoder->forward(x.slice(0, w, w + 1)).tokens[0].contiguous();  // (5, 128)
    for (std::int64_t i = 0; i < torch_tokens.numel(); ++i)
      c.max_token_diff = std::max(c.max_token_diff,
                                  static_cast<double>(std::abs(torch_tokens.data_ptr<float>()[i] - enc.tokens.data()[i])));
    for (auto m : mappings) {
      policy.set_mapping(bla::actions::mapping_at(m));
      const auto d = policy.decide(enc.tokens.data(), enc.probabilities.data());
      bla::eval::Sample s;
      s.mapping = m;
      s.phrasing = policy.manifest().phrasing;
      s.target = d.tokens;  // teacher forcing on the runtime's own choices
      const BlaExample ex = builder.make(s);
      const auto logits = e.model->forward(x.slice(0, w, w + 1), {ex}).action_logits[0].index_select(1, act);  // (3, 3)
      const double scale = std::max(1.0, logits.abs().max().item<double>());
      bla::actions::Tokens torch_choice{};
      for (int k = 0; k < 3; ++k) {
        for (int v = 0; v < 3; ++v)
          c.max_rel_diff = std::max(
              c.max_rel_diff, std::abs(logits[k][v].item<double>() - d.step_logits[k][v]) / scale);
        torch_choice[k] = static_cast<std::uint8_t>(logits[k].argmax().item<std::int64_t>());
      }
      ++c.decisions;
      c.agreeing += torch_choice == d.tokens;
    }
  }
  return c;
}

TEST(BlaExport, RuntimeMatchesLibTorchInF32) {
  auto& e = exported(bla::io::DType::F32);
  for (const char* f : {"bla.json", "projector.safetensors", "encoder/config.json", "lm/config.json", "lm/tokenizer.json"})
    EXPECT_TRUE(fs::is_regular_file(e.dir / f)) << f;
  const auto manifest = bla::policy::read_manifest(e.dir.string());
  EXPECT_EQ(manifest.token_dim, 128);
  EXPECT_EQ(manifest.brain_tokens, 5);
  EXPECT_EQ(manifest.brain_input, bla::policy::BrainInput::TokensAndDecodedClass);
  EXPECT_EQ(manifest.num_classes, 4);
  const auto c = compare(e, 4, {0, 17, 423, 839});
  EXPECT_EQ(c.decisions, 16);
  std::cout << "f32 export: max step-logit difference " << c.max_rel_diff << " (relative), encoder tokens "
            << c.max_token_diff << ", " << c.agreeing << "/" << c.decisions << " decisions agree" << std::endl;
  // f32 everywhere: only the order of the sums differs between the two implementations.
  EXPECT_LT(c.max_token_diff, 1e-3) << "encoder tokens";
  EXPECT_LT(c.max_rel_diff, 1e-4) << "step logits";
  EXPECT_EQ(c.agreeing, c.decisions);
}

// The other brain inputs that read the class: the probabilities themselves, and the decoded
// class alone (no token path).
TEST(BlaExport, RuntimeMatchesLibTorchForTheOtherClassInputs) {
  for (auto input : {bla::policy::BrainInput::TokensAndProbabilities, bla::policy::BrainInput::DecodedClass}) {
    auto& e = exported(bla::io::DType::F32, input);
    EXPECT_EQ(bla::policy::read_manifest(e.dir.string()).brain_input, input);
    const auto c = compare(e, 3, {3, 611});
    EXPECT_LT(c.max_rel_diff, 1e-4) << bla::policy::to_string(input) << ": step logits";
    EXPECT_EQ(c.agreeing, c.decisions) << bla::policy::to_string(input);
  }
}

TEST(BlaExport, Bf16ExportStaysClose) {
  auto& e = exported(bla::io::DType::BF16);
  const auto c = compare(e, 2, {5, 600});
  std::cout << "bf16 export: max step-logit difference " << c.max_rel_diff << " (relative), " << c.agreeing << "/"
            << c.decisions << " decisions agree" << std::endl;
  // bf16 weights (8 bits of mantissa) against the f32 LibTorch model.
  EXPECT_LT(c.max_rel_diff, 5e-2) << "step logits";
  EXPECT_LT(c.max_token_diff, 1e-3) << "encoder tokens (exported in f32)";
}

TEST(BlaExport, OnlyEegInceptionExports) {
  torch::manual_seed(1);
  auto lm_cfg = bla::lm::qwen3_tiny(3072);
  BlaModel model(make_encoder(EncoderArch::Gru, {}), Qwen3ForCausalLM(lm_cfg));
  try {
    export_bla(model, (fs::temp_directory_path() / "bla_export_gru").string(), kTokenizer, {});
    ADD_FAILURE() << "a GRU encoder was exported";
  } catch (const std::invalid_argument& err) {
    EXPECT_NE(std::string(err.what()).find("GRU"), std::string::npos) << err.what();
  }
}

}  // namespace
