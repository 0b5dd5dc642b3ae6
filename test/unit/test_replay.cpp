// The replay core: chunking, data-quality scanning, pacing and source parsing, on small
// hand-made recordings so that every expected number can be read off the test.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <limits>
#include <numeric>
#include <random>

#include "bla_drone/eeg/io.h"
#include "bla_drone/eeg/replay.h"
#include "bla_drone/eeg/synthetic.h"

namespace {

using namespace bla::eeg;

// n samples x labels.size() channels; sample r of channel c = r * 100 + c, so a value names
// its own position.
Recording make_recording(std::int64_t n, std::vector<std::string> labels = {"C3", "Cz", "C4"},
                         double rate = 250.0) {
  Recording rec;
  rec.source = "test";
  rec.sample_rate = rate;
  for (const auto& l : labels) rec.channels.push_back(Channel{l});
  rec.samples.resize(n, static_cast<Eigen::Index>(labels.size()));
  for (std::int64_t r = 0; r < n; ++r)
    for (Eigen::Index c = 0; c < rec.samples.cols(); ++c)
      rec.samples(r, c) = static_cast<float>(r * 100 + c);
  return rec;
}

Recording noise_recording(std::int64_t n, int channels, std::uint32_t seed = 1) {
  std::vector<std::string> labels;
  for (int c = 0; c < channels; ++c) labels.push_back("ch" + std::to_string(c));
  Recording rec = make_recording(n, labels);
  std::mt19937 gen(seed);
  std::normal_distribution<float> g(0.f, 15.f);
  for (std::int64_t r = 0; r < n; ++r)
    for (int c = 0; c < channels; ++c) rec.samples(r, c) = g(gen);
  return rec;
}

std::vector<ChunkView> all_chunks(Chunker& chunker, std::size_t limit = 1000000) {
  std::vector<ChunkView> out;
  ChunkView v;
  while (out.size() < limit && chunker.next(v)) out.push_back(v);
  return out;
}

// ---------------------------------------------------------------------------- chunking

TEST(Chunker, EverySampleExactlyOnceInOrderWithPartialLastChunk) {
  const Recording rec = make_recording(1003);
  ChunkerOptions o;
  o.chunk_size = 10;
  Chunker chunker(rec, o);
  std::int64_t expected = 0;
  int chunks = 0;
  ChunkView v;
  while (chunker.next(v)) {
    ++chunks;
    EXPECT_EQ(v.first_sample, expected);
    EXPECT_EQ(v.stream_sample, expected);
    EXPECT_EQ(v.n_channels, 3);
    for (int r = 0; r < v.n_samples; ++r)
      for (int c = 0; c < 3; ++c) ASSERT_EQ(v.at(r, c), rec.samples(expected + r, c));
    expected += v.n_samples;
    EXPECT_EQ(v.ends_pass, expected == 1003);
    if (!v.ends_pass) {
      EXPECT_EQ(v.n_samples, 10);
    }
  }
  EXPECT_EQ(expected, 1003);
  EXPECT_EQ(chunks, 101);
  EXPECT_EQ(v.n_samples, 3);  // the last, partial chunk
  EXPECT_FALSE(chunker.next(v));
}

TEST(Chunker, AllChannelsPointIntoTheRecording) {
  const Recording rec = make_recording(100);
  Chunker chunker(rec, ChunkerOptions{});
  ChunkView v;
  ASSERT_TRUE(chunker.next(v));
  ASSERT_TRUE(chunker.next(v));
  // No copy: the chunk is the recording's own row block.
  EXPECT_EQ(v.data, rec.samples.data() + 10 * 3);
}

TEST(Chunker, EventsLandInTheChunkOfTheirSample) {
  Recording rec = make_recording(100);
  // Unsorted on purpose: the chunker must not rely on the reader's order.
  rec.events = {{769, 25, 312, ""}, {768, 0, 0, ""}, {770, 9, 0, ""}, {771, 10, 0, ""},
                {772, 99, 0, ""}, {1023, 100, 0, "end"}};
  ChunkerOptions o;
  o.chunk_size = 10;
  Chunker chunker(rec, o);
  std::vector<std::pair<std::uint16_t, std::int64_t>> seen;
  ChunkView v;
  while (chunker.next(v)) {
    for (std::size_t i = 0; i < v.n_events; ++i) {
      const Event& e = v.events[i];
      if (e.sample < rec.n_samples()) {
        EXPECT_GE(e.sample, v.first_sample);
        EXPECT_LT(e.sample, v.first_sample + v.n_samples);
      } else {
        EXPECT_TRUE(v.ends_pass) << "an end-of-recording event goes with the last chunk";
      }
      seen.emplace_back(e.code, e.sample);
    }
  }
  const std::vector<std::pair<std::uint16_t, std::int64_t>> want = {
      {768, 0}, {770, 9}, {771, 10}, {769, 25}, {772, 99}, {1023, 100}};
  EXPECT_EQ(seen, want);
}

TEST(Chunker, StartOffsetSkipsSamplesAndEarlierEvents) {
  Recording rec = make_recording(100);
  rec.events = {{768, 5, 0, ""}, {769, 42, 0, ""}, {770, 43, 0, ""}};
  ChunkerOptions o;
  o.chunk_size = 8;
  o.start_sample = 42;
  Chunker chunker(rec, o);
  const auto chunks = all_chunks(chunker);
  ASSERT_FALSE(chunks.empty());
  EXPECT_EQ(chunks.front().first_sample, 42);
  EXPECT_EQ(chunks.front().stream_sample, 0);
  EXPECT_FLOAT_EQ(chunks.front().at(0, 0), 4200.f);
  std::int64_t total = 0;
  std::size_t events = 0;
  for (const auto& c : chunks) {
    total += c.n_samples;
    events += c.n_events;
  }
  EXPECT_EQ(total, 58);
  EXPECT_EQ(events, 2u);  // 768 at 5 lies before the offset
  EXPECT_EQ(chunks.front().n_events, 2u);
  EXPECT_EQ(chunks.front().events[0].code, 769);
  EXPECT_EQ(chunks.back().n_samples, 58 % 8);
}

TEST(Chunker, LoopRestartsAtTheOffsetAndStreamCountKeepsGoing) {
  Recording rec = make_recording(25);
  rec.events = {{768, 2, 0, ""}, {769, 20, 0, ""}};
  ChunkerOptions o;
  o.chunk_size = 10;
  o.loop = true;
  o.start_sample = 5;
  Chunker chunker(rec, o);
  const auto chunks = all_chunks(chunker, 7);  // 2 chunks per pass (10 + 10)
  ASSERT_EQ(chunks.size(), 7u);
  std::int64_t stream = 0;
  for (std::size_t i = 0; i < chunks.size(); ++i) {
    const auto& c = chunks[i];
    EXPECT_EQ(c.pass, static_cast<int>(i / 2));
    EXPECT_EQ(c.first_sample, i % 2 == 0 ? 5 : 15);
    EXPECT_EQ(c.n_samples, 10);
    EXPECT_EQ(c.ends_pass, i % 2 == 1);
    EXPECT_EQ(c.stream_sample, stream);
    stream += c.n_samples;
    // 769 at 20 comes once per pass, in the second chunk; 768 at 2 never (before offset).
    EXPECT_EQ(c.n_events, i % 2 == 1 ? 1u : 0u);
  }
  EXPECT_FLOAT_EQ(chunks[2].at(0, 1), 501.f);  // pass 2 starts at row 5 again
}

TEST(Chunker, ChannelSubsetInGivenOrder) {
  const Recording rec = make_recording(30, {"Fz", "C3", "Cz", "C4", "Pz"});
  ChunkerOptions o;
  o.chunk_size = 7;
  o.columns = resolve_channels(rec, {"C4", "EEG-Fz", "cz"});
  ASSERT_EQ(o.columns, (std::vector<int>{3, 0, 2}));
  Chunker chunker(rec, o);
  // A subset is gathered into one reused buffer: check each chunk before the next call.
  std::int64_t row = 0;
  int chunks = 0;
  ChunkView c;
  while (chunker.next(c)) {
    ++chunks;
    EXPECT_EQ(c.n_channels, 3);
    for (int r = 0; r < c.n_samples; ++r, ++row) {
      EXPECT_FLOAT_EQ(c.at(r, 0), row * 100 + 3);
      EXPECT_FLOAT_EQ(c.at(r, 1), row * 100 + 0);
      EXPECT_FLOAT_EQ(c.at(r, 2), row * 100 + 2);
    }
  }
  EXPECT_EQ(chunks, 5);
  EXPECT_EQ(row, 30);
}

TEST(Chunker, RejectsImpossibleOptions) {
  const Recording rec = make_recording(30);
  ChunkerOptions o;
  o.chunk_size = 0;
  EXPECT_THROW(Chunker(rec, o), ReplayError);
  o.chunk_size = 10;
  o.start_sample = 30;
  EXPECT_THROW(Chunker(rec, o), ReplayError);
  o.start_sample = 0;
  o.columns = {0, 3};
  EXPECT_THROW(Chunker(rec, o), ReplayError);
}

TEST(Channels, UnknownChannelNamed) {
  const Recording rec = make_recording(10);
  try {
    resolve_channels(rec, {"C3", "Xy", "Q1"});
    FAIL() << "no throw";
  } catch (const ReplayError& e) {
    const std::string msg = e.what();
    EXPECT_NE(msg.find("Xy"), std::string::npos) << msg;
    EXPECT_NE(msg.find("Q1"), std::string::npos) << msg;
    EXPECT_EQ(msg.find('\n'), std::string::npos);
  }
  EXPECT_EQ(split_channel_list(" C3, Cz,,C4 "), (std::vector<std::string>{"C3", "Cz", "C4"}));
}

// ---------------------------------------------------------------------------- quality

std::vector<QualityWarning> scan_all(const Recording& rec, int chunk_size, QualityOptions q = {}) {
  ChunkerOptions o;
  o.chunk_size = chunk_size;
  Chunker chunker(rec, o);
  std::vector<std::string> labels;
  for (const auto& ch : rec.channels) labels.push_back(ch.label);
  QualityScanner scanner(labels, rec.sample_rate, q);
  std::vector<QualityWarning> out;
  ChunkView v;
  while (chunker.next(v)) scanner.scan(v, out);
  scanner.flush(out);
  return out;
}

TEST(Quality, CleanDataGivesNothing) {
  EXPECT_TRUE(scan_all(noise_recording(5000, 8), 10).empty());
  // A ramp never repeats a value either.
  EXPECT_TRUE(scan_all(make_recording(5000), 10).empty());
}

TEST(Quality, NanBurstFoundWithSampleDurationAndChannel) {
  Recording rec = noise_recording(2000, 4);
  rec.channels[2].label = "Cz";
  // 13 samples of NaN then 4 of +Inf on Cz from row 1234: one non-finite run of 17,
  // straddling chunk boundaries (chunks of 10).
  for (int r = 1234; r < 1247; ++r) rec.samples(r, 2) = std::numeric_limits<float>::quiet_NaN();
  for (int r = 1247; r < 1251; ++r) rec.samples(r, 2) = std::numeric_limits<float>::infinity();
  const auto w = scan_all(rec, 10);
  ASSERT_EQ(w.size(), 1u);
  EXPECT_EQ(w[0].kind, QualityWarning::Kind::NonFinite);
  EXPECT_EQ(w[0].sample, 1234);
  EXPECT_EQ(w[0].n_samples, 17);
  EXPECT_EQ(w[0].columns, std::vector<int>{2});
  EXPECT_EQ(w[0].label, "nan_burst Cz");
}

TEST(Quality, FlatLineFoundOnlyFromThreshold) {
  Recording rec = noise_recording(3000, 3);
  rec.channels[0].label = "Fz";
  // 0.2 s at 250 Hz = 50 samples: 60 equal samples are flat, 49 are not.
  for (int r = 500; r < 560; ++r) rec.samples(r, 0) = 12.5f;
  for (int r = 1500; r < 1549; ++r) rec.samples(r, 1) = -3.f;
  const auto w = scan_all(rec, 10);
  ASSERT_EQ(w.size(), 1u);
  EXPECT_EQ(w[0].kind, QualityWarning::Kind::Flat);
  EXPECT_EQ(w[0].sample, 500);
  EXPECT_EQ(w[0].n_samples, 60);
  EXPECT_EQ(w[0].label, "flat_line Fz");
  // The threshold is configurable.
  QualityOptions q;
  q.flat_seconds = 0.1;
  EXPECT_EQ(scan_all(rec, 10, q).size(), 2u);
}

TEST(Quality, SimultaneousRunsAreOneWarningNamingAllChannels) {
  Recording rec = noise_recording(1000, 4);
  for (int c : {0, 3})
    for (int r = 100; r < 130; ++r) rec.samples(r, c) = std::numeric_limits<float>::quiet_NaN();
  const auto w = scan_all(rec, 7);
  ASSERT_EQ(w.size(), 1u);
  EXPECT_EQ(w[0].columns, (std::vector<int>{0, 3}));
  EXPECT_EQ(w[0].label, "nan_burst ch0,ch3");
  EXPECT_EQ(w[0].n_samples, 30);
}

TEST(Quality, LongRunReportedInStretchesBeforeItEnds) {
  Recording rec = noise_recording(2000, 2);
  for (int r = 100; r < 700; ++r) rec.samples(r, 1) = 0.f;  // 2.4 s dead electrode
  ChunkerOptions o;
  Chunker chunker(rec, o);
  QualityScanner scanner({"a", "b"}, 250.0);
  std::vector<QualityWarning> w;
  ChunkView v;
  std::int64_t first_report_row = -1;
  while (chunker.next(v)) {
    scanner.scan(v, w);
    if (!w.empty() && first_report_row < 0) first_report_row = v.first_sample + v.n_samples;
  }
  // Stretches of 1 s (250 samples) tile the run: 250 + 250 + 100.
  ASSERT_EQ(w.size(), 3u);
  EXPECT_EQ(w[0].sample, 100);
  EXPECT_EQ(w[0].n_samples, 250);
  EXPECT_EQ(w[1].sample, 350);
  EXPECT_EQ(w[2].sample, 600);
  EXPECT_EQ(w[2].n_samples, 100);
  EXPECT_LE(first_report_row, 100 + 250 + 10) << "known within max_report_seconds";
}

TEST(Quality, RunAtTheEndOfAPassIsClosedThere) {
  Recording rec = noise_recording(200, 1);
  for (int r = 150; r < 200; ++r) rec.samples(r, 0) = 1.f;
  ChunkerOptions o;
  o.loop = true;
  Chunker chunker(rec, o);
  QualityScanner scanner({"a"}, 250.0);
  std::vector<QualityWarning> w;
  ChunkView v;
  for (int i = 0; i < 40; ++i) {  // two passes
    ASSERT_TRUE(chunker.next(v));
    scanner.scan(v, w);
  }
  ASSERT_EQ(w.size(), 2u);  // once per pass, not stitched to the next pass's start
  EXPECT_EQ(w[0].sample, 150);
  EXPECT_EQ(w[0].n_samples, 50);
  EXPECT_EQ(w[1].stream_sample, 350);
}

TEST(Quality, BadOptionsRejected) {
  QualityOptions q;
  q.flat_seconds = 0;
  EXPECT_THROW(QualityScanner({"a"}, 250.0, q), ReplayError);
  EXPECT_THROW(QualityScanner({"a"}, 0.0), ReplayError);
}

// ---------------------------------------------------------------------------- sources

TEST(Source, ParsesSyntheticNames) {
  for (const char* text : {"synthetic:A01T", "synthetic:a1t", "synthetic:1T", "synthetic:1"}) {
    const auto s = ReplaySource::parse(text);
    EXPECT_EQ(s.kind, ReplaySource::Kind::Synthetic) << text;
    EXPECT_EQ(s.subject, 1) << text;
    EXPECT_EQ(s.session, 'T') << text;
  }
  const auto e = ReplaySource::parse("synthetic:9E");
  EXPECT_EQ(e.subject, 9);
  EXPECT_EQ(e.session, 'E');
  EXPECT_EQ(e.describe(), "synthetic:A09E");
  const auto f = ReplaySource::parse(" /data/A01T.gdf ");
  EXPECT_EQ(f.kind, ReplaySource::Kind::File);
  EXPECT_EQ(f.path, "/data/A01T.gdf");
}

TEST(Source, ParseErrorsNameTheText) {
  for (const std::string text : {"synthetic:A10T", "synthetic:A0T", "synthetic:A01X", "synthetic:",
                                  "synthetic:A01TT", "synthetic:0E"}) {
    try {
      ReplaySource::parse(text);
      FAIL() << text << " accepted";
    } catch (const ReplayError& e) {
      EXPECT_NE(std::string(e.what()).find(text), std::string::npos) << e.what();
    }
  }
  EXPECT_THROW(ReplaySource::parse("  "), ReplayError);
}

TEST(Source, MissingFileNamed) {
  try {
    load_source(ReplaySource::parse("/nonexistent/A01T.gdf"));
    FAIL() << "no throw";
  } catch (const ReplayError& e) {
    EXPECT_NE(std::string(e.what()).find("/nonexistent/A01T.gdf"), std::string::npos);
  }
}

TEST(Source, NonEegFileNamed) {
  const std::string path = ::testing::TempDir() + "replay_not_eeg.gdf";
  {
    std::FILE* f = std::fopen(path.c_str(), "w");
    ASSERT_NE(f, nullptr);
    std::fputs("plain text, not a recording\n", f);
    std::fclose(f);
  }
  try {
    load_source(ReplaySource::parse(path));
    FAIL() << "no throw";
  } catch (const std::exception& e) {
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
  }
  std::remove(path.c_str());
}

TEST(Source, SpeedText) {
  EXPECT_EQ(parse_speed("max"), 0.0);
  EXPECT_EQ(parse_speed("MAX"), 0.0);
  EXPECT_EQ(parse_speed("2.5"), 2.5);
  EXPECT_EQ(parse_speed("0"), 0.0);
  EXPECT_THROW(parse_speed("-1"), ReplayError);
  EXPECT_THROW(parse_speed("fast"), ReplayError);
  EXPECT_THROW(parse_speed("2x"), ReplayError);
}

// ---------------------------------------------------------------------------- replay

TEST(Replay, ImpossibleParametersNamed) {
  const auto expect_error = [](ReplayConfig c, const std::string& word) {
    try {
      Replay r(make_recording(2500), c);
      FAIL() << "accepted, expected an error about " << word;
    } catch (const ReplayError& e) {
      EXPECT_NE(std::string(e.what()).find(word), std::string::npos) << e.what();
    }
  };
  ReplayConfig c;
  c.chunk_size = 0;
  expect_error(c, "chunk_size");
  c = {};
  c.speed = -2;
  expect_error(c, "speed");
  c = {};
  c.start_offset = 10.0;  // the recording is 10 s long
  expect_error(c, "start_offset");
  c = {};
  c.channels = {"C3", "Oz"};
  expect_error(c, "Oz");
}

TEST(Replay, StepsCarryChunksAndWarnings) {
  Recording rec = noise_recording(1000, 3);
  for (int r = 300; r < 320; ++r) rec.samples(r, 1) = std::numeric_limits<float>::quiet_NaN();
  rec.events = {{768, 500, 0, ""}};
  ReplayConfig c;
  c.start_offset = 0.4;  // row 100
  c.channels = {"ch1"};
  Replay replay(std::move(rec), c);
  EXPECT_EQ(replay.start_sample(), 100);
  EXPECT_EQ(replay.channel_labels(), std::vector<std::string>{"ch1"});
  ReplayStep step;
  std::int64_t samples = 0;
  std::size_t events = 0, warnings = 0;
  while (replay.next(step)) {
    samples += step.chunk.n_samples;
    events += step.chunk.n_events;
    for (const auto& w : step.warnings) {
      ++warnings;
      EXPECT_EQ(w.sample, 300);
      EXPECT_EQ(w.stream_sample, 200);
      EXPECT_EQ(w.label, "nan_burst ch1");
    }
  }
  EXPECT_EQ(samples, 900);
  EXPECT_EQ(events, 1u);
  EXPECT_EQ(warnings, 1u);
  EXPECT_NE(replay.summary().find("1 channel"), std::string::npos) << replay.summary();
}

}  // namespace

