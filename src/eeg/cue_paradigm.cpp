#include "bla_drone/eeg/cue_paradigm.h"

#include <algorithm>
#include <stdexcept>

#include "bla_drone/common/random.h"
#include "bla_drone/eeg/bci_iv_2a.h"

namespace bla::eeg {

CueSchedule make_cue_schedule(const CueParadigmOptions& o) {
  if (o.runs < 1) throw std::invalid_argument("cue paradigm: runs must be >= 1, got " + std::to_string(o.runs));
  if (o.trials_per_run < bci2a::kNumClasses || o.trials_per_run % bci2a::kNumClasses != 0)
    throw std::invalid_argument("cue paradigm: trials per run must be a positive multiple of 4, got " +
                                std::to_string(o.trials_per_run));
  if (!(o.start_delay >= 0))
    throw std::invalid_argument("cue paradigm: start delay must be >= 0 s, got " + std::to_string(o.start_delay));
  common::SplitMix64 rng(o.seed);
  CueSchedule s;
  double t = o.start_delay;
  for (int run = 0; run < o.runs; ++run) {
    s.run_starts.push_back(t);
    t += bci2a::kRunLeadIn;
    std::vector<int> classes;
    for (int c = 0; c < bci2a::kNumClasses; ++c)
      classes.insert(classes.end(), o.trials_per_run / bci2a::kNumClasses, c);
    rng.shuffle(classes);
    for (int c : classes) {
      CueTrial trial;
      trial.run = run;
      trial.start = t;
      trial.class_index = c;
      trial.break_after = bci2a::kBreakMin + (bci2a::kBreakMax - bci2a::kBreakMin) * rng.uniform();
      s.trials.push_back(trial);
      t += bci2a::kImageryEnd + trial.break_after;
    }
    t += bci2a::kRunTail;
  }
  s.end = t;
  return s;
}

CueSchedule cue_schedule_from_events(const std::vector<Event>& events, double sample_rate, const std::string& source) {
  if (!(sample_rate > 0)) throw EegError(source + ": sample rate must be positive to read a cue schedule");
  std::vector<Event> sorted = events;
  std::stable_sort(sorted.begin(), sorted.end(), [](const Event& a, const Event& b) { return a.sample < b.sample; });
  CueSchedule s;
  const auto seconds = [&](std::int64_t sample) { return static_cast<double>(sample) / sample_rate; };
  for (const Event& e : sorted) {
    if (e.code == bci2a::code::kNewRun) {
      s.run_starts.push_back(seconds(e.sample));
    } else if (e.code == bci2a::code::kTrialStart) {
      CueTrial trial;
      trial.run = std::max(0, static_cast<int>(s.run_starts.size()) - 1);
      trial.start = seconds(e.sample);
      trial.class_index = -1;
      s.trials.push_back(trial);
    } else if (!s.trials.empty() && (bci2a::class_of_cue(e.code) >= 0 || e.code == bci2a::code::kCueUnknown)) {
      CueTrial& last = s.trials.back();
      if (seconds(e.sample) < last.start + bci2a::kImageryEnd) last.class_index = bci2a::class_of_cue(e.code);
    }
  }
  if (s.trials.empty()) throw EegError(source + ": no trial start (768) event to take a cue schedule from");
  for (std::size_t i = 0; i < s.trials.size(); ++i) {
    const double imagery_end = s.trials[i].start + bci2a::kImageryEnd;
    const double next = i + 1 < s.trials.size() ? s.trials[i + 1].start : imagery_end + bci2a::kBreakMax;
    s.trials[i].break_after = std::max(0.0, next - imagery_end);
  }
  const CueTrial& last = s.trials.back();
  s.end = last.start + bci2a::kImageryEnd + last.break_after + bci2a::kRunTail;
  return s;
}

std::vector<CueMarker> cue_markers(const CueSchedule& s) {
  std::vector<CueMarker> out;
  for (double t : s.run_starts) out.push_back({t, bci2a::code::kNewRun, 0.0, -1});
  for (std::size_t i = 0; i < s.trials.size(); ++i) {
    const CueTrial& trial = s.trials[i];
    const int index = static_cast<int>(i);
    out.push_back({trial.start, bci2a::code::kTrialStart, bci2a::kImageryEnd, index});
    const std::uint16_t cue = trial.class_index >= 0 ? bci2a::cue_of_class(trial.class_index) : bci2a::code::kCueUnknown;
    out.push_back({trial.start + bci2a::kCueOnset, cue, bci2a::kCueDuration, index});
  }
  // Ties keep run start < trial start < cue, the order in which they were added.
  std::stable_sort(out.begin(), out.end(), [](const CueMarker& a, const CueMarker& b) { return a.time < b.time; });
  return out;
}

CueFrame cue_frame_at(const CueSchedule& s, double t) {
  CueFrame f;
  const auto run_it = std::upper_bound(s.run_starts.begin(), s.run_starts.end(), t);
  if (run_it != s.run_starts.begin() && t < s.end) f.run = static_cast<int>(run_it - s.run_starts.begin()) - 1;
  // The last trial starting at or before t.
  const auto it = std::upper_bound(s.trials.begin(), s.trials.end(), t,
                                   [](double x, const CueTrial& trial) { return x < trial.start; });
  if (it == s.trials.begin()) return f;
  const CueTrial& trial = *(it - 1);
  const double dt = t - trial.start;
  if (dt >= bci2a::kImageryEnd) return f;
  f.trial = static_cast<int>(it - s.trials.begin()) - 1;
  f.run = trial.run;
  const bool cue = dt >= bci2a::kCueOnset && dt < bci2a::kCueOnset + bci2a::kCueDuration;
  f.display = cue ? CueFrame::Display::Arrow : CueFrame::Display::Fixation;
  if (cue) f.class_index = trial.class_index;
  return f;
}

}  // namespace bla::eeg
