// The synthetic BCI IV 2a look-alike: the structure of the real sessions, determinism, and the
// physiology the decoders rely on.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <memory>
#include <set>

#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/synthetic.h"
#include "bla_drone/eeg/trials.h"

using namespace bla::eeg;
namespace code = bla::eeg::bci2a::code;

namespace {

// Sessions are cached: each takes a second or two to make.
const Recording& session(int subject, char s, int n_eog_runs = 3, std::uint64_t seed = 2025,
                         std::vector<int>* labels = nullptr) {
  struct Entry {
    Recording rec;
    std::vector<int> labels;
  };
  static std::map<std::tuple<int, char, int, std::uint64_t>, std::unique_ptr<Entry>> cache;
  auto key = std::make_tuple(subject, s, n_eog_runs, seed);
  auto it = cache.find(key);
  if (it == cache.end()) {
    SyntheticOptions opt;
    opt.seed = seed;
    opt.n_eog_runs = n_eog_runs;
    auto e = std::make_unique<Entry>();
    e->rec = synthesize_session(subject, s, opt, &e->labels);
    it = cache.emplace(key, std::move(e)).first;
  }
  if (labels) *labels = it->second->labels;
  return it->second->rec;
}

int count_code(const Recording& rec, std::uint16_t c) {
  return static_cast<int>(std::count_if(rec.events.begin(), rec.events.end(),
                                        [c](const Event& e) { return e.code == c; }));
}

// Mean power of one channel of a window over [lo, hi] Hz (direct DFT at 0.5 Hz steps).
double band_power(const SampleMatrix& w, int channel, double lo, double hi) {
  const double fs = bci2a::kSampleRate;
  double mean = 0;
  for (Eigen::Index i = 0; i < w.rows(); ++i) mean += w(i, channel);
  mean /= static_cast<double>(w.rows());
  double total = 0;
  int bins = 0;
  for (double f = lo; f <= hi + 1e-9; f += 0.5, ++bins) {
    double re = 0, im = 0;
    for (Eigen::Index i = 0; i < w.rows(); ++i) {
      const double hann = 0.5 - 0.5 * std::cos(2 * M_PI * static_cast<double>(i) / static_cast<double>(w.rows() - 1));
      const double x = (w(i, channel) - mean) * hann;
      re += x * std::cos(2 * M_PI * f * static_cast<double>(i) / fs);
      im -= x * std::sin(2 * M_PI * f * static_cast<double>(i) / fs);
    }
    total += re * re + im * im;
  }
  return total / bins;
}

int most_responsive_subject(std::uint64_t seed) {
  int best = 1;
  for (int s = 2; s <= 9; ++s)
    if (synthetic_subject(s, seed).erd_depth > synthetic_subject(best, seed).erd_depth) best = s;
  return best;
}

}  // namespace

TEST(Synthetic, ChannelsRateAndHeader) {
  const Recording& rec = session(1, 'T');
  EXPECT_NO_THROW(rec.validate());
  EXPECT_EQ(rec.sample_rate, 250.0);
  ASSERT_EQ(rec.n_channels(), 25);
  EXPECT_EQ(rec.samples.cols(), 25);
  for (int c = 0; c < 22; ++c) {
    EXPECT_EQ(rec.channels[c].kind, ChannelKind::Eeg);
    EXPECT_EQ(rec.find_channel(bci2a::kEegChannels[c]), c) << bci2a::kEegChannels[c];
    EXPECT_EQ(rec.channels[c].unit, "uV");
  }
  for (int c = 0; c < 3; ++c) {
    EXPECT_EQ(rec.channels[22 + c].kind, ChannelKind::Eog);
    EXPECT_EQ(rec.channels[22 + c].label, bci2a::kEogChannels[c]);
  }
  EXPECT_EQ(eeg_channel_indices(rec).size(), 22u);
  EXPECT_EQ(rec.patient_id, "A01");
  EXPECT_EQ(rec.recording_id, "A01T");
  EXPECT_GT(rec.start_unix_seconds, 1100000000);
  EXPECT_LT(session(1, 'T').start_unix_seconds, session(1, 'E').start_unix_seconds);
  // Samples lie within the physical range the writers quantise to, and are finite.
  for (int c = 0; c < rec.n_channels(); ++c) {
    EXPECT_TRUE(rec.samples.col(c).allFinite());
    EXPECT_LE(rec.samples.col(c).maxCoeff(), rec.channels[c].physical_max);
    EXPECT_GE(rec.samples.col(c).minCoeff(), rec.channels[c].physical_min);
  }
  // About 40 min of recording (EOG runs + 6 runs of 48 trials of 7.5-8.5 s).
  EXPECT_GT(rec.duration_seconds(), 35 * 60);
  EXPECT_LT(rec.duration_seconds(), 45 * 60);
}

