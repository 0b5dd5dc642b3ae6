// eeg/acquisition.h on eegdev's real datafile plugin: a GDF written by our writer is played
// as a device; the test checks the rate, labels, values (against the file as libbiosig reads
// it, within the file's quantisation step), the trigger channel's events, the end of the
// stream, and each error (bad device string, missing plugin, missing file, channel count).
#include "bla_drone/eeg/acquisition.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <string>
#include <thread>

#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/io.h"

namespace {

namespace fs = std::filesystem;
using bla::eeg::Acquisition;
using bla::eeg::AcquisitionConfig;
using bla::eeg::AcquisitionError;
using Kind = bla::eeg::AcquisitionError::Kind;

// 22 EEG + 3 EOG in BCI IV 2a order, then a "Trigger" channel holding event codes while the
// event lasts (as a BioSemi Status channel or a recorder's trigger line would).
bla::eeg::Recording test_recording(double seconds) {
  namespace b = bla::eeg::bci2a;
  bla::eeg::Recording rec;
  rec.source = "test_acquisition";
  rec.sample_rate = b::kSampleRate;
  for (const char* l : b::kEegChannels) rec.channels.push_back({l, bla::eeg::ChannelKind::Eeg});
  for (const char* l : b::kEogChannels) rec.channels.push_back({l, bla::eeg::ChannelKind::Eog});
  bla::eeg::Channel trig{"Trigger", bla::eeg::ChannelKind::Other, "", -32768, 32767};
  rec.channels.push_back(trig);
  const auto n = static_cast<Eigen::Index>(seconds * rec.sample_rate);
  rec.samples.resize(n, 26);
  for (Eigen::Index r = 0; r < n; ++r) {
    for (Eigen::Index c = 0; c < 25; ++c)
      rec.samples(r, c) = static_cast<float>(30.0 * std::sin(0.03 * r + 0.4 * c) + 5.0 * std::cos(0.17 * r * (c + 1)));
    rec.samples(r, 25) = 0;
  }
  // Trial start at 1 s for 0.5 s, a cue at 2 s for 0.25 s, the next trial start right after.
  const auto hold = [&](Eigen::Index from, Eigen::Index len, float code) {
    for (Eigen::Index r = from; r < from + len && r < n; ++r) rec.samples(r, 25) = code;
  };
  hold(250, 125, 768);
  hold(500, 62, 770);
  hold(562, 50, 768);
  return rec;
}

class AcquisitionTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = fs::temp_directory_path() / ("test_acquisition_" + std::to_string(getpid()));
    fs::create_directories(dir_);
    file_ = (dir_ / "A01T.gdf").string();
    bla::eeg::write_gdf(test_recording(3.0), file_);
  }
  static void TearDownTestSuite() {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  static AcquisitionConfig config() {
    AcquisitionConfig c;
    c.device = "datafile|path|" + file_;
    return c;
  }
  static Kind kind_of_error(const AcquisitionConfig& c, std::string* what = nullptr) {
    try {
      Acquisition::open(c);
    } catch (const AcquisitionError& e) {
      if (what) *what = e.what();
      return e.kind();
    }
    ADD_FAILURE() << "opened " << c.device;
    return Kind::BadConfig;
  }
  static fs::path dir_;
  static std::string file_;
};
fs::path AcquisitionTest::dir_;
std::string AcquisitionTest::file_;

