// The acquisition clock of a chunked EEG stream: which sample was being acquired at a given
// stamp, and the stamp of a given sample, from the chunks' first_sample and stamps (the stamp
// of a chunk is its first sample's acquisition time). The rate in samples per second of
// stamp time is measured over the chunks seen (a replay at speed 10 runs ten times faster
// than its sample_rate); until the chunks span 50 ms of stamps, the nominal sample_rate is used.
#pragma once

#include <cstdint>

namespace bla::eeg {

class AcquisitionClock {
 public:
  void observe(std::uint64_t first_sample, std::int64_t stamp_ns, double sample_rate);
  bool valid() const { return have_; }
  // Index of the sample acquired at `stamp_ns` (rounded to the nearest), extrapolated from
  // the latest chunk; never below 0.
  std::int64_t sample_at(std::int64_t stamp_ns) const;
  // Acquisition time of `sample`.
  std::int64_t stamp_of(std::int64_t sample) const;
  double samples_per_second() const { return rate_; }
  double sample_rate() const { return nominal_; }

 private:
  bool have_ = false;
  std::uint64_t anchor_sample_ = 0, last_sample_ = 0;
  std::int64_t anchor_ns_ = 0, last_ns_ = 0;
  double nominal_ = 0, rate_ = 0;
};

}  // namespace bla::eeg
