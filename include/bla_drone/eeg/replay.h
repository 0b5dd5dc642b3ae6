// Streaming a recording as if it were being acquired: the core of the `eeg_replay` node,
// with no ROS in it. A ReplaySource names what to play (a file or a synthetic session), a
// Chunker cuts it into blocks of consecutive samples (with loop, start offset and channel
// subset), a QualityScanner flags NaN/Inf bursts and flat lines as they go by, and the node
// paces it with bla::common::Pacer (common/clock.h), which turns sample positions into
// absolute deadlines of an injectable clock.
//
// Timing convention (the node and every test rely on it):
//   t0               the clock reading when replay starts
//   stream sample s  samples emitted since t0 (keeps counting across loops)
//   due(s)           = t0 + s / (rate * speed): the time sample s is "acquired"
//   a chunk [s, s+n) is published at due(s + n), when its last sample exists, exactly
//   as an amplifier delivers a block; its header stamp is due(s), the acquisition time of
//   its first sample. Publishing at due(s) instead would put samples on the wire before
//   their own acquisition stamp and make downstream latencies negative.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "bla_drone/common/error.h"
#include "bla_drone/eeg/recording.h"

namespace bla::eeg {

// Bad replay input (source text, parameter, selection). what() is one line naming the
// value at fault.
class ReplayError : public bla::Error {
 public:
  using bla::Error::Error;
};

// "synthetic:A01T", "synthetic:A1E", "synthetic:1E", "synthetic:3" (session T), or a path.
struct ReplaySource {
  enum class Kind { File, Synthetic };
  Kind kind = Kind::File;
  std::string path;    // Kind::File
  int subject = 1;     // Kind::Synthetic, 1..9
  char session = 'T';  // Kind::Synthetic, 'T' or 'E'

  // Throws ReplayError for an empty text or a malformed synthetic name.
  static ReplaySource parse(const std::string& text);
  std::string describe() const;  // "synthetic:A01T" or the path
};

// The recording a source names: synthesize_session(subject, session, {seed}) or
// read_recording(path). Synthetic A04T has a single EOG run, as the real file and as
// write_synthetic_dataset writes it, so "synthetic:A04T" and that A04T.gdf agree. Throws ReplayError for a missing file, EegError (naming the file)
// for a truncated or malformed one, ReplayError for a file with no channels or samples.
Recording load_source(const ReplaySource& source, std::uint64_t seed = 2025);
// The same, with true labels attached as ReplayConfig::true_labels says ("auto", "none" or a
// path).
Recording load_source(const ReplaySource& source, std::uint64_t seed, const std::string& true_labels);

// "max" (any case) -> 0, else a number >= 0. Throws ReplayError otherwise.
double parse_speed(const std::string& text);
// "C3, Cz,C4" -> {"C3", "Cz", "C4"}; empty entries dropped.
std::vector<std::string> split_channel_list(const std::string& text);
// Column indices of `labels` in `rec` (Recording::find_channel matching); empty labels =
// every channel. Throws ReplayError naming every unknown channel.
std::vector<int> resolve_channels(const Recording& rec, const std::vector<std::string>& labels);

// ---------------------------------------------------------------------------- chunker

struct ChunkerOptions {
  int chunk_size = 10;            // samples per chunk (the last of a pass may be shorter)
  bool loop = false;              // restart at start_sample after the end, forever
  std::int64_t start_sample = 0;  // first sample played, in every pass
  std::vector<int> columns;       // channel columns in output order; empty = all
};

// One block of the stream. `data` is valid until the next call of Chunker::next.
struct ChunkView {
  std::int64_t first_sample = 0;   // row in the recording
  std::int64_t stream_sample = 0;  // samples emitted before this chunk (for pacing)
  int n_samples = 0;
  int n_channels = 0;
  const float* data = nullptr;     // (n_samples, n_channels), row-major, contiguous
  const Event* events = nullptr;   // events starting in [first_sample, first_sample + n_samples)
  std::size_t n_events = 0;        // (the end-of-recording events go with the last chunk)
  int pass = 0;                    // 0 for the first run through the recording
  bool ends_pass = false;          // the last chunk before the end (or the loop restart)

  float at(int row, int col) const { return data[static_cast<std::size_t>(row) * n_channels + col]; }
};

// Cuts `rec` into chunks without copying it: with every channel in file order `data`
// points into the recording; with a subset the rows of one chunk are gathered into a
// buffer allocated once. `rec` must outlive the Chunker.
class Chunker {
 public:
  // Throws ReplayError: chunk_size < 1, start_sample outside [0, n_samples), bad column.
  Chunker(const Recording& rec, ChunkerOptions options);

  // The next chunk; false once the (non-looping) recording is exhausted.
  bool next(ChunkView& out);
  int n_channels() const { return static_cast<int>(columns_.size()); }
  const std::vector<int>& columns() const { return columns_; }
  std::int64_t samples_per_pass() const { return rec_.n_samples() - options_.start_sample; }

