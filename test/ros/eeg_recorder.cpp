// rostest of the eeg_recorder node (eeg_recorder.test). A synthetic session (`bla synth`) is
// replayed from its GDF file by eeg_replay and recorded by eeg_recorder; the recording is read
// back with the project's reader (libbiosig) and compared with the source file and with what
// was published:
//   - samples equal the source's within the int16 quantisation of both files;
//   - every recorded event lies on the sample it was published with and on the sample the
//     source file has it at (the misalignment, in samples, is printed and must be 0);
//   - the header carries ~subject and ~session;
//   - a second recorder on the same path refuses (non-zero exit) and leaves the file alone;
//   - a recorder killed with SIGKILL mid-session (replay at real time) leaves a file that
//     opens, has lost at most one second of what was published before the kill, and holds
//     the source's events of the stretch it kept.
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <mutex>
#include <string>
#include <vector>

#include "bla_drone/EegChunk.h"
#include "bla_drone/EegEvent.h"
#include "bla_drone/eeg/io.h"
#include "test_processes.h"

namespace {

namespace fs = std::filesystem;
using bla::eeg::Recording;

using bla_test::finish;
using bla_test::spawn;
using bla_test::subscribes;
using bla_test::wait_for;
const std::string kBinDir = bla_test::node_dir();

struct Seen {
  std::mutex mutex;
  std::vector<bla_drone::EegEvent> events;
  std::uint64_t end_sample = 0;  // one past the last sample published
  void on_event(const bla_drone::EegEvent::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    events.push_back(*m);
  }
  void on_chunk(const bla_drone::EegChunk::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    end_sample = std::max<std::uint64_t>(end_sample, m->first_sample + m->n_samples);
  }
  std::uint64_t end() {
    std::lock_guard<std::mutex> lock(mutex);
    return end_sample;
  }
  void clear() {
    std::lock_guard<std::mutex> lock(mutex);
    events.clear();
    end_sample = 0;
  }
};

class Recorder : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = (fs::temp_directory_path() / ("bla_eeg_recorder_" + std::to_string(::getpid()))).string();
    fs::create_directories(dir_);
    const std::string cmd = std::string(BLA_TOOL) + " synth --out " + dir_ + " --subjects 1 --formats gdf";
    ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
    source_ = new Recording(bla::eeg::read_recording(dir_ + "/A01T.gdf"));
  }
  static void TearDownTestSuite() {
    delete source_;
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  void SetUp() override { raw_sub_ = nh_.subscribe("eeg/raw", 1000, &Seen::on_chunk, &seen_); }
  // This client's eeg/events subscription comes after the recorder's: the replay starts once
  // eeg/events has a subscriber, and it must be the recorder (which subscribes to it once its
  // eeg/raw is connected), as in calibrate.launch.
  void listen_to_events(const std::string& recorder) {
    EXPECT_TRUE(wait_for([&] { return subscribes("/" + recorder, "/eeg/events"); }, 20));
    event_sub_ = nh_.subscribe("eeg/events", 1000, &Seen::on_event, &seen_);
  }

  // Starts a recorder named `name` on `file` and waits until it listens to eeg/raw (it
  // subscribes to eeg/events once a source is connected).
  pid_t start_recorder(const std::string& name, const std::string& file) {
    const pid_t pid = spawn(kBinDir + "/eeg_recorder __name:=" + name + " _path:=" + file +
                            " _subject:=A01 _session:=calibration-T");
    EXPECT_TRUE(wait_for([&] { return subscribes("/" + name, "/eeg/raw"); }, 20)) << name << " did not subscribe";
    return pid;
  }
  pid_t start_replay(const std::string& name, double speed) {
    // 1.5 s before the first trial of the first trial run.
    return spawn(kBinDir + "/eeg_replay __name:=" + name + " _source:=" + dir_ + "/A01T.gdf _speed:=" +
                 std::to_string(speed) + " _start_offset:=128.5 _wait_for_subscribers:=10");
  }

  // The source sample where `r` begins: the offset (from 128.5 s, within 2 s) at which its
  // first 50 samples match the source to within the quantisation steps.
  static std::int64_t origin_in_source(const Recording& r) {
    const std::int64_t from = std::llround(128.5 * 250.0);
    std::int64_t best = -1;
    double best_err = 1e30;
    for (std::int64_t d = 0; d < 500; ++d) {
      double err = 0;
      for (std::int64_t i = 0; i < 50 && i < r.n_samples(); ++i)
        for (int k = 0; k < 22; ++k)
          err = std::max(err, std::abs(double(r.samples(i, k)) - source_->samples(from + d + i, k)));
      if (err < best_err) {
        best_err = err;
        best = from + d;
      }
    }
    std::printf("origin: source sample %lld (matched to %.4f uV)\n", static_cast<long long>(best), best_err);
    return best;
  }

  static std::string dir_;
  static Recording* source_;
  ros::NodeHandle nh_;
  Seen seen_;
  ros::Subscriber event_sub_, raw_sub_;
};
std::string Recorder::dir_;
Recording* Recorder::source_ = nullptr;

