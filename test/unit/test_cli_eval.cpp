// `bla eval` as a user runs it on an exported BLA folder: the split rebuilt from bla.json, the
// sample counts and held-out shares, the metrics' invariants, restricted decoding, and the
// one-line errors for a manifest that cannot rebuild its split.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "bla_drone/eval/evaluation.h"
#include "bla_fixture.h"
#include "cli_runner.h"

namespace fs = std::filesystem;
using nlohmann::json;
using bla::test::RunResult;
using bla::test::run_bla;

namespace {

class CliEvalTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    root_ = fs::temp_directory_path() / ("bla_cli_eval_" + std::to_string(::getpid()));
    fs::remove_all(root_);
    fs::create_directories(root_);
    const RunResult r = run_bla("synth --out " + (root_ / "data").string() + " --subjects 1 --formats gdf");
    ASSERT_EQ(r.status, 0) << r.output;
    write_model(model(), training_json());
  }
  static void TearDownTestSuite() { fs::remove_all(root_); }

  static json training_json() {
    const auto split = bla::eval::split_mappings(0.1, {bla::actions::Phrasing::Verbose}, 2025);
    return {{"data", (root_ / "data").string()}, {"subject", 1}, {"protocol", "session"},
            {"seed", 2025}, {"validation_fraction", 0.1}, {"test_fraction", 0.1},
            {"held_out_mapping_fraction", 0.1}, {"held_out_mappings", split.held_out_mappings},
            {"held_out_phrasings", {"verbose"}}, {"test_per_trial", 4}};
  }
  static void write_model(const std::string& dir, const json& training) {
    bla::test::write_random_bla(dir);
    auto m = bla::policy::read_manifest(dir);
    m.training_json = training.dump();
    bla::policy::write_manifest(dir, m);
  }
  static std::string model() { return (root_ / "model").string(); }
  static fs::path root_;
};
fs::path CliEvalTest::root_;

json read_json(const fs::path& p) {
  std::ifstream in(p);
  return json::parse(in);
}

}  // namespace

TEST_F(CliEvalTest, EvaluatesTheSessionSplitWithHeldOutSamples) {
  const auto out = root_ / "eval.json";
  const RunResult r = run_bla("eval --model " + model() + " --per-trial 2 --json " + out.string());
  ASSERT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("held-out mappings"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("paper 0.904"), std::string::npos) << r.output;
  const auto j = read_json(out);
  EXPECT_EQ(j["protocol"], "session");
  // Session protocol: every labelled E trial is a test trial (synthetic A01E: 281).
  EXPECT_EQ(j["test_trials"].get<int>(), 281);
  EXPECT_EQ(j["samples"].get<int>(), 2 * 281);
  const auto& all = j["overall"];
  EXPECT_EQ(all["n"].get<int>(), 562);
  // Half of the test samples at least are held out (mapping or phrasing).
  const int held = j["held_out_mapping_samples"]["n"].get<int>() + j["held_out_phrasing_samples"]["n"].get<int>();
  EXPECT_GE(held, 281);
  EXPECT_GT(j["held_out_mapping_samples"]["n"].get<int>(), 0);
  EXPECT_DOUBLE_EQ(all["fidelity_true"].get<double>(), all["exact_accuracy"].get<double>());
  EXPECT_GT(all["token_floor"].get<double>(), 0.6);
  EXPECT_LT(all["token_floor"].get<double>(), 0.8);
  int confusion_total = 0;
  for (const auto& row : all["class_confusion"])
    for (const auto& v : row) confusion_total += v.get<int>();
  EXPECT_EQ(confusion_total, 562);
}

TEST_F(CliEvalTest, RestrictedDecodingNeverLeavesTheMapping) {
  const auto out = root_ / "eval_restricted.json";
  const RunResult r = run_bla("eval --model " + model() + " --per-trial 1 --restrict --json " + out.string());
  ASSERT_EQ(r.status, 0) << r.output;
  const auto j = read_json(out);
  const auto& conf = j["overall"]["action_confusion"];
  int unlisted = 0, total = 0;
  for (const auto& row : conf) {
    unlisted += row[7].get<int>();
    for (const auto& v : row) total += v.get<int>();
  }
  EXPECT_EQ(total, 281);
  EXPECT_EQ(unlisted, 0);
}

TEST_F(CliEvalTest, AManifestThatCannotRebuildItsSplitIsRefused) {
  auto training = training_json();
  training.erase("held_out_mappings");
  const auto dir = (root_ / "no_list").string();
  write_model(dir, training);
  RunResult r = run_bla("eval --model " + dir);
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("training.held_out_mappings is missing"), std::string::npos) << r.output;

  training = training_json();
  training["held_out_mappings"] = {0, 1, 2};
  const auto tampered = (root_ / "tampered").string();
  write_model(tampered, training);
  r = run_bla("eval --model " + tampered);
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("held-out mappings rebuilt from the seed differ"), std::string::npos) << r.output;

  r = run_bla("eval --model " + (root_ / "missing").string());
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.output.find("missing/bla.json"), std::string::npos) << r.output;
  r = run_bla("eval --model " + model() + " --per-trial 0");
  EXPECT_EQ(r.status, 2);
}
