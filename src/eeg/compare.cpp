#include "bla_drone/eeg/compare.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>

namespace bla::eeg {

double int16_step(const Channel& channel) { return (channel.physical_max - channel.physical_min) / 65535.0; }

namespace {

// Sum of |difference| over the first `rows` rows of the channel pairs, the recording from row
// 0 and the source from `offset`: the match score of an offset.
double mismatch(const Recording& recorded, const Recording& source, const std::vector<std::pair<int, int>>& pairs,
                std::int64_t offset, std::int64_t rows) {
  double sum = 0;
  for (std::int64_t i = 0; i < rows; ++i)
    for (const auto& [r, s] : pairs) sum += std::abs(double(recorded.samples(i, r)) - source.samples(offset + i, s));
  return sum;
}

}  // namespace

RecordingComparison compare_recordings(const Recording& recorded, const Recording& source, std::int64_t offset,
                                       std::int64_t tolerance_samples, std::int64_t max_offset) {
  if (std::abs(recorded.sample_rate - source.sample_rate) > 1e-6 * source.sample_rate)
    throw EegError(recorded.source + ": recorded at " + std::to_string(recorded.sample_rate) + " Hz, " + source.source +
                   " is at " + std::to_string(source.sample_rate) + " Hz");
  RecordingComparison c;
  std::vector<std::pair<int, int>> pairs;  // (recorded channel, source channel)
  for (int s = 0; s < source.n_channels(); ++s) {
    const int r = recorded.find_channel(source.channels[static_cast<std::size_t>(s)].label);
    if (r < 0) c.channels_missing.push_back(source.channels[static_cast<std::size_t>(s)].label);
    else pairs.emplace_back(r, s);
  }
  if (pairs.empty()) throw EegError(recorded.source + ": no channel label in common with " + source.source);
  c.channels_compared = static_cast<int>(pairs.size());

  if (offset < 0) {
    const std::int64_t probe = std::min<std::int64_t>(250, recorded.n_samples());
    double best = std::numeric_limits<double>::infinity();
    offset = 0;
    for (std::int64_t o = 0; o <= max_offset && o + probe <= source.n_samples(); ++o) {
      const double m = mismatch(recorded, source, pairs, o, probe);
      if (m < best) best = m, offset = o;
    }
  }
  c.offset = offset;
  c.samples_compared = std::max<std::int64_t>(0, std::min(recorded.n_samples(), source.n_samples() - offset));
  c.samples_missing = std::max<std::int64_t>(0, source.n_samples() - offset - recorded.n_samples());
  for (const auto& [r, s] : pairs) {
    const double step = int16_step(recorded.channels[static_cast<std::size_t>(r)]);
    for (std::int64_t i = 0; i < c.samples_compared; ++i) {
      const double d = std::abs(double(recorded.samples(i, r)) - source.samples(offset + i, s));
      if (d > c.worst_difference) {
        c.worst_difference = d;
        c.worst_channel = source.channels[static_cast<std::size_t>(s)].label;
      }
      if (step > 0) c.worst_in_steps = std::max(c.worst_in_steps, d / step);
    }
  }

  // Events: each source event inside the recorded stretch is matched to the nearest unused
  // recorded event of its code within the tolerance.
  std::multimap<std::uint16_t, std::int64_t> unused;  // code -> recorded sample (in source samples)
  for (const Event& e : recorded.events) unused.emplace(e.code, e.sample + offset);
  for (const Event& e : source.events) {
    if (e.sample < offset || e.sample >= offset + recorded.n_samples()) continue;
    ++c.events_source;
    auto [lo, hi] = unused.equal_range(e.code);
    auto best = hi;
    for (auto it = lo; it != hi; ++it)
      if (std::abs(it->second - e.sample) <= tolerance_samples &&
          (best == hi || std::abs(it->second - e.sample) < std::abs(best->second - e.sample)))
        best = it;
    if (best == hi) {
      ++c.events_missing;
      continue;
    }
    ++c.events_matched;
    c.worst_event_offset = std::max(c.worst_event_offset, std::abs(best->second - e.sample));
    unused.erase(best);
  }
  c.events_extra = static_cast<int>(unused.size());
  return c;
}

}  // namespace bla::eeg
