// `bla encode` and `bla bench encoder` as a user runs them: a random-weight model folder, a
// synthetic session from `bla synth`, the printed lines, the JSON (checked against the
// library on the same trial) and the one-line errors.
#include <gtest/gtest.h>

#include "cli_runner.h"
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>

#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/io.h"
#include "bla_drone/eeg/montage.h"
#include "bla_drone/eeg/trials.h"
#include "bla_drone/encoder/eeg_inception.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

using bla::test::RunResult;
using bla::test::run_bla;

using bla::test::count_lines;

std::vector<std::string> lines_starting(const std::string& text, const std::string& prefix) {
  std::vector<std::string> out;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line))
    if (line.rfind(prefix, 0) == 0) out.push_back(line);
  return out;
}

class CliEncodeTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    root_ = fs::temp_directory_path() / ("bla_cli_encode_" + std::to_string(::getpid()));
    fs::remove_all(root_);
    fs::create_directories(root_);
    const RunResult r = run_bla("synth --out " + (root_ / "data").string() + " --subjects 1 --formats gdf");
    ASSERT_EQ(r.status, 0) << r.output;
    const auto cfg = bla::encoder::EegInceptionConfig::preset_config("compact");
    bla::encoder::save_eeg_inception((root_ / "model").string(), cfg,
                                     bla::encoder::random_eeg_inception_weights(cfg, 42));
  }
  static void TearDownTestSuite() { fs::remove_all(root_); }
  static fs::path root_;
  std::string model() const { return (root_ / "model").string(); }
  std::string data(const std::string& f) const { return (root_ / "data" / f).string(); }
};
fs::path CliEncodeTest::root_;

}  // namespace

TEST_F(CliEncodeTest, HelpAndUsageErrors) {
  RunResult r = run_bla("encode --help");
  EXPECT_EQ(r.status, 0);
  EXPECT_NE(r.output.find("usage: bla encode"), std::string::npos) << r.output;
  r = run_bla("encode --data " + data("A01T.gdf"));
  EXPECT_EQ(r.status, 2);
  EXPECT_EQ(count_lines(r.output), 1) << r.output;
  EXPECT_NE(r.output.find("--model"), std::string::npos) << r.output;
  r = run_bla("encode --model " + model() + " --data " + data("A01T.gdf") + " --trial -1");
  EXPECT_EQ(r.status, 2);
  EXPECT_EQ(count_lines(r.output), 1) << r.output;
  r = run_bla("bench encoder --help");
  EXPECT_EQ(r.status, 0);
  EXPECT_NE(r.output.find("usage: bla bench encoder"), std::string::npos) << r.output;
}

TEST_F(CliEncodeTest, EncodesEveryTrialWithTrueClasses) {
  const RunResult r = run_bla("encode --model " + model() + " --data " + data("A01T.gdf") + " --threads 2");
  ASSERT_EQ(r.status, 0) << r.output;
  const auto rec = bla::eeg::read_recording(data("A01T.gdf"));
  bla::eeg::TrialOptions o;
  o.include_rejected = true;
  const auto trials = bla::eeg::extract_trials(rec, o);
  const auto lines = lines_starting(r.output, "trial ");
  ASSERT_EQ(lines.size(), trials.size()) << r.output.substr(0, 2000);
  for (const auto& l : lines) {
    EXPECT_NE(l.find("predicted "), std::string::npos) << l;
    EXPECT_NE(l.find("p = "), std::string::npos) << l;
    EXPECT_NE(l.find("true "), std::string::npos) << l;  // session T: the cues give the classes
  }
  EXPECT_EQ(lines_starting(r.output, "accuracy ").size(), 1u) << r.output.substr(0, 500);
}

