// Decoding windows cut from a live EEG stream: the core of the `eeg_encoder` node, with no ROS
// in it. A WindowStream is fed chunks of consecutive samples (any channel order and chunk
// size) and the events of the stream, keeps the last seconds in a ring buffer in the
// BCI IV 2a channel order, and hands out windows of 875 samples x 22 channels:
//
//   mode Cue      samples 2.5 .. 6.0 s after each trial start (768), the decoding window of
//                 trial_window() in trials.h, with the trial's cue as its true class
//                 (769-772 -> 0..3, 783 or none -> -1); rejected trials (1023) only when
//                 asked for;
//   mode Sliding  the last 3.5 s every `hop` seconds, on a grid that starts with the first
//                 sample received (the first window ends at first + 874), so the positions do
//                 not depend on how the stream is cut into chunks.
//
// A window is never handed out when it holds a gap (samples that never arrived), a NaN or
// infinite value, or a flat channel (max - min within `flat_tolerance` for at least
// `flat_seconds`): it is reported as skipped, with a reason, instead, so that a dropout or a
// dead electrode never reaches the model.
//
// Sample indices are those of the chunks (EegChunk.first_sample) and events (EegEvent.sample):
// the same counter. A chunk that starts before the end of the previous one (a replay looping
// or a bag restarting) or far after it starts the stream afresh.
#pragma once

#include <cstdint>
#include <deque>
#include <stdexcept>
#include <string>
#include <vector>

#include "bla_drone/common/error.h"
#include "bla_drone/eeg/recording.h"

namespace bla::eeg {

// Bad stream input: wrong channel set, wrong rate, malformed chunk, bad option. what() is one
// line naming the value at fault.
class WindowStreamError : public bla::Error {
 public:
  using bla::Error::Error;
};

// The largest sample index a chunk or event may carry (2^62: 584 years at 250 kHz), so that
// index arithmetic never overflows; larger ones are errors.
constexpr std::int64_t kMaxSampleIndex = std::int64_t{1} << 62;

enum class WindowKind { Cue, Sliding };
const char* to_string(WindowKind kind);  // "cue" / "sliding"
// "cue" / "sliding" (any case); throws WindowStreamError otherwise.
WindowKind parse_window_kind(const std::string& text);

struct WindowStreamOptions {
  WindowKind mode = WindowKind::Cue;
  double hop_seconds = 0.5;       // Sliding: seconds between window ends
  bool include_rejected = false;  // Cue: also trials marked 1023
  double flat_seconds = 1.0;      // a channel this long within flat_tolerance is flat
  double flat_tolerance = 1e-3;   // uV, max - min of a flat stretch
  double buffer_seconds = 12.0;   // history kept; must hold the window (3.5 s) at least
  double sample_rate = 250.0;     // the rate chunks must have (the encoder's input rate)
};

struct StreamWindow {
  SampleMatrix window;                 // (875, 22), BCI IV 2a channel order, microvolts
  std::int64_t window_end_sample = 0;  // index of the window's last sample
  std::int64_t end_stamp_ns = 0;       // acquisition time of that sample (from the chunk stamps)
  std::int64_t trial_start = -1;       // sample of the trial's 768 (Cue; Sliding: the trial
                                       // whose imagery holds the last sample, or -1)
  int true_class = -1;                 // 0..3, -1 unknown
  WindowKind kind = WindowKind::Cue;
};

struct SkippedWindow {
  std::int64_t window_end_sample = 0;
  WindowKind kind = WindowKind::Cue;
  std::string reason;  // "gap of 12 samples (1200..1211)", "NaN/Inf in C3, Cz (...)", ...
};

struct WindowStreamStats {
  std::int64_t chunks = 0;
  std::int64_t samples = 0;
  std::int64_t windows = 0;          // handed out
  std::int64_t skipped = 0;          // reported in SkippedWindow
  std::int64_t rejected = 0;         // Cue trials left out because of their 1023 mark
  std::int64_t restarts = 0;         // the stream began again (backwards or a jump forward)
  std::int64_t missing_samples = 0;  // gaps between chunks
};

class WindowStream {
 public:
  // Throws WindowStreamError for a bad option (hop <= 0, rate <= 0, buffer < window, ...).
  explicit WindowStream(WindowStreamOptions options = {});

