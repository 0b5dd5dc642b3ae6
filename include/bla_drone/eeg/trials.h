// Trials of a BCI IV 2a-style session and the decoding windows cut from them.
#pragma once

#include <cstdint>
#include <vector>

#include "bla_drone/eeg/recording.h"

namespace bla::eeg {

struct Trial {
  std::int64_t start_sample = 0;  // sample of the 768 event
  int label = -1;                 // class index 0..3, -1 unknown (783 and no true label)
  bool rejected = false;          // a 1023 event at the same trial start
  int run = -1;                   // 0-based index of the run (32766 events) it lies in
  int index_in_session = 0;       // 0-based order among all trials, rejected included
};

struct TrialOptions {
  bool include_rejected = false;
  // Labels for sessions whose cues are 783 (index 0..3 or 1..4, one per trial in order,
  // as read from the true-label file). Empty = labels from the cue codes.
  std::vector<int> true_labels;
};

// Trials from the event table (768 starts, 769..772/783 cues, 1023 rejections, 32766 runs).
// Throws EegError when true_labels is given and its length differs from the trial count.
std::vector<Trial> extract_trials(const Recording& rec, const TrialOptions& options = {});

// The EEG channels (kind Eeg) of the window [start + offset, start + offset + length) of a
// trial: (length * rate, n_eeg). Throws EegError if the window leaves the recording.
SampleMatrix trial_window(const Recording& rec, const Trial& trial, double offset_seconds = 2.5,
                          double length_seconds = 3.5);

// The stretch of `rec` holding `count` consecutive trials from the 0-based trial `first`
// (rejected trials included, in the order of their 768 events): from `lead_seconds` before the
// first one's 768 (the run marker 32766 of a run starting there included, never before the
// recording's start) to the next trial's 768, or the recording's end after the last. The
// events inside it move with the samples; header and channels are kept. A short calibration
// session, or a quick try of a long one. An evaluation session's labels (783 cues) stay in its
// label file: rows first .. first + count - 1 are this stretch's. Throws EegError naming the
// recording when it has fewer than first + count trials or count < 1.
Recording excerpt_trials(const Recording& rec, int first, int count, double lead_seconds = 1.0);

// Indices of the channels of kind Eeg, in order.
std::vector<int> eeg_channel_indices(const Recording& rec);

}  // namespace bla::eeg
