#include "bla_drone/eeg/window_stream.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <iomanip>
#include <sstream>

#include "bla_drone/common/strings.h"
#include "bla_drone/eeg/bci_iv_2a.h"

namespace bla::eeg {

namespace {

namespace code = bci2a::code;

constexpr std::size_t kMaxTrials = 4096;

std::string join(const std::vector<std::string>& items, const char* sep = ", ") {
  std::string out;
  for (std::size_t i = 0; i < items.size(); ++i) {
    if (i) out += sep;
    out += items[i];
  }
  return out;
}

std::string range_text(std::int64_t a, std::int64_t b) {
  return "samples " + std::to_string(a) + ".." + std::to_string(b);
}

std::string seconds_text(double s) {
  std::ostringstream out;
  out << std::fixed << std::setprecision(2) << s << " s";
  return out.str();
}

// The distributed BCI IV 2a GDF files number most electrodes ("EEG-0", "EEG-C3", ...,
// "EEG-Pz" for POz at position 22): such a set of exactly 22 EEG labels maps by position,
// as to_bci2a_montage does for recordings.
bool numbered_layout(const std::vector<std::string>& labels, std::vector<int>& columns) {
  std::vector<int> eeg;
  for (std::size_t i = 0; i < labels.size(); ++i)
    if (kind_from_label(labels[i]) == ChannelKind::Eeg) eeg.push_back(static_cast<int>(i));
  if (eeg.size() != static_cast<std::size_t>(bci2a::kNumEegChannels)) return false;
  for (int i = 0; i < bci2a::kNumEegChannels; ++i) {
    const std::string have = normalize_label(labels[eeg[i]]);
    if (have == normalize_label(bci2a::kEegChannels[i])) continue;
    const bool number = !have.empty() && std::all_of(have.begin(), have.end(),
                                                     [](unsigned char c) { return std::isdigit(c) != 0; });
    const bool pz_for_poz = i == bci2a::kNumEegChannels - 1 && have == "pz";
    if (!number && !pz_for_poz) return false;
  }
  columns = eeg;
  return true;
}

// Longest stretch of `n` values (stride `stride`) whose max - min stays within `tol`; its
// first index in *begin. Two monotonic queues of indices give it in one pass.
std::int64_t longest_flat(const float* x, std::int64_t n, std::int64_t stride, double tol,
                          std::int64_t* begin, std::vector<std::int64_t>& qmax,
                          std::vector<std::int64_t>& qmin) {
  qmax.assign(static_cast<std::size_t>(n), 0);
  qmin.assign(static_cast<std::size_t>(n), 0);
  std::size_t hmax = 0, tmax = 0, hmin = 0, tmin = 0;  // [head, tail) of each queue
  std::int64_t left = 0, best = 0;
  *begin = 0;
  for (std::int64_t r = 0; r < n; ++r) {
    const float v = x[r * stride];
    while (tmax > hmax && x[qmax[tmax - 1] * stride] <= v) --tmax;
    qmax[tmax++] = r;
    while (tmin > hmin && x[qmin[tmin - 1] * stride] >= v) --tmin;
    qmin[tmin++] = r;
    while (static_cast<double>(x[qmax[hmax] * stride]) - x[qmin[hmin] * stride] > tol) {
      ++left;
      while (qmax[hmax] < left) ++hmax;
      while (qmin[hmin] < left) ++hmin;
    }
    if (r - left + 1 > best) {
      best = r - left + 1;
      *begin = left;
    }
  }
  return best;
}

}  // namespace

const char* to_string(WindowKind kind) { return kind == WindowKind::Cue ? "cue" : "sliding"; }

WindowKind parse_window_kind(const std::string& text) {
  const std::string lower = bla::common::lower_ascii(text);
  if (lower == "cue") return WindowKind::Cue;
  if (lower == "sliding") return WindowKind::Sliding;
  throw WindowStreamError("window mode must be \"cue\" or \"sliding\", got '" + text + "'");
}

WindowStream::WindowStream(WindowStreamOptions options) : options_(std::move(options)) {
  const WindowStreamOptions& o = options_;
  const auto positive = [](double v) { return std::isfinite(v) && v > 0; };
  if (!positive(o.sample_rate))
    throw WindowStreamError("sample_rate must be > 0 Hz, got " + std::to_string(o.sample_rate));
  window_ = static_cast<int>(std::llround(bci2a::kWindowLength * o.sample_rate));
  offset_ = static_cast<int>(std::llround(bci2a::kWindowStart * o.sample_rate));
  if (o.mode == WindowKind::Sliding) {
    if (!positive(o.hop_seconds))
      throw WindowStreamError("hop must be > 0 s, got " + std::to_string(o.hop_seconds));
    hop_ = std::max<std::int64_t>(1, std::llround(o.hop_seconds * o.sample_rate));
  }
  if (!positive(o.flat_seconds) || o.flat_seconds > bci2a::kWindowLength)
    throw WindowStreamError("flat_seconds must be in (0, 3.5] s (a window's length), got " +
                            std::to_string(o.flat_seconds));
  if (!(o.flat_tolerance >= 0) || !std::isfinite(o.flat_tolerance))
    throw WindowStreamError("flat_tolerance must be >= 0 uV, got " + std::to_string(o.flat_tolerance));
  flat_run_ = std::max<std::int64_t>(2, std::llround(o.flat_seconds * o.sample_rate));
  cue_span_ = std::llround(8.0 * o.sample_rate);
  capacity_ = std::llround(o.buffer_seconds * o.sample_rate);
  if (!std::isfinite(o.buffer_seconds) || capacity_ < window_)
    throw WindowStreamError("buffer_seconds must hold a window (>= 3.5 s), got " +
                            std::to_string(o.buffer_seconds));
  ring_.setZero(capacity_, bci2a::kNumEegChannels);  // (capacity, 22)
  present_.assign(static_cast<std::size_t>(capacity_), 0);
  stamps_.assign(static_cast<std::size_t>(capacity_), 0);
}

std::int64_t WindowStream::slot(std::int64_t sample) const { return sample % capacity_; }

const std::vector<int>& WindowStream::columns_for(const std::vector<std::string>& labels) {
  if (!columns_.empty() && labels == labels_) return columns_;
  Recording names;  // labels only: Recording::find_channel is the project's label matching
  for (const std::string& l : labels) {
    Channel ch;
    ch.label = l;
    names.channels.push_back(ch);
  }
  std::vector<int> columns;
  std::vector<std::string> missing;
  for (const char* want : bci2a::kEegChannels) {
    const int c = names.find_channel(want);
    if (c < 0) missing.push_back(want);
    columns.push_back(c);
  }
  if (!missing.empty() && !numbered_layout(labels, columns))
    throw WindowStreamError(std::string("EEG chunk lacks the BCI IV 2a ") +
                            (missing.size() == 1 ? "channel " : "channels ") + join(missing) +
                            " (it has: " + (labels.empty() ? std::string("none") : join(labels)) + ")");
  labels_ = labels;
  columns_ = columns;
  return columns_;
}

void WindowStream::restart(std::int64_t first_sample, bool count) {
  std::fill(present_.begin(), present_.end(), 0);
  if (count) ++stats_.restarts;
  begin_ = first_sample;
  end_ = first_sample;
  next_sliding_end_ = first_sample + window_ - 1;
}

void WindowStream::reset() {
  std::fill(present_.begin(), present_.end(), 0);
  begin_ = end_ = -1;
  last_first_ = -1;
  next_sliding_end_ = 0;
  pending_.clear();
  recent_.clear();
  last_reject_ = -1;
  early_skips_.clear();
}

void WindowStream::add_chunk(std::int64_t first_sample, const SampleMatrix& samples,
                             const std::vector<std::string>& labels, double sample_rate,
                             std::int64_t stamp_ns) {
  const std::string where = "EEG chunk at sample " + std::to_string(first_sample);
  if (samples.cols() != static_cast<Eigen::Index>(labels.size()))
    throw WindowStreamError(where + ": " + std::to_string(samples.cols()) + " columns but " +
                            std::to_string(labels.size()) + " channel labels");
  if (first_sample < 0) throw WindowStreamError(where + ": negative sample index");
  if (first_sample > kMaxSampleIndex - samples.rows())
    throw WindowStreamError(where + ": sample index beyond " + std::to_string(kMaxSampleIndex));
  if (!(std::fabs(sample_rate - options_.sample_rate) <= 1e-3 * options_.sample_rate))
    throw WindowStreamError(where + ": sample rate " + std::to_string(sample_rate) +
                            " Hz, the encoder expects " + std::to_string(options_.sample_rate) + " Hz");
  const std::vector<int>& columns = columns_for(labels);
  const std::int64_t n = samples.rows();
  if (n == 0) return;

  const bool contiguous = end_ >= 0 && first_sample == end_;
  if (end_ < 0) {
    restart(first_sample, false);
  } else if (first_sample < end_) {
    // A replay looping or a bag restarting: what came before is another stream.
    early_skips_.push_back({first_sample, options_.mode,
                            "stream went back from sample " + std::to_string(end_ - 1) + " to " +
                                std::to_string(first_sample) + ": buffer and pending trials cleared"});
    pending_.clear();
    recent_.clear();
    restart(first_sample, true);
  } else if (first_sample > end_) {
    const std::int64_t gap = first_sample - end_;
    stats_.missing_samples += gap;
    if (gap >= capacity_) {
      early_skips_.push_back({first_sample, options_.mode,
                              "gap of " + std::to_string(gap) + " samples (" +
                                  range_text(end_, first_sample - 1) + "): buffer cleared"});
      restart(first_sample, true);
    } else {
      for (std::int64_t s = end_; s < first_sample; ++s) present_[static_cast<std::size_t>(slot(s))] = 0;
    }
  }

  double ns_per_sample = 1e9 / options_.sample_rate;
  if (last_first_ >= 0 && first_sample > last_first_ && stamp_ns > last_stamp_ && contiguous) {
    const double pace =
        static_cast<double>(stamp_ns - last_stamp_) / static_cast<double>(first_sample - last_first_);
    // A pace far from any plausible replay speed is a clock jump, not a pace.
    if (pace > ns_per_sample / 1000 && pace < ns_per_sample * 10) ns_per_sample = pace;
  }
  last_first_ = first_sample;
  last_stamp_ = stamp_ns;
  // Only the last `capacity` rows of a very long chunk can stay in the ring.
  const std::int64_t r0 = std::max<std::int64_t>(0, n - capacity_);
  for (std::int64_t r = r0; r < n; ++r) {
    const std::int64_t s = first_sample + r;
    const std::int64_t k = slot(s);
    const float* src = samples.data() + r * samples.cols();
    float* dst = ring_.data() + k * ring_.cols();
    for (int c = 0; c < bci2a::kNumEegChannels; ++c) dst[c] = src[columns[c]];
    present_[static_cast<std::size_t>(k)] = 1;
    stamps_[static_cast<std::size_t>(k)] = stamp_ns + std::llround(static_cast<double>(r) * ns_per_sample);
  }
  end_ = first_sample + n;
  ++stats_.chunks;
  stats_.samples += n;
}

bool WindowStream::add_event(std::int64_t sample, std::uint16_t event_code) {
  const std::string where = "event " + std::to_string(event_code) + " at sample " + std::to_string(sample);
  if (sample < 0) throw WindowStreamError(where + ": negative sample index");
  if (sample > kMaxSampleIndex) throw WindowStreamError(where + ": sample index beyond " + std::to_string(kMaxSampleIndex));
  if (end_ >= 0 && sample - end_ > capacity_)
    throw WindowStreamError(where + ": " + std::to_string(sample - end_) + " samples ahead of the stream (at sample " +
                            std::to_string(end_) + "; at most buffer_seconds, " + std::to_string(capacity_) + ")");
  // The latest trial that starts at or before `sample`, within one trial's length.
  const auto owner = [&]() -> Trial* {
    for (auto it = recent_.rbegin(); it != recent_.rend(); ++it)
      if (it->start <= sample) return sample - it->start < cue_span_ ? &*it : nullptr;
    return nullptr;
  };
  if (event_code == code::kTrialStart) {
    for (const Trial& t : recent_)
      if (t.start == sample) return false;  // the same event twice
    // A buffer holds a few trials; thousands are a flood (before any chunk, nothing prunes them).
    if (recent_.size() >= kMaxTrials)
      throw WindowStreamError(where + ": " + std::to_string(kMaxTrials) + " trials are waiting already");
    Trial t;
    t.start = sample;
    t.rejected = last_reject_ == sample;
    const auto at = std::upper_bound(recent_.begin(), recent_.end(), sample,
                                     [](std::int64_t s, const Trial& x) { return s < x.start; });
    recent_.insert(at, t);
    if (options_.mode == WindowKind::Cue) {
      const auto p = std::upper_bound(pending_.begin(), pending_.end(), sample,
                                      [](std::int64_t s, const Trial& x) { return s < x.start; });
      pending_.insert(p, t);
    }
    return true;
  }
  const bool cue = bci2a::class_of_cue(event_code) >= 0 || event_code == code::kCueUnknown;
  if (!cue && event_code != code::kRejectedTrial) return false;
  Trial* t = owner();
  if (t == nullptr) {
    if (event_code == code::kRejectedTrial) last_reject_ = sample;
    return event_code == code::kRejectedTrial;
  }
  // The pending copy (Cue) is the one handed out; keep both in step.
  Trial* p = nullptr;
  for (Trial& x : pending_)
    if (x.start == t->start) p = &x;
  if (cue) {
    t->true_class = bci2a::class_of_cue(event_code);
    if (p) p->true_class = t->true_class;
  } else {
    t->rejected = true;
    if (p) p->rejected = true;
  }
  return true;
}

std::string WindowStream::extract(std::int64_t first, StreamWindow& out) const {
  const std::int64_t last = first + window_ - 1;
  std::int64_t missing = 0, miss_a = -1, miss_b = -1;
  for (std::int64_t s = first; s <= last; ++s)
    if (!present_[static_cast<std::size_t>(slot(s))]) {
      if (miss_a < 0) miss_a = s;
      miss_b = s;
      ++missing;
    }
  if (missing > 0)
    return "gap of " + std::to_string(missing) + " missing samples (" + range_text(miss_a, miss_b) + ")";

  out.window.resize(window_, bci2a::kNumEegChannels);  // (875, 22)
  const std::int64_t k0 = slot(first);
  const std::int64_t head = std::min<std::int64_t>(window_, capacity_ - k0);  // rows before the wrap
  out.window.topRows(head) = ring_.middleRows(k0, head);
  if (head < window_) out.window.bottomRows(window_ - head) = ring_.topRows(window_ - head);
  out.window_end_sample = last;
  out.end_stamp_ns = stamps_[static_cast<std::size_t>(slot(last))];

  std::vector<std::string> reasons;
  std::vector<std::string> bad;
  std::int64_t bad_a = -1, bad_b = -1;
  std::vector<bool> nonfinite(bci2a::kNumEegChannels, false);
  for (int c = 0; c < bci2a::kNumEegChannels; ++c)
    for (int r = 0; r < window_; ++r)
      if (!std::isfinite(out.window(r, c))) {
        if (!nonfinite[c]) bad.push_back(bci2a::kEegChannels[c]);
        nonfinite[c] = true;
        bad_a = bad_a < 0 ? first + r : std::min(bad_a, first + r);
        bad_b = std::max(bad_b, first + r);
      }
  if (!bad.empty()) reasons.push_back("NaN/Inf in " + join(bad) + " (" + range_text(bad_a, bad_b) + ")");

  std::vector<std::int64_t> qmax, qmin;
  std::vector<std::string> flat;
  for (int c = 0; c < bci2a::kNumEegChannels; ++c) {
    if (nonfinite[c]) continue;
    std::int64_t at = 0;
    const std::int64_t run = longest_flat(out.window.data() + c, window_, out.window.cols(),
                                          options_.flat_tolerance, &at, qmax, qmin);
    if (run >= flat_run_)
      flat.push_back(std::string(bci2a::kEegChannels[c]) + " for " +
                     seconds_text(static_cast<double>(run) / options_.sample_rate) + " (" +
                     range_text(first + at, first + at + run - 1) + ")");
  }
  if (!flat.empty())
    reasons.push_back(std::string(flat.size() == 1 ? "flat channel " : "flat channels ") + join(flat));
  return join(reasons, "; ");
}

int WindowStream::sliding_class(std::int64_t last_sample, std::int64_t* trial_start) const {
  const std::int64_t cue = std::llround(bci2a::kCueOnset * options_.sample_rate);
  const std::int64_t end = std::llround(bci2a::kImageryEnd * options_.sample_rate);
  *trial_start = -1;
  for (auto it = recent_.rbegin(); it != recent_.rend(); ++it) {
    if (it->start > last_sample) continue;
    if (last_sample >= it->start + cue && last_sample < it->start + end) {
      *trial_start = it->start;
      return it->true_class;
    }
    break;
  }
  return -1;
}

std::vector<StreamWindow> WindowStream::take_windows(std::vector<SkippedWindow>* skipped) {
  std::vector<StreamWindow> out;
  const auto skip = [&](SkippedWindow s) {
    ++stats_.skipped;
    if (skipped) skipped->push_back(std::move(s));
  };
  for (SkippedWindow& s : early_skips_) skip(std::move(s));
  early_skips_.clear();
  if (end_ < 0) return out;
  const std::int64_t oldest = std::max(begin_, end_ - capacity_);

  if (options_.mode == WindowKind::Cue) {
    while (!pending_.empty() && pending_.front().start + offset_ + window_ <= end_) {
      const Trial t = pending_.front();
      pending_.pop_front();
      const std::int64_t first = t.start + offset_;
      const std::int64_t last = first + window_ - 1;
      if (t.rejected && !options_.include_rejected) {
        ++stats_.rejected;
        continue;
      }
      if (first < oldest) {
        skip({last, WindowKind::Cue,
              "trial at sample " + std::to_string(t.start) + ": its window starts at sample " +
                  std::to_string(first) + ", before the buffered samples (from " + std::to_string(oldest) +
                  ")"});
        continue;
      }
      StreamWindow w;
      w.kind = WindowKind::Cue;
      w.trial_start = t.start;
      w.true_class = t.true_class;
      std::string reason = extract(first, w);
      if (!reason.empty()) {
        skip({last, WindowKind::Cue, "trial at sample " + std::to_string(t.start) + ": " + reason});
        continue;
      }
      ++stats_.windows;
      out.push_back(std::move(w));
    }
  } else {
    while (next_sliding_end_ < end_) {
      const std::int64_t last = next_sliding_end_;
      const std::int64_t first = last - window_ + 1;
      next_sliding_end_ += hop_;
      if (first < oldest) {
        skip({last, WindowKind::Sliding,
              "window starts at sample " + std::to_string(first) + ", before the buffered samples (from " +
                  std::to_string(oldest) + ")"});
        continue;
      }
      StreamWindow w;
      w.kind = WindowKind::Sliding;
      w.true_class = sliding_class(last, &w.trial_start);
      std::string reason = extract(first, w);
      if (!reason.empty()) {
        skip({last, WindowKind::Sliding, reason});
        continue;
      }
      ++stats_.windows;
      out.push_back(std::move(w));
    }
  }

  // Trials whose samples have left the buffer are of no further use.
  while (!recent_.empty() && recent_.front().start + cue_span_ < oldest &&
         (pending_.empty() || pending_.front().start > recent_.front().start))
    recent_.pop_front();
  return out;
}

}  // namespace bla::eeg
