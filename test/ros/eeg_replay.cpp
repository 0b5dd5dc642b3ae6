// rostest of eeg_replay. The node launched by eeg_replay.test replays a synthetic session at
// real time; this test regenerates the same session in-process and checks the rate, every
// sample and every event. Bad input and data-quality warnings are checked by running the
// node binary directly (BLA_EEG_REPLAY) with other parameters and reading its exit status
// and stderr.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <sstream>
#include <thread>

#include "bla_drone/EegChunk.h"
#include "bla_drone/EegEvent.h"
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
  std::int64_t samples_covered() {
    std::lock_guard<std::mutex> lock(mutex);
    return samples_covered_locked();
  }
  std::int64_t samples_covered_locked() const {
    if (chunks.empty()) return 0;
    return static_cast<std::int64_t>(chunks.back()->first_sample + chunks.back()->n_samples -
                                     chunks.front()->first_sample);
  }
};

bool is_warning(const EegEvent& e) {
  return e.code == EegEvent::WARNING_NAN || e.code == EegEvent::WARNING_FLAT;
}

// ---------------------------------------------------------------------------- streaming

TEST(EegReplay, StreamsTheRecordingAtRealTimeWithItsEvents) {
  ros::NodeHandle nh;  // the test's namespace is the node's (eeg_replay.test)
  Received rx;
  ros::Subscriber raw = nh.subscribe("eeg/raw", 2000, &Received::on_chunk, &rx);
  ros::Subscriber ev = nh.subscribe("eeg/events", 2000, &Received::on_event, &rx);
  ros::AsyncSpinner spinner(2);
  spinner.start();

  // The node's own parameters, so that the test replays in its head what the node replays.
  std::string source;
  int seed = 0;
  double start_offset = 0;
  ASSERT_TRUE(nh.getParam("eeg_replay/source", source));
  ASSERT_TRUE(nh.getParam("eeg_replay/seed", seed));
  ASSERT_TRUE(nh.getParam("eeg_replay/start_offset", start_offset));
  // Generated while the node already streams (it waits for this test's subscription).
  const bla::eeg::Recording rec =
      bla::eeg::load_source(bla::eeg::ReplaySource::parse(source), static_cast<std::uint64_t>(seed));
  const double rate = rec.sample_rate;
  const std::int64_t start_sample = std::llround(start_offset * rate);

  const std::int64_t wanted = static_cast<std::int64_t>(10.4 * rate);  // a little over 10 s
  const ros::WallTime give_up = ros::WallTime::now() + ros::WallDuration(45.0);
  while (rx.samples_covered() < wanted && ros::WallTime::now() < give_up && ros::ok())
    ros::WallDuration(0.05).sleep();
  ros::WallDuration(0.2).sleep();  // events of the last chunk
  spinner.stop();

  std::lock_guard<std::mutex> lock(rx.mutex);
  ASSERT_GE(rx.samples_covered_locked(), wanted) << "the node did not stream 10 s of data in time";
  const auto& chunks = rx.chunks;

  // Contiguous from the start offset (the node waited for us), chunks of 10, all channels.
  EXPECT_EQ(static_cast<std::int64_t>(chunks.front()->first_sample), start_sample);
  std::int64_t next = static_cast<std::int64_t>(chunks.front()->first_sample);
  double max_diff = 0;
  std::size_t mismatched = 0;
  for (const auto& c : chunks) {
    ASSERT_EQ(static_cast<std::int64_t>(c->first_sample), next) << "a chunk was lost or repeated";
    ASSERT_EQ(c->n_samples, 10u);
    ASSERT_EQ(c->channels.size(), static_cast<std::size_t>(rec.n_channels()));
    ASSERT_FLOAT_EQ(c->sample_rate, static_cast<float>(rate));
    const bla::eeg::SampleMatrix m = bla::conversions::samples_from_msg(*c);
    for (Eigen::Index r = 0; r < m.rows(); ++r)
      for (Eigen::Index k = 0; k < m.cols(); ++k) {
        const double d = std::abs(static_cast<double>(m(r, k)) - rec.samples(next + r, k));
        if (d != 0) ++mismatched;
        max_diff = std::max(max_diff, d);
      }
    next += c->n_samples;
  }
  EXPECT_EQ(mismatched, 0u) << "samples differ from the recording, max |diff| " << max_diff;
  for (int k = 0; k < rec.n_channels(); ++k) EXPECT_EQ(chunks.front()->channels[k], rec.channels[k].label);

  // Rate: samples per second of arrival, first chunk to the one 10 s later, within 0.5 %.
  std::size_t last = 0;
  while (last + 1 < chunks.size() &&
         static_cast<std::int64_t>(chunks[last]->first_sample - chunks.front()->first_sample) < 10 * rate)
    ++last;
  const double span = (rx.chunk_times[last] - rx.chunk_times.front()).toSec();
  const double samples = static_cast<double>(chunks[last]->first_sample - chunks.front()->first_sample);
  const double measured = samples / span;
  EXPECT_NEAR(measured, rate, 0.005 * rate) << samples << " samples in " << span << " s";
  std::printf("eeg_replay rate: %.0f samples in %.4f s = %.3f samples/s (%+.3f %%)\n", samples, span,
              measured, 100.0 * (measured / rate - 1.0));

  // Stamps: the due time of each chunk's first sample, exactly sample/rate apart, and never
  // later than the chunk's arrival (a chunk is sent once its last sample is due).
  const ros::Time t_first = chunks.front()->header.stamp;
  for (std::size_t i = 0; i < chunks.size(); ++i) {
    const double expect = (chunks[i]->first_sample - chunks.front()->first_sample) / rate;
    ASSERT_NEAR((chunks[i]->header.stamp - t_first).toSec(), expect, 2e-6) << "chunk " << i;
  }

  // Events: exactly the recording's events in the covered samples, at their samples, with
  // the stamp of their sample.
  const std::int64_t covered_end = next;
  std::vector<const bla::eeg::Event*> want;
  for (const auto& e : rec.events)
    if (e.sample >= start_sample && e.sample < covered_end) want.push_back(&e);
  ASSERT_FALSE(want.empty()) << "no event in the replayed stretch: move start_offset in eeg_replay.test";
  std::vector<EegEvent::ConstPtr> got;
  for (const auto& e : rx.events) {
    EXPECT_FALSE(is_warning(*e)) << "unexpected quality warning: " << e->label;
    if (!is_warning(*e) && static_cast<std::int64_t>(e->sample) < covered_end) got.push_back(e);
  }
  ASSERT_EQ(got.size(), want.size());
  for (std::size_t i = 0; i < want.size(); ++i) {
    EXPECT_EQ(got[i]->code, want[i]->code) << "event " << i;
    EXPECT_EQ(static_cast<std::int64_t>(got[i]->sample), want[i]->sample) << "event " << i;
    EXPECT_NEAR(got[i]->duration, want[i]->duration / rate, 1e-4) << "event " << i;
    EXPECT_FALSE(got[i]->label.empty());
    const double expect = (want[i]->sample - static_cast<std::int64_t>(chunks.front()->first_sample)) / rate;
    EXPECT_NEAR((got[i]->header.stamp - t_first).toSec(), expect, 2e-6) << "event " << i;
  }
}

