// WindowStream: decoding windows cut from a chunked stream. The cue windows are compared with
// trial_window() of the same synthetic recording (the offline definition), and damaged
// stretches (gaps, NaN bursts, flat channels) are made by hand so the expected skips can be
// read off the test.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/synthetic.h"
#include "bla_drone/eeg/trials.h"
#include "bla_drone/eeg/window_stream.h"

namespace {

using namespace bla::eeg;

const Recording& session() {
  static const Recording rec = synthesize_session(1, 'T');
  return rec;
}

std::vector<std::string> labels_of(const Recording& rec) {
  std::vector<std::string> out;
  for (const Channel& c : rec.channels) out.push_back(c.label);
  return out;
}

struct Streamed {
  std::vector<StreamWindow> windows;
  std::vector<SkippedWindow> skipped;
};

// Streams rows [begin, end) of `samples` in chunks of `chunk`, each chunk followed by the
// events that start in it (as eeg_replay publishes them), and collects what comes out.
// `columns` reorders the chunk's channels (empty = file order); `drop` leaves out the rows
// [drop_a, drop_b) (a transport gap). Chunk i is stamped 1 s + first_sample * 4 ms.
Streamed stream(const Recording& rec, const SampleMatrix& samples, std::int64_t begin, std::int64_t end,
                int chunk, WindowStream& ws, std::vector<int> columns = {}, std::int64_t drop_a = -1,
                std::int64_t drop_b = -1) {
  if (columns.empty()) {
    columns.resize(static_cast<std::size_t>(samples.cols()));
    std::iota(columns.begin(), columns.end(), 0);
  }
  std::vector<std::string> labels;
  for (int c : columns) labels.push_back(rec.channels[c].label);
  Streamed out;
  SampleMatrix block;
  for (std::int64_t first = begin; first < end; first += chunk) {
    const std::int64_t n = std::min<std::int64_t>(chunk, end - first);
    std::int64_t a = first, b = first + n;  // rows actually sent
    if (drop_a >= 0) {
      if (a >= drop_a && b <= drop_b) continue;
      if (a < drop_a && b > drop_a) b = drop_a;
      if (a < drop_b && b > drop_b && a >= drop_a) a = drop_b;
    }
    block.resize(b - a, static_cast<Eigen::Index>(columns.size()));
    for (std::size_t c = 0; c < columns.size(); ++c)
      block.col(static_cast<Eigen::Index>(c)) = samples.block(a, columns[c], b - a, 1);
    ws.add_chunk(a, block, labels, rec.sample_rate, 1000000000LL + a * 4000000LL);
    for (const Event& e : rec.events)
      if (e.sample >= first && e.sample < first + n) ws.add_event(e.sample, e.code);
    for (StreamWindow& w : ws.take_windows(&out.skipped)) out.windows.push_back(std::move(w));
  }
  return out;
}

// Trials of the session (rejected ones too when asked) whose window lies in [begin, end).
std::vector<Trial> trials_in(const Recording& rec, std::int64_t begin, std::int64_t end, bool rejected) {
  TrialOptions o;
  o.include_rejected = rejected;
  std::vector<Trial> out;
  for (const Trial& t : extract_trials(rec, o))
    if (t.start_sample >= begin && t.start_sample + 1500 <= end) out.push_back(t);
  return out;
}

// A stretch of the session around its first rejected trial: three trials either side.
struct Stretch {
  std::int64_t begin = 0, end = 0;
};
Stretch around_rejected() {
  TrialOptions o;
  o.include_rejected = true;
  const std::vector<Trial> all = extract_trials(session(), o);
  std::size_t i = 3;
  while (i + 4 < all.size() && !all[i].rejected) ++i;
  EXPECT_TRUE(all[i].rejected) << "the synthetic session has no rejected trial";
  return {all[i - 3].start_sample - 250, all[i + 3].start_sample + 1600};
}

WindowStreamOptions cue_options(bool rejected = false) {
  WindowStreamOptions o;
  o.mode = WindowKind::Cue;
  o.include_rejected = rejected;
  return o;
}

WindowStreamOptions sliding_options(double hop) {
  WindowStreamOptions o;
  o.mode = WindowKind::Sliding;
  o.hop_seconds = hop;
  return o;
}

bool all_finite(const SampleMatrix& m) { return m.allFinite(); }

// ---------------------------------------------------------------------------- cue windows

TEST(WindowStream, CueWindowsAreTheTrialWindowsOfTheRecording) {
  const Recording& rec = session();
  const Stretch s = around_rejected();
  // Chunk columns in reverse order (EOG first): windows come back in the 2a order by label.
  std::vector<int> reversed(static_cast<std::size_t>(rec.n_channels()));
  std::iota(reversed.rbegin(), reversed.rend(), 0);
  WindowStream ws(cue_options());
  const Streamed got = stream(rec, rec.samples, s.begin, s.end, 10, ws, reversed);
  const std::vector<Trial> want = trials_in(rec, s.begin, s.end, false);
  ASSERT_EQ(got.windows.size(), want.size());
  ASSERT_GE(want.size(), 6u);
  EXPECT_TRUE(got.skipped.empty()) << got.skipped.front().reason;
  EXPECT_EQ(ws.stats().rejected, 1);
  for (std::size_t i = 0; i < want.size(); ++i) {
    const StreamWindow& w = got.windows[i];
    const SampleMatrix expected = trial_window(rec, want[i]);  // (875, 22)
    ASSERT_EQ(w.window.rows(), 875);
    ASSERT_EQ(w.window.cols(), 22);
    EXPECT_EQ(w.kind, WindowKind::Cue);
    EXPECT_EQ(w.trial_start, want[i].start_sample);
    EXPECT_EQ(w.window_end_sample, want[i].start_sample + 625 + 874);
    EXPECT_EQ(w.true_class, want[i].label);
    EXPECT_GE(w.true_class, 0);
    EXPECT_TRUE(w.window == expected) << "trial " << want[i].index_in_session << ": max |diff| "
                                      << (w.window - expected).cwiseAbs().maxCoeff();
    EXPECT_EQ(w.end_stamp_ns, 1000000000LL + w.window_end_sample * 4000000LL);
  }
}

TEST(WindowStream, RejectedTrialsOnlyWhenAsked) {
  const Recording& rec = session();
  const Stretch s = around_rejected();
  WindowStream ws(cue_options(true));
  const Streamed got = stream(rec, rec.samples, s.begin, s.end, 25, ws);
  const std::vector<Trial> want = trials_in(rec, s.begin, s.end, true);
  ASSERT_EQ(got.windows.size(), want.size());
  EXPECT_EQ(want.size(), trials_in(rec, s.begin, s.end, false).size() + 1);
  for (std::size_t i = 0; i < want.size(); ++i) {
    EXPECT_EQ(got.windows[i].trial_start, want[i].start_sample);
    EXPECT_TRUE(got.windows[i].window == trial_window(rec, want[i]));
  }
  EXPECT_EQ(ws.stats().rejected, 0);
}

TEST(WindowStream, UnknownCueGivesMinusOne) {
  const Recording& rec = session();
  const Stretch s = around_rejected();
  WindowStream ws(cue_options());
  // Events replaced: each cue becomes 783, as in an evaluation session.
  Recording copy;
  copy.channels = rec.channels;
  copy.sample_rate = rec.sample_rate;
  copy.events = rec.events;
  for (Event& e : copy.events)
    if (bci2a::class_of_cue(e.code) >= 0) e.code = bci2a::code::kCueUnknown;
  const Streamed got = stream(copy, rec.samples, s.begin, s.end, 50, ws);
  ASSERT_FALSE(got.windows.empty());
  for (const StreamWindow& w : got.windows) EXPECT_EQ(w.true_class, -1);
}

TEST(WindowStream, EventsBeforeTheirSamplesAndLateEventsWork) {
  const Recording& rec = session();
  const Stretch s = around_rejected();
  WindowStream ws(cue_options());
  // Every event up front (a subscriber that got eeg/events first), then the samples.
  for (const Event& e : rec.events)
    if (e.sample >= s.begin && e.sample < s.end) ws.add_event(e.sample, e.code);
  const Recording none = [&] {
    Recording r;
    r.channels = rec.channels;
    r.sample_rate = rec.sample_rate;
    return r;
  }();
  const Streamed got = stream(none, rec.samples, s.begin, s.end, 100, ws);
  const std::vector<Trial> want = trials_in(rec, s.begin, s.end, false);
  ASSERT_EQ(got.windows.size(), want.size());
  for (std::size_t i = 0; i < want.size(); ++i) EXPECT_EQ(got.windows[i].true_class, want[i].label);
}

// ---------------------------------------------------------------------------- chunk sizes

TEST(WindowStream, ChunkSizesGiveIdenticalWindows) {
  const Recording& rec = session();
  const Stretch s = around_rejected();
  for (WindowKind mode : {WindowKind::Cue, WindowKind::Sliding}) {
    std::vector<Streamed> runs;
    for (int chunk : {1, 10, 333}) {
      WindowStreamOptions o = mode == WindowKind::Cue ? cue_options() : sliding_options(0.5);
      WindowStream ws(o);
      runs.push_back(stream(rec, rec.samples, s.begin, s.end, chunk, ws));
    }
    ASSERT_GT(runs[0].windows.size(), 5u) << to_string(mode);
    for (std::size_t r = 1; r < runs.size(); ++r) {
      ASSERT_EQ(runs[r].windows.size(), runs[0].windows.size()) << to_string(mode) << " run " << r;
      for (std::size_t i = 0; i < runs[0].windows.size(); ++i) {
        const StreamWindow& a = runs[0].windows[i];
        const StreamWindow& b = runs[r].windows[i];
        EXPECT_EQ(a.window_end_sample, b.window_end_sample);
        EXPECT_EQ(a.true_class, b.true_class);
        EXPECT_EQ(a.end_stamp_ns, b.end_stamp_ns);
        EXPECT_TRUE(a.window == b.window) << to_string(mode) << " window " << i;
      }
    }
  }
}

// ---------------------------------------------------------------------------- sliding

TEST(WindowStream, SlidingHopCountAndPositions) {
  const Recording& rec = session();
  const std::int64_t begin = 100000, n = 5000;
  for (double hop : {0.5, 0.3, 1.0}) {
    WindowStream ws(sliding_options(hop));
    const Streamed got = stream(rec, rec.samples, begin, begin + n, 37, ws);
    const std::int64_t h = std::llround(hop * 250);
    const std::int64_t expect = (n - 875) / h + 1;
    ASSERT_EQ(static_cast<std::int64_t>(got.windows.size()), expect) << "hop " << hop;
    EXPECT_TRUE(got.skipped.empty());
    for (std::size_t k = 0; k < got.windows.size(); ++k) {
      const StreamWindow& w = got.windows[k];
      const std::int64_t last = begin + 874 + static_cast<std::int64_t>(k) * h;
      ASSERT_EQ(w.window_end_sample, last);
      EXPECT_EQ(w.kind, WindowKind::Sliding);
      // Channel j of the window is EEG channel j of the recording, rows last-874..last.
      EXPECT_EQ(w.window(0, 0), rec.samples(last - 874, 0));
      EXPECT_EQ(w.window(874, 21), rec.samples(last, 21));
    }
  }
}

TEST(WindowStream, SlidingTrueClassFollowsTheImageryPeriod) {
  const Recording& rec = session();
  const Stretch s = around_rejected();
  WindowStream ws(sliding_options(0.5));
  const Streamed got = stream(rec, rec.samples, s.begin, s.end, 10, ws);
  TrialOptions o;
  o.include_rejected = true;
  const std::vector<Trial> trials = extract_trials(rec, o);
  int labelled = 0;
  for (const StreamWindow& w : got.windows) {
    int want = -1;
    for (const Trial& t : trials)
      if (w.window_end_sample >= t.start_sample + 500 && w.window_end_sample < t.start_sample + 1500)
        want = t.label;
    EXPECT_EQ(w.true_class, want) << "window ending at " << w.window_end_sample;
    labelled += want >= 0;
  }
  EXPECT_GT(labelled, 10);
}

// ---------------------------------------------------------------------------- bad stretches

TEST(WindowStream, GapsAreSkippedWithAReason) {
  const Recording& rec = session();
  const std::int64_t begin = 100000, n = 5000, gap_a = 102000, gap_b = 102010;
  WindowStream ws(sliding_options(0.5));
  const Streamed got = stream(rec, rec.samples, begin, begin + n, 10, ws, {}, gap_a, gap_b);
  // Windows [last - 874, last] that hold any of the 10 missing rows.
  std::int64_t expect_skipped = 0, expect_kept = 0;
  for (std::int64_t last = begin + 874; last < begin + n; last += 125) {
    const bool hit = last >= gap_a && last - 874 < gap_b;
    (hit ? expect_skipped : expect_kept) += 1;
  }
  EXPECT_EQ(static_cast<std::int64_t>(got.skipped.size()), expect_skipped);
  EXPECT_EQ(static_cast<std::int64_t>(got.windows.size()), expect_kept);
  ASSERT_FALSE(got.skipped.empty());
  EXPECT_NE(got.skipped.front().reason.find("gap of 10 missing samples"), std::string::npos)
      << got.skipped.front().reason;
  for (const StreamWindow& w : got.windows)
    EXPECT_TRUE(w.window_end_sample < gap_a || w.window_end_sample - 874 >= gap_b);
  EXPECT_EQ(ws.stats().missing_samples, 10);
}

TEST(WindowStream, NanBurstNeverReachesAWindow) {
  const Recording& rec = session();
  const Stretch s = around_rejected();
  const std::vector<Trial> want = trials_in(rec, s.begin, s.end, false);
  SampleMatrix damaged = rec.samples;
  const int cz = rec.find_channel("Cz");
  const std::int64_t burst = want[1].start_sample + 1000;  // inside trial 1's window
  for (std::int64_t r = burst; r < burst + 20; ++r) damaged(r, cz) = std::numeric_limits<float>::quiet_NaN();
  damaged(burst + 5, cz) = std::numeric_limits<float>::infinity();
  for (WindowKind mode : {WindowKind::Cue, WindowKind::Sliding}) {
    WindowStream ws(mode == WindowKind::Cue ? cue_options() : sliding_options(0.5));
    const Streamed got = stream(rec, damaged, s.begin, s.end, 10, ws);
    for (const StreamWindow& w : got.windows) ASSERT_TRUE(all_finite(w.window)) << w.window_end_sample;
    ASSERT_FALSE(got.skipped.empty()) << to_string(mode);
    for (const SkippedWindow& k : got.skipped) {
      EXPECT_NE(k.reason.find("NaN/Inf in Cz"), std::string::npos) << k.reason;
      if (mode == WindowKind::Cue) {
        EXPECT_NE(k.reason.find("samples " + std::to_string(burst) + ".."), std::string::npos) << k.reason;
      }
    }
    if (mode == WindowKind::Cue) {
      EXPECT_EQ(got.windows.size(), want.size() - 1);
      EXPECT_EQ(got.skipped.size(), 1u);
      for (const StreamWindow& w : got.windows) EXPECT_NE(w.trial_start, want[1].start_sample);
    }
  }
}

TEST(WindowStream, FlatChannelSkippedFromOneSecond) {
  const Recording& rec = session();
  const Stretch s = around_rejected();
  const std::vector<Trial> want = trials_in(rec, s.begin, s.end, false);
  const int c3 = rec.find_channel("C3");
  const auto flatten = [&](std::int64_t from, std::int64_t length) {
    SampleMatrix m = rec.samples;
    for (std::int64_t r = from; r < from + length; ++r) m(r, c3) = 12.5f;
    return m;
  };
  // 1.2 s flat inside trial 2's window: skipped; 0.6 s: kept.
  {
    WindowStream ws(cue_options());
    const Streamed got = stream(rec, flatten(want[2].start_sample + 800, 300), s.begin, s.end, 10, ws);
    EXPECT_EQ(got.windows.size(), want.size() - 1);
    ASSERT_EQ(got.skipped.size(), 1u);
    EXPECT_NE(got.skipped[0].reason.find("flat channel C3 for 1.20 s"), std::string::npos)
        << got.skipped[0].reason;
    EXPECT_EQ(got.skipped[0].window_end_sample, want[2].start_sample + 1499);
  }
  {
    WindowStream ws(cue_options());
    const Streamed got = stream(rec, flatten(want[2].start_sample + 800, 150), s.begin, s.end, 10, ws);
    EXPECT_EQ(got.windows.size(), want.size());
    EXPECT_TRUE(got.skipped.empty());
  }
}

TEST(WindowStream, SampleStampsFollowThePaceOfTheChunkStamps) {
  const Recording& rec = session();
  const std::int64_t begin = 100000;
  WindowStream ws(sliding_options(0.5));
  // A replay at 4x: chunk stamps 1 ms per sample apart, and a last chunk of 7 samples.
  std::vector<StreamWindow> got;
  for (std::int64_t first = begin; first < begin + 1003; first += 10) {
    const std::int64_t n = std::min<std::int64_t>(10, begin + 1003 - first);
    ws.add_chunk(first, rec.samples.middleRows(first, n), labels_of(rec), 250.0,
                 5000000000LL + (first - begin) * 1000000LL);
    for (StreamWindow& w : ws.take_windows()) got.push_back(std::move(w));
  }
  ASSERT_EQ(got.size(), 2u);  // ends at begin + 874 and begin + 999
  for (const StreamWindow& w : got)
    EXPECT_EQ(w.end_stamp_ns, 5000000000LL + (w.window_end_sample - begin) * 1000000LL)
        << w.window_end_sample;
}

// ---------------------------------------------------------------------------- restarts, bad input

TEST(WindowStream, GoingBackRestartsTheStream) {
  const Recording& rec = session();
  const std::int64_t begin = 100000, n = 2000;
  WindowStream ws(sliding_options(0.5));
  Streamed first = stream(rec, rec.samples, begin, begin + n, 10, ws);
  Streamed second = stream(rec, rec.samples, begin, begin + n, 10, ws);  // a replay looping
  EXPECT_EQ(ws.stats().restarts, 1);
  ASSERT_EQ(second.skipped.size(), 1u);
  EXPECT_NE(second.skipped[0].reason.find("stream went back"), std::string::npos);
  ASSERT_EQ(first.windows.size(), second.windows.size());
  for (std::size_t i = 0; i < first.windows.size(); ++i) {
    EXPECT_EQ(first.windows[i].window_end_sample, second.windows[i].window_end_sample);
    EXPECT_TRUE(first.windows[i].window == second.windows[i].window);
  }
}

TEST(WindowStream, MissingChannelsAreNamed) {
  const Recording& rec = session();
  WindowStream ws(cue_options());
  std::vector<std::string> labels = labels_of(rec);
  labels[static_cast<std::size_t>(rec.find_channel("C3"))] = "T7";
  labels[static_cast<std::size_t>(rec.find_channel("Cz"))] = "T8";
  SampleMatrix block = rec.samples.topRows(10);
  try {
    ws.add_chunk(0, block, labels, 250.0);
    FAIL() << "no error for a chunk without C3 and Cz";
  } catch (const WindowStreamError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("lacks the BCI IV 2a channels C3, Cz"), std::string::npos) << what;
    EXPECT_NE(what.find("T7"), std::string::npos) << what;
  }
  EXPECT_EQ(ws.end_sample(), -1);  // the stream is as it was
  // Labels in the file's own style map too ("EEG-C3", numbers with "EEG-Pz" for POz).
  std::vector<std::string> numbered;
  for (int i = 0; i < 22; ++i)
    numbered.push_back(i == 7 ? "EEG-C3" : i == 21 ? "EEG-Pz" : "EEG-" + std::to_string(i));
  for (int i = 0; i < 3; ++i) numbered.push_back(rec.channels[22 + i].label);
  EXPECT_NO_THROW(ws.add_chunk(0, block, numbered, 250.0));
  EXPECT_THROW(ws.add_chunk(10, block, labels_of(rec), 160.0), WindowStreamError);
  EXPECT_THROW(ws.add_chunk(10, block.leftCols(20), labels_of(rec), 250.0), WindowStreamError);
  EXPECT_THROW(WindowStream(sliding_options(0.0)), WindowStreamError);
  EXPECT_THROW(parse_window_kind("trial"), WindowStreamError);
  EXPECT_EQ(parse_window_kind("Sliding"), WindowKind::Sliding);
}