TEST(Synthetic, TrainingSessionEventsAndTrials) {
  const Recording& rec = session(1, 'T');
  EXPECT_TRUE(std::is_sorted(rec.events.begin(), rec.events.end(),
                             [](const Event& a, const Event& b) { return a.sample < b.sample; }));
  for (const Event& e : rec.events) EXPECT_EQ(e.text, bci2a::event_description(e.code));
  EXPECT_EQ(count_code(rec, code::kNewRun), 9);
  EXPECT_EQ(count_code(rec, code::kEyesOpen), 1);
  EXPECT_EQ(count_code(rec, code::kEyesClosed), 1);
  EXPECT_EQ(count_code(rec, code::kEyeMovements), 1);
  EXPECT_EQ(count_code(rec, code::kTrialStart), 288);
  EXPECT_EQ(count_code(rec, code::kCueUnknown), 0);
  const int rejected = count_code(rec, code::kRejectedTrial);
  EXPECT_GE(rejected, 1);
  EXPECT_LE(rejected, 30);

  TrialOptions all;
  all.include_rejected = true;
  const std::vector<Trial> trials = extract_trials(rec, all);
  ASSERT_EQ(trials.size(), 288u);
  std::map<int, int> per_class, per_run;
  int n_rejected = 0;
  for (const Trial& t : trials) {
    ++per_class[t.label];
    ++per_run[t.run];
    n_rejected += t.rejected ? 1 : 0;
    EXPECT_NO_THROW(trial_window(rec, t));
  }
  EXPECT_EQ(n_rejected, rejected);
  EXPECT_EQ(extract_trials(rec).size(), 288u - static_cast<std::size_t>(rejected));
  for (int c = 0; c < 4; ++c) EXPECT_EQ(per_class[c], 72) << "class " << c;
  ASSERT_EQ(per_run.size(), 6u);
  for (int r = 3; r < 9; ++r) EXPECT_EQ(per_run[r], 48) << "run " << r;
  // 12 of each class in every run, shuffled (not in class order).
  std::map<std::pair<int, int>, int> run_class;
  for (const Trial& t : trials) ++run_class[{t.run, t.label}];
  for (const auto& [k, v] : run_class) EXPECT_EQ(v, 12);
  int changes = 0;
  for (std::size_t i = 1; i < 48; ++i) changes += trials[i].label != trials[i - 1].label ? 1 : 0;
  EXPECT_GT(changes, 10);
  // Trial timing: cue 2 s after the trial start, 1.25 s long; trials 7.5-8.5 s apart in a run.
  for (const Event& e : rec.events) {
    if (bci2a::class_of_cue(e.code) >= 0) {
      EXPECT_EQ(e.duration, 313);
    }
  }
  for (std::size_t i = 1; i < trials.size(); ++i) {
    if (trials[i].run != trials[i - 1].run) continue;
    const auto gap = trials[i].start_sample - trials[i - 1].start_sample;
    EXPECT_GE(gap, 1875);
    EXPECT_LE(gap, 2125);
  }
}

TEST(Synthetic, EvaluationSessionHasUnknownCuesAndTrueLabels) {
  std::vector<int> labels;
  const Recording& rec = session(2, 'E', 3, 2025, &labels);
  EXPECT_EQ(rec.recording_id, "A02E");
  EXPECT_EQ(count_code(rec, code::kCueUnknown), 288);
  for (std::uint16_t c = code::kCueLeftHand; c <= code::kCueTongue; ++c) EXPECT_EQ(count_code(rec, c), 0);
  ASSERT_EQ(labels.size(), 288u);
  std::map<int, int> counts;
  for (int l : labels) ++counts[l];
  ASSERT_EQ(counts.size(), 4u);
  for (int l = 1; l <= 4; ++l) EXPECT_EQ(counts[l], 72);

  TrialOptions opt;
  opt.include_rejected = true;
  const auto unlabelled = extract_trials(rec, opt);
  EXPECT_TRUE(std::all_of(unlabelled.begin(), unlabelled.end(), [](const Trial& t) { return t.label == -1; }));
  opt.true_labels = labels;
  const auto trials = extract_trials(rec, opt);
  ASSERT_EQ(trials.size(), 288u);
  for (std::size_t i = 0; i < trials.size(); ++i) EXPECT_EQ(trials[i].label, labels[i] - 1);
}

