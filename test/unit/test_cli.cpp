// The `bla` tool as a user runs it: exit codes, one-line errors, --help, JSON output, and
// byte-identical output for the same seed.
#include <gtest/gtest.h>

#include "cli_runner.h"

#include <algorithm>
#include <sstream>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <string>

namespace fs = std::filesystem;

namespace {

using bla::test::RunResult;
using bla::test::run_bla;

std::string read_bytes(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

using bla::test::count_lines;

class CliTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("bla_cli_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  fs::path dir_;
};

}  // namespace

TEST_F(CliTest, EverySubcommandHasHelp) {
  const RunResult top = run_bla("--help");
  EXPECT_EQ(top.status, 0);
  // Every command the tool lists (two-space indent, then the name) answers --help.
  std::vector<std::string> commands;
  std::istringstream lines(top.output);
  for (std::string line; std::getline(lines, line);)
    if (line.rfind("  ", 0) == 0 && line.size() > 2 && line[2] != ' ')
      commands.push_back(line.substr(2, line.find(' ', 2) - 2));
  for (const char* expected : {"synth", "inspect", "baseline", "bench", "validate-sim", "tokenize",
                               "generate", "export-gguf", "encode"})
    EXPECT_NE(std::find(commands.begin(), commands.end(), expected), commands.end()) << expected;
  for (const std::string& cmd : commands) {
    const RunResult r = run_bla(cmd + " --help");
    EXPECT_EQ(r.status, 0) << cmd;
    EXPECT_NE(r.output.find("usage: bla " + cmd), std::string::npos) << r.output;
  }
  for (const char* target : {"replay", "sim", "lm", "encoder"}) {
    const RunResult r = run_bla(std::string("bench ") + target + " --help");
    EXPECT_EQ(r.status, 0) << target;
    EXPECT_NE(r.output.find(std::string("usage: bla bench ") + target), std::string::npos) << r.output;
  }
}

TEST_F(CliTest, UsageErrorsAreOneLineAndExitTwo) {
  RunResult r = run_bla("synth");
  EXPECT_EQ(r.status, 2);
  EXPECT_EQ(count_lines(r.output), 1) << r.output;
  EXPECT_NE(r.output.find("missing --out"), std::string::npos) << r.output;

  r = run_bla("synth --out " + dir_.string() + " --subjects 3-12");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.output.find("outside 1-9"), std::string::npos) << r.output;

  r = run_bla("synth --out " + dir_.string() + " --seed abc");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.output.find("--seed expects an integer"), std::string::npos) << r.output;

  r = run_bla("synth --out " + dir_.string() + " --formats gdf,edf");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.output.find("unknown format 'edf'"), std::string::npos) << r.output;

  r = run_bla("inspect --frobnicate x");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.output.find("unknown option --frobnicate"), std::string::npos) << r.output;

  r = run_bla("no-such-command");
  EXPECT_EQ(r.status, 2);
}

TEST_F(CliTest, MissingFileNamesTheFile) {
  const std::string missing = (dir_ / "A09T.gdf").string();
  const RunResult r = run_bla("inspect " + missing);
  EXPECT_EQ(r.status, 1);
  EXPECT_EQ(count_lines(r.output), 1) << r.output;
  EXPECT_NE(r.output.find(missing), std::string::npos) << r.output;
}

TEST_F(CliTest, SynthIsByteIdenticalForTheSameSeedAndInspectReportsTheSession) {
  const fs::path a = dir_ / "a", b = dir_ / "b", c = dir_ / "c";
  ASSERT_EQ(run_bla("synth --out " + a.string() + " --subjects 2 --seed 7").status, 0);
  ASSERT_EQ(run_bla("synth --out " + b.string() + " --subjects 2 --seed 7").status, 0);
  ASSERT_EQ(run_bla("synth --out " + c.string() + " --subjects 2 --seed 8 --formats gdf").status, 0);
  EXPECT_FALSE(fs::exists(c / "A02T.mat")) << "--formats gdf wrote a .mat file";
  for (const char* name : {"A02T.gdf", "A02E.gdf", "A02T.mat", "A02E.mat", "true_labels/A02E.mat"}) {
    ASSERT_TRUE(fs::exists(a / name)) << name;
    EXPECT_EQ(read_bytes(a / name), read_bytes(b / name)) << name << " differs for the same seed";
  }
  EXPECT_NE(read_bytes(a / "A02T.gdf"), read_bytes(c / "A02T.gdf")) << "seed has no effect";

  const fs::path json_path = dir_ / "inspect.json";
  const RunResult r = run_bla("inspect " + (a / "A02E.gdf").string() + " --labels " +
                              (a / "true_labels/A02E.mat").string() + " --json " + json_path.string());
  ASSERT_EQ(r.status, 0) << r.output;
  std::ifstream in(json_path);
  const nlohmann::json j = nlohmann::json::parse(in);
  EXPECT_DOUBLE_EQ(j["sample_rate"].get<double>(), 250.0);
  EXPECT_EQ(j["channels"].size(), 25u);
  EXPECT_EQ(j["trials"]["total"].get<int>(), 288);
  EXPECT_EQ(j["events"]["783"]["count"].get<int>(), 288);  // E sessions hide the cue
  int labelled = 0;
  for (const auto& [name, n] : j["trials"]["per_class"].items()) {
    EXPECT_NE(name, "unknown");
    labelled += n.get<int>();
  }
  EXPECT_EQ(labelled + j["trials"]["rejected"].get<int>(), 288);
}

