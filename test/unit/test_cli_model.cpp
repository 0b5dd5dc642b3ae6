// `bla attach-encoder` as a user runs it: the bundled subject-1 BLA's language part with
// another subject's encoder. The folder must load as a policy, its encoder must be the one
// given (same outputs), its LM must route every class of any encoder through the mapping
// (the decoded_class input), and the refusals are one line naming the reason.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>

#include "bla_drone/common/paths.h"
#include "bla_drone/encoder/eeg_inception.h"
#include "bla_drone/policy/policy.h"
#include "bla_fixture.h"
#include "cli_runner.h"

namespace fs = std::filesystem;
using bla::test::run_bla;

namespace {

std::string bytes_of(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

class CliAttachEncoder : public ::testing::Test {
 protected:
  void SetUp() override {
    root_ = fs::temp_directory_path() / ("bla_cli_model_" + std::to_string(::getpid()));
    fs::remove_all(root_);
    fs::create_directories(root_);
  }
  void TearDown() override { fs::remove_all(root_); }
  static std::string bundled_bla() { return bla::policy::bundled_model_dir(1); }
  static std::string other_encoder() { return bla::common::models_dir() + "/eeg_inception_A03"; }
  fs::path root_;
};

}  // namespace

TEST_F(CliAttachEncoder, JoinsTheLanguagePartWithTheGivenEncoder) {
  const fs::path out = root_ / "S03_model";
  const auto r = run_bla("attach-encoder --bla " + bundled_bla() + " --encoder " + other_encoder() + " --out " + out.string());
  ASSERT_EQ(r.status, 0) << r.output;

  // Self-contained copies: the encoder given, the LM and projector of the model given.
  const bla::policy::BlaManifest source = bla::policy::read_manifest(bundled_bla());
  const bla::policy::BlaManifest m = bla::policy::read_manifest(out.string());
  EXPECT_EQ(m.encoder, "encoder");
  EXPECT_EQ(m.lm, "lm");
  EXPECT_EQ(m.brain_input, bla::policy::BrainInput::DecodedClass);
  EXPECT_EQ(m.phrasing, source.phrasing);
  EXPECT_EQ(bytes_of(out / "encoder" / "model.safetensors"), bytes_of(fs::path(other_encoder()) / "model.safetensors"));
  EXPECT_EQ(bytes_of(out / "lm" / "model.safetensors"),
            bytes_of(fs::path(bundled_bla()) / source.lm / "model.safetensors"));
  EXPECT_EQ(bytes_of(out / "projector.safetensors"), bytes_of(fs::path(bundled_bla()) / source.projector));
  const auto training = nlohmann::json::parse(m.training_json);
  EXPECT_EQ(training["attached"]["encoder"], fs::absolute(other_encoder()).lexically_normal().string());
  EXPECT_TRUE(training["attached"]["encoder_metrics"].contains("test_accuracy"));  // its metrics.json
  EXPECT_TRUE(fs::exists(out / "README.md"));

  // The encoder the policy folder loads is the one given: same outputs on a window.
  std::mt19937 rng(5);
  std::normal_distribution<float> n(0.0f, 10.0f);
  bla::encoder::RowMatrix window(875, 22);
  for (Eigen::Index i = 0; i < window.size(); ++i) window.data()[i] = n(rng);
  const auto given = bla::encoder::EegInceptionEncoder::load(other_encoder()).encode(window);
  const auto attached = bla::policy::load_encoder(out.string()).encode(window);
  EXPECT_EQ(attached.predicted_class, given.predicted_class);
  EXPECT_LT((attached.tokens - given.tokens).cwiseAbs().maxCoeff(), 1e-6f);

  // The LM routes each decided class through the mapping, whoever decided it, and decides as
  // the model it came from on the same input.
  auto policy = bla::policy::BlaPolicy::load(out.string());
  auto original = bla::policy::BlaPolicy::load(bundled_bla());
  const bla::actions::Mapping mapping = bla::actions::mapping_at(517);
  policy.set_mapping(mapping);
  original.set_mapping(mapping);
  const std::vector<float> tokens = bla::test::random_tokens(3);
  for (int c = 0; c < bla::actions::kNumClasses; ++c) {
    std::array<float, 4> probabilities{0.1f, 0.1f, 0.1f, 0.1f};
    probabilities[static_cast<std::size_t>(c)] = 0.7f;
    const auto d = policy.decide(tokens.data(), probabilities.data());
    ASSERT_TRUE(d.action.has_value()) << "class " << c;
    EXPECT_EQ(*d.action, mapping[static_cast<std::size_t>(c)]) << "class " << c;
    EXPECT_EQ(d.tokens, original.decide(tokens.data(), probabilities.data()).tokens) << "class " << c;
  }
}

TEST_F(CliAttachEncoder, RefusesAModelThatReadsTheEncodersTokens) {
  const std::string tokens_model = bla::test::write_random_bla((root_ / "tokens_model").string());
  const fs::path out = root_ / "out";
  const auto r = run_bla("attach-encoder --bla " + tokens_model + " --encoder " + other_encoder() + " --out " + out.string());
  EXPECT_EQ(r.status, 2) << r.output;
  EXPECT_EQ(bla::test::count_lines(r.output), 1) << r.output;
  EXPECT_NE(r.output.find("brain_input is 'tokens'"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("bla train-bla --encoder"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(out));
}

TEST_F(CliAttachEncoder, NeverWritesIntoAFolderThatHoldsFiles) {
  const fs::path out = root_ / "taken";
  fs::create_directories(out);
  std::ofstream(out / "keep.txt") << "mine\n";
  const auto r = run_bla("attach-encoder --bla " + bundled_bla() + " --encoder " + other_encoder() + " --out " + out.string());
  EXPECT_EQ(r.status, 2) << r.output;
  EXPECT_NE(r.output.find("not an empty folder"), std::string::npos) << r.output;
  EXPECT_EQ(bytes_of(out / "keep.txt"), "mine\n");
  EXPECT_FALSE(fs::exists(out / "bla.json"));
}

TEST_F(CliAttachEncoder, NamesAMissingEncoderFolder) {
  const auto r = run_bla("attach-encoder --bla " + bundled_bla() + " --encoder " + (root_ / "nowhere").string() +
                         " --out " + (root_ / "out").string());
  EXPECT_NE(r.status, 0) << r.output;
  EXPECT_NE(r.output.find((root_ / "nowhere" / "config.json").string()), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(root_ / "out"));
}
