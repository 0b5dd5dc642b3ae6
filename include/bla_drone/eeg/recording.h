// The in-memory form of an EEG recording, shared by every reader, writer and consumer.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "bla_drone/common/error.h"

namespace bla::eeg {

// Error raised by every EEG reader and writer. `what()` always names the file (and, where
// it applies, the byte offset or field at fault).
class EegError : public bla::Error {
 public:
  using bla::Error::Error;
};

enum class ChannelKind { Eeg, Eog, Other };

const char* to_string(ChannelKind kind);

struct Channel {
  std::string label;            // as stored in the file, e.g. "EEG-C3" or "C3"
  ChannelKind kind = ChannelKind::Eeg;
  std::string unit = "uV";      // unit of `Recording::samples` for this channel after reading
  double physical_min = -1000;  // uV range the writer quantises to (kept from the source file)
  double physical_max = 1000;
};

// One entry of the GDF event table. Samples are 0-based (GDF stores 1-based positions).
struct Event {
  std::uint16_t code = 0;
  std::int64_t sample = 0;
  std::int64_t duration = 0;    // in samples, 0 = none
  std::string text;             // free text (GDF 2 event descriptions), may be empty
};

// Row-major so that one row is one sample across all channels: the layout of EegChunk.data.
using SampleMatrix = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

struct Recording {
  std::string source;           // file it came from, or a description of how it was made
  std::string patient_id;       // GDF/EDF patient field, e.g. "A01"
  std::string recording_id;     // GDF/EDF recording field
  std::int64_t start_unix_seconds = 0;
  double sample_rate = 0;       // Hz, one rate for all channels
  std::vector<Channel> channels;
  SampleMatrix samples;         // (n_samples, n_channels), microvolts for EEG/EOG
  std::vector<Event> events;    // sorted by sample

  std::int64_t n_samples() const { return samples.rows(); }
  int n_channels() const { return static_cast<int>(channels.size()); }
  double duration_seconds() const { return sample_rate > 0 ? n_samples() / sample_rate : 0; }

  // Index of a channel by label (exact match first, then the tolerant match of
  // normalize_label), or -1.
  int find_channel(const std::string& label) const;

  // Throws EegError naming `source` when sizes disagree or the rate is not positive.
  void validate() const;
};

// Lower-case, strip punctuation, whitespace and the common "EEG"/"EOG" prefixes, so that
// "EEG-C3", "c3.", "C3 " and "EEG C3" all compare equal ("C3" -> "c3").
std::string normalize_label(const std::string& label);

// Guess a channel's kind from its label ("EOG-left" -> Eog, "EEG-Fz" or "Fz" -> Eeg,
// "Status"/"Trigger"/"ECG" -> Other).
ChannelKind kind_from_label(const std::string& label);

}  // namespace bla::eeg
