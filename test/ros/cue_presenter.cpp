// rostest of the cue_presenter node (cue_presenter.test), against eeg_replay as the source of
// the acquisition clock:
//   - seeded: the events it publishes are the schedule make_cue_schedule gives for the same
//     runs / trials / seed (32766, 768, cue, in order, classes included), at the samples
//     origin + t * rate, where origin is the first chunk's sample + start_delay; each stamp is
//     the acquisition time of its sample (from the replay's chunk stamps) to within a sample,
//     and arrives within a display tick or so of that time; cue/image shows the cross and the
//     arrow, at the requested size;
//   - cues_from a GDF file that eeg_replay replays: its events (32766, 768, 769..772) are the
//     file's, at the file's samples.
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <sensor_msgs/Image.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <mutex>
#include <string>
#include <vector>

#include "bla_drone/EegChunk.h"
#include "bla_drone/EegEvent.h"
#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/cue_paradigm.h"
#include "bla_drone/eeg/io.h"
#include "bla_drone/eeg/synthetic.h"
#include "test_processes.h"

namespace {

namespace fs = std::filesystem;
using bla_test::finish;
using bla_test::spawn;
using bla_test::subscribes;
using bla_test::wait_for;
namespace bci2a = bla::eeg::bci2a;

struct Got {
  ros::WallTime received;
  bla_drone::EegEvent event;
};

struct Seen {
  std::mutex mutex;
  std::string presenter;                 // publisher whose events count
  std::vector<Got> events;
  std::map<std::uint64_t, ros::Time> chunk_stamps;  // first_sample -> stamp
  std::uint64_t first_sample = ~0ull;
  int images = 0, arrows = 0, crosses = 0, rows = 0;
  void on_event(const ros::MessageEvent<bla_drone::EegEvent const>& m) {
    std::lock_guard<std::mutex> lock(mutex);
    if (m.getPublisherName() == presenter) events.push_back({ros::WallTime::now(), *m.getMessage()});
  }
  void on_chunk(const bla_drone::EegChunk::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    chunk_stamps[m->first_sample] = m->header.stamp;
    first_sample = std::min<std::uint64_t>(first_sample, m->first_sample);
  }
  void on_image(const sensor_msgs::Image::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    ++images;
    rows = static_cast<int>(m->height);
    if (m->encoding != "bgr8") return;
    bool red = false, white = false;
    for (std::size_t i = 0; i + 2 < m->data.size(); i += 3) {
      const std::uint8_t b = m->data[i], g = m->data[i + 1], r = m->data[i + 2];
      red = red || (r > 200 && g < 60 && b < 60);
      white = white || (r == 255 && g == 255 && b == 255);
    }
    arrows += red;
    crosses += white;
  }
  // The acquisition time of `sample` as the replay stamps it: the stamp of the chunk that
  // holds it, plus its offset at the stream's rate (measured between chunks).
  double stamp_of(std::uint64_t sample) {
    std::lock_guard<std::mutex> lock(mutex);
    auto hi = chunk_stamps.upper_bound(sample);
    if (hi == chunk_stamps.begin() || hi == chunk_stamps.end()) return -1;
    auto lo = std::prev(hi);
    const double rate = static_cast<double>(hi->first - lo->first) / (hi->second - lo->second).toSec();
    return lo->second.toSec() + static_cast<double>(sample - lo->first) / rate;
  }
};

class CuePresenter : public ::testing::Test {
 protected:
  void SetUp() override {
    event_sub_ = nh_.subscribe("eeg/events", 1000, &Seen::on_event, &seen_);
    raw_sub_ = nh_.subscribe("eeg/raw", 2000, &Seen::on_chunk, &seen_);
    image_sub_ = nh_.subscribe("cue/image", 100, &Seen::on_image, &seen_);
  }
  ros::NodeHandle nh_;
  Seen seen_;
  ros::Subscriber event_sub_, raw_sub_, image_sub_;
};

TEST_F(CuePresenter, PublishesTheSeededScheduleOnTheAcquisitionClock) {
  seen_.presenter = "/cues_s";
  const std::string dir = bla_test::node_dir();
  const pid_t cues = spawn(dir + "/cue_presenter __name:=cues_s _runs:=2 _trials:=4 _seed:=5 _start_delay:=1.0 "
                                 "_rate:=100 _image_size:=240");
  ASSERT_TRUE(wait_for([] { return subscribes("/cues_s", "/eeg/raw"); }, 20));
  // A synthetic session at speed 10 is only the clock here: its own events come from
  // eeg_replay and are not counted.
  const pid_t replay = spawn(dir + "/eeg_replay __name:=replay_s _source:=synthetic:A01T _speed:=10 "
                                   "_wait_for_subscribers:=10");
  bla::eeg::CueParadigmOptions o;
  o.runs = 2;
  o.trials_per_run = 4;
  o.seed = 5;
  const bla::eeg::CueSchedule schedule = bla::eeg::make_cue_schedule(o);
  const std::vector<bla::eeg::CueMarker> markers = bla::eeg::cue_markers(schedule);
  // 1 s delay + the schedule, at speed 10, plus start-up.
  const bool all = wait_for([&] {
    std::lock_guard<std::mutex> lock(seen_.mutex);
    return seen_.events.size() >= markers.size();
  }, 60);
  ros::WallDuration(0.5).sleep();
  finish(cues, SIGINT, 10);
  finish(replay, SIGINT, 10);
  ASSERT_TRUE(all);

  std::vector<Got> got;
  std::uint64_t first = 0;
  {
    std::lock_guard<std::mutex> lock(seen_.mutex);
    got = seen_.events;
    first = seen_.first_sample;
    EXPECT_GT(seen_.images, 10);
    EXPECT_GT(seen_.arrows, 0);
    EXPECT_GT(seen_.crosses, 0);
    EXPECT_EQ(seen_.rows, 240);
  }
  ASSERT_EQ(got.size(), markers.size());
  // The schedule starts 1 s (250 samples) after the first chunk the presenter received. The
  // replay starts once any subscriber listens (this test is one), so the presenter's first
  // chunk may be a little later than this test's: the origin is taken from the first event
  // and must lie within a second of signal after this test's first chunk + 250; every event
  // after it must sit exactly at its scheduled offset.
  ASSERT_FALSE(got.empty());
  const std::int64_t origin =
      static_cast<std::int64_t>(got[0].event.sample) - std::llround(markers[0].time * 250.0);
  EXPECT_GE(origin, static_cast<std::int64_t>(first) + 250);
  EXPECT_LE(origin, static_cast<std::int64_t>(first) + 500);
  double worst_stamp = 0, worst_lag = 0;
  for (std::size_t i = 0; i < markers.size(); ++i) {
    const bla_drone::EegEvent& e = got[i].event;
    EXPECT_EQ(e.code, markers[i].code) << i;
    EXPECT_EQ(static_cast<std::int64_t>(e.sample), origin + std::llround(markers[i].time * 250.0)) << i;
    EXPECT_NEAR(e.duration, markers[i].duration, 1e-6) << i;
    const double want = seen_.stamp_of(e.sample);
    ASSERT_GT(want, 0) << i;
    worst_stamp = std::max(worst_stamp, std::abs(e.header.stamp.toSec() - want));
    worst_lag = std::max(worst_lag, got[i].received.toSec() - e.header.stamp.toSec());
  }
  // Stamp error in samples of the stream (2500 samples per second of stamp time at speed 10).
  std::printf("seeded: %zu events; stamp vs the sample's acquisition time: %.3f samples; published up to %.1f ms "
              "after that time (speed 10)\n",
              got.size(), worst_stamp * 2500.0, worst_lag * 1e3);
  EXPECT_LT(worst_stamp * 2500.0, 1.0);
  EXPECT_LT(worst_lag, 0.25);
}

TEST_F(CuePresenter, CuesFromARecordingMatchItsEvents) {
  const fs::path tmp = fs::temp_directory_path() / ("bla_cue_presenter_" + std::to_string(::getpid()));
  fs::create_directories(tmp);
  bla::eeg::SyntheticOptions so;
  so.n_eog_runs = 1;
  so.trial_runs = 1;
  so.trials_per_run = 8;
  const bla::eeg::Recording rec = bla::eeg::synthesize_session(2, 'T', so);
  const std::string file = (tmp / "session.gdf").string();
  bla::eeg::write_gdf(rec, file);
  seen_.presenter = "/cues_f";
  // The replay starts once eeg/raw has a subscriber: here that must be the presenter, whose
  // schedule begins at the file's first samples, not this test.
  raw_sub_.shutdown();
  const std::string dir = bla_test::node_dir();
  const pid_t cues = spawn(dir + "/cue_presenter __name:=cues_f _cues_from:=" + file + " _rate:=100");
  ASSERT_TRUE(wait_for([] { return subscribes("/cues_f", "/eeg/raw"); }, 20));
  const pid_t replay = spawn(dir + "/eeg_replay __name:=replay_f _source:=" + file + " _speed:=20 _wait_for_subscribers:=10");
  std::vector<bla::eeg::Event> want;
  for (const auto& e : rec.events)
    if (e.code == bci2a::code::kNewRun || e.code == bci2a::code::kTrialStart || bci2a::class_of_cue(e.code) >= 0)
      want.push_back(e);
  const bool all = wait_for([&] {
    std::lock_guard<std::mutex> lock(seen_.mutex);
    return seen_.events.size() >= want.size();
  }, 60);
  finish(cues, SIGINT, 10);
  finish(replay, SIGINT, 10);
  std::error_code ec;
  fs::remove_all(tmp, ec);
  ASSERT_TRUE(all);
  std::lock_guard<std::mutex> lock(seen_.mutex);
  ASSERT_EQ(seen_.events.size(), want.size());
  for (std::size_t i = 0; i < want.size(); ++i) {
    EXPECT_EQ(seen_.events[i].event.code, want[i].code) << i;
    EXPECT_EQ(static_cast<std::int64_t>(seen_.events[i].event.sample), want[i].sample) << i;
  }
  std::printf("cues_from: %zu events at the file's samples\n", want.size());
}

}  // namespace

int main(int argc, char** argv) {
  ::testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "cue_presenter_rostest");
  ros::AsyncSpinner spinner(2);
  spinner.start();
  const int rc = RUN_ALL_TESTS();
  spinner.stop();
  ros::shutdown();
  return rc;
}