  // Adds a chunk: `samples` (n_samples, labels.size()) row-major, microvolts; `stamp_ns` the
  // acquisition time of its first sample (any clock, returned in end_stamp_ns). The samples
  // inside a chunk are stamped at the pace the chunk stamps advance (a replay at 10x speed
  // stamps 0.4 ms apart), at the nominal rate for the first chunk and after a jump. Throws
  // WindowStreamError, leaving the stream as it was, when the columns and labels disagree,
  // the rate is not the expected one, a BCI IV 2a EEG channel is missing or first_sample is
  // negative or beyond kMaxSampleIndex (all named). Channels beyond the 22 (EOG, ...) are
  // ignored.
  void add_chunk(std::int64_t first_sample, const SampleMatrix& samples,
                 const std::vector<std::string>& labels, double sample_rate, std::int64_t stamp_ns = 0);
  // Adds an event (GDF code at a sample). Trial starts, cues and rejections are used, the
  // rest ignored; returns whether it was used (a cue with no trial start before it is not).
  // Events may come before or after the chunk holding their sample, but not more than
  // buffer_seconds ahead of the samples received: such an event, or one at a negative
  // sample or beyond kMaxSampleIndex, throws WindowStreamError and changes nothing (a
  // trial start from far in the future would wait in the pending trials for ever).
  bool add_event(std::int64_t sample, std::uint16_t code);

  // The windows completed since the last call, in order of their last sample; those that
  // were skipped are appended to `skipped` (when given).
  std::vector<StreamWindow> take_windows(std::vector<SkippedWindow>* skipped = nullptr);

  // Forgets the samples, pending trials and the sliding grid (not the statistics).
  void reset();

  const WindowStreamOptions& options() const { return options_; }
  const WindowStreamStats& stats() const { return stats_; }
  int window_samples() const { return window_; }
  // One past the last sample received, or -1 before the first chunk.
  std::int64_t end_sample() const { return end_; }

 private:
  struct Trial {
    std::int64_t start = 0;
    int true_class = -1;
    bool rejected = false;
  };

  const std::vector<int>& columns_for(const std::vector<std::string>& labels);
  void restart(std::int64_t first_sample, bool count);
  std::int64_t slot(std::int64_t sample) const;
  // Copies [first, first + window) into out.window; returns "" or why it must be skipped.
  std::string extract(std::int64_t first, StreamWindow& out) const;
  int sliding_class(std::int64_t last_sample, std::int64_t* trial_start) const;

  WindowStreamOptions options_;
  int window_ = 875;        // samples of a window
  int offset_ = 625;        // Cue: samples from the trial start to the window's first
  std::int64_t hop_ = 125;  // Sliding: samples between window ends
  std::int64_t flat_run_ = 250;
  std::int64_t cue_span_ = 2000;  // a cue or 1023 belongs to a trial start this close before
  std::int64_t capacity_ = 0;

  // The ring: (capacity, 22) samples, and per slot whether it arrived and its stamp.
  SampleMatrix ring_;
  std::vector<std::uint8_t> present_;
  std::vector<std::int64_t> stamps_;
  std::int64_t begin_ = -1;                        // first sample of the current stream
  std::int64_t end_ = -1;                          // one past the last sample received
  std::int64_t next_sliding_end_ = 0;              // last sample of the next sliding window
  std::int64_t last_first_ = -1, last_stamp_ = 0;  // the previous chunk, for the stamp pace

  std::deque<Trial> pending_;               // Cue: trials whose window is not complete yet
  std::deque<Trial> recent_;                // trials still in the buffer (Sliding classes, late events)
  std::int64_t last_reject_ = -1;           // a 1023 seen before its 768 (same sample)
  std::vector<SkippedWindow> early_skips_;  // restarts, trials already out of the buffer

  std::vector<std::string> labels_;  // the labels columns_ was made for
  std::vector<int> columns_;         // chunk column of each of the 22 channels
  WindowStreamStats stats_;
};

}  // namespace bla::eeg
