#include "bla_drone/eeg/filters.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace bla::eeg {

namespace {

constexpr double kPi = 3.14159265358979323846;

// RBJ-cookbook biquads (bilinear transform with pre-warping); with the Butterworth Q values
// the cascade is an exact digital Butterworth filter.
void add_biquad(std::vector<double>& sos, bool highpass, double fc, double fs, double q) {
  const double w0 = 2.0 * kPi * fc / fs;
  const double cw = std::cos(w0), alpha = std::sin(w0) / (2.0 * q);
  const double a0 = 1.0 + alpha;
  const double b0 = highpass ? (1.0 + cw) / 2.0 : (1.0 - cw) / 2.0;
  const double b1 = highpass ? -(1.0 + cw) : (1.0 - cw);
  sos.insert(sos.end(), {b0 / a0, b1 / a0, b0 / a0, -2.0 * cw / a0, (1.0 - alpha) / a0});
}

}  // namespace

BandPass::BandPass(double low_hz, double high_hz, double sample_rate) : sample_rate_(sample_rate) {
  if (!(sample_rate > 0)) throw std::invalid_argument("band-pass: sample rate must be positive");
  if (low_hz > 0 && high_hz > 0 && !(low_hz < high_hz))
    throw std::invalid_argument("band-pass: low edge " + std::to_string(low_hz) + " Hz is not below the high edge " +
                                std::to_string(high_hz) + " Hz");
  const double nyquist = sample_rate / 2.0;
  constexpr double kQ[2] = {1.3065629648763766, 0.5411961001461971};  // 4th-order Butterworth
  if (low_hz > 0 && low_hz < nyquist)
    for (double q : kQ) add_biquad(sos_, true, low_hz, sample_rate, q);
  if (high_hz > 0 && high_hz < nyquist)
    for (double q : kQ) add_biquad(sos_, false, high_hz, sample_rate, q);
}

void BandPass::apply_inplace(float* data, long n, long ch) const {
  if (sos_.empty() || n <= 0) return;
  const long pad = std::min<long>(n - 1, static_cast<long>(0.5 * sample_rate_));
  const std::size_t n_sec = sos_.size() / 5;
  std::vector<double> z(2 * n_sec);
  for (long c = 0; c < ch; ++c) {
    std::fill(z.begin(), z.end(), 0.0);
    auto at = [&](long i) -> float& { return data[i * ch + c]; };
    // Offset so the filter does not see a DC step at the start.
    const double x0 = at(0);
    auto run = [&](double x) {
      for (std::size_t s = 0; s < n_sec; ++s) {  // direct form II transposed
        const double* k = &sos_[5 * s];
        const double y = k[0] * x + z[2 * s];
        z[2 * s] = k[1] * x - k[3] * y + z[2 * s + 1];
        z[2 * s + 1] = k[2] * x - k[4] * y;
        x = y;
      }
      return x;
    };
    for (long i = pad; i >= 1; --i) run(x0 - at(i));  // odd reflection about the first sample
    for (long i = 0; i < n; ++i) at(i) = static_cast<float>(run(at(i) - x0));
  }
}

SampleMatrix BandPass::apply(const SampleMatrix& window) const {
  SampleMatrix out = window;
  apply_inplace(out.data(), static_cast<long>(out.rows()), static_cast<long>(out.cols()));
  return out;
}

}  // namespace bla::eeg
