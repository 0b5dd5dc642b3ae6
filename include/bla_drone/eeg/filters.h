// The band-pass used before decoding, defined once: CSP+LDA filters its windows with it, and an
// EEG-Inception encoder whose config names an input band applies it to each window (in the
// runtime's encode and to the training data), so that training and inference see the same
// signal.
#pragma once

#include <vector>

#include "bla_drone/eeg/recording.h"

namespace bla::eeg {

// 4th-order Butterworth high-pass at `low_hz` and 4th-order low-pass at `high_hz`
// (biquads from the RBJ cookbook with Butterworth Q: an exact digital Butterworth cascade),
// run causally over each window after a mirrored lead-in of up to 0.5 s, so that the
// transient has died out by the first real sample and the whole window can be used. A band
// edge <= 0 or at/above Nyquist is left out (both out: the identity).
class BandPass {
 public:
  BandPass() = default;  // the identity
  // Throws std::invalid_argument for a non-positive rate or low >= high (both set).
  BandPass(double low_hz, double high_hz, double sample_rate);

  bool identity() const { return sos_.empty(); }
  // window (n_samples, n_channels) -> filtered, same shape.
  SampleMatrix apply(const SampleMatrix& window) const;
  // In place on (n_samples, n_channels) row-major floats.
  void apply_inplace(float* data, long n_samples, long n_channels) const;

 private:
  double sample_rate_ = 250.0;
  std::vector<double> sos_;  // biquads (b0 b1 b2 a1 a2 per section)
};

}  // namespace bla::eeg
