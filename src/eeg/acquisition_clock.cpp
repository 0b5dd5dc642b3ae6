#include "bla_drone/eeg/acquisition_clock.h"

#include <algorithm>
#include <cmath>

namespace bla::eeg {

namespace {
// Shorter spans leave the nominal rate: the stamps of a real amplifier's chunks jitter by a few
// ms, and 50 ms is long enough for the measured rate to extrapolate one chunk to well under
// a sample of error at 250 Hz, short enough that a replay at speed 10 is followed within a
// tenth of a second of signal.
constexpr double kMinSpanSeconds = 0.05;
}  // namespace

void AcquisitionClock::observe(std::uint64_t first_sample, std::int64_t stamp_ns, double sample_rate) {
  // A stream that restarts (samples or stamps going back) starts a new measurement.
  if (!have_ || first_sample < last_sample_ || stamp_ns < last_ns_ || sample_rate != nominal_) {
    have_ = true;
    anchor_sample_ = first_sample;
    anchor_ns_ = stamp_ns;
    nominal_ = sample_rate;
    rate_ = sample_rate;
  }
  last_sample_ = first_sample;
  last_ns_ = stamp_ns;
  const double span_s = static_cast<double>(last_ns_ - anchor_ns_) * 1e-9;
  if (span_s >= kMinSpanSeconds) rate_ = static_cast<double>(last_sample_ - anchor_sample_) / span_s;
}

std::int64_t AcquisitionClock::sample_at(std::int64_t stamp_ns) const {
  const double ds = static_cast<double>(stamp_ns - last_ns_) * 1e-9 * rate_;
  return std::max<std::int64_t>(0, static_cast<std::int64_t>(last_sample_) + std::llround(ds));
}

std::int64_t AcquisitionClock::stamp_of(std::int64_t sample) const {
  if (!(rate_ > 0)) return last_ns_;
  const double dt = static_cast<double>(sample - static_cast<std::int64_t>(last_sample_)) / rate_;
  return last_ns_ + std::llround(dt * 1e9);
}

}  // namespace bla::eeg
