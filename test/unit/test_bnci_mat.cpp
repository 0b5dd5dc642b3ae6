// The BNCI Horizon .mat layout of BCI IV 2a: our writer and reader round-trip a session, the
// A04T layout (7 cells, one EOG run) reads like any other, E sessions take their labels from
// the true-label file, a file built directly with matio in the published layout is read
// correctly, and malformed files give an EegError that names the file and the field.
#include <gtest/gtest.h>
#include <matio.h>

#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/io.h"
#include "bla_drone/eeg/trials.h"

namespace {

using namespace bla::eeg;
namespace code = bla::eeg::bci2a::code;
namespace fs = std::filesystem;

fs::path scratch_dir() {
  const fs::path dir = fs::temp_directory_path() / ("bla_test_bnci_mat_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  return dir;
}

std::string scratch(const std::string& name) { return (scratch_dir() / name).string(); }

// Removes the scratch folder when the test program ends.
struct ScratchCleanup {
  ~ScratchCleanup() {
    std::error_code ec;
    fs::remove_all(scratch_dir(), ec);
  }
} scratch_cleanup;

struct SessionSpec {
  int eog_runs = 3;
  int trial_runs = 6;
  int trials_per_run = 48;
  char session = 'T';            // 'E': cues 783
  std::int64_t eog_length = 500;
  std::int64_t trial_spacing = 1000;  // samples between trial starts (4 s: small files)
  std::int64_t lead = 250;        // samples from the run start to its first trial
};

int label_of(int run, int k) { return (k * 7 + run * 3) % 4; }  // 0..3, all classes per run
bool rejected_of(int run, int k) { return (k + run) % 11 == 3; }

// A hand-made 2a-style session: 22 EEG + 3 EOG, 250 Hz, the event table of the GDF files.
// Sample (i, c) = a value unique to its position, so that any misplacement shows.
Recording make_session(const SessionSpec& spec, std::vector<int>* true_labels = nullptr) {
  Recording rec;
  rec.source = "hand-made";
  rec.sample_rate = 250;
  for (const char* l : bci2a::kEegChannels) rec.channels.push_back({l, ChannelKind::Eeg});
  for (const char* l : bci2a::kEogChannels) rec.channels.push_back({l, ChannelKind::Eog});
  std::vector<std::int64_t> run_starts;
  std::int64_t n = 0;
  for (int r = 0; r < spec.eog_runs; ++r) run_starts.push_back(n), n += spec.eog_length;
  // The tail holds the decoding window (2.5 .. 6 s) of the last trial.
  const std::int64_t run_length = spec.lead + spec.trials_per_run * spec.trial_spacing + 1500;
  for (int r = 0; r < spec.trial_runs; ++r) run_starts.push_back(n), n += run_length;
  rec.samples.resize(n, 25);  // (n, 25)
  for (std::int64_t i = 0; i < n; ++i)
    for (int c = 0; c < 25; ++c)
      rec.samples(i, c) = static_cast<float>((i % 10007) * 0.01 - 50.0 + c * 0.125);
  for (std::size_t r = 0; r < run_starts.size(); ++r)
    rec.events.push_back({code::kNewRun, run_starts[r], 0, ""});
  for (int r = 0; r < spec.trial_runs; ++r) {
    for (int k = 0; k < spec.trials_per_run; ++k) {
      const std::int64_t start = run_starts[spec.eog_runs + r] + spec.lead + k * spec.trial_spacing;
      const int label = label_of(r, k);
      rec.events.push_back({code::kTrialStart, start, 0, ""});
      if (rejected_of(r, k)) rec.events.push_back({code::kRejectedTrial, start, 0, ""});
      const std::uint16_t cue = spec.session == 'E' ? code::kCueUnknown : bci2a::cue_of_class(label);
      rec.events.push_back({cue, start + 500, 313, ""});
      if (true_labels) true_labels->push_back(label + 1);
    }
  }
  std::stable_sort(rec.events.begin(), rec.events.end(),
                   [](const Event& a, const Event& b) { return a.sample < b.sample; });
  return rec;
}

int count_code(const Recording& rec, std::uint16_t c) {
  return static_cast<int>(std::count_if(rec.events.begin(), rec.events.end(),
                                        [&](const Event& e) { return e.code == c; }));
}

// Cells of `data` in a file, read with matio directly.
std::size_t cell_count(const std::string& path) {
  mat_t* mat = Mat_Open(path.c_str(), MAT_ACC_RDONLY);
  if (mat == nullptr) return 0;
  matvar_t* v = Mat_VarReadInfo(mat, "data");
  const std::size_t n = v ? v->dims[0] * v->dims[1] : 0;
  Mat_VarFree(v);
  Mat_Close(mat);
  return n;
}

void expect_trials_match(const std::vector<Trial>& got, const std::vector<Trial>& want) {
  ASSERT_EQ(got.size(), want.size());
  for (std::size_t i = 0; i < got.size(); ++i) {
    EXPECT_EQ(got[i].start_sample, want[i].start_sample) << "trial " << i;
    EXPECT_EQ(got[i].label, want[i].label) << "trial " << i;
    EXPECT_EQ(got[i].rejected, want[i].rejected) << "trial " << i;
    EXPECT_EQ(got[i].run, want[i].run) << "trial " << i;
  }
}

TrialOptions all_trials() {
  TrialOptions o;
  o.include_rejected = true;
  return o;
}

// Runs `f`, expects an EegError whose text holds every string of `needles`.
template <typename F>
void expect_error(F f, const std::vector<std::string>& needles) {
  try {
    f();
    ADD_FAILURE() << "no EegError";
  } catch (const EegError& e) {
    for (const std::string& n : needles)
      EXPECT_NE(std::string(e.what()).find(n), std::string::npos) << "'" << n << "' not in: " << e.what();
  }
}

// ------------------------------------------------------------------ round trips

TEST(BnciMat, SmallSessionRoundTrips) {
  SessionSpec spec;
  spec.eog_runs = 2;
  spec.trial_runs = 2;
  spec.trials_per_run = 5;
  const Recording rec = make_session(spec);
  const std::string path = scratch("small.mat");
  write_bnci_mat(rec, path, {}, "f", 31);
  EXPECT_EQ(cell_count(path), 4u);

  const Recording back = read_bnci_mat(path);
  EXPECT_EQ(back.source, path);
  EXPECT_DOUBLE_EQ(back.sample_rate, 250.0);
  ASSERT_EQ(back.n_channels(), 25);
  for (int c = 0; c < 22; ++c) {
    EXPECT_EQ(back.channels[c].label, bci2a::kEegChannels[c]);
    EXPECT_EQ(back.channels[c].kind, ChannelKind::Eeg);
  }
  for (int c = 0; c < 3; ++c) {
    EXPECT_EQ(back.channels[22 + c].label, bci2a::kEogChannels[c]);
    EXPECT_EQ(back.channels[22 + c].kind, ChannelKind::Eog);
  }
  ASSERT_EQ(back.n_samples(), rec.n_samples());
  EXPECT_EQ((back.samples - rec.samples).cwiseAbs().maxCoeff(), 0.0f);  // double in the file: exact

  EXPECT_EQ(count_code(back, code::kNewRun), 4);
  EXPECT_EQ(count_code(back, code::kTrialStart), 10);
  EXPECT_EQ(count_code(back, code::kRejectedTrial), count_code(rec, code::kRejectedTrial));
  expect_trials_match(extract_trials(back, all_trials()), extract_trials(rec, all_trials()));
  // The cue sits 2 s after the trial start and lasts 1.25 s.
  for (std::size_t i = 0; i + 1 < back.events.size(); ++i)
    if (back.events[i].code == code::kTrialStart) {
      auto cue = std::find_if(back.events.begin() + i, back.events.end(),
                              [](const Event& e) { return bci2a::class_of_cue(e.code) >= 0; });
      ASSERT_NE(cue, back.events.end());
      EXPECT_EQ(cue->sample - back.events[i].sample, 500);
      EXPECT_EQ(cue->duration, 313);
    }
  // Writing what we read gives the same file contents again.
  const std::string again = scratch("small_again.mat");
  write_bnci_mat(back, again, {}, "f", 31);
  const Recording back2 = read_bnci_mat(again);
  EXPECT_EQ(back2.samples, back.samples);
  ASSERT_EQ(back2.events.size(), back.events.size());
  for (std::size_t i = 0; i < back.events.size(); ++i) {
    EXPECT_EQ(back2.events[i].code, back.events[i].code);
    EXPECT_EQ(back2.events[i].sample, back.events[i].sample);
  }
}

TEST(BnciMat, FullSessionAndTheA04TLayoutRead288Trials) {
  for (int eog_runs : {3, 1}) {
    SessionSpec spec;
    spec.eog_runs = eog_runs;
    const Recording rec = make_session(spec);
    const std::string path = scratch("full_" + std::to_string(eog_runs) + ".mat");
    write_bnci_mat(rec, path);
    EXPECT_EQ(cell_count(path), eog_runs == 3 ? 9u : 7u);
    const Recording back = read_bnci_mat(path);
    EXPECT_EQ(back.n_samples(), rec.n_samples());
    EXPECT_EQ(count_code(back, code::kNewRun), 6 + eog_runs);
    const std::vector<Trial> trials = extract_trials(back, all_trials());
    ASSERT_EQ(trials.size(), 288u) << eog_runs << " EOG runs";
    for (int r = 0; r < 6; ++r)
      for (int k = 0; k < 48; ++k) {
        const Trial& t = trials[r * 48 + k];
        EXPECT_EQ(t.label, label_of(r, k));
        EXPECT_EQ(t.rejected, rejected_of(r, k));
        EXPECT_EQ(t.run, eog_runs + r);  // runs are counted by their 32766, EOG runs included
      }
    // The decoding window of every trial lies inside the recording and holds its samples.
    const SampleMatrix w = trial_window(back, trials.back());
    EXPECT_EQ(w.rows(), 875);
    EXPECT_EQ(w.cols(), 22);
    EXPECT_EQ(w(0, 0), rec.samples(trials.back().start_sample + 625, 0));
  }
}

TEST(BnciMat, EvaluationSessionWithTrueLabels) {
  SessionSpec spec;
  spec.trial_runs = 2;
  spec.trials_per_run = 12;
  spec.session = 'E';
  std::vector<int> labels;
  const Recording rec = make_session(spec, &labels);
  ASSERT_EQ(labels.size(), 24u);

  // The label file round-trips (uint8 column as the published files).
  const std::string label_path = scratch("A09E_labels.mat");
  write_true_labels(labels, label_path);
  EXPECT_EQ(read_true_labels(label_path), labels);

  // Without labels the E session keeps its 783 cues (y = [] in every run).
  const std::string unlabelled = scratch("A09E_unlabelled.mat");
  write_bnci_mat(rec, unlabelled);
  const Recording u = read_bnci_mat(unlabelled);
  EXPECT_EQ(count_code(u, code::kCueUnknown), 24);
  TrialOptions with_file = all_trials();
  with_file.true_labels = read_true_labels(label_path);
  const std::vector<Trial> from_file = extract_trials(u, with_file);
  ASSERT_EQ(from_file.size(), 24u);
  for (std::size_t i = 0; i < 24; ++i) EXPECT_EQ(from_file[i].label, labels[i] - 1);

  // With the true labels the .mat holds y, as the BNCI export of the E sessions does.
  const std::string labelled = scratch("A09E.mat");
  write_bnci_mat(rec, labelled, labels);
  const Recording l = read_bnci_mat(labelled);
  EXPECT_EQ(count_code(l, code::kCueUnknown), 0);
  const std::vector<Trial> trials = extract_trials(l, all_trials());
  ASSERT_EQ(trials.size(), 24u);
  for (std::size_t i = 0; i < 24; ++i) EXPECT_EQ(trials[i].label, labels[i] - 1);

  // A label list of the wrong length is refused, naming the output file.
  try {
    write_bnci_mat(rec, scratch("bad.mat"), std::vector<int>(23, 1));
    FAIL() << "no error";
  } catch (const EegError& e) {
    EXPECT_NE(std::string(e.what()).find("bad.mat"), std::string::npos) << e.what();
  }
}

// ------------------------------------------------------------------ the published layout

// Builds `data` exactly as the BNCI files hold it, with matio directly (not our writer):
// trial/y/artifacts as double columns, empty [] for the EOG runs, fields in the published
// order. Uncompressed: matio 1.5.23 writes a compressed struct holding a cell of strings
// that it cannot read back past that cell (its reader is fine on compressed files written by
// others: see PublishedCompressedFileWrittenBySciPy).
struct RunSpec {
  std::int64_t rows = 0;
  std::vector<double> trial, y, artifacts;
  std::size_t columns = 25;
  bool with_fs = true;
};

matvar_t* dbl(const std::vector<double>& v, std::size_t rows, std::size_t cols) {
  std::size_t dims[2] = {rows, cols};
  if (v.empty()) dims[0] = dims[1] = 0;
  return Mat_VarCreate(nullptr, MAT_C_DOUBLE, MAT_T_DOUBLE, 2, dims,
                       v.empty() ? nullptr : const_cast<double*>(v.data()), 0);
}
matvar_t* chars(const char* s) {
  std::size_t dims[2] = {1, std::strlen(s)};
  return Mat_VarCreate(nullptr, MAT_C_CHAR, MAT_T_UINT8, 2, dims, const_cast<char*>(s), 0);
}

// X(i, c) = 1000 * run + i + c / 100 (uV).
double x_value(std::size_t run, std::int64_t i, std::size_t c) { return 1000.0 * run + i + c / 100.0; }

void write_published_layout(const std::string& path, const std::vector<RunSpec>& runs,
                            const char* var_name = "data") {
  std::size_t dims[2] = {1, runs.size()};
  matvar_t* cell = Mat_VarCreate(var_name, MAT_C_CELL, MAT_T_CELL, 2, dims, nullptr, 0);
  const char* fields[] = {"X", "trial", "y", "fs", "classes", "artifacts", "gender", "age"};
  for (std::size_t r = 0; r < runs.size(); ++r) {
    const RunSpec& spec = runs[r];
    std::size_t one[2] = {1, 1};
    matvar_t* s = Mat_VarCreateStruct(nullptr, 2, one, fields, 8);
    std::vector<double> x(spec.rows * spec.columns);  // (rows, columns) column-major
    for (std::size_t c = 0; c < spec.columns; ++c)
      for (std::int64_t i = 0; i < spec.rows; ++i) x[c * spec.rows + i] = x_value(r, i, c);
    Mat_VarSetStructFieldByName(s, "X", 0, dbl(x, spec.rows, spec.columns));
    Mat_VarSetStructFieldByName(s, "trial", 0, dbl(spec.trial, spec.trial.size(), 1));
    Mat_VarSetStructFieldByName(s, "y", 0, dbl(spec.y, spec.y.size(), 1));
    if (spec.with_fs) Mat_VarSetStructFieldByName(s, "fs", 0, dbl({250.0}, 1, 1));
    std::size_t cdims[2] = {1, 4};
    matvar_t* classes = Mat_VarCreate(nullptr, MAT_C_CELL, MAT_T_CELL, 2, cdims, nullptr, 0);
    const char* names[] = {"left hand", "right hand", "feet", "tongue"};
    for (int k = 0; k < 4; ++k) Mat_VarSetCell(classes, k, chars(names[k]));
    Mat_VarSetStructFieldByName(s, "classes", 0, classes);
    Mat_VarSetStructFieldByName(s, "artifacts", 0, dbl(spec.artifacts, spec.artifacts.size(), 1));
    Mat_VarSetStructFieldByName(s, "gender", 0, chars("m"));
    Mat_VarSetStructFieldByName(s, "age", 0, dbl({24.0}, 1, 1));
    Mat_VarSetCell(cell, static_cast<int>(r), s);
  }
  mat_t* mat = Mat_CreateVer(path.c_str(), nullptr, MAT_FT_MAT5);
  ASSERT_NE(mat, nullptr);
  ASSERT_EQ(Mat_VarWrite(mat, cell, MAT_COMPRESSION_NONE), 0);
  Mat_VarFree(cell);
  Mat_Close(mat);
}

// A04T-like: one EOG run, then two trial runs (the real one has six).
std::vector<RunSpec> published_runs() {
  RunSpec eog;
  eog.rows = 300;
  RunSpec a;
  a.rows = 3000;
  a.trial = {101, 1101, 2001};
  a.y = {4, 1, 3};
  a.artifacts = {0, 1, 0};
  RunSpec b;
  b.rows = 2500;
  b.trial = {1, 1000};
  b.y = {2, 2};
  b.artifacts = {0, 0};
  return {eog, a, b};
}

TEST(BnciMat, ReadsTheLayoutWrittenDirectlyWithMatio) {
  const std::string path = scratch("A04T.mat");
  write_published_layout(path, published_runs());
  const Recording rec = read_bnci_mat(path);
  EXPECT_EQ(rec.patient_id, "A04");
  ASSERT_EQ(rec.n_samples(), 300 + 3000 + 2500);
  ASSERT_EQ(rec.n_channels(), 25);
  // Column-major X of each run lands in the right row and column.
  EXPECT_FLOAT_EQ(rec.samples(0, 0), static_cast<float>(x_value(0, 0, 0)));
  EXPECT_FLOAT_EQ(rec.samples(299, 24), static_cast<float>(x_value(0, 299, 24)));
  EXPECT_FLOAT_EQ(rec.samples(300 + 17, 7), static_cast<float>(x_value(1, 17, 7)));
  EXPECT_FLOAT_EQ(rec.samples(3300 + 2499, 21), static_cast<float>(x_value(2, 2499, 21)));

  EXPECT_EQ(count_code(rec, code::kNewRun), 3);
  const std::vector<Trial> trials = extract_trials(rec, all_trials());
  ASSERT_EQ(trials.size(), 5u);
  const std::int64_t starts[] = {300 + 100, 300 + 1100, 300 + 2000, 3300 + 0, 3300 + 999};
  const int labels[] = {3, 0, 2, 1, 1};
  const bool rejected[] = {false, true, false, false, false};
  const int run[] = {1, 1, 1, 2, 2};
  for (int i = 0; i < 5; ++i) {
    EXPECT_EQ(trials[i].start_sample, starts[i]);
    EXPECT_EQ(trials[i].label, labels[i]);
    EXPECT_EQ(trials[i].rejected, rejected[i]);
    EXPECT_EQ(trials[i].run, run[i]);
  }
  // Without rejected trials: 4 left.
  EXPECT_EQ(extract_trials(rec).size(), 4u);

  // The same layout without y (an old E export): cues 783.
  std::vector<RunSpec> no_y = published_runs();
  for (RunSpec& r : no_y) r.y.clear();
  const std::string e_path = scratch("A04E.mat");
  write_published_layout(e_path, no_y);
  const Recording e = read_bnci_mat(e_path);
  EXPECT_EQ(count_code(e, code::kCueUnknown), 5);
  EXPECT_EQ(count_code(e, code::kTrialStart), 5);
}

// A compressed (v7-style) file in the BNCI layout written by other software than matio:
// scipy.io.savemat(..., do_compression=True), which, like MATLAB, deflates each variable
// whole. Made by:
//   cls = np.empty((1, 4), dtype=object); cls[0, :] = ['left hand', 'right hand', 'feet', 'tongue']
//   col = lambda v: np.array(v, float).reshape(-1, 1) if v else np.zeros((0, 0))
//   run = lambda rows, trial, y, art, r: {'X': np.array([[1000.0 * r + 30.0 * i + c
//       for c in range(25)] for i in range(rows)]), 'trial': col(trial), 'y': col(y),
//       'fs': np.array([[250.0]]), 'classes': cls, 'artifacts': col(art), 'gender': 'f',
//       'age': np.array([[31.0]])}
//   data = np.empty((1, 3), dtype=object)
//   data[0, 0] = run(20, [], [], [], 0)                     # an EOG run
//   data[0, 1] = run(60, [11, 31], [4, 1], [0, 1], 1)
//   data[0, 2] = run(50, [1, 40], [2, 3], [0, 0], 2)
//   savemat('tiny.mat', {'data': data}, do_compression=True)
const char* const kSciPyBnciHex =
    "4d41544c414220352e30204d41542d66696c6520506c6174666f726d3a20706f7369782c2043726561746564206f6e3a"
    "204d6f6e204465632031342031393a31363a303420323032360000000000000000000000000000000000000000000000"
    "000000000000000000000000000000000000000000000000000000000001494d0f000000d1150000789ceddd7168d409"
    "9fdff1dfe3a59247823748909c0419247841829dda9c1724f8fc6a539bda60a736b5a90d76d627ebe6b1a93775733667"
    "533b952041829ddad4a636b5d369cea65e9041820409324890204106091296b00c12242c611924489020dddd794dcff3"
    "9ee7ca75ff78aee10479194d663ff9be59363a89bb3308829664106cffceeaefbeff24287ffb2b1fbdfc1b3f5815f47c"
    "d6ffd9ceef7ebcb1eb8f5f7fdb2f79fd9ffc89c7a90a767839feddf7aea0f2adffd22f3eebfbe1477ff07f7eeefc9795"
    "1ffdbcefb32fbffcfcfb173fbbd4ff8bf39ffdbcffcbe08bcf2ff67c7ee9fb5ffdec8bcfbddef77b0abff9c77bb67fb2"
    "a7f6bbefbff5d19e9f7ef73df39bc127df8e86654f964d9df6f2d9b2f9737efe7cd9f0825fbf58b698f47a97ca66fabd"
    "fee5b289016f77a56c74d0db5ff5f6ff86a9b2857febd74b3f2bfb338f675fdebed0bea27d19fb12f645ed2bd957b02f"
    "675fdabea47d71fb62f645ec2bd9b76adf52655fc0907f8fffc85efb829fdb6d5fcabed0bee05f783feccbdb97b12f65"
    "5fc2bed0bea87d815d25162bfbaabdbd7d29fb42fbf2f645ed2bda97b12f615fc4be927d05fb72f6a5ed4bda17b72f66"
    "5fb55d1b5cadec8bf06f306ea77dc13fb5d7bee00bbbed4bd917b52ff8d2fb615fdebe8c7d29fb12f685f645ec0aec2a"
    "55f6d57a3bfb42fbf2f685f625ec8bda57b42f635fccbe887d25fb0af6e5ec4bdb97b42f6e5f9d7dd5766d54f6d5f198"
    "9df6055d5eb62f655f685ff0cfbc1ff685f645ed0b7edffb615fdebe8c7d29fb12f645ed8b54765d63bdd7b72f6f5f68"
    "5fdebe8c7d09fba2f615ed8bdb17b32f625fc9be827d39fbd2f625ed6bb4afcebeeacabe28ff26ffbebdf605093bed4b"
    "d917da17fc9eddf685f645ed0bfea5f7c3bebc7d19fb52f6c5ec8bda17a9ecdbe7f5ec0bedcbdb17b5af685fc6be847d"
    "51fb92f6c5ed8bd917b1af645fc1be9c7d69fb5aec6bb4afaeb2af816d76da17fc637bed0b7aecb62f655f685fcabe84"
    "7da17d51fb823ff07eda97b72f635f685fccbe6865df7e8f6f5fdebed0be847d51fb8af665ec4bd897b62f695fdcbe98"
    "7d11fb4af615eccbd9d76e5f8b7d8d957d8dfc5b3c65af7d29fb42fb825eef877d29fb32f6a5ec4bd817da17b52ff857"
    "de4ffbf2f6c5ed0bed8b55f61df0b8f685f6e5edcbd897b02f6a5fd1be8c7d39fbd2f625ed8bdb17b32f625fc9be827d"
    "5df6b5dbd752d9d7c4e376da179cb1d3be947da17d419f5fb72f6f5fc6be947d09fb42fba2f605ffdafb695fc2beb87d"
    "6165df418f675fdebed0bea27d19fb12f645ed2bda57b02f675fdabea47d71fb62f645ec2bd9d76b5f977ded957d31fe"
    "6dfe037bed0b3eb3dbbe947da17d818fab8af6e5edcbd897b22f615f685fd4bec0c75549fb12f6c52bfbfe9ac7b12fb4"
    "2f6f5fd4bea27d19fb12f645ec2bd957b02f675fdabea47d71fb62f645ec1bb0afd7beaecabe436cb7d3bee09fd86b5f"
    "f0b9ddf6a5ec8bda17f8b8aa685fdebe8c7d29fb12f685f645ed4bd997b42f51d9f7d7fdba7d79fb42fb12f645ed2bda"
    "97b12f665fc4be927d05fb72f6a5ed4bda17b72f66dfb07d03f6f556f635f3efb0d35efb52f685f605bff07ed817da17"
    "b52ff07155d1bebc7d19fb52f625ec0bed4bdb97b22f59d9f73b7edebed0bebc7d19fb12f645ed2bda17b72f665fc4be"
    "927d05fb72f6a5ed4bda17b76fccbe61fb062afb0ef3849df605dd76da97b22fb42ff8e776db17da17b52ff07155d1be"
    "bc7d19fb52f625eccbd897b62f55d9f7bb5eb62f6f5f685fd1be8c7d09fba2f625ed8bdb17b32f625fc9be827d39fbd2"
    "f625ed9bb46fccbee1cabe16fe5dfe437bed0bced96d5fcabed0be947d09fb42fba2f6053eae2ada97b72f635fcabe9c"
    "7d19fbd2d7c2ef7f5f1f0b7ef5efeb2bdf3efe7dfdf7df7eccdbb5fc196ff7e99f6bfcf4e3c7fbeee3b81ffeb93ff9b3"
    "ff1ca5eaa39ffffef5c38ffe7955bfe4f57ffad1eb47bcdcf7f9f9fe68ef67177bfe1c8fb3e393c7f9fee54bbff8a2f7"
    "e307faf46ebfec71aafec4e35405e73fffbcffd3bbfdb2b7dbfec93ffffb97fb7fefe217bffff98febf57fdbfb71afc8"
    "773f3a1ffcc8cec1cf7ee8dc7be82fd69f7f45feeaaf7e7f5a833ffde75fc5835e08ff5df88375e9b26956fffbb2296e"
    "3079abec2a13ffa1ec12e3a365e719fec7b2338cdd2e3bc9e87f2a3bc6c858d96106ffb9ec004becbd53b6c8aeff52b6"
    "c0f6f1b279b6fcd7b23936de2d9b61dd7f2b9b6655c67e0e7286eb8cfdf7b27d9ce40aa3d9b2dd1ce32223ffa36c0787"
    "39c760a26c2b0738cd129bfeb06c2f27d8ae6fbdaea3acd173889becd7758d3dba2eb353d705b6e93acb665da7d8a0eb"
    "386b751d61959e835c679fae2becd675911dbaceb155d76936e93ac17a5d47b95dbf63bccac77cc7433a5ee47dbee1be"
    "6cd9b3bcc357dca5e349dee0336ed3ef28aff011dff2a09e17788f717da3ba8e31a2e730033d075862afae4576e95a60"
    "bbae79b6e89a63a3ae19d6e99a66b59e296e30a9eb2a13ba2e31aeeb3c435d6718d37592515dc758ad5f1b539ce5069b"
    "754c728aab6cc8dac7712eb156c7384738cf2afd420e7286eb8ce9d9c74976e9dba0eb386b751d61959e835c679fae2b"
    "ecd675911dbaceb155d76936e93ac17a5d4759a3e71037d9afeb1a7b745d66a7ae0b6cd37596cdba4eb141d771eed0ef"
    "38aff109dff3b08e97f880df707fb6ec39dee557dcade329dee4736ed7ef18aff231dff1909e17799f097d1b75cdb04e"
    "d734abf54c7183495d5799d07589715de719ea3ac398ae938cea3ac6889ec30cf41c6089bdba16d9a56b81edbae6d9a2"
    "6b8e8dba6658a35f3b8798e7265b74ec678e6b6ccc96ed6186cbacd3b193692eb05abf36a638cb0d36eb99e454e5bfc7"
    "fa36e93ac17a5d4759a3e71037d9afeb1a7b745d66a7ae0b6cd37596cdba4eb141d771d6ea3ac22a3d07b9ce3e5d57d8"
    "adeb223b749d63abaed36cd275823bf53bc1eb7cca0f3ca2e3653ee4b73c902d7b9e597ecd3d3a9ee62dbee00efd8ef3"
    "1a9ff03d0feb79890f2abdf58de93ac9a8ae638ce839cc40cf0196d8ab6b915dba16d8ae6b9e2dbae6d8a86b8675baa6"
    "59ad678a1b4ceabaca84ae4b8ceb3acf50d719c6749d6444bf0e0e738e817ead1ce0344b6cca96ede5048bacd7b18ba3"
    "2cb046bf760e31cf4db6e8d9cf1c07f46dd6758a0dba8eb356d71156e939c875f6e9bac26e5d17d9a1eb1c5b759d6693"
    "ae13acd77594357a0e7193fdbaaeb147d76576eabac0365d67d9aceb1477e9789237f88cdbf43bca2b7cc4b73c982d7b"
    "81f7f89a7b753cc3db7cc99dfa9de0753ee5071ed1f3321f32a56f8bae3936ea9a619dae6956eb99e20693baae32a1eb"
    "12e3bace33d47586315d2719d5758c113d8719e839c0127b752db24bd702db75cdb345d71c6b758c7384f3acd22fe420"
    "67b8ce58b66c1f27b9c2a88edd1ce32223fa757098730c746cadfcfbca690eebdbaaeb349b749d60bdaea3acd173889b"
    "ecd7758d3dba2eb353d705b6e93acb665da7d8a0eb386b751d61959e835c679fae2becd675911dbaceb155d769eed6f1"
    "146ff239b7eb778c57f998ef78285bf622eff30df7e9789677f88abb743cc91b7cc66d3a1ee5153e625adf50d719c674"
    "9d6454d73146f41c66a0e7004becd5b5c82e5d0b6cd735cf165d736cd435c33a5dd3acd633c50d26755d6542d725c675"
    "9d67a8eb0ceb74ec649a0bacd6af8d29ce7283cd597b38c55536e898e0389758ab639c239c67958e210739c3317ddb74"
    "9d65b3ae536cd0759cb5ba8eb04acf41aeb34fd71576ebbac80e5de7d8aaeb349b749d60bdaea3acd173889becd7758d"
    "3dba2eb353d705b6e93acb3d3a9ee62dbee00efd8ef31a9ff03d0f67cb5ee2037ec3fd3a9ee35d7ec5dd3a9ee24d3ee7"
    "761d8ff12a1f33a36fbbae79b6e89a63a3ae19d6e99a66b59e296e30a9eb2a13ba2e31aeeb3c435d6718d37592515dc7"
    "18d17398819e032cb157d722bb742db05dd73ceb75ece2280bacd1af9d43cc73932dd9b2fdcc718d8d3af630c365d6e9"
    "d8c9341758ad635be5e329ce56fe1c4bdf0e5de7d8aaeb349b749d60bdaea3acd173889becd7758d3dba2eb353d705b6"
    "e93acb665da7d8a0eb386b751d61959e835c679fae2becd675911dbace71af8e67789b2fb953bf13bccea7fcc023d9b2"
    "97f990dff2808ee799e5d7dca3e369dee20beed0f138aff149e5f749fac6759d67a8eb0c63ba4e32aaeb18237a0e33d0"
    "738025f6ea5a6497ae05b6eb9a678bae3936ea9a619dae6956eb99e20693baae32a1eb12e3bace33aa6337c7b8c8887e"
    "1d1ce61c836cd9560e709a2536e9d8cb091659af63174759604de579220e315ff9efb0be9dba2eb04dd75936eb3ac506"
    "5dc759abeb08abf41ce43afb745d61b7ae8becd0758eadba4eb349d709d6eb3aca1a3d87b8c97e5dd7d8a3eb323b755d"
    "e03e1dcff20e5f71978e277983cfb82d5bf628aff011dff2a08e17788fafb957c733bccd97dca9e3095ee7d34a677dbb"
    "742db05dd73c5b74cdb151d70ceb744db35acf143798d47595095d9718d7759ea1ae338ce93ac9a8ae638ce839cc40cf"
    "0196d8ab6b915dba16d8a06382e35c62ad8e718e709e5559fb39c819ae33a6631f27b9c2a88edd1ce322233a76547ebf"
    "cb39ceebdbadeb223b749d63abaed36cd27582f5ba8eb246cf216eb25fd735f6e8bacc4e5d17d8a6eb2c9b759d6283ae"
    "e3acd57584557a0e729d7dbaaeb05bd745eed7f11ceff22beed6f1146ff239b767cb1ee3553ee63b1ed2f122eff30df7"
    "e9789677f88abb743cc91b7cc682be095d9718d7759ea1ae338ce93ac9a8ae638ce839cc40cf0196d8ab6b915dba16d8"
    "ae6b9e2dbae6d8a86b8675baa659ad678a1b4ceabaca84ae4b6cd4b187192eb34ec74ea6b9c0ea6cd936a638cb0d36eb"
    "98e41457d9a06382e35c626de5797c8e54febde592be3dba2eb353d705b6e93acb665da7d8a0eb386b751d61959e835c"
    "679fae2becd675911dbaceb155d76936e93ac17a5d4759a3e71037d9afeb1a7b745de6011dcf33cbafb947c7d3bcc517"
    "dc912d7b9cd7f884ef7958c74b7cc06fb85fc773bccbafb85bc753bcc9e72ceadbab6b915dba16d8ae6b9e2dbae6d8a8"
    "6b8675baa659ad678a1b4ceabaca84ae4b8ceb3acf50d719c6749d6454d73146f41c66a0e7004becd5b5c8261d7b39c1"
    "22eb75ece2280bacc9966de710f3dc648b8efdcc718d8d3af630c365d6e9d859f9f3482e7055df3e5d57d8adeb223b74"
    "9d63abaed36cd27582f5ba8eb246cf216eb25fd735f6e8bacc4e5d17d8a6eb2c9b759d6283aee3acd57584557a0e729d"
    "7dbaaef0a08e17788fafb957c733bccd97dc992d7b82d7f9941f7844c7cb7cc86f7940c7f3ccf26beed1f1346ff1054b"
    "fa26755d6542d725c6759d67a8eb0c63ba4e32aaeb18237a0e33d0738025f6ea5a6497ae05b6eb9a678bae3936ea9a61"
    "9dae6956eb99e20693baae32a6631f27b9c2a88edd1ce32223d9b21d1ce61c03fd5a39c06996d8a4632f2758647de5f3"
    "ac385af9b88a1bfaf6ebbac61e5d97d9a9eb02db749d65b3ae536cd0759cb5ba8eb04acf41aeb34fd71576ebbac80e5d"
    "e7d8aaeb349b749d60bdaea3acd173889becd7758d8774bcc8fb7cc37d3a9ee51dbee2ae6cd993bcc167dca6df515ee1"
    "23bee5411d2ff01e5f73af8e67789b2f19e839c0127b752db24bd702db75cdb345d71c1b75cdb04ed734abf54c718349"
    "5d5799d07589715de719ea3ac398ae938cea3ac6889ec30cf41c6089cd3a2639c55536e898e03897589bb597239c6795"
    "7e210739c375c674ece3245718d5b1bbf27c1117ff30fcf4eb223efdbcf8ef3f6fffd3cff38f04956fbe6ed6e7fbffbf"
    "3f4ee5ebfb4b3ffbcbaf2ff9f57d7dc9c7fbff7cfd2adfcafd7e5d5f6f3276e02fd6d79b84bffdabdf9f43c19ffe7a93"
    "c86f7b61ab3e4fbdced8bdb27d9ce40aa3ffb36c37c7b8c8c864d90e0e738ec1ff2adbca014eb3c4a6fb657b39c122eb"
    "ffa8ec567d5ef91d0fb9fb45dee71bee73f7b3bcc357dce5ee277983cfb8cdbd8ff20a1ff12d0fbafb05dee36beed563"
    "ab3e0fbcc166774f728aab6c70f704c7b9c45a778f7384f3ac72ef90839ce13a63eedec749ae30aac7567ddef63d0fbb"
    "fb253ee037dcefeee778975f71b7bb9fe24d3ee776f73ec6ab7ccc773ce4ee17799f6fb84f8fadfa3ceb265bdcbd9f39"
    "aeb1d1dd7b98e132ebdcbd93692eb0dabddb98e22c37d8ecee494e71950d7a6cd5e7453ff088bb5fe6437ecb03ee7e9e"
    "597ecd3dee7e9ab7f8823bdcfb38aff109dff3b0bb5fe2037ec3fd7a6cd5e73103f76ee500a7596293bbf7728245d6bb"
    "7b174759608d7bb77388796eb2c5ddfb99e31a1bf5d8aacf3b6e73efa3bcc2477ccb83ee7e81f7f89a7bddfd0c6ff325"
    "77baf7095ee7537ee01177bfcc87fc9607f4d8aacf1356b977c841ce709d3177efe324571875f76e8e719111f7eee030"
    "e718b8772b0738cd129bf4d8aacfeb6d77ef63bccac77cc743ee7e91f7f986fbdcfd2ceff01577b9fb49dee0336e73ef"
    "a3bcc2477ccb837a6cd5e7e1aaddbb8d29ce7283cdee9ee41457d9e0ee098e7389b5ee1ee708e759e5de210739c375c6"
    "f4d8aacf9bed70efe3bcc6277ccfc3ee7e890ff80df7bbfb39dee557dcedeea77893cfb9ddbd8ff12a1ff31d0fe9b155"
    "9fe7aa71ef760e31cf4db6b87b3f735c63a3bbf730c365d6b97b27d35c60b57bb731c5596eb0598fadfabcd44ef73ec1"
    "eb7cca0f3ce2ee97f990dff280bb9f67965f738fbb9fe62dbee00ef73ece6b7cc2f73cacc7167c1ee90723eeddc161ce"
    "3170ef560e709a2536b97b2f275864bdbb77719405d6b8773b8798e7265bf418d4619d87ddfd121ff01bee77f773bccb"
    "afb83b5bf6146ff239b7bbf7315ee563bee32177bfc8fb7cc37dee7e9677f88abbdcfd246ff019b7b9f7515ee123bee5"
    "4177bfc07b7ccdbdee7e86b7f9923bddfb04aff3293ff0881e291d36d8e2eefdcc718d8deedec30c9759972ddbc93417"
    "58edde6d4c71961b6c76f724a7b8ca06774f70bcf2f989ac75f7384738cf2af70e39c819ae33e6ee7d9ce40aa3eedecd"
    "312e32e2de1d1ce61c031d5a39a4c3268fb8fb653ee4b73ce0eee799e5d7dc932d7b9ab7f8823bdcfb38aff109dff3b0"
    "bb5fe2037ec3fdee7e8e77f91577bbfb29dee4736e77ef63bccac77cc743ee7e91f7f986fbdcfd2ceff01577b9fb49de"
    "e0336ed3e128877508dcbb95039c66894deedecb0916599f2ddbc5511658e3deed1c629e9b6c71f77ee6b8c64677ef61"
    "86cbac73f74ea6b9c06af76e638ab3dc60b3bb2739c55536b87b82e35c62adbbc739c27956e91072448f6dee7d9457f8"
    "886f79d0dd2ff01e5f736fb6ec19dee64bee74ef13bccea7fcc023ee7e990ff92d0fb8fb7966f935f7b8fb69dee20bee"
    "70efe3bcc6277ccfc3ee7e890ff80df7bbfb39dee557dcedeea77893cfb95d8763dc6a7f3f6191f5eedec5511658e3de"
    "ed1c629e9b6c71f77ee6b8c64677ef6186cbac73f74ea6b9c0eacaf3e6dc6a7f9fe06bee75f733bccd97dce9de27789d"
    "4ff98147dcfd321ff25b1e70f7f3ccf26bee71f7d3bcc517dca1c3716eb5bfff6f855177efe618171971ef0e0e738e81"
    "7bb77280d32cb1c9dd7b39c122ebddbd8ba32cb0a6f2790cdc6a7f5fdf1bee73f7b3bcc357dce5ee277983cfb8cdbd8f"
    "f20a1ff12d0fbafb05dee36bee75f733bccd97dca9c3096eb5bf5f6f950dee9ee0389758ebee718e709e55ee1d729033"
    "5c67ccddfb38c91546ddbd9b635c64a4f279257ff4233fafb4f2ff056bfb918f1394f704d5e15f7e7eeaffcf9f9ffaeb"
    "fbfbd0ff3733f53563";

TEST(BnciMat, PublishedCompressedFileWrittenBySciPy) {
  const std::string hex = kSciPyBnciHex;
  std::string bytes;
  for (std::size_t i = 0; i + 1 < hex.size(); i += 2)
    bytes.push_back(static_cast<char>(std::stoi(hex.substr(i, 2), nullptr, 16)));
  const std::string path = scratch("A05T.mat");
  std::ofstream(path, std::ios::binary).write(bytes.data(), static_cast<std::streamsize>(bytes.size()));

  const Recording rec = read_bnci_mat(path);
  ASSERT_EQ(rec.n_samples(), 20 + 60 + 50);
  ASSERT_EQ(rec.n_channels(), 25);
  for (std::int64_t i : {0, 19}) EXPECT_EQ(rec.samples(i, 3), 30.0f * i + 3);
  for (std::int64_t i : {0, 59}) EXPECT_EQ(rec.samples(20 + i, 24), 1000.0f + 30.0f * i + 24);
  EXPECT_EQ(rec.samples(80 + 49, 0), 2000.0f + 30.0f * 49);
  EXPECT_EQ(count_code(rec, code::kNewRun), 3);
  const std::vector<Trial> trials = extract_trials(rec, all_trials());
  ASSERT_EQ(trials.size(), 4u);
  const std::int64_t starts[] = {20 + 10, 20 + 30, 80 + 0, 80 + 39};
  const int labels[] = {3, 0, 1, 2};
  for (int i = 0; i < 4; ++i) {
    EXPECT_EQ(trials[i].start_sample, starts[i]);
    EXPECT_EQ(trials[i].label, labels[i]);
    EXPECT_EQ(trials[i].rejected, i == 1);
  }
  // (Cutting only the final checksum bytes goes unnoticed: matio does not check it, and all
  // data are there.)
  // Truncated anywhere inside the deflated stream: an error, never a crash.
  for (std::size_t keep : {bytes.size() * 3 / 4, bytes.size() / 2, std::size_t{200}, std::size_t{130}}) {
    const std::string cut = scratch("A05T_cut.mat");
    std::ofstream(cut, std::ios::binary).write(bytes.data(), static_cast<std::streamsize>(keep));
    expect_error([&] { read_bnci_mat(cut); }, {cut});
  }
}

TEST(BnciMat, ReadsAPublishedStyleLabelFileOfDoubles) {
  const std::string path = scratch("A01E_true.mat");
  std::vector<double> values = {1, 2, 3, 4, 4, 3};
  std::size_t dims[2] = {values.size(), 1};
  matvar_t* v = Mat_VarCreate("classlabel", MAT_C_DOUBLE, MAT_T_DOUBLE, 2, dims, values.data(), 0);
  mat_t* mat = Mat_CreateVer(path.c_str(), nullptr, MAT_FT_MAT5);
  ASSERT_NE(mat, nullptr);
  ASSERT_EQ(Mat_VarWrite(mat, v, MAT_COMPRESSION_ZLIB), 0);
  Mat_VarFree(v);
  Mat_Close(mat);
  EXPECT_EQ(read_true_labels(path), (std::vector<int>{1, 2, 3, 4, 4, 3}));
}

// ------------------------------------------------------------------ malformed files

TEST(BnciMat, MalformedFilesNameTheFileAndTheField) {
  const std::string missing = scratch("does_not_exist.mat");
  expect_error([&] { read_bnci_mat(missing); }, {missing});
  expect_error([&] { read_true_labels(missing); }, {missing});

  const std::string text = scratch("text.mat");
  std::ofstream(text) << "this is not a MAT file at all\n";
  expect_error([&] { read_bnci_mat(text); }, {text});

  const std::string empty = scratch("empty.mat");
  std::ofstream(empty).close();
  expect_error([&] { read_bnci_mat(empty); }, {empty});

  const std::string other = scratch("other_var.mat");
  write_published_layout(other, published_runs(), "runs");
  expect_error([&] { read_bnci_mat(other); }, {other, "data"});
  expect_error([&] { read_true_labels(other); }, {other, "classlabel"});

  // `data` of the wrong class.
  const std::string not_cell = scratch("not_cell.mat");
  write_true_labels({1, 2}, not_cell);  // classlabel only
  expect_error([&] { read_bnci_mat(not_cell); }, {not_cell, "data"});
  {
    std::vector<double> values = {1, 2};
    std::size_t dims[2] = {1, 2};
    matvar_t* v = Mat_VarCreate("data", MAT_C_DOUBLE, MAT_T_DOUBLE, 2, dims, values.data(), 0);
    mat_t* mat = Mat_CreateVer(not_cell.c_str(), nullptr, MAT_FT_MAT5);
    Mat_VarWrite(mat, v, MAT_COMPRESSION_NONE);
    Mat_VarFree(v);
    Mat_Close(mat);
    expect_error([&] { read_bnci_mat(not_cell); }, {not_cell, "data", "cell"});
  }

  auto broken = [&](const std::string& name, auto mutate, const std::vector<std::string>& needles) {
    std::vector<RunSpec> runs = published_runs();
    mutate(runs);
    const std::string path = scratch(name);
    write_published_layout(path, runs);
    std::vector<std::string> all = needles;
    all.push_back(path);
    expect_error([&] { read_bnci_mat(path); }, all);
  };
  broken("narrow.mat", [](auto& r) { r[1].columns = 22; }, {"data{2}.X", "25"});
  broken("past_end.mat", [](auto& r) { r[2].trial[1] = 2501; }, {"data{3}.trial(2)", "2501"});
  broken("zero_trial.mat", [](auto& r) { r[2].trial[0] = 0; }, {"data{3}.trial(1)"});
  broken("fraction.mat", [](auto& r) { r[1].trial[0] = 10.5; }, {"data{2}.trial(1)", "integer"});
  broken("y_length.mat", [](auto& r) { r[1].y.pop_back(); }, {"data{2}.y"});
  broken("y_value.mat", [](auto& r) { r[2].y[0] = 5; }, {"data{3}.y(1)"});
  broken("artifacts.mat", [](auto& r) { r[1].artifacts = {0}; }, {"data{2}.artifacts"});
  broken("no_fs.mat", [](auto& r) { r[0].with_fs = false; }, {"data{1}.fs"});

  // Truncated files (compressed and not): an error naming the file, never a crash.
  const std::string good = scratch("good_uncompressed.mat");
  SessionSpec spec;
  spec.eog_runs = 1;
  spec.trial_runs = 1;
  spec.trials_per_run = 4;
  write_bnci_mat(make_session(spec), good);
  const std::string compressed = scratch("good_compressed.mat");
  write_published_layout(compressed, published_runs());
  for (const std::string& source : {good, compressed}) {
    const auto size = fs::file_size(source);
    for (double fraction : {0.9, 0.5, 0.1, 0.01}) {
      const std::string cut = scratch("truncated.mat");
      fs::copy_file(source, cut, fs::copy_options::overwrite_existing);
      fs::resize_file(cut, static_cast<std::uintmax_t>(size * fraction));
      expect_error([&] { read_bnci_mat(cut); }, {cut});
    }
  }
}

// matio trusts an array's dimensions over its data element: a label file whose dimensions
// said 289 (or 16 million) labels for 288 bytes of data was read past its data, the tail of
// the buffer uninitialised (and 16 million labels copied twice more, 270 MB for a 500-byte
// file). The file is walked before matio reads it, and such a file named with the byte.
TEST(BnciMat, DimensionsBeyondTheDataAreRejected) {
  std::vector<int> labels(288);
  for (std::size_t i = 0; i < labels.size(); ++i) labels[i] = 1 + static_cast<int>(i % 4);
  const std::string good = scratch("labels_288.mat");
  write_true_labels(labels, good);
  std::ifstream in(good, std::ios::binary);
  std::string bytes((std::istreambuf_iterator<char>(in)), {});
  // 128-byte header, the array's tag (8), its flags (16), the dimensions' tag (8): rows at 160.
  std::uint32_t rows = 0;
  std::memcpy(&rows, bytes.data() + 160, 4);
  ASSERT_EQ(rows, 288u);
  for (std::uint32_t declared : {289u, 16777216u}) {
    const std::string path = scratch("labels_" + std::to_string(declared) + ".mat");
    std::string b = bytes;
    std::memcpy(b.data() + 160, &declared, 4);
    std::ofstream(path, std::ios::binary) << b;
    expect_error([&] { read_true_labels(path); },
                 {path, "corrupt MAT file", "declares " + std::to_string(declared) + " elements", "288 bytes"});
  }
  // A `data` cell declaring 2^31 runs (matio allocated the table before reading one).
  SessionSpec spec;
  spec.eog_runs = 1;
  spec.trial_runs = 1;
  spec.trials_per_run = 2;
  const std::string session = scratch("cells.mat");
  write_bnci_mat(make_session(spec), session);
  std::ifstream sin(session, std::ios::binary);
  std::string s((std::istreambuf_iterator<char>(sin)), {});
  std::uint32_t runs = 0;
  std::memcpy(&runs, s.data() + 164, 4);  // `data` is 1 x R
  ASSERT_EQ(runs, 2u);
  const std::uint32_t huge = 0x80000000u;
  std::memcpy(s.data() + 164, &huge, 4);
  std::ofstream(session, std::ios::binary | std::ios::trunc) << s;
  expect_error([&] { read_bnci_mat(session); }, {session, "declares 2147483648 cells"});
}

TEST(BnciMat, BadLabelFilesAndBadInputsToTheWriters) {
  const std::string path = scratch("labels_bad.mat");
  write_true_labels({1, 2, 3}, path);
  {
    std::vector<double> values = {1, 0, 3};
    std::size_t dims[2] = {3, 1};
    matvar_t* v = Mat_VarCreate("classlabel", MAT_C_DOUBLE, MAT_T_DOUBLE, 2, dims, values.data(), 0);
    mat_t* mat = Mat_CreateVer(path.c_str(), nullptr, MAT_FT_MAT5);
    Mat_VarWrite(mat, v, MAT_COMPRESSION_NONE);
    Mat_VarFree(v);
    Mat_Close(mat);
  }
  expect_error([&] { read_true_labels(path); }, {path, "classlabel(2)"});
  expect_error([&] { write_true_labels({1, 5}, scratch("w.mat")); }, {"w.mat", "5"});

  Recording three;
  three.source = "three.gdf";
  three.sample_rate = 250;
  three.channels = {{"C3"}, {"Cz"}, {"C4"}};
  three.samples = SampleMatrix::Zero(100, 3);
  expect_error([&] { write_bnci_mat(three, scratch("three.mat")); }, {"three.mat", "25"});
}

}  // namespace