TEST(Synthetic, A04TStyleSessionHasOneEogRun) {
  const Recording& rec = session(4, 'T', 1);
  EXPECT_EQ(count_code(rec, code::kNewRun), 7);
  EXPECT_EQ(count_code(rec, code::kEyesOpen), 0);
  EXPECT_EQ(count_code(rec, code::kEyesClosed), 0);
  EXPECT_EQ(count_code(rec, code::kEyeMovements), 1);
  TrialOptions all;
  all.include_rejected = true;
  const auto trials = extract_trials(rec, all);
  ASSERT_EQ(trials.size(), 288u);
  EXPECT_EQ(trials.front().run, 1);
  EXPECT_EQ(trials.back().run, 6);
  EXPECT_LT(rec.n_samples(), session(1, 'T').n_samples());
}

TEST(Synthetic, ShortSessionHasTheRunsAndTrialsAskedFor) {
  SyntheticOptions opt;
  opt.n_eog_runs = 0;
  opt.trial_runs = 2;
  opt.trials_per_run = 8;
  std::vector<int> labels;
  const Recording rec = synthesize_session(2, 'E', opt, &labels);
  EXPECT_EQ(count_code(rec, code::kNewRun), 2);
  EXPECT_EQ(count_code(rec, code::kTrialStart), 16);
  EXPECT_EQ(count_code(rec, code::kCueUnknown), 16);
  ASSERT_EQ(labels.size(), 16u);
  for (int c = 1; c <= 4; ++c) EXPECT_EQ(std::count(labels.begin(), labels.end(), c), 4) << "class " << c;
  EXPECT_LT(rec.n_samples(), session(2, 'E').n_samples() / 10);
  EXPECT_EQ(rec.n_channels(), 25);
  for (auto [runs, trials] : {std::pair{0, 48}, std::pair{7, 48}, std::pair{6, 6}, std::pair{6, 52}}) {
    opt.trial_runs = runs;
    opt.trials_per_run = trials;
    EXPECT_THROW(synthesize_session(2, 'T', opt), std::invalid_argument) << runs << " runs of " << trials;
  }
}

TEST(Synthetic, DeterministicInSeedSubjectAndSession) {
  SyntheticOptions opt;
  std::vector<int> la, lb;
  const Recording a = synthesize_session(3, 'E', opt, &la);
  const Recording b = synthesize_session(3, 'E', opt, &lb);
  ASSERT_EQ(a.samples.rows(), b.samples.rows());
  EXPECT_TRUE((a.samples.array() == b.samples.array()).all());
  EXPECT_EQ(la, lb);
  ASSERT_EQ(a.events.size(), b.events.size());
  for (std::size_t i = 0; i < a.events.size(); ++i) {
    EXPECT_EQ(a.events[i].code, b.events[i].code);
    EXPECT_EQ(a.events[i].sample, b.events[i].sample);
    EXPECT_EQ(a.events[i].duration, b.events[i].duration);
  }
  EXPECT_EQ(a.start_unix_seconds, b.start_unix_seconds);

  opt.seed = 2026;
  std::vector<int> lc;
  const Recording c = synthesize_session(3, 'E', opt, &lc);
  EXPECT_NE(la, lc);
  const Eigen::Index n = std::min(a.samples.rows(), c.samples.rows());
  EXPECT_FALSE((a.samples.topRows(n).array() == c.samples.topRows(n).array()).all());
  // Another subject or session under the same seed differs too.
  EXPECT_FALSE((session(1, 'T').samples.topRows(1000).array() == session(1, 'E').samples.topRows(1000).array()).all());
}