TEST_F(Recorder, RecordsSamplesAndEventsWhereTheyWerePublished) {
  const std::string file = dir_ + "/calibration.gdf";
  const pid_t rec = start_recorder("rec_a", file);
  const pid_t replay = start_replay("replay_a", 20.0);
  listen_to_events("rec_a");
  // 8 s at speed 20: 160 s of signal, about 20 trials.
  ros::WallDuration(8.0).sleep();
  EXPECT_EQ(finish(rec, SIGINT, 20), 0);  // a clean stop closes the file
  finish(replay, SIGINT, 20);

  const Recording r = bla::eeg::read_recording(file);
  EXPECT_EQ(r.patient_id, "A01");
  EXPECT_EQ(r.recording_id, "calibration-T");
  ASSERT_EQ(r.n_channels(), source_->n_channels());
  ASSERT_GT(r.n_samples(), 250 * 100);
  // The recording starts at the first chunk the recorder got: the replay's first, 128.5 s into
  // the source, unless the recorder connected a little after the replay started. The origin is
  // found from the signal itself; the events are then checked against it.
  const std::int64_t origin = origin_in_source(r);
  EXPECT_LT(origin - std::llround(128.5 * 250.0), 250);
  double worst = 0;
  for (std::int64_t i = 0; i < r.n_samples() - 25; ++i)  // the last record may be padding
    for (int k = 0; k < r.n_channels(); ++k)
      worst = std::max(worst, std::abs(double(r.samples(i, k)) - source_->samples(origin + i, k)));
  const double step = 1000.0 / 65535.0;  // the recorder's +-500 uV in int16
  std::printf("samples: %lld recorded, worst difference to the source %.5f uV (int16 step %.5f uV)\n",
              static_cast<long long>(r.n_samples()), worst, step);
  EXPECT_LE(worst, step);

  // Events: on the published sample, and on the source's.
  std::vector<bla_drone::EegEvent> published;
  {
    std::lock_guard<std::mutex> lock(seen_.mutex);
    published = seen_.events;
  }
  ASSERT_GE(r.events.size(), 30u);
  ASSERT_FALSE(published.empty());
  std::int64_t worst_published = 0, worst_source = 0;
  for (const bla::eeg::Event& e : r.events) {
    const std::int64_t at = e.sample + origin;
    std::int64_t best = 1 << 30;
    // (this client may have connected after the replay's first event)
    if (at >= static_cast<std::int64_t>(published.front().sample)) {
      for (const auto& p : published)
        if (p.code == e.code) best = std::min<std::int64_t>(best, std::abs(static_cast<std::int64_t>(p.sample) - at));
      worst_published = std::max(worst_published, best);
    }
    best = 1 << 30;
    for (const auto& s : source_->events)
      if (s.code == e.code) best = std::min<std::int64_t>(best, std::abs(s.sample - at));
    worst_source = std::max(worst_source, best);
  }
  std::printf("events: %zu recorded; misalignment vs published %lld samples, vs the source file %lld samples\n",
              r.events.size(), static_cast<long long>(worst_published), static_cast<long long>(worst_source));
  EXPECT_EQ(worst_published, 0);
  EXPECT_EQ(worst_source, 0);
  // Every event of the source from the recording's first sample to a second before its end
  // is in the file, once (at the stop, an event may come before its chunk, which never does:
  // it would lie past the data).
  std::size_t in_source = 0;
  for (const auto& s : source_->events)
    in_source += s.sample >= origin && s.sample < origin + r.n_samples() - 250;
  EXPECT_GE(r.events.size(), in_source);
  EXPECT_LE(r.events.size(), in_source + 3);
  std::size_t trials_recorded = 0;
  for (const auto& e : r.events) trials_recorded += e.code == 768;
  EXPECT_GE(trials_recorded, 10u);

  // A second recorder on the same path exits with an error and leaves the file as it was.
  const auto size = fs::file_size(file);
  const auto mtime = fs::last_write_time(file);
  const pid_t again = spawn(kBinDir + "/eeg_recorder __name:=rec_again _path:=" + file);
  const int status = finish(again, 0, 20);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) != 0) << status;
  EXPECT_EQ(fs::file_size(file), size);
  EXPECT_TRUE(fs::last_write_time(file) == mtime);
}

TEST_F(Recorder, KillNineLosesAtMostOneSecond) {
  const std::string file = dir_ + "/killed.gdf";
  seen_.clear();
  const pid_t rec = start_recorder("rec_k", file);
  const pid_t replay = start_replay("replay_k", 1.0);
  listen_to_events("rec_k");
  ASSERT_TRUE(wait_for([&] { return seen_.end() > 0; }, 20));
  ros::WallDuration(6.3).sleep();
  const std::uint64_t published_end = seen_.end();
  ::kill(rec, SIGKILL);
  int status = 0;
  ::waitpid(rec, &status, 0);
  EXPECT_TRUE(WIFSIGNALED(status));
  finish(replay, SIGINT, 20);

  const Recording r = bla::eeg::read_recording(file);  // opens: no exception
  const std::int64_t origin = origin_in_source(r);
  const double lost_s = (static_cast<double>(published_end) - static_cast<double>(origin + r.n_samples())) / 250.0;
  std::printf("kill -9 after %.2f s of signal: %.2f s on disk, %.3f s lost; %zu events on disk\n",
              (published_end - origin) / 250.0, r.n_samples() / 250.0, lost_s, r.events.size());
  EXPECT_GT(r.n_samples(), 250 * 4);
  EXPECT_LE(lost_s, 1.0);
  EXPECT_GE(lost_s, 0.0);
  // The events of the flushed stretch are the source's there, at their samples.
  std::vector<bla::eeg::Event> want;
  for (const auto& e : source_->events)
    if (e.sample >= origin && e.sample < origin + r.n_samples()) want.push_back(e);
  ASSERT_GE(want.size(), 2u);
  ASSERT_EQ(r.events.size(), want.size());
  for (std::size_t i = 0; i < want.size(); ++i) {
    EXPECT_EQ(r.events[i].code, want[i].code) << i;
    EXPECT_EQ(r.events[i].sample + origin, want[i].sample) << i;
  }
}

}  // namespace

int main(int argc, char** argv) {
  ::testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "eeg_recorder_rostest");
  ros::AsyncSpinner spinner(2);
  spinner.start();
  const int rc = RUN_ALL_TESTS();
  spinner.stop();
  ros::shutdown();
  return rc;
}