// ---------------------------------------------------------------------------- the binary

using bla_test::lines_of;
using bla_test::NodeRun;

// The eeg_replay binary with ROS arguments: its exit code and stderr.
NodeRun run_node(const std::vector<std::string>& ros_args, double timeout_s = 30.0) {
  return bla_test::run_binary(BLA_EEG_REPLAY, ros_args, {}, timeout_s);
}

bla::eeg::Recording small_recording(double seconds) {
  bla::eeg::Recording rec;
  rec.source = "rostest";
  rec.patient_id = "X01";
  rec.sample_rate = 250;
  for (const char* l : {"C3", "Cz", "C4", "Pz"}) rec.channels.push_back(bla::eeg::Channel{l});
  rec.samples.resize(static_cast<Eigen::Index>(seconds * 250), 4);
  for (Eigen::Index r = 0; r < rec.samples.rows(); ++r)
    for (Eigen::Index c = 0; c < 4; ++c)
      rec.samples(r, c) = static_cast<float>(40.0 * std::sin(0.05 * r + c) + 3.0 * std::cos(0.31 * r * (c + 1)));
  rec.events = {{768, 250, 1500, ""}, {769, 750, 313, ""}};
  return rec;
}

class EegReplayBinary : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = fs::temp_directory_path() / ("eeg_replay_rostest_" + std::to_string(getpid()));
    fs::create_directories(dir_);
    good_ = (dir_ / "small.gdf").string();
    bla::eeg::write_gdf(small_recording(20.0), good_);
  }
  static void TearDownTestSuite() {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  // Expects exit != 0 and exactly one stderr line, a FATAL one, containing `needle`.
  static void expect_fatal(const std::vector<std::string>& args, const std::string& needle) {
    // A fresh name each run: `_param:=` values stay on the master under the node's name.
    static int run_index = 0;
    std::vector<std::string> a = {"__name:=eeg_replay_bad" + std::to_string(run_index++)};
    a.insert(a.end(), args.begin(), args.end());
    const NodeRun r = run_node(a);
    EXPECT_NE(r.exit_code, 0) << "stderr: " << r.err;
    EXPECT_NE(r.exit_code, -1) << "the node did not exit";
    const auto lines = lines_of(r.err);
    ASSERT_EQ(lines.size(), 1u) << "want one line, got:\n" << r.err;
    std::printf("exit %d: %s\n", r.exit_code, lines[0].c_str());
    EXPECT_NE(lines[0].find("FATAL"), std::string::npos) << lines[0];
    EXPECT_NE(lines[0].find(needle), std::string::npos) << lines[0];
  }
  static fs::path dir_;
  static std::string good_;
};
fs::path EegReplayBinary::dir_;
std::string EegReplayBinary::good_;

