// Labelled decoding windows of one BCI IV 2a-style session, found by the competition's file
// names: A0<s>T / A0<s>E as .gdf (or BNCI .mat) in a folder, the E session's labels in
// true_labels/A0<s>E.mat. Used by the baseline, the trainers and the evaluation.
#pragma once

#include <string>
#include <vector>

#include "bla_drone/eeg/recording.h"

namespace bla::eeg {

struct SessionWindows {
  int subject = 0;
  char session = 'T';
  std::string path;                     // the recording read
  std::vector<SampleMatrix> windows;    // each (875, 22): 2.5-6.0 s after trial start, EEG only
  std::vector<int> labels;              // class 0..3
  std::vector<int> trial_index;         // Trial::index_in_session of each window
  std::vector<std::int64_t> window_end_sample;  // the window's last sample in the recording
};

// Non-rejected, labelled trials. Throws EegError naming the folder when no file is found,
// and the file when it has no labelled trial (e.g. an E session without its label file).
// context_seconds > 0 widens every window by that much on both sides (2.5 - c .. 6.0 + c s:
// room for training crops); a trial whose widened window leaves the recording keeps the
// standard one at the centre, padded by repeating its edge samples.
SessionWindows load_session_windows(const std::string& dir, int subject, char session,
                                    double context_seconds = 0);

// Where a subject's sessions are: the competition's folder layout, or explicit files (a
// calibration recording of eeg_recorder, any GDF/EDF/BDF/.mat with BCI IV 2a events:
// 768 trial starts and 769..772 cues, or 783 with a true_labels/<stem>.mat beside the file).
struct SessionFiles {
  std::string dir;         // A0<s>T / A0<s>E (.gdf or .mat) and true_labels/ in it
  std::string train_file;  // the T session; when set, dir is not searched
  std::string test_file;   // the E session; with train_file and no test_file there is none
  // The file of `session` ('T' or 'E') of `subject`, "" when there is none. Throws EegError
  // naming the folder when dir holds neither A0<s><session>.gdf nor .mat.
  std::string path(int subject, char session) const;
};

// The windows of the file files.path(subject, session); an E session's true labels come from
// true_labels/<stem>.mat beside that file when it exists. Throws EegError when there is none.
SessionWindows load_session_windows(const SessionFiles& files, int subject, char session,
                                    double context_seconds = 0);

// The same from a recording in memory (a synthetic session), with `true_labels` (1..4 per
// trial) for a session whose cues are unknown. `where` names it in errors.
SessionWindows session_windows(const Recording& rec, int subject, char session, const std::vector<int>& true_labels,
                               const std::string& where, double context_seconds = 0);

}  // namespace bla::eeg
