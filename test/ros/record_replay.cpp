// rostest of record.launch and replay.launch (record_replay.test): the pipeline runs on
// synthetic A01T at speed 8 while record.launch writes a bag, with one instruction in the
// middle; then replay.launch plays the bag's EEG and instruction with --clock and re-runs
// the pipeline downstream of the EEG. The re-computed actions must be the recorded ones,
// window by window (joined on window_end_sample).
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <signal.h>
#include <std_msgs/String.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <functional>
#include <map>
#include <mutex>
#include <string>
#include <vector>

#include "bla_drone/actions/actions.h"
#include "bla_drone/DroneAction.h"
#include "bla_drone/policy/policy.h"
#include "test_processes.h"

namespace {

namespace fs = std::filesystem;

struct Decision {
  std::vector<std::uint8_t> tokens;
  std::uint16_t mapping_index = 0;
};

struct Received {
  std::mutex mutex;
  std::map<std::uint64_t, Decision> decisions;  // by window_end_sample; watchdog hovers left out
  void on_action(const bla_drone::DroneAction::ConstPtr& m) {
    if (m->window_end_sample == 0) return;
    std::lock_guard<std::mutex> lock(mutex);
    decisions.emplace(m->window_end_sample, Decision{m->tokens, m->mapping_index});
  }
  std::size_t size() {
    std::lock_guard<std::mutex> lock(mutex);
    return decisions.size();
  }
};

using bla_test::wait_for;

pid_t spawn(const std::string& cmd) {
  std::printf("starting: %s\n", cmd.c_str());
  std::fflush(stdout);
  const pid_t pid = ::fork();
  if (pid == 0) {
    ::execl("/bin/sh", "sh", "-c", cmd.c_str(), static_cast<char*>(nullptr));
    ::_exit(127);
  }
  return pid;
}

// SIGINT (roslaunch then stops its nodes, rosbag closes the bag) and wait up to `seconds`.
bool stop(pid_t pid, double seconds) {
  ::kill(pid, SIGINT);
  const ros::WallTime end = ros::WallTime::now() + ros::WallDuration(seconds);
  int status = 0;
  while (ros::WallTime::now() < end) {
    if (::waitpid(pid, &status, WNOHANG) == pid) return true;
    ros::WallDuration(0.1).sleep();
  }
  ::kill(pid, SIGKILL);
  ::waitpid(pid, &status, 0);
  return false;
}

bool exited(pid_t pid) {
  int status = 0;
  return ::waitpid(pid, &status, WNOHANG) == pid;
}

// A roslaunch this test started: stopped when the test leaves early (a failed ASSERT).
class Launch {
 public:
  explicit Launch(const std::string& cmd) : pid_(spawn(cmd)) {}
  ~Launch() {
    if (!done_) stop();
  }
  Launch(const Launch&) = delete;
  Launch& operator=(const Launch&) = delete;
  bool stop() {
    done_ = true;
    return ::stop(pid_, 30);
  }
  bool ended() {
    if (!done_ && exited(pid_)) done_ = true;
    return done_;
  }

