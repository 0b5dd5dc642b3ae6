// The Graz cue schedule (eeg/cue_paradigm.h): balanced shuffled classes per run, the trial
// timing of BCI IV 2a, breaks in [1.5, 2.5] s, determinism in the seed, the markers and the
// screen at each moment, and a schedule read back from a recording's events.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <stdexcept>
#include <vector>

#include "bla_drone/eeg/acquisition_clock.h"
#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/cue_paradigm.h"
#include "bla_drone/eeg/synthetic.h"

namespace {

using namespace bla::eeg;
namespace code = bci2a::code;

TEST(CueParadigm, ClassesBalancedAndShuffledInEveryRun) {
  CueParadigmOptions o;
  o.seed = 7;
  const CueSchedule s = make_cue_schedule(o);
  ASSERT_EQ(s.run_starts.size(), 6u);
  ASSERT_EQ(s.trials.size(), 288u);
  std::vector<std::vector<int>> orders(6);
  for (const CueTrial& t : s.trials) orders.at(t.run).push_back(t.class_index);
  for (const auto& order : orders) {
    ASSERT_EQ(order.size(), 48u);
    std::array<int, 4> count{};
    for (int c : order) count.at(c)++;
    EXPECT_EQ(count, (std::array<int, 4>{12, 12, 12, 12}));
  }
  // Shuffled: not sorted, and the runs do not all repeat one order.
  EXPECT_FALSE(std::is_sorted(orders[0].begin(), orders[0].end()));
  EXPECT_NE(orders[0], orders[1]);
}

TEST(CueParadigm, TimingWindowsAndBreaks) {
  CueParadigmOptions o;
  o.runs = 2;
  o.trials_per_run = 8;
  o.seed = 3;
  o.start_delay = 1.0;
  const CueSchedule s = make_cue_schedule(o);
  ASSERT_EQ(s.trials.size(), 16u);
  EXPECT_DOUBLE_EQ(s.run_starts[0], 1.0);
  EXPECT_DOUBLE_EQ(s.trials[0].start, 1.0 + bci2a::kRunLeadIn);
  double lo = 10, hi = 0;
  for (std::size_t i = 0; i < s.trials.size(); ++i) {
    const CueTrial& t = s.trials[i];
    EXPECT_GE(t.break_after, 1.5);
    EXPECT_LE(t.break_after, 2.5);
    lo = std::min(lo, t.break_after);
    hi = std::max(hi, t.break_after);
    if (i + 1 < s.trials.size() && s.trials[i + 1].run == t.run) {
      EXPECT_NEAR(s.trials[i + 1].start - t.start, 6.0 + t.break_after, 1e-9);
    }
  }
  EXPECT_GT(hi - lo, 0.3);  // randomised, not a constant break
  // Run 2 starts after run 1's last break and tail.
  const CueTrial& last_of_first = s.trials[7];
  EXPECT_NEAR(s.run_starts[1], last_of_first.start + 6.0 + last_of_first.break_after + bci2a::kRunTail, 1e-9);
  EXPECT_GT(s.end, s.trials.back().start + 6.0);

  // The screen: blank before, cross from 0 s, arrow during [2, 3.25) s, cross to 6 s, blank in the break.
  const CueTrial& t = s.trials[3];
  EXPECT_EQ(cue_frame_at(s, 0.5).display, CueFrame::Display::Blank);
  EXPECT_EQ(cue_frame_at(s, 0.5).run, -1);
  EXPECT_EQ(cue_frame_at(s, t.start - 0.01).display, CueFrame::Display::Blank);
  EXPECT_EQ(cue_frame_at(s, t.start).display, CueFrame::Display::Fixation);
  EXPECT_EQ(cue_frame_at(s, t.start).trial, 3);
  EXPECT_EQ(cue_frame_at(s, t.start + 1.99).display, CueFrame::Display::Fixation);
  const CueFrame arrow = cue_frame_at(s, t.start + 2.0);
  EXPECT_EQ(arrow.display, CueFrame::Display::Arrow);
  EXPECT_EQ(arrow.class_index, t.class_index);
  EXPECT_EQ(cue_frame_at(s, t.start + 3.24).display, CueFrame::Display::Arrow);
  EXPECT_EQ(cue_frame_at(s, t.start + 3.26).display, CueFrame::Display::Fixation);
  EXPECT_EQ(cue_frame_at(s, t.start + 5.99).display, CueFrame::Display::Fixation);
  EXPECT_EQ(cue_frame_at(s, t.start + 6.01).display, CueFrame::Display::Blank);
  EXPECT_EQ(cue_frame_at(s, t.start + 6.01).run, 0);
  EXPECT_EQ(cue_frame_at(s, s.end + 1).run, -1);
}

TEST(CueParadigm, MarkersInOrderWithCodesAndDurations) {
  CueParadigmOptions o;
  o.runs = 2;
  o.trials_per_run = 4;
  const CueSchedule s = make_cue_schedule(o);
  const std::vector<CueMarker> m = cue_markers(s);
  ASSERT_EQ(m.size(), 2u + 2 * 8u);
  EXPECT_EQ(m[0].code, code::kNewRun);
  EXPECT_EQ(m[1].code, code::kTrialStart);
  EXPECT_DOUBLE_EQ(m[1].duration, 6.0);
  EXPECT_EQ(m[2].code, bci2a::cue_of_class(s.trials[0].class_index));
  EXPECT_DOUBLE_EQ(m[2].time, s.trials[0].start + 2.0);
  EXPECT_DOUBLE_EQ(m[2].duration, 1.25);
  for (std::size_t i = 1; i < m.size(); ++i) EXPECT_LE(m[i - 1].time, m[i].time);
}

TEST(CueParadigm, SameSeedSameScheduleOtherSeedOther) {
  CueParadigmOptions o;
  o.seed = 11;
  const CueSchedule a = make_cue_schedule(o), b = make_cue_schedule(o);
  ASSERT_EQ(a.trials.size(), b.trials.size());
  for (std::size_t i = 0; i < a.trials.size(); ++i) {
    EXPECT_EQ(a.trials[i].class_index, b.trials[i].class_index);
    EXPECT_EQ(a.trials[i].start, b.trials[i].start);
    EXPECT_EQ(a.trials[i].break_after, b.trials[i].break_after);
  }
  o.seed = 12;
  const CueSchedule c = make_cue_schedule(o);
  int same = 0;
  for (std::size_t i = 0; i < a.trials.size(); ++i) same += a.trials[i].class_index == c.trials[i].class_index;
  EXPECT_LT(same, 200);  // about 72 of 288 by chance
}

TEST(CueParadigm, BadOptionsAreRejected) {
  CueParadigmOptions o;
  o.trials_per_run = 10;
  EXPECT_THROW(make_cue_schedule(o), std::invalid_argument);
  o.trials_per_run = 0;
  EXPECT_THROW(make_cue_schedule(o), std::invalid_argument);
  o.trials_per_run = 4;
  o.runs = 0;
  EXPECT_THROW(make_cue_schedule(o), std::invalid_argument);
}

TEST(CueParadigm, ScheduleFromARecordingMatchesItsEvents) {
  SyntheticOptions so;
  so.trial_runs = 2;
  so.trials_per_run = 8;
  const Recording rec = synthesize_session(1, 'T', so);
  const CueSchedule s = cue_schedule_from_events(rec.events, rec.sample_rate, rec.source);
  ASSERT_EQ(s.trials.size(), 16u);
  // Each 768 and cue of the recording appears among the markers at the same sample.
  std::vector<Event> want;
  for (const Event& e : rec.events)
    if (e.code == code::kTrialStart || bci2a::class_of_cue(e.code) >= 0) want.push_back(e);
  std::vector<CueMarker> got;
  for (const CueMarker& m : cue_markers(s))
    if (m.code != code::kNewRun) got.push_back(m);
  ASSERT_EQ(got.size(), want.size());
  for (std::size_t i = 0; i < got.size(); ++i) {
    EXPECT_EQ(got[i].code, want[i].code) << i;
    EXPECT_EQ(std::llround(got[i].time * rec.sample_rate), want[i].sample) << i;
  }
  // The session's trial runs start with a 32766, and the trials of the last run belong to it.
  EXPECT_EQ(s.trials.back().run, static_cast<int>(s.run_starts.size()) - 1);
  // An evaluation session's cues are unknown (783), class -1.
  const Recording e = synthesize_session(1, 'E', so);
  const CueSchedule se = cue_schedule_from_events(e.events, e.sample_rate, e.source);
  for (const CueTrial& t : se.trials) EXPECT_EQ(t.class_index, -1);
  int unknown = 0;
  for (const CueMarker& m : cue_markers(se)) unknown += m.code == code::kCueUnknown;
  EXPECT_EQ(unknown, 16);
  EXPECT_THROW(cue_schedule_from_events({}, 250.0, "empty"), EegError);
}

}  // namespace