 private:
  const Recording& rec_;
  ChunkerOptions options_;
  std::vector<int> columns_;
  bool identity_columns_ = true;
  std::vector<Event> events_;  // sorted copy of rec.events (readers need not sort)
  SampleMatrix gather_;        // (chunk_size, n_channels) for a channel subset
  std::int64_t next_row_ = 0, stream_ = 0;
  std::size_t next_event_ = 0;
  int pass_ = 0;
  bool done_ = false;
};

// ---------------------------------------------------------------------------- quality

struct QualityOptions {
  double flat_seconds = 0.2;    // a run of exactly equal values at least this long is flat
  double nan_seconds = 0.0;     // a NaN/Inf run is reported from this length (0 = any)
  // A run still going on after this long is reported as a stretch of this length and
  // continues as a new stretch, so that a dead electrode is known within a second, not at
  // the end of the recording.
  double max_report_seconds = 1.0;
};

// One finding. Samples are recording rows; `columns` index the scanned channels.
struct QualityWarning {
  enum class Kind { NonFinite, Flat };
  Kind kind = Kind::NonFinite;
  std::int64_t sample = 0;        // first affected row
  std::int64_t stream_sample = 0; // the same position in stream samples (for stamps)
  std::int64_t n_samples = 0;     // length of the stretch
  std::vector<int> columns;
  std::string label;              // "nan_burst C3,Cz" / "flat_line Fz"
};

// Scans chunks as they pass, one state per channel, and reports each NaN/Inf run and each
// flat line once its end is seen (or its stretch reaches max_report_seconds). Runs that
// start and end together on several channels are one warning naming them all.
class QualityScanner {
 public:
  // labels: one per scanned column (the chunk's columns). Throws ReplayError on a bad
  // option (flat_seconds <= 0, max_report_seconds < flat_seconds, rate <= 0).
  QualityScanner(std::vector<std::string> labels, double sample_rate, QualityOptions options = {});

  // Appends the warnings completed by this chunk to `out`. Chunks must be consecutive
  // within a pass; a chunk with ends_pass closes every open run (the data do not continue).
  void scan(const ChunkView& chunk, std::vector<QualityWarning>& out);
  // Closes open runs (end of stream) and forgets all state.
  void flush(std::vector<QualityWarning>& out);

  std::int64_t flat_samples() const { return flat_samples_; }

 private:
  struct Run {
    enum class State { None, NonFinite, Equal } state = State::None;
    std::int64_t start = 0, stream_start = 0;  // where the current run began
    float value = 0;                           // the repeated value (Equal)
    bool continued = false;                    // a stretch after a max_report split
  };
  struct Closed {
    QualityWarning::Kind kind;
    std::int64_t start, stream_start, length;
    int column;
  };
  void close(int column, std::int64_t end_row, std::vector<Closed>& closed);
  void emit(std::vector<Closed>& closed, std::vector<QualityWarning>& out) const;

  std::vector<std::string> labels_;
  double rate_;
  std::int64_t flat_samples_, nan_samples_, max_report_samples_;
  std::vector<Run> runs_;
  std::vector<Closed> closed_;  // reused between chunks
  std::int64_t expected_row_ = -1;
};

// ---------------------------------------------------------------------------- replay

// The parameters of a replay, as the node reads them (private parameters of the same names).
struct ReplayConfig {
  std::string source = "synthetic:A01T";
  double speed = 1.0;             // 0 = as fast as possible
  int chunk_size = 10;
  bool loop = false;
  double start_offset = 0.0;      // seconds from the start of the recording
  std::vector<std::string> channels;  // empty = all
  std::uint64_t seed = 2025;      // of synthetic sources
  QualityOptions quality;
  // The true classes of an evaluation session's trials, whose cues the recording does not
  // name (783): "auto" (a synthetic E session's own labels, or true_labels/<name>.mat next to
  // a file when it exists), "none", or the path of a BNCI true-labels .mat file. Attached
  // labels turn the 783 cues into 769..772, so every later stage knows each cue window's class.
  std::string true_labels = "auto";
};

// Replaces the unknown cues (783) of `rec`, in order, by the cue codes of `labels` (1..4, one
// per trial); returns how many were replaced. Throws ReplayError naming `where` when the
// counts differ or a label is outside 1..4.
int attach_true_labels(Recording& rec, const std::vector<int>& labels, const std::string& where);

// What one step of the replay produces: a chunk and the quality warnings it completed.
struct ReplayStep {
  ChunkView chunk;
  std::vector<QualityWarning> warnings;
};

// A recording, its chunker and its scanner, built from a validated config.
class Replay {
 public:
  // Throws ReplayError naming the parameter at fault (chunk_size 0, negative speed,
  // unknown channel, start offset past the end) or the source's error.
  Replay(Recording recording, const ReplayConfig& config);
  // load_source + the constructor above.
  static std::unique_ptr<Replay> open(const ReplayConfig& config);
  // The chunker keeps a reference to the recording held here: neither copy nor move.
  Replay(const Replay&) = delete;
  Replay& operator=(const Replay&) = delete;

  // The next chunk and the warnings it completes (at the end of a pass the scanner is
  // flushed, so runs touching the end are reported with that chunk). False at the end.
  bool next(ReplayStep& step);

  const Recording& recording() const { return recording_; }
  const std::vector<std::string>& channel_labels() const { return labels_; }
  double sample_rate() const { return recording_.sample_rate; }
  std::int64_t start_sample() const { return start_sample_; }
  const ReplayConfig& config() const { return config_; }
  // "synthetic:A01T (seed 2025): 25 channels at 250 Hz, 2712.4 s (from 0 s), speed 1x,
  //  chunk 10, loop off"
  std::string summary() const;

 private:
  ReplayConfig config_;
  Recording recording_;
  std::int64_t start_sample_ = 0;
  std::vector<std::string> labels_;
  std::unique_ptr<Chunker> chunker_;
  std::unique_ptr<QualityScanner> scanner_;
};

// Checks the config's own values (no recording needed). Throws ReplayError.
void validate_config(const ReplayConfig& config);

}  // namespace bla::eeg