TEST(Synthetic, SubjectParametersSpreadAndStayInRange) {
  int non_responders = 0;
  std::set<double> depths;
  for (int s = 1; s <= 9; ++s) {
    const SyntheticSubject p = synthetic_subject(s, 2025);
    const SyntheticSubject q = synthetic_subject(s, 2025);
    EXPECT_EQ(p.erd_depth, q.erd_depth);
    EXPECT_EQ(p.subject, s);
    EXPECT_GE(p.erd_depth, 0.05);
    EXPECT_LE(p.erd_depth, 0.5);
    EXPECT_GE(p.erd_probability, 0.7);
    EXPECT_LE(p.erd_probability, 0.95);
    EXPECT_NEAR(p.mu_peak_hz, 11.7, 0.51);
    EXPECT_GE(p.spectral_exponent, 1.2);
    EXPECT_LE(p.spectral_exponent, 2.0);
    EXPECT_GE(p.blink_rate_per_min, 4.5);
    EXPECT_LE(p.blink_rate_per_min, 17.0);
    non_responders += p.erd_depth < 0.21 ? 1 : 0;
    depths.insert(p.erd_depth);
  }
  EXPECT_GE(non_responders, 1);
  EXPECT_LE(non_responders, 2);
  EXPECT_GT(*depths.rbegin() - *depths.begin(), 0.25);
  EXPECT_THROW(synthetic_subject(0), std::invalid_argument);
  EXPECT_THROW(synthesize_session(1, 'X'), std::invalid_argument);
}

TEST(Synthetic, HandImageryDesynchronisesTheContralateralMu) {
  const int subject = most_responsive_subject(2025);
  const Recording& rec = session(subject, 'T');
  const int c3 = rec.find_channel("C3"), c4 = rec.find_channel("C4");
  ASSERT_GE(c3, 0);
  ASSERT_GE(c4, 0);
  double c3_left = 0, c3_right = 0, c4_left = 0, c4_right = 0;
  int n_left = 0, n_right = 0;
  for (const Trial& t : extract_trials(rec)) {
    if (t.label > 1) continue;
    const SampleMatrix w = trial_window(rec, t);
    const double p3 = std::log(band_power(w, c3, 9.0, 13.5)), p4 = std::log(band_power(w, c4, 9.0, 13.5));
    if (t.label == 0) {
      c3_left += p3, c4_left += p4, ++n_left;
    } else {
      c3_right += p3, c4_right += p4, ++n_right;
    }
  }
  c3_left /= n_left, c3_right /= n_right, c4_left /= n_left, c4_right /= n_right;
  // Right-hand imagery: ERD over the left hand area (C3); left-hand imagery: over C4.
  EXPECT_LT(c3_right, c3_left - 0.2);
  EXPECT_LT(c4_left, c4_right - 0.2);
}

TEST(Synthetic, BlinksDominateTheEogChannels) {
  const Recording& rec = session(1, 'T');
  std::int64_t begin = -1, end = -1;
  for (const Event& e : rec.events)
    if (e.code == code::kEyesOpen) begin = e.sample, end = e.sample + e.duration;
  ASSERT_GE(begin, 0);
  const int eog = rec.find_channel("EOG-central"), cz = rec.find_channel("Cz"), fz = rec.find_channel("Fz");
  ASSERT_GE(eog, 0);
  const auto peak = [&](int c) { return rec.samples.block(begin, c, end - begin, 1).cwiseAbs().maxCoeff(); };
  EXPECT_GT(peak(eog), 1.5 * peak(cz));
  EXPECT_GT(peak(eog), 60.0f);
  EXPECT_GT(peak(fz), 0.0f);
  // Eyes closed: posterior alpha grows. Welch estimate (1 s Hann segments) over both runs,
  // since single periodogram bins are far too noisy.
  std::int64_t cb = -1, ce = -1;
  for (const Event& e : rec.events)
    if (e.code == code::kEyesClosed) cb = e.sample, ce = e.sample + e.duration;
  ASSERT_GE(cb, 0);
  const int poz = rec.find_channel("POz");
  const auto alpha = [&](std::int64_t from, std::int64_t to) {
    double total = 0;
    int n = 0;
    for (std::int64_t s = from + 250; s + 250 <= to - 250; s += 250, ++n) {
      const SampleMatrix seg = rec.samples.block(s, 0, 250, 25);
      total += band_power(seg, poz, 9.0, 12.0);
    }
    return total / n;
  };
  EXPECT_GT(alpha(cb, ce), 2.0 * alpha(begin, end));
}
