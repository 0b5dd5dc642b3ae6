#include "bla_drone/eeg/trials.h"

#include <algorithm>
#include <cmath>

#include "bla_drone/eeg/bci_iv_2a.h"

namespace bla::eeg {

namespace code = bci2a::code;

std::vector<int> eeg_channel_indices(const Recording& rec) {
  std::vector<int> out;
  for (int i = 0; i < rec.n_channels(); ++i)
    if (rec.channels[i].kind == ChannelKind::Eeg) out.push_back(i);
  return out;
}

std::vector<Trial> extract_trials(const Recording& rec, const TrialOptions& options) {
  std::vector<const Event*> events;
  for (const Event& e : rec.events) events.push_back(&e);
  // Stable so that events at one sample keep their file order (768 before 1023 before cue).
  std::stable_sort(events.begin(), events.end(),
                   [](const Event* a, const Event* b) { return a->sample < b->sample; });

  std::vector<Trial> all;
  int run = -1;
  // A cue or rejection belongs to the latest trial start before it, within one trial length.
  const std::int64_t trial_span = static_cast<std::int64_t>(std::llround(8.0 * rec.sample_rate));
  for (const Event* e : events) {
    if (e->code == code::kNewRun) {
      ++run;
    } else if (e->code == code::kTrialStart) {
      Trial t;
      t.start_sample = e->sample;
      t.run = std::max(run, 0);
      t.index_in_session = static_cast<int>(all.size());
      all.push_back(t);
    } else if (!all.empty() && e->sample - all.back().start_sample < trial_span) {
      Trial& t = all.back();
      if (e->code == code::kRejectedTrial) t.rejected = true;
      const int cls = bci2a::class_of_cue(e->code);
      if (cls >= 0) t.label = cls;
    }
  }

  if (!options.true_labels.empty()) {
    if (options.true_labels.size() != all.size())
      throw EegError(rec.source + ": " + std::to_string(options.true_labels.size()) +
                     " true labels for " + std::to_string(all.size()) + " trials");
    // Accept both 1..4 (the label files) and 0..3.
    const int min_label = *std::min_element(options.true_labels.begin(), options.true_labels.end());
    const int base = min_label >= 1 ? 1 : 0;
    for (std::size_t i = 0; i < all.size(); ++i) {
      const int label = options.true_labels[i] - base;
      if (label < 0 || label >= bci2a::kNumClasses)
        throw EegError(rec.source + ": true label " + std::to_string(options.true_labels[i]) +
                       " of trial " + std::to_string(i + 1) + " is not a class");
      all[i].label = label;
    }
  }

  if (options.include_rejected) return all;
  std::vector<Trial> kept;
  std::copy_if(all.begin(), all.end(), std::back_inserter(kept),
               [](const Trial& t) { return !t.rejected; });
  return kept;
}

SampleMatrix trial_window(const Recording& rec, const Trial& trial, double offset_seconds,
                          double length_seconds) {
  const std::int64_t first =
      trial.start_sample + static_cast<std::int64_t>(std::llround(offset_seconds * rec.sample_rate));
  const std::int64_t length = static_cast<std::int64_t>(std::llround(length_seconds * rec.sample_rate));
  if (first < 0 || first + length > rec.n_samples())
    throw EegError(rec.source + ": window of trial " + std::to_string(trial.index_in_session + 1) +
                   " (samples " + std::to_string(first) + ".." + std::to_string(first + length) +
                   ") leaves the recording of " + std::to_string(rec.n_samples()) + " samples");
  const std::vector<int> eeg = eeg_channel_indices(rec);
  SampleMatrix window(length, static_cast<Eigen::Index>(eeg.size()));  // (875, 22) for BCI IV 2a
  for (std::size_t c = 0; c < eeg.size(); ++c)
    window.col(static_cast<Eigen::Index>(c)) = rec.samples.block(first, eeg[c], length, 1);
  return window;
}

Recording excerpt_trials(const Recording& rec, int first, int count, double lead_seconds) {
  TrialOptions all_trials;
  all_trials.include_rejected = true;
  const std::vector<Trial> trials = extract_trials(rec, all_trials);
  if (first < 0 || count < 1 || static_cast<std::size_t>(first) + static_cast<std::size_t>(count) > trials.size())
    throw EegError(rec.source + ": trials " + std::to_string(first + 1) + ".." + std::to_string(first + count) +
                   " asked, the recording has " + std::to_string(trials.size()));
  const std::int64_t lead = std::llround(std::max(0.0, lead_seconds) * rec.sample_rate);
  const std::int64_t begin = std::max<std::int64_t>(0, trials[first].start_sample - lead);
  const std::size_t after = static_cast<std::size_t>(first + count);
  const std::int64_t end = after < trials.size() ? trials[after].start_sample : rec.n_samples();

  Recording out;
  out.source = rec.source + " (trials " + std::to_string(first + 1) + ".." + std::to_string(first + count) + ")";
  out.patient_id = rec.patient_id;
  out.recording_id = rec.recording_id;
  out.start_unix_seconds = rec.start_unix_seconds + static_cast<std::int64_t>(begin / rec.sample_rate);
  out.sample_rate = rec.sample_rate;
  out.channels = rec.channels;
  out.samples = rec.samples.middleRows(begin, end - begin);
  for (const Event& e : rec.events) {
    if (e.sample < begin || e.sample >= end) continue;
    Event moved = e;
    moved.sample -= begin;
    moved.duration = std::min(e.duration, end - e.sample);
    out.events.push_back(moved);
  }
  // A run's marker more than the lead before its first trial is out of the stretch: the
  // stretch still starts a run.
  if (out.events.empty() || out.events.front().code != code::kNewRun) {
    const bool in_a_run = std::any_of(rec.events.begin(), rec.events.end(),
                                      [&](const Event& e) { return e.code == code::kNewRun && e.sample < begin; });
    if (in_a_run) out.events.insert(out.events.begin(), Event{code::kNewRun, 0, 0, ""});
  }
  return out;
}

}  // namespace bla::eeg