TEST_F(CliEncodeTest, OneTrialJsonMatchesTheLibrary) {
  const std::string out = (root_ / "t5.json").string();
  const RunResult r = run_bla("encode --model " + model() + " --data " + data("A01E.gdf") + " --labels " +
                              (root_ / "data" / "true_labels" / "A01E.mat").string() + " --trial 5 --json " + out);
  ASSERT_EQ(r.status, 0) << r.output;
  ASSERT_EQ(lines_starting(r.output, "trial ").size(), 1u) << r.output;
  EXPECT_NE(lines_starting(r.output, "trial ")[0].find("true "), std::string::npos) << r.output;
  std::ifstream in(out);
  const json j = json::parse(in);
  ASSERT_EQ(j["trials"].size(), 1u);
  const json& t = j["trials"][0];
  EXPECT_EQ(t["trial"], 5);
  ASSERT_EQ(t["tokens"].size(), 5u);
  ASSERT_EQ(t["tokens"][0].size(), 128u);
  ASSERT_EQ(t["probabilities"].size(), 4u);
  EXPECT_GE(t["true_class"].get<int>(), 0);

  // The same trial through the library: channels picked by label, window 2.5-6.0 s.
  const auto enc = bla::encoder::EegInceptionEncoder::load(model());
  const auto rec = bla::eeg::to_bci2a_montage(bla::eeg::read_recording(data("A01E.gdf")), false);
  bla::eeg::TrialOptions o;
  o.include_rejected = true;
  const auto trials = bla::eeg::extract_trials(rec, o);
  const auto window = bla::eeg::trial_window(rec, trials.at(5), bla::eeg::bci2a::kWindowStart,
                                             bla::eeg::bci2a::kWindowLength);
  const auto res = enc.encode(window);
  double sum = 0;
  for (int k = 0; k < 4; ++k) {
    EXPECT_NEAR(t["probabilities"][k].get<double>(), res.probabilities[k], 1e-5);
    sum += t["probabilities"][k].get<double>();
  }
  EXPECT_NEAR(sum, 1.0, 1e-5);
  EXPECT_EQ(t["predicted_class"].get<int>(), res.predicted_class);
  for (int d = 0; d < 128; d += 17)
    EXPECT_NEAR(t["tokens"][2][d].get<double>(), res.tokens(2, d), 1e-4 * std::max(1.0f, std::abs(res.tokens(2, d))));
}

TEST_F(CliEncodeTest, EvaluationSessionWithoutLabelsHasNoTrueClass) {
  const RunResult r = run_bla("encode --model " + model() + " --data " + data("A01E.gdf") + " --trial 0");
  ASSERT_EQ(r.status, 0) << r.output;
  const auto lines = lines_starting(r.output, "trial ");
  ASSERT_EQ(lines.size(), 1u) << r.output;
  EXPECT_EQ(lines[0].find("true "), std::string::npos) << lines[0];
  EXPECT_TRUE(lines_starting(r.output, "accuracy ").empty());
}

TEST_F(CliEncodeTest, ErrorsAreOneLine) {
  RunResult r = run_bla("encode --model " + (root_ / "nomodel").string() + " --data " + data("A01T.gdf"));
  EXPECT_EQ(r.status, 1);
  EXPECT_EQ(count_lines(r.output), 1) << r.output;
  EXPECT_NE(r.output.find("nomodel"), std::string::npos) << r.output;
  r = run_bla("encode --model " + model() + " --data " + data("A09T.gdf"));
  EXPECT_EQ(r.status, 1);
  EXPECT_EQ(count_lines(r.output), 1) << r.output;
  EXPECT_NE(r.output.find("A09T.gdf"), std::string::npos) << r.output;
  r = run_bla("encode --model " + model() + " --data " + data("A01T.gdf") + " --trial 9999");
  EXPECT_EQ(r.status, 1);
  EXPECT_EQ(count_lines(r.output), 1) << r.output;
  EXPECT_NE(r.output.find("out of range"), std::string::npos) << r.output;
  // A model folder whose weights do not fit its config.
  const fs::path bad = root_ / "badmodel";
  fs::create_directories(bad);
  fs::copy_file(root_ / "model" / "model.safetensors", bad / "model.safetensors", fs::copy_options::overwrite_existing);
  auto paper = bla::encoder::EegInceptionConfig::preset_config("paper");
  std::ofstream(bad / "config.json") << bla::encoder::eeg_inception_config_json(paper);
  r = run_bla("encode --model " + bad.string() + " --data " + data("A01T.gdf"));
  EXPECT_EQ(r.status, 1);
  EXPECT_EQ(count_lines(r.output), 1) << r.output;
  // compact (6F = 72) weights under a paper (6F = 288) config.
  EXPECT_NE(r.output.find("has shape [72], expected [288]"), std::string::npos) << r.output;
}

TEST_F(CliEncodeTest, BenchWritesJson) {
  const std::string out = (root_ / "bench.json").string();
  const RunResult r = run_bla("bench encoder --presets compact --threads 1 --min-time 0.05 --no-torch --json " + out);
  ASSERT_EQ(r.status, 0) << r.output;
  std::ifstream in(out);
  const json j = json::parse(in);
  ASSERT_EQ(j["cases"].size(), 1u);
  EXPECT_EQ(j["cases"][0]["preset"], "compact");
  EXPECT_GT(j["cases"][0]["runtime_ms_per_window"].get<double>(), 0.0);
}