// Indices no stream reaches are refused and leave the stream as it was: a chunk or event
// beyond kMaxSampleIndex (whose arithmetic would overflow), a negative event, an event
// further ahead of the samples than the buffer holds, a flood of trial starts.
TEST(WindowStream, SampleIndicesOutOfRangeAreRefused) {
  const Recording& rec = session();
  WindowStream ws(cue_options());
  const SampleMatrix block = rec.samples.topRows(10);
  EXPECT_THROW(ws.add_chunk(kMaxSampleIndex - 5, block, labels_of(rec), 250.0), WindowStreamError);
  EXPECT_EQ(ws.end_sample(), -1);
  ws.add_chunk(1000, block, labels_of(rec), 250.0);
  EXPECT_THROW(ws.add_event(-1, 768), WindowStreamError);
  EXPECT_THROW(ws.add_event(kMaxSampleIndex + 1, 768), WindowStreamError);
  EXPECT_THROW(ws.add_event(1010 + 3001, 768), WindowStreamError);  // buffer 12 s = 3000 samples
  EXPECT_TRUE(ws.add_event(1010 + 3000, 768));
  EXPECT_FALSE(ws.add_event(1010 + 3000, 768));  // the same trial start twice
  EXPECT_FALSE(ws.add_event(1500, 769));         // a cue without a trial start before it
  EXPECT_FALSE(ws.add_event(1500, 65535));       // not an event of the paradigm
  WindowStream early(cue_options());
  for (int i = 0; i < 4096; ++i) early.add_event(i, 768);  // before any chunk: nothing prunes them
  EXPECT_THROW(early.add_event(5000, 768), WindowStreamError);
  // The stream still works: the trial at 4010 gets its window.
  const std::int64_t start = 4010;
  for (std::int64_t s = 1010; s < start + 1500; s += 10) {
    SampleMatrix b = rec.samples.middleRows(static_cast<Eigen::Index>(s), 10);
    ws.add_chunk(s, b, labels_of(rec), 250.0);
    if (s == start) {
      EXPECT_TRUE(ws.add_event(start + 500, 769));  // its cue, once within reach
    }
  }
  const std::vector<StreamWindow> got = ws.take_windows();
  ASSERT_EQ(got.size(), 1u);
  EXPECT_EQ(got[0].window_end_sample, start + 1499);
  EXPECT_EQ(got[0].true_class, 0);
}

}  // namespace