namespace {

using bla::eeg::AcquisitionClock;

// A stream replayed at speed 10: 250 Hz of samples, chunks of 10 every 4 ms of stamp time.
TEST(AcquisitionClock, MeasuresTheStreamRateAndMapsBothWays) {
  AcquisitionClock c;
  EXPECT_FALSE(c.valid());
  const std::int64_t t0 = 1'000'000'000'000;
  for (int i = 0; i <= 400; ++i) c.observe(5000 + 10 * i, t0 + i * 4'000'000, 250.0);  // 1.6 s
  ASSERT_TRUE(c.valid());
  EXPECT_NEAR(c.samples_per_second(), 2500.0, 1e-6);
  const std::int64_t last = t0 + 400 * 4'000'000;
  EXPECT_EQ(c.sample_at(last), 9000);
  EXPECT_EQ(c.sample_at(last + 2'000'000), 9005);  // 2 ms later: 5 samples at 2500/s
  EXPECT_EQ(c.stamp_of(9000), last);
  EXPECT_EQ(c.sample_at(c.stamp_of(12345)), 12345);
  // A restart re-anchors, and before 50 ms of stamps the nominal rate holds.
  c.observe(0, last + 1, 250.0);
  EXPECT_DOUBLE_EQ(c.samples_per_second(), 250.0);
  EXPECT_EQ(c.sample_at(last + 1 + 1'000'000'000), 250);
  c.observe(10, last + 1 + 40'000'000, 250.0);  // 40 ms: still nominal
  EXPECT_DOUBLE_EQ(c.samples_per_second(), 250.0);
  c.observe(250, last + 1 + 100'000'000, 250.0);  // 250 samples in 0.1 s: speed 10
  EXPECT_NEAR(c.samples_per_second(), 2500.0, 1e-6);
}

}  // namespace
