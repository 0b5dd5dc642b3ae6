// A seeded, physiologically grounded look-alike of BCI IV 2a (see docs/synthetic_subjects.md):
// 22 EEG + 3 EOG channels at 250 Hz, EOG calibration runs, 6 runs x 48 trials, the event
// table of the real files, ERD/ERS of the four motor-imagery classes, blinks and other
// artefacts, a few rejected trials.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "bla_drone/eeg/recording.h"

namespace bla::eeg {

// Per-subject physiology, drawn from the seed and the subject number.
struct SyntheticSubject {
  int subject = 1;           // 1..9
  double erd_depth = 0.3;    // fraction of band amplitude removed at the active area
  double erd_probability = 0.9;  // chance that a trial shows its pattern at all
  double mu_peak_hz = 11.7;
  double beta_peak_hz = 22.0;
  double background_rms_uv = 15.0;
  double spectral_exponent = 1.7;  // 1/f^b of the background
  double blink_rate_per_min = 10.0;
  double session_gain_shift = 0.1;   // relative gain change T -> E
  double pattern_shift = 0.1;        // relative change of source mixing T -> E
  double mu_rms_uv = 5.0;            // mu rhythm at the hand areas (rest, peak electrode)
  double beta_rms_uv = 2.0;          // beta rhythm at the hand areas
  double alpha_rms_uv = 6.0;         // posterior alpha (eyes open), a class-free distractor
  double heart_rate_bpm = 70.0;      // ECG leaking in through the mastoid reference
};

struct SyntheticOptions {
  std::uint64_t seed = 2025;
  int n_eog_runs = 3;          // 3 as in most real sessions, 1 as in A04T
  double rejected_fraction = 0.04;
  // A shorter session, for tests that need a real-looking recording but not 40 minutes of
  // one: the first trial_runs motor-imagery runs, of trials_per_run trials each (a multiple
  // of 4, the classes balanced in each run). With fewer trials per run the labels are
  // shuffled differently, so it is not a prefix of the full session.
  int trial_runs = 6;          // 1..6
  int trials_per_run = 48;     // 4..48, a multiple of 4
};

// The per-subject parameters for `subject` (1..9) under `seed`.
SyntheticSubject synthetic_subject(int subject, std::uint64_t seed = 2025);

// One session, 'T' (cues 769..772) or 'E' (cues 783; the labels in `true_labels`, 1..4).
// Deterministic in (subject, session, options).
Recording synthesize_session(int subject, char session, const SyntheticOptions& options = {},
                             std::vector<int>* true_labels = nullptr);

struct SynthWriteResult {
  std::vector<std::string> files;  // every file written
};

// Which files write_synthetic_dataset makes. The BNCI .mat files are uncompressed (about
// 120 MB a session against 30 MB of GDF), so callers that only replay can skip them.
struct SynthFormats {
  bool gdf = true;
  bool mat = true;
};

// Writes, for each subject, A0<s>T.gdf, A0<s>E.gdf, true_labels/A0<s>E.mat (classlabel) and
// the BNCI layout A0<s>T.mat, A0<s>E.mat into `out_dir` (created if missing). A04T gets a
// single EOG run, as the real file. `progress` is called after each file.
SynthWriteResult write_synthetic_dataset(const std::string& out_dir, const std::vector<int>& subjects,
                                         std::uint64_t seed,
                                         void (*progress)(const std::string& file) = nullptr,
                                         SynthFormats formats = {});

}  // namespace bla::eeg
