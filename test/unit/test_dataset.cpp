// Where the trainers find a subject's sessions (eeg/dataset.h SessionFiles): the competition's
// folder layout (A0<s>T/E) or explicit files with any name, e.g. a calibration recording.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <string>
#include <vector>

#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/dataset.h"
#include "bla_drone/eeg/io.h"
#include "bla_drone/eeg/synthetic.h"

namespace {

using namespace bla::eeg;
namespace fs = std::filesystem;

class Dataset : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("bla_dataset_" + std::to_string(::getpid()));
    fs::remove_all(dir_);
    fs::create_directories(dir_ / "true_labels");
    SyntheticOptions o;
    o.n_eog_runs = 1;
    o.trial_runs = 1;
    o.trials_per_run = 8;
    o.rejected_fraction = 0;
    t_ = synthesize_session(3, 'T', o);
    e_ = synthesize_session(3, 'E', o, &e_labels_);
    write_gdf(t_, (dir_ / "S07_calibration.gdf").string());
    write_gdf(e_, (dir_ / "S07_feedback.gdf").string());
    write_true_labels(e_labels_, (dir_ / "true_labels" / "S07_feedback.mat").string());
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  fs::path dir_;
  Recording t_, e_;
  std::vector<int> e_labels_;
};

TEST_F(Dataset, ExplicitFilesOfAnyNameAreRead) {
  SessionFiles files;
  files.train_file = (dir_ / "S07_calibration.gdf").string();
  EXPECT_EQ(files.path(3, 'T'), files.train_file);
  EXPECT_EQ(files.path(3, 'E'), "");  // no test file: no E session, the folder is not searched
  const SessionWindows w = load_session_windows(files, 3, 'T');
  ASSERT_EQ(w.windows.size(), 8u);
  EXPECT_EQ(w.path, files.train_file);
  // The labels are the recording's cues, in order.
  std::vector<int> cues;
  for (const Event& e : t_.events)
    if (bci2a::class_of_cue(e.code) >= 0) cues.push_back(bci2a::class_of_cue(e.code));
  EXPECT_EQ(w.labels, cues);
  EXPECT_EQ(w.windows[0].rows(), 875);
  EXPECT_EQ(w.windows[0].cols(), 22);
  EXPECT_THROW(load_session_windows(files, 3, 'E'), EegError);

  // A test file with unknown cues (783) takes its labels from true_labels/<stem>.mat beside it.
  files.test_file = (dir_ / "S07_feedback.gdf").string();
  const SessionWindows e = load_session_windows(files, 3, 'E');
  ASSERT_EQ(e.labels.size(), e_labels_.size());
  for (std::size_t i = 0; i < e.labels.size(); ++i) EXPECT_EQ(e.labels[i], e_labels_[i] - 1);
}

TEST_F(Dataset, TheFolderLayoutStillNeedsTheCompetitionNames) {
  SessionFiles files;
  files.dir = dir_.string();
  try {
    files.path(3, 'T');
    FAIL() << "no exception";
  } catch (const EegError& err) {
    EXPECT_NE(std::string(err.what()).find("A03T"), std::string::npos) << err.what();
  }
  fs::copy_file(dir_ / "S07_calibration.gdf", dir_ / "A03T.gdf");
  EXPECT_EQ(load_session_windows(dir_.string(), 3, 'T').windows.size(), 8u);
}

}  // namespace