TEST_F(EegReplayBinary, MissingFile) {
  expect_fatal({"_source:=/nonexistent/A01T.gdf"}, "/nonexistent/A01T.gdf");
}

TEST_F(EegReplayBinary, NonEegFile) {
  const std::string path = (dir_ / "notes.gdf").string();
  std::ofstream(path) << "these are my notes, not an EEG recording\n";
  expect_fatal({"_source:=" + path}, path);
}

TEST_F(EegReplayBinary, TruncatedFile) {
  const std::string path = (dir_ / "truncated.gdf").string();
  fs::copy_file(good_, path, fs::copy_options::overwrite_existing);
  fs::resize_file(path, fs::file_size(path) / 2);
  expect_fatal({"_source:=" + path}, path);
}

TEST_F(EegReplayBinary, ImpossibleParameters) {
  expect_fatal({"_source:=" + good_, "_chunk_size:=0"}, "chunk_size");
  expect_fatal({"_source:=" + good_, "_speed:=-1.0"}, "speed");
  expect_fatal({"_source:=" + good_, "_channels:=C3,Xq7"}, "Xq7");
  expect_fatal({"_source:=" + good_, "_start_offset:=25.0"}, "start_offset");
  expect_fatal({"_source:=synthetic:A12T"}, "synthetic:A12T");
}

TEST_F(EegReplayBinary, FlatLineIsReportedAsAWarningEvent) {
  bla::eeg::Recording rec = small_recording(6.0);
  for (Eigen::Index r = 500; r < 600; ++r) rec.samples(r, 1) = 12.0f;  // 0.4 s flat on Cz
  const std::string path = (dir_ / "flat.gdf").string();
  bla::eeg::write_gdf(rec, path);

  ros::NodeHandle nh("flat");
  Received rx;
  ros::Subscriber raw = nh.subscribe("eeg/raw", 5000, &Received::on_chunk, &rx);
  ros::Subscriber ev = nh.subscribe("eeg/events", 100, &Received::on_event, &rx);
  ros::AsyncSpinner spinner(1);
  spinner.start();
  const NodeRun r = run_node({"__name:=eeg_replay_flat", "__ns:=" + nh.getNamespace(), "_source:=" + path,
                              "_speed:=max", "_wait_for_subscribers:=10"});
  ros::WallDuration(0.3).sleep();
  spinner.stop();
  EXPECT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("flat_line Cz"), std::string::npos) << "no ROS_WARN: " << r.err;

  std::lock_guard<std::mutex> lock(rx.mutex);
  std::vector<EegEvent::ConstPtr> warnings;
  for (const auto& e : rx.events)
    if (is_warning(*e)) warnings.push_back(e);
  ASSERT_EQ(warnings.size(), 1u);
  EXPECT_EQ(warnings[0]->code, EegEvent::WARNING_FLAT);
  EXPECT_EQ(warnings[0]->sample, 500u);
  EXPECT_NEAR(warnings[0]->duration, 0.4, 1e-6);
  EXPECT_EQ(warnings[0]->label, "flat_line Cz");
  // The data still flow unchanged: the flat stretch is in the chunks as it is in the file.
  bool saw_flat = false;
  for (const auto& c : rx.chunks)
    if (c->first_sample == 500) saw_flat = std::abs(c->data[1] - 12.0f) < 0.01f;
  EXPECT_TRUE(saw_flat);
}

}  // namespace

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "eeg_replay_test");
  ros::NodeHandle nh;  // starts the node before any test subscribes
  return RUN_ALL_TESTS();
}