TEST_F(CliTest, BaselineWritesJsonWithAnAccuracyAboveChance) {
  ASSERT_EQ(run_bla("synth --out " + dir_.string() + " --subjects 1 --formats gdf").status, 0);
  const fs::path json_path = dir_ / "baseline.json";
  const RunResult r = run_bla("baseline --data " + dir_.string() + " --subject 1 --json " + json_path.string());
  ASSERT_EQ(r.status, 0) << r.output;
  std::ifstream in(json_path);
  const nlohmann::json j = nlohmann::json::parse(in);
  ASSERT_EQ(j["subjects"].size(), 1u);
  EXPECT_GT(j["subjects"][0]["test_trials"].get<int>(), 250);
  // Chance is 0.25 for four balanced classes; subject 1 is a responder.
  EXPECT_GT(j["mean_accuracy"].get<double>(), 0.4);
}

TEST_F(CliTest, ExcerptCutsTrialsWithTheirLabelsAndCompareJudgesTheRoundTrip) {
  ASSERT_EQ(run_bla("synth --out " + dir_.string() + " --subjects 3 --formats gdf").status, 0);
  const fs::path e = dir_ / "A03E.gdf", part = dir_ / "cut" / "A03E_5.gdf";
  RunResult r = run_bla("excerpt " + e.string() + " --trials 5 --first 3 --out " + part.string());
  ASSERT_EQ(r.status, 0) << r.output;
  // The evaluation session's labels came along, rows 3..7, beside the excerpt.
  const fs::path labels = dir_ / "cut" / "true_labels" / "A03E_5.mat";
  ASSERT_TRUE(fs::exists(labels)) << r.output;
  const fs::path json_path = dir_ / "part.json";
  r = run_bla("inspect " + part.string() + " --labels " + labels.string() + " --json " + json_path.string());
  ASSERT_EQ(r.status, 0) << r.output;
  std::ifstream in(json_path);
  const nlohmann::json j = nlohmann::json::parse(in);
  EXPECT_EQ(j["trials"]["total"].get<int>(), 5);
  EXPECT_EQ(j["events"]["783"]["count"].get<int>(), 5);
  int labelled = 0;
  for (const auto& [name, n] : j["trials"]["per_class"].items()) {
    EXPECT_NE(name, "unknown");
    labelled += n.get<int>();
  }
  EXPECT_EQ(labelled + j["trials"]["rejected"].get<int>(), 5);

  // Nothing is overwritten.
  r = run_bla("excerpt " + e.string() + " --trials 2 --out " + part.string());
  EXPECT_EQ(r.status, 2) << r.output;
  EXPECT_NE(r.output.find("exists"), std::string::npos) << r.output;
  r = run_bla("excerpt " + e.string() + " --trials 300 --out " + (dir_ / "x.gdf").string());
  EXPECT_EQ(r.status, 1) << r.output;
  EXPECT_NE(r.output.find("the recording has 288"), std::string::npos) << r.output;

  // A file against itself round-trips; an excerpt of it (its trials 2-3) is found at its
  // offset, and the rest counts as missing: not a round trip.
  const fs::path cmp = dir_ / "compare.json";
  r = run_bla("compare " + part.string() + " " + part.string() + " --json " + cmp.string());
  EXPECT_EQ(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("round trip ok"), std::string::npos) << r.output;
  const fs::path inner = dir_ / "cut" / "inner.gdf";
  ASSERT_EQ(run_bla("excerpt " + part.string() + " --first 2 --trials 2 --out " + inner.string()).status, 0);
  EXPECT_TRUE(fs::exists(dir_ / "cut" / "true_labels" / "inner.mat"));
  r = run_bla("compare " + inner.string() + " " + part.string() + " --offset auto --json " + cmp.string());
  EXPECT_EQ(r.status, 1) << r.output;
  std::ifstream cin(cmp);
  const nlohmann::json c = nlohmann::json::parse(cin);
  EXPECT_GT(c["offset"].get<int>(), 0);
  EXPECT_LE(c["worst_in_steps"].get<double>(), 1.0);
  EXPECT_GT(c["samples_missing"].get<int>(), 0);
  EXPECT_EQ(c["events_missing"].get<int>(), 0);
  EXPECT_FALSE(c["round_trip"].get<bool>());
}