namespace {

int count_code(const bla::eeg::Recording& rec, std::uint16_t code) {
  int n = 0;
  for (const auto& e : rec.events) n += e.code == code;
  return n;
}

TEST(TrueLabels, AnEvaluationSessionGetsItsTrueClassesAttached) {
  using bla::eeg::ReplaySource;
  const auto source = ReplaySource::parse("synthetic:A02E");
  const auto plain = bla::eeg::load_source(source, 2025, "none");
  const int unknown = count_code(plain, 783);
  ASSERT_GT(unknown, 0);
  EXPECT_EQ(count_code(plain, 769), 0);
  // "auto": the generator's own labels replace the 783 cues, in trial order.
  const auto labelled = bla::eeg::load_source(source, 2025, "auto");
  EXPECT_EQ(count_code(labelled, 783), 0);
  int cues = 0;
  for (std::uint16_t c = 769; c <= 772; ++c) cues += count_code(labelled, c);
  EXPECT_EQ(cues, unknown);
  std::vector<int> labels;
  bla::eeg::SyntheticOptions options;
  options.seed = 2025;
  bla::eeg::synthesize_session(2, 'E', options, &labels);
  std::vector<int> attached;
  for (const auto& e : labelled.events)
    if (e.code >= 769 && e.code <= 772) attached.push_back(e.code - 768);
  EXPECT_EQ(attached, labels);
  // The same labels from a file; a count that does not fit is named.
  const std::string path = ::testing::TempDir() + "/bla_true_labels_A02E.mat";
  bla::eeg::write_true_labels(labels, path);
  const auto from_file = bla::eeg::load_source(source, 2025, path);
  EXPECT_EQ(count_code(from_file, 783), 0);
  auto rec = plain;
  try {
    bla::eeg::attach_true_labels(rec, {1, 2, 3}, "three.mat");
    FAIL() << "no throw";
  } catch (const bla::eeg::ReplayError& e) {
    EXPECT_NE(std::string(e.what()).find("three.mat: 3 true labels for " + std::to_string(unknown)), std::string::npos)
        << e.what();
  }
  // A training session has no unknown cue: "auto" leaves it as it is.
  const auto train = bla::eeg::load_source(ReplaySource::parse("synthetic:A02T"), 2025, "auto");
  EXPECT_EQ(count_code(train, 783), 0);
  EXPECT_GT(count_code(train, 769), 0);
}

}  // namespace
