// rostest of eeg_acquisition. The client writes the file the device plays (datafile plugin),
// runs the node binary (BLA_EEG_ACQUISITION) in its own namespace, and compares what comes on
// eeg/raw and eeg/events with the file as libbiosig reads it.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <mutex>
#include <sstream>
#include <thread>

#include "bla_drone/EegChunk.h"
#include "bla_drone/EegEvent.h"
#include "bla_drone/common/stats.h"
#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/io.h"
#include "bla_drone/eeg/replay.h"
#include "bla_drone/ros/conversions.h"
#include "test_processes.h"

namespace {

namespace fs = std::filesystem;
using bla_drone::EegChunk;
using bla_drone::EegEvent;

struct Received {
  std::mutex mutex;
  std::vector<EegChunk::ConstPtr> chunks;
  std::vector<ros::WallTime> chunk_times;
  std::vector<EegEvent::ConstPtr> events;
  void on_chunk(const EegChunk::ConstPtr& m) {
    const ros::WallTime now = ros::WallTime::now();
    std::lock_guard<std::mutex> lock(mutex);
    chunks.push_back(m);
    chunk_times.push_back(now);
  }
  void on_event(const EegEvent::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    events.push_back(m);
  }
};

using bla_test::lines_of;
using bla_test::NodeRun;

// The eeg_acquisition binary with ROS arguments (and extra environment): its exit code and stderr.
NodeRun run_node(const std::vector<std::string>& ros_args, const std::vector<std::string>& env = {},
                 double timeout_s = 40.0) {
  return bla_test::run_binary(BLA_EEG_ACQUISITION, ros_args, env, timeout_s);
}

constexpr double kStart = 128.5;  // s into synthetic A01T: trial starts and cues follow
constexpr double kSeconds = 10.0;

// 10 s of synthetic A01T from kStart, with a "Trigger" channel holding each event's code from
// its sample for its duration (at least one sample), as a trigger line would.
bla::eeg::Recording device_recording() {
  const bla::eeg::Recording session = bla::eeg::load_source(bla::eeg::ReplaySource::parse("synthetic:A01T"), 2025);
  const double rate = session.sample_rate;
  const auto first = static_cast<Eigen::Index>(kStart * rate);
  const auto n = static_cast<Eigen::Index>(kSeconds * rate);
  bla::eeg::Recording rec;
  rec.source = "eeg_acquisition rostest";
  rec.patient_id = "A01";
  rec.sample_rate = rate;
  rec.channels = session.channels;
  rec.channels.push_back({"Trigger", bla::eeg::ChannelKind::Other, "", -32768, 32767});
  const auto nch = static_cast<Eigen::Index>(rec.channels.size());
  rec.samples = bla::eeg::SampleMatrix::Zero(n, nch);
  rec.samples.leftCols(nch - 1) = session.samples.block(first, 0, n, nch - 1);
  for (const bla::eeg::Event& e : session.events) {
    if (e.sample < first || e.sample >= first + n) continue;
    const Eigen::Index from = e.sample - first;
    for (Eigen::Index r = from; r < from + std::max<std::int64_t>(1, e.duration) && r < n; ++r)
      rec.samples(r, nch - 1) = e.code;
  }
  return rec;
}

class EegAcquisition : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = fs::temp_directory_path() / ("eeg_acquisition_rostest_" + std::to_string(getpid()));
    fs::create_directories(dir_);
    file_ = (dir_ / "A01T_stretch.gdf").string();
    bla::eeg::write_gdf(device_recording(), file_);
  }
  static void TearDownTestSuite() {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  static std::string device() { return "datafile|path|" + file_; }
  // Expects exit != 0 and exactly one stderr line, a FATAL one, containing `needle`.
  static void expect_fatal(const std::vector<std::string>& args, const std::string& needle,
                           const std::vector<std::string>& env = {}) {
    static int run_index = 0;
    std::vector<std::string> a = {"__name:=eeg_acquisition_bad" + std::to_string(run_index++)};
    a.insert(a.end(), args.begin(), args.end());
    const NodeRun r = run_node(a, env);
    EXPECT_NE(r.exit_code, 0) << "stderr: " << r.err;
    EXPECT_NE(r.exit_code, -1) << "the node did not exit";
    const auto lines = lines_of(r.err);
    ASSERT_EQ(lines.size(), 1u) << "want one line, got:\n" << r.err;
    std::printf("exit %d: %s\n", r.exit_code, lines[0].c_str());
    EXPECT_NE(lines[0].find("FATAL"), std::string::npos) << lines[0];
    EXPECT_NE(lines[0].find(needle), std::string::npos) << lines[0];
  }
  static fs::path dir_;
  static std::string file_;
};
fs::path EegAcquisition::dir_;
std::string EegAcquisition::file_;

