// rostest of calibrate.launch (calibrate.test) with a replayed source: the launch runs until
// the replay of a short synthetic session ends (eeg_replay is required), and the file the
// recorder wrote must be that session: every sample (within int16 steps), every event once and
// at its sample (eeg_replay publishes the file's events; cue_presenter, reading its cues from
// the same file, publishes none), the subject and session in the header. While it runs,
// cue/image shows the cues.
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <sensor_msgs/Image.h>

#include <atomic>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <string>

#include "bla_drone/eeg/io.h"
#include "bla_drone/eeg/synthetic.h"
#include "test_processes.h"

namespace {

namespace fs = std::filesystem;

TEST(Calibrate, RecordsTheReplayedSessionWithItsEventsOnce) {
  const fs::path root = fs::temp_directory_path() / ("bla_calibrate_" + std::to_string(::getpid()));
  fs::remove_all(root);
  fs::create_directories(root);
  bla::eeg::SyntheticOptions o;
  o.n_eog_runs = 1;
  o.trial_runs = 1;
  o.trials_per_run = 8;
  const bla::eeg::Recording source = bla::eeg::synthesize_session(4, 'T', o);
  const std::string file = (root / "session.gdf").string();
  bla::eeg::write_gdf(source, file);
  const std::string out = (root / "out" / "S04T.gdf").string();

  ros::NodeHandle nh;
  std::atomic<int> images{0};
  const ros::Subscriber sub = nh.subscribe<sensor_msgs::Image>(
      "cue/image", 10, [&](const sensor_msgs::Image::ConstPtr&) { images++; });
  const pid_t launch = bla_test::spawn("roslaunch bla_drone calibrate.launch subject:=S04 session:=T source:=" + file +
                                       " speed:=20 dashboard:=false out:=" + out);
  // The session is about 130 s: 6.5 s at speed 20, plus start-up; the launch ends with it.
  const int status = bla_test::finish(launch, 0, 120);
  ASSERT_NE(status, -1) << "calibrate.launch did not end with its replay";
  EXPECT_GT(images.load(), 5);

  const bla::eeg::Recording r = bla::eeg::read_recording(out);
  EXPECT_EQ(r.patient_id, "S04");
  EXPECT_EQ(r.recording_id, "T");
  ASSERT_EQ(r.n_channels(), source.n_channels());
  // All of it: the last record is padded up to a tenth of a second.
  ASSERT_GE(r.n_samples(), source.n_samples());
  ASSERT_LT(r.n_samples(), source.n_samples() + 25);
  double worst = 0;
  for (std::int64_t i = 0; i < source.n_samples(); ++i)
    for (int k = 0; k < r.n_channels(); ++k) worst = std::max(worst, std::abs(double(r.samples(i, k)) - source.samples(i, k)));
  EXPECT_LE(worst, 1000.0 / 65535.0 + 250.0 / 65535.0);  // both files' half steps, and more
  ASSERT_EQ(r.events.size(), source.events.size());
  for (std::size_t i = 0; i < r.events.size(); ++i) {
    EXPECT_EQ(r.events[i].code, source.events[i].code) << i;
    EXPECT_EQ(r.events[i].sample, source.events[i].sample) << i;
    EXPECT_EQ(r.events[i].duration, source.events[i].duration) << i;
  }
  std::printf("calibrate.launch: %lld samples, %zu events recorded, worst sample difference %.4f uV\n",
              static_cast<long long>(r.n_samples()), r.events.size(), worst);
  fs::remove_all(root);
}

}  // namespace

int main(int argc, char** argv) {
  ::testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "calibrate_rostest");
  ros::AsyncSpinner spinner(1);
  spinner.start();
  const int rc = RUN_ALL_TESTS();
  spinner.stop();
  ros::shutdown();
  return rc;
}