TEST_F(AcquisitionTest, PlaysTheFileWithItsLabelsValuesAndTriggers) {
  const bla::eeg::Recording file = bla::eeg::read_recording(file_);  // libbiosig's reading
  AcquisitionConfig c = config();
  c.chunk_size = 10;
  c.expected_channels = 25;
  const auto acq = Acquisition::open(c);
  EXPECT_EQ(acq->sample_rate(), 250.0);
  EXPECT_EQ(acq->device_type(), "Data file");
  ASSERT_EQ(acq->channels().size(), 25u);
  ASSERT_TRUE(acq->has_trigger());
  for (int k = 0; k < 25; ++k) {
    EXPECT_EQ(acq->channels()[k].label, file.channels[k].label) << k;
    EXPECT_EQ(acq->channels()[k].unit, "uV") << k;
  }
  EXPECT_EQ(acq->channels()[0].kind, bla::eeg::ChannelKind::Eeg);
  EXPECT_EQ(acq->channels()[24].kind, bla::eeg::ChannelKind::Eog);

  const double step = 2000.0 / 65535.0;  // int16 over the writer's +-1000 uV
  bla::eeg::AcquiredChunk chunk;
  std::vector<bla::eeg::Event> events;
  std::int64_t next = 0;
  double max_err = 0;
  const auto t0 = std::chrono::steady_clock::now();
  acq->start();
  while (acq->read(chunk)) {
    ASSERT_EQ(chunk.first_sample, next);
    ASSERT_EQ(chunk.n_channels, 25);
    for (int r = 0; r < chunk.n_samples; ++r)
      for (int k = 0; k < 25; ++k)
        max_err = std::max(max_err, std::abs(static_cast<double>(chunk.data[r * 25 + k]) - file.samples(next + r, k)));
    events.insert(events.end(), chunk.events.begin(), chunk.events.end());
    next += chunk.n_samples;
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_EQ(next, file.n_samples()) << "every sample of the file, none twice";
  EXPECT_LE(max_err, step) << "values differ from the file by more than its quantisation step";
  // Real time: 750 samples at 250 Hz take 3 s.
  EXPECT_NEAR(seconds, 3.0, 0.15);
  std::printf("datafile: %lld samples in %.3f s (%.2f samples/s), max |error| %.3g uV (step %.3g)\n",
              static_cast<long long>(next), seconds, next / seconds, max_err, step);

  ASSERT_EQ(events.size(), 3u);
  EXPECT_EQ(events[0].code, 768);
  EXPECT_EQ(events[0].sample, 250);
  EXPECT_EQ(events[1].code, 770);
  EXPECT_EQ(events[1].sample, 500);
  EXPECT_EQ(events[2].code, 768);  // a change from one code to another is an event too
  EXPECT_EQ(events[2].sample, 562);
}

TEST_F(AcquisitionTest, ChannelGroupsSelectTypesAndRanges) {
  AcquisitionConfig c = config();
  c.groups = bla::eeg::parse_channel_groups("eeg:7:3, sensor");
  const auto acq = Acquisition::open(c);
  ASSERT_EQ(acq->labels(), (std::vector<std::string>{"C3", "C1", "Cz", "EOG-left", "EOG-central", "EOG-right"}));

  c.groups = bla::eeg::parse_channel_groups("eeg:20:5");
  std::string what;
  EXPECT_EQ(kind_of_error(c, &what), Kind::ChannelMismatch);
  EXPECT_NE(what.find("eeg 22"), std::string::npos) << what;
  c.groups = bla::eeg::parse_channel_groups("emg");
  EXPECT_EQ(kind_of_error(c, &what), Kind::ChannelMismatch);
  EXPECT_THROW(bla::eeg::parse_channel_groups("eeg:1"), AcquisitionError);
  EXPECT_THROW(bla::eeg::parse_channel_groups("eeg:x:2"), AcquisitionError);
}

TEST_F(AcquisitionTest, ClearErrors) {
  std::string what;
  AcquisitionConfig c = config();
  c.expected_channels = 22;
  EXPECT_EQ(kind_of_error(c, &what), Kind::ChannelMismatch);
  EXPECT_NE(what.find("25 channels, 22 expected"), std::string::npos) << what;

  c = config();
  c.device = "datafile|path|/nonexistent/A01E.gdf";
  EXPECT_EQ(kind_of_error(c, &what), Kind::DeviceMissing);
  EXPECT_NE(what.find("/nonexistent/A01E.gdf"), std::string::npos) << what;

  for (const char* bad : {"", "datafile|path", "|path|x", "datafile||x"}) {
    c.device = bad;
    EXPECT_EQ(kind_of_error(c, &what), Kind::BadConfig) << bad;
  }

  c.device = "gtec|deviceid|any";
  EXPECT_EQ(kind_of_error(c, &what), Kind::PluginMissing);
  EXPECT_NE(what.find("\"gtec\""), std::string::npos) << what;
  // datafile itself, from a plugin folder that lacks it.
  c = config();
  c.plugins_dir = dir_.string();
  EXPECT_EQ(kind_of_error(c, &what), Kind::PluginMissing);
  EXPECT_NE(what.find(dir_.string()), std::string::npos) << what;

  c = config();
  c.chunk_size = 0;
  EXPECT_EQ(kind_of_error(c), Kind::BadConfig);
}

TEST(MicrovoltScale, VoltageUnits) {
  EXPECT_EQ(bla::eeg::microvolts_per_unit("uV"), 1.0);
  EXPECT_EQ(bla::eeg::microvolts_per_unit("mV"), 1000.0);
  EXPECT_EQ(bla::eeg::microvolts_per_unit("V"), 1e6);
  EXPECT_EQ(bla::eeg::microvolts_per_unit("Ohm"), 0.0);
}

TEST(SampleClock, StampsFollowTheSampleCountAndOnlyMoveBack) {
  bla::eeg::SampleClock clock(250.0);
  clock.start(1'000'000'000);
  EXPECT_EQ(clock.stamp_ns(250), 2'000'000'000);
  clock.observe(10, 1'000'000'000 + 50'000'000);  // late arrival: no change
  EXPECT_EQ(clock.corrections(), 0);
  EXPECT_EQ(clock.stamp_ns(0), 1'000'000'000);
  clock.observe(250, 1'990'000'000);  // sample 249 was there 10 ms before t0 + 1 s
  EXPECT_EQ(clock.corrections(), 1);
  EXPECT_EQ(clock.t0_ns(), 990'000'000);
  clock.observe(500, 3'100'000'000);
  EXPECT_EQ(clock.t0_ns(), 990'000'000);
}

// eegdev's ring buffer holds 10 s: a reader that stops for longer loses samples, and the
// acquisition says so with counts instead of carrying on.
TEST_F(AcquisitionTest, OverrunIsReportedWithCounts) {
  const std::string path = (dir_ / "long.gdf").string();
  bla::eeg::write_gdf(test_recording(14.0), path);
  AcquisitionConfig c;
  c.device = "datafile|path|" + path;
  c.chunk_size = 50;
  const auto acq = Acquisition::open(c);
  acq->start();
  bla::eeg::AcquiredChunk chunk;
  ASSERT_TRUE(acq->read(chunk));
  std::this_thread::sleep_for(std::chrono::milliseconds(10800));
  std::string what;
  try {
    while (acq->read(chunk)) {
    }
    FAIL() << "no overrun after " << acq->samples_read() << " samples";
  } catch (const AcquisitionError& e) {
    EXPECT_EQ(e.kind(), Kind::Overrun);
    what = e.what();
  }
  std::printf("%s\n", what.c_str());
  EXPECT_NE(what.find("samples read"), std::string::npos) << what;
  EXPECT_NE(what.find("lost"), std::string::npos) << what;
  EXPECT_LT(acq->samples_read(), 14 * 250);
}

}  // namespace
