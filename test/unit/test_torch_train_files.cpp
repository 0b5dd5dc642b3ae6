// The trainers on a recording that does not follow the competition's file names: `bla
// train-encoder` and `bla train-bla` read --train-file FILE [--test-file FILE], and refuse
// what cannot work (the session protocol without a test file, --data and --train-file
// together, a missing file) with a non-zero exit and a message naming it.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>

#include "bla_drone/eeg/io.h"
#include "bla_drone/eeg/synthetic.h"

namespace {

namespace fs = std::filesystem;

std::string slurp(const fs::path& p) {
  std::ifstream in(p);
  return {std::istreambuf_iterator<char>(in), {}};
}

int run(const std::string& args, const fs::path& log) {
  const std::string cmd = std::string(BLA_TOOL) + " " + args + " > " + log.string() + " 2>&1";
  const int status = std::system(cmd.c_str());
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

TEST(TrainFiles, TrainEncoderReadsARecordingByName) {
  const fs::path root = fs::temp_directory_path() / ("bla_train_files_" + std::to_string(::getpid()));
  fs::remove_all(root);
  fs::create_directories(root);
  bla::eeg::SyntheticOptions o;
  o.n_eog_runs = 1;
  o.trial_runs = 2;
  o.trials_per_run = 24;
  const bla::eeg::Recording rec = bla::eeg::synthesize_session(1, 'T', o);
  const fs::path file = root / "S01T.gdf";  // as calibrate.launch names it
  bla::eeg::write_gdf(rec, file.string());

  const std::string common = " --arch mlp --epochs 1 --pretrain-epochs 0 --threads 1 --quiet --out ";
  // The session protocol tests on an E session: refused without --test-file.
  EXPECT_NE(run("train-encoder --train-file " + file.string() + common + (root / "a").string(), root / "a.log"), 0);
  EXPECT_NE(slurp(root / "a.log").find("--test-file"), std::string::npos) << slurp(root / "a.log");
  // Both ways at once, or a missing file: refused.
  EXPECT_NE(run("train-encoder --data " + root.string() + " --train-file " + file.string() + common +
                    (root / "b").string(), root / "b.log"), 0);
  EXPECT_NE(run("train-encoder --train-file " + (root / "none.gdf").string() + " --protocol pooled" + common +
                    (root / "c").string(), root / "c.log"), 0);
  EXPECT_NE(slurp(root / "c.log").find("none.gdf"), std::string::npos) << slurp(root / "c.log");

  // Pooled: trains and tests on the one recording's trials.
  ASSERT_EQ(run("train-encoder --train-file " + file.string() + " --protocol pooled --test-fraction 0.2" + common +
                    (root / "out").string(), root / "out.log"), 0)
      << slurp(root / "out.log");
  EXPECT_TRUE(fs::exists(root / "out" / "mlp" / "A01" / "metrics.json")) << slurp(root / "out.log");
  // With a test file (here a second recording of the same subject), the session protocol.
  const bla::eeg::Recording other = bla::eeg::synthesize_session(1, 'T', o);
  bla::eeg::write_gdf(other, (root / "S01_day2.gdf").string());
  ASSERT_EQ(run("train-encoder --train-file " + file.string() + " --test-file " + (root / "S01_day2.gdf").string() +
                    common + (root / "out2").string(), root / "out2.log"), 0)
      << slurp(root / "out2.log");
  EXPECT_TRUE(fs::exists(root / "out2" / "mlp" / "A01" / "metrics.json"));

  // Stage 2 on the same file: an EEG-Inception encoder, then train-bla writes the runtime folder.
  ASSERT_EQ(run("train-encoder --train-file " + file.string() + " --protocol pooled --arch inception --epochs 1 "
                "--pretrain-epochs 0 --threads 1 --quiet --out " + (root / "stage1").string(), root / "s1.log"), 0)
      << slurp(root / "s1.log");
  ASSERT_EQ(run("train-bla --train-file " + file.string() + " --protocol pooled --subject 1 --encoder " +
                    (root / "stage1" / "inception" / "A01" / "model").string() +
                    " --lm tiny --epochs 1 --per-trial 2 --test-per-trial 2 --threads 1 --quiet --out " +
                    (root / "model").string(), root / "s2.log"), 0)
      << slurp(root / "s2.log");
  EXPECT_TRUE(fs::exists(root / "model" / "bla.json"));
  EXPECT_NE(slurp(root / "model" / "bla.json").find("S01T.gdf"), std::string::npos);
  fs::remove_all(root);
}

}  // namespace
