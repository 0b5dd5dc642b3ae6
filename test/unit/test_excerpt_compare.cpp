// eeg::excerpt_trials (a run of a session's trials, events moved with the samples) and
// eeg::compare_recordings (a recording against the file it came from): the two ends of the
// calibration loop's round trip.
#include <gtest/gtest.h>

#include <filesystem>

#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/compare.h"
#include "bla_drone/eeg/io.h"
#include "bla_drone/eeg/synthetic.h"
#include "bla_drone/eeg/trials.h"

namespace fs = std::filesystem;
namespace eeg = bla::eeg;
namespace code = bla::eeg::bci2a::code;

namespace {

eeg::Recording short_session() {
  eeg::SyntheticOptions o;
  o.n_eog_runs = 0;
  o.trial_runs = 2;
  o.trials_per_run = 8;
  return eeg::synthesize_session(2, 'T', o);
}

// Every trial, rejected ones included: the excerpt counts them as the file orders them.
std::vector<eeg::Trial> trials_of(const eeg::Recording& rec) {
  eeg::TrialOptions o;
  o.include_rejected = true;
  return eeg::extract_trials(rec, o);
}

}  // namespace

TEST(ExcerptTrials, KeepsTheTrialsAskedForWithTheirEventsAndSignal) {
  const eeg::Recording session = short_session();
  const auto all = trials_of(session);
  ASSERT_EQ(all.size(), 16u);
  // Trials 7..11: across the boundary of the two runs.
  const eeg::Recording part = eeg::excerpt_trials(session, 6, 5, 1.0);
  const auto trials = trials_of(part);
  ASSERT_EQ(trials.size(), 5u);
  const std::int64_t begin = all[6].start_sample - 250;  // the 1 s lead
  EXPECT_EQ(part.n_samples(), all[11].start_sample - begin);
  for (std::size_t i = 0; i < trials.size(); ++i) {
    EXPECT_EQ(trials[i].label, all[6 + i].label) << i;
    EXPECT_EQ(trials[i].start_sample, all[6 + i].start_sample - begin) << i;
  }
  EXPECT_EQ(trials.front().run, 0);
  EXPECT_EQ(trials.back().run, 1);  // the second run's marker came along
  // The signal is the session's, row for row.
  EXPECT_EQ(part.samples.row(0), session.samples.row(begin));
  EXPECT_EQ(part.samples.row(part.n_samples() - 1), session.samples.row(all[11].start_sample - 1));
  EXPECT_EQ(part.n_channels(), session.n_channels());
  EXPECT_EQ(part.patient_id, session.patient_id);
  // It starts a run: the stretch holds a 32766 at its first sample.
  ASSERT_FALSE(part.events.empty());
  EXPECT_EQ(part.events.front().code, code::kNewRun);
  EXPECT_EQ(part.events.front().sample, 0);
}

TEST(ExcerptTrials, TheLastTrialRunsToTheEndAndBadRangesAreRefused) {
  const eeg::Recording session = short_session();
  const eeg::Recording tail = eeg::excerpt_trials(session, 14, 2, 0.0);
  const auto all = trials_of(session);
  EXPECT_EQ(tail.n_samples(), session.n_samples() - all[14].start_sample);
  EXPECT_EQ(trials_of(tail).size(), 2u);
  try {
    eeg::excerpt_trials(session, 10, 7);
    FAIL() << "17 trials of 16";
  } catch (const eeg::EegError& e) {
    EXPECT_NE(std::string(e.what()).find("trials 11..17 asked, the recording has 16"), std::string::npos) << e.what();
  }
  EXPECT_THROW(eeg::excerpt_trials(session, 0, 0), eeg::EegError);
  EXPECT_THROW(eeg::excerpt_trials(session, -1, 2), eeg::EegError);
}

TEST(CompareRecordings, AFileThroughGdfMatchesWithinOneStepAndEveryEventAtItsSample) {
  const eeg::Recording part = eeg::excerpt_trials(short_session(), 0, 4);
  const fs::path file = fs::temp_directory_path() / ("bla_compare_" + std::to_string(::getpid()) + ".gdf");
  eeg::write_gdf(part, file.string());
  const eeg::Recording back = eeg::read_recording(file.string());
  fs::remove(file);
  const eeg::RecordingComparison c = eeg::compare_recordings(back, part);
  EXPECT_EQ(c.offset, 0);
  EXPECT_EQ(c.samples_missing, 0);
  EXPECT_EQ(c.samples_compared, part.n_samples());
  EXPECT_EQ(c.channels_compared, part.n_channels());
  EXPECT_GT(c.worst_difference, 0.0);  // int16 quantisation
  EXPECT_LE(c.worst_in_steps, 0.5 + 1e-3);
  EXPECT_EQ(c.events_source, static_cast<int>(part.events.size()));
  EXPECT_EQ(c.events_matched, c.events_source);
  EXPECT_EQ(c.events_missing, 0);
  EXPECT_EQ(c.events_extra, 0);
}

TEST(CompareRecordings, FindsTheOffsetAndCountsWhatIsWrong) {
  const eeg::Recording source = eeg::excerpt_trials(short_session(), 0, 4);
  // A "recording" that started 100 samples late, lost its tail, has one event moved by 3
  // samples, one missing, one invented, and a sample 2 uV off.
  eeg::Recording rec = source;
  rec.samples = source.samples.middleRows(100, source.n_samples() - 300);
  rec.samples(50, 3) += 2.0f;
  rec.events.clear();
  for (const eeg::Event& e : source.events)
    if (e.sample >= 100 && e.sample < 100 + rec.n_samples()) rec.events.push_back({e.code, e.sample - 100, e.duration, ""});
  ASSERT_GE(rec.events.size(), 4u);
  rec.events[1].sample += 3;
  const std::uint16_t dropped_code = rec.events[2].code;
  rec.events.erase(rec.events.begin() + 2);
  rec.events.push_back({dropped_code == 770 ? std::uint16_t{771} : std::uint16_t{770}, 10, 0, ""});

  const eeg::RecordingComparison c = eeg::compare_recordings(rec, source, -1, 3);
  EXPECT_EQ(c.offset, 100);
  EXPECT_EQ(c.samples_missing, 200);
  EXPECT_NEAR(c.worst_difference, 2.0, 1e-4);
  EXPECT_EQ(c.worst_channel, source.channels[3].label);
  EXPECT_NEAR(c.worst_in_steps, 2.0 / eeg::int16_step(rec.channels[3]), 1e-2);
  EXPECT_EQ(c.events_missing, 1);
  EXPECT_EQ(c.events_extra, 1);
  EXPECT_EQ(c.worst_event_offset, 3);
  // Without tolerance the moved event no longer matches.
  const eeg::RecordingComparison strict = eeg::compare_recordings(rec, source, 100, 0);
  EXPECT_EQ(strict.events_missing, 2);
  EXPECT_EQ(strict.events_extra, 2);
}

TEST(CompareRecordings, RefusesRecordingsWithNothingInCommon) {
  const eeg::Recording source = eeg::excerpt_trials(short_session(), 0, 2);
  eeg::Recording other = source;
  for (auto& ch : other.channels) ch.label = "X" + ch.label;
  EXPECT_THROW(eeg::compare_recordings(other, source), eeg::EegError);
  eeg::Recording slow = source;
  slow.sample_rate = 128;
  EXPECT_THROW(eeg::compare_recordings(slow, source), eeg::EegError);
}