TEST_F(EegAcquisition, StreamsTheDeviceLikeTheReplay) {
  const bla::eeg::Recording file = bla::eeg::read_recording(file_);  // libbiosig's reading
  const double rate = file.sample_rate;
  const int n_data = file.n_channels() - 1;  // the trigger channel becomes events
  ros::NodeHandle nh;
  Received rx;
  ros::Subscriber raw = nh.subscribe("eeg/raw", 5000, &Received::on_chunk, &rx);
  ros::Subscriber ev = nh.subscribe("eeg/events", 1000, &Received::on_event, &rx);
  ros::AsyncSpinner spinner(2);
  spinner.start();
  const NodeRun r = run_node({"__name:=eeg_acquisition", "_device:=" + device(), "_chunk_size:=10",
                              "_expected_channels:=25", "_wait_for_subscribers:=10"});
  ros::WallDuration(0.3).sleep();
  spinner.stop();
  EXPECT_EQ(r.exit_code, 0) << r.err;

  std::lock_guard<std::mutex> lock(rx.mutex);
  const auto& chunks = rx.chunks;
  ASSERT_FALSE(chunks.empty());
  // Labels: BCI IV 2a order, 22 EEG + 3 EOG, as the file has them (trigger not among them).
  ASSERT_EQ(chunks.front()->channels.size(), static_cast<std::size_t>(n_data));
  for (int k = 0; k < n_data; ++k) {
    EXPECT_EQ(chunks.front()->channels[k], file.channels[k].label);
    // The synthetic session is labelled as the real files ("EEG-Fz", "EOG-left").
    EXPECT_EQ(bla::eeg::normalize_label(chunks.front()->channels[k]),
              bla::eeg::normalize_label(k < 22 ? bla::eeg::bci2a::kEegChannels[k] : bla::eeg::bci2a::kEogChannels[k - 22]));
  }
  // Continuity and values: every sample once, in order, equal to the file within its step.
  const double step = 2000.0 / 65535.0;  // int16 over the writer's +-1000 uV
  std::int64_t next = 0;
  double max_err = 0;
  for (const auto& c : chunks) {
    ASSERT_EQ(static_cast<std::int64_t>(c->first_sample), next) << "a chunk was lost or repeated";
    ASSERT_EQ(c->n_samples, 10u);
    ASSERT_FLOAT_EQ(c->sample_rate, static_cast<float>(rate));
    const bla::eeg::SampleMatrix m = bla::conversions::samples_from_msg(*c);
    for (Eigen::Index i = 0; i < m.rows(); ++i)
      for (Eigen::Index k = 0; k < m.cols(); ++k)
        max_err = std::max(max_err, std::abs(static_cast<double>(m(i, k)) - file.samples(next + i, k)));
    next += c->n_samples;
  }
  EXPECT_EQ(next, file.n_samples());
  EXPECT_LE(max_err, step);

  // Rate: samples per second of arrival over the whole file.
  const double span = (rx.chunk_times.back() - rx.chunk_times.front()).toSec();
  const double samples = static_cast<double>(chunks.back()->first_sample - chunks.front()->first_sample);
  const double measured = samples / span;
  EXPECT_NEAR(measured, rate, 0.01 * rate) << samples << " samples in " << span << " s";

  // Stamps: first_sample / rate apart, exactly; latency = arrival here - acquisition time of
  // the chunk's last sample, never negative by more than scheduling noise.
  const ros::Time t_first = chunks.front()->header.stamp;
  std::vector<double> latency_ms;
  for (std::size_t i = 0; i < chunks.size(); ++i) {
    const double expect = (chunks[i]->first_sample - chunks.front()->first_sample) / rate;
    ASSERT_NEAR((chunks[i]->header.stamp - t_first).toSec(), expect, 2e-6) << "chunk " << i;
    const double last_sample = chunks[i]->header.stamp.toSec() + (chunks[i]->n_samples - 1) / rate;
    latency_ms.push_back((rx.chunk_times[i].toSec() - last_sample) * 1e3);
  }
  const double p50 = bla::common::percentile(latency_ms, 50), p99 = bla::common::percentile(latency_ms, 99);
  const double lmin = bla::common::percentile(latency_ms, 0), lmax = bla::common::percentile(latency_ms, 100);
  std::printf("eeg_acquisition: %.0f samples in %.4f s = %.3f samples/s (%+.3f %%); max |value - file| %.3g uV "
              "(step %.3g); latency device sample -> eeg/raw: min %.2f p50 %.2f p99 %.2f max %.2f ms\n",
              samples, span, measured, 100.0 * (measured / rate - 1.0), max_err, step, lmin, p50, p99, lmax);
  EXPECT_GT(lmin, -1.0) << "a chunk arrived before its last sample was acquired";
  EXPECT_LT(p50, 30.0);
  EXPECT_LT(p99, 100.0);

  // Events: the trigger changes, at their samples, with their sample's stamp.
  std::vector<std::pair<std::uint16_t, std::int64_t>> want;
  float prev = 0;
  for (Eigen::Index i = 0; i < file.n_samples(); ++i) {
    const float v = file.samples(i, n_data);
    if (v != prev && v != 0) want.emplace_back(static_cast<std::uint16_t>(v), i);
    prev = v;
  }
  ASSERT_GE(want.size(), 3u) << "the stretch holds too few events";
  ASSERT_EQ(rx.events.size(), want.size());
  for (std::size_t i = 0; i < want.size(); ++i) {
    EXPECT_EQ(rx.events[i]->code, want[i].first) << "event " << i;
    EXPECT_EQ(static_cast<std::int64_t>(rx.events[i]->sample), want[i].second) << "event " << i;
    EXPECT_NEAR((rx.events[i]->header.stamp - t_first).toSec(), want[i].second / rate, 2e-6) << "event " << i;
    EXPECT_FALSE(rx.events[i]->label.empty());
  }
}

TEST_F(EegAcquisition, MissingFile) {
  expect_fatal({"_device:=datafile|path|/nonexistent/A01E.gdf"}, "/nonexistent/A01E.gdf");
}

TEST_F(EegAcquisition, BadDeviceString) {
  expect_fatal({"_device:=datafile|path"}, "device string");
  expect_fatal({}, "~device");
}

TEST_F(EegAcquisition, MissingPlugin) {
  expect_fatal({"_device:=gtec|deviceid|any"}, "\"gtec\"");
  // The datafile plugin itself, absent from the folder eegdev searches.
  expect_fatal({"_device:=" + device()}, "\"datafile\"", {"EEGDEV_PLUGINS_DIR=" + dir_.string()});
}

TEST_F(EegAcquisition, ChannelCountMismatch) {
  expect_fatal({"_device:=" + device(), "_expected_channels:=22"}, "25 channels, 22 expected");
  expect_fatal({"_device:=" + device(), "_channel_groups:=eeg:20:5"}, "beyond");
}

}  // namespace

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "eeg_acquisition_test");
  ros::NodeHandle nh;
  return RUN_ALL_TESTS();
}