 private:
  pid_t pid_;
  bool done_ = false;
};

TEST(RecordReplay, TheReplayedPipelineDecidesAsTheRecordedOne) {
  ros::NodeHandle nh;
  std::string model;
  ros::param::param<std::string>("~model", model, bla::policy::bundled_model_dir(1));
  const std::string dir = (fs::temp_directory_path() / ("bla_record_replay_" + std::to_string(::getpid()))).string();
  fs::create_directories(dir);
  const std::string bag = dir + "/run.bag";

  // --- record
  Received live;
  ros::Subscriber live_sub = nh.subscribe("bla/action", 100, &Received::on_action, &live);
  Launch recorder("exec roslaunch bla_drone record.launch bag:=" + bag + " > " + dir + "/record.log 2>&1");
  ros::WallDuration(3.0).sleep();  // the recorder subscribes before the EEG starts
  Launch pipeline("exec roslaunch bla_drone pipeline.launch source:=synthetic:A01T speed:=8 rviz:=false "
                               "dashboard:=false required:=false model:=" + model + " > " + dir + "/pipeline.log 2>&1");
  ASSERT_TRUE(wait_for([&] { return live.size() >= 10; }, 180)) << "the pipeline made no decisions; see " << dir;
  ros::Publisher instruction_pub = nh.advertise<std_msgs::String>("bla/instruction", 1, true);
  std_msgs::String instr;
  instr.data = "left hand: turn right; right hand: descend; feet: fly forward; tongue: hover";
  instruction_pub.publish(instr);
  ASSERT_TRUE(wait_for([&] { return live.size() >= 25; }, 120));
  EXPECT_TRUE(pipeline.stop()) << "pipeline.launch did not stop on SIGINT";
  EXPECT_TRUE(recorder.stop()) << "record.launch did not stop on SIGINT";
  instruction_pub.shutdown();
  live_sub.shutdown();
  ASSERT_TRUE(fs::exists(bag)) << "no bag at " << bag;

  std::map<std::uint64_t, Decision> recorded;
  std::size_t instructions = 0;
  {
    rosbag::Bag b(bag, rosbag::bagmode::Read);
    for (const rosbag::MessageInstance& m : rosbag::View(b)) {
      if (const auto a = m.instantiate<bla_drone::DroneAction>())
        if (a->window_end_sample > 0) recorded.emplace(a->window_end_sample, Decision{a->tokens, a->mapping_index});
      // rosbag record keeps the names as given: relative, as record.launch lists them.
      const std::string& topic = m.getTopic();
      if (topic == "bla/instruction" || topic == "/bla/instruction") ++instructions;
    }
  }
  EXPECT_EQ(instructions, 1u) << "the instruction is not in the bag";
  ASSERT_GE(recorded.size(), 20u) << "too few decisions in the bag";

  // --- replay
  Received replayed;
  ros::Subscriber replay_sub = nh.subscribe("bla/action", 100, &Received::on_action, &replayed);
  Launch replay("exec roslaunch bla_drone replay.launch bag:=" + bag + " model:=" + model + " > " + dir +
                             "/replay.log 2>&1");
  // The launch ends when the bag has been played (rosbag play is required).
  const bool ended = wait_for([&] { return replay.ended(); }, 240);
  if (!ended) replay.stop();
  EXPECT_TRUE(ended) << "replay.launch did not end after the bag";
  ros::WallDuration(0.5).sleep();

  std::size_t compared = 0, same = 0, missing = 0;
  {
    std::lock_guard<std::mutex> lock(replayed.mutex);
    for (const auto& [end_sample, rec] : recorded) {
      const auto it = replayed.decisions.find(end_sample);
      if (it == replayed.decisions.end()) {
        ++missing;
        continue;
      }
      // Around the instruction the two runs may switch mappings between different windows.
      if (it->second.mapping_index != rec.mapping_index) continue;
      ++compared;
      same += it->second.tokens == rec.tokens;
      EXPECT_EQ(it->second.tokens, rec.tokens) << "window " << end_sample;
    }
  }
  std::printf("record_replay: %zu decisions recorded, %zu replayed; %zu compared, %zu identical, %zu not replayed\n",
              recorded.size(), replayed.size(), compared, same, missing);
  EXPECT_GE(compared, recorded.size() * 8 / 10) << "most recorded windows must be decided again";
  EXPECT_EQ(same, compared);
  // The logs and the bag stay for a look when something failed.
  if (!HasFailure()) fs::remove_all(dir);
}

}  // namespace

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "record_replay_test");
  ros::AsyncSpinner spinner(2);
  spinner.start();
  const int rc = RUN_ALL_TESTS();
  spinner.stop();
  return rc;
}
