// rostest of bla_policy alone (bla_policy.test). The test writes a BLA folder with seeded
// random weights, starts the node on it in its own namespace and plays both of its inputs:
// brain tokens (made up, 5 x 128) and the latched mapping. Checked: hover before any
// mapping; one action per window with the window's stamp and window_end_sample, the active
// mapping's index and policy_ms > 0; the decision is the BlaPolicy's own on the same tokens;
// stale windows hover; malformed windows and mappings are dropped without harm; the watchdog
// hovers only after hover_after without input; a model that does not load is fatal.
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <mutex>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "../unit/bla_fixture.h"
#include "bla_drone/actions/actions.h"
#include "bla_drone/BrainTokens.h"
#include "bla_drone/DroneAction.h"
#include "bla_drone/Mapping.h"
#include "bla_drone/policy/policy.h"
#include "bla_drone/ros/mapping_msgs.h"
#include "test_processes.h"

namespace {

namespace fs = std::filesystem;
namespace acts = bla::actions;
using acts::Action;

const acts::Mapping kMapping = {Action::Forward, Action::Ascend, Action::Hover, Action::TurnLeft};
const acts::Mapping kOther = {Action::Descend, Action::TurnRight, Action::Backward, Action::Hover};
const double kHoverAfter = 1.5;

std::string node_path(const std::string& name) {
  // The nodes are built next to each other; the build names eeg_replay's path.
  const std::string replay = BLA_EEG_REPLAY;
  return replay.substr(0, replay.rfind('/') + 1) + name;
}


bla_drone::BrainTokens tokens_msg(std::uint64_t seed, std::uint64_t end_sample, const ros::Time& stamp) {
  bla_drone::BrainTokens m;
  m.header.stamp = stamp;
  m.window_end_sample = end_sample;
  m.n_tokens = 5;
  m.dim = 128;
  m.embeddings = bla::test::random_tokens(seed);
  m.class_probabilities = {0.25f, 0.25f, 0.25f, 0.25f};
  m.predicted_class = 0;
  m.true_class = -1;
  m.window_kind = "sliding";
  m.encode_ms = 1.0f;
  return m;
}

struct Received {
  std::mutex mutex;
  std::vector<bla_drone::DroneAction> actions;
  std::vector<ros::WallTime> times;
  void on_action(const bla_drone::DroneAction::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    actions.push_back(*m);
    times.push_back(ros::WallTime::now());
  }
  std::size_t size() {
    std::lock_guard<std::mutex> lock(mutex);
    return actions.size();
  }
  // The first action for this window, if any.
  bool find(std::uint64_t end_sample, bla_drone::DroneAction& out) {
    std::lock_guard<std::mutex> lock(mutex);
    for (const auto& a : actions)
      if (a.window_end_sample == end_sample) {
        out = a;
        return true;
      }
    return false;
  }
};

using bla_test::wait_for;

// Runs a command in the background with `sh -c`; returns its process id.
pid_t spawn(const std::string& cmd) {
  const pid_t pid = ::fork();
  if (pid == 0) {
    ::execl("/bin/sh", "sh", "-c", cmd.c_str(), static_cast<char*>(nullptr));
    ::_exit(127);
  }
  return pid;
}

class BlaPolicyNode : public testing::Test {
 protected:
  static void SetUpTestSuite() {
    model_ = (fs::temp_directory_path() / ("bla_policy_rostest_" + std::to_string(::getpid()))).string();
    bla::test::write_random_bla(model_);
    const std::string ns = "/policy_test";
    ros::param::set(ns + "/bla_policy/model", model_);
    ros::param::set(ns + "/bla_policy/stale_after", 1.0);
    ros::param::set(ns + "/bla_policy/hover_after", kHoverAfter);
    ros::param::set(ns + "/bla_policy/hover_rate", 10.0);
    log_ = model_ + ".log";
    // exec: the shell becomes the node, so its pid is the node's.
    pid_ = spawn("ROS_NAMESPACE=" + ns + " exec " + node_path("bla_policy") + " > " + log_ + " 2>&1");
  }
  static void TearDownTestSuite() {
    if (pid_ > 0) {
      ::kill(pid_, SIGINT);
      int status = 0;
      ::waitpid(pid_, &status, 0);
    }
    std::ifstream in(log_);
    std::stringstream text;
    text << in.rdbuf();
    std::printf("bla_policy log:\n%s\n", text.str().c_str());
    fs::remove_all(model_);
    fs::remove(log_);
  }

  void SetUp() override {
    ros::NodeHandle nh("/policy_test");
    action_sub_ = nh.subscribe("bla/action", 100, &Received::on_action, &rx_);
    tokens_pub_ = nh.advertise<bla_drone::BrainTokens>("bla/brain_tokens", 10);
    mapping_pub_ = nh.advertise<bla_drone::Mapping>("bla/mapping", 1, true);
    ASSERT_TRUE(wait_for([&] { return tokens_pub_.getNumSubscribers() > 0 && action_sub_.getNumPublishers() > 0; },
                         30))
        << "bla_policy did not come up";
  }

  // Publishes until the node answers (the first messages after connecting may be lost).
  bla_drone::DroneAction decide(std::uint64_t seed, std::uint64_t end_sample, const ros::Time& stamp) {
    const auto msg = tokens_msg(seed, end_sample, stamp);
    bla_drone::DroneAction out;
    tokens_pub_.publish(msg);
    EXPECT_TRUE(wait_for([&] { return rx_.find(end_sample, out); }, 10)) << "no action for window " << end_sample;
    return out;
  }

  static std::string model_, log_;
  static pid_t pid_;
  Received rx_;
  ros::Subscriber action_sub_;
  ros::Publisher tokens_pub_, mapping_pub_;
};

std::string BlaPolicyNode::model_, BlaPolicyNode::log_;
pid_t BlaPolicyNode::pid_ = -1;

TEST_F(BlaPolicyNode, DecidesEachWindowAsThePolicyDoes) {
  // No mapping yet: hover, for that window.
  const ros::Time stamp0 = ros::Time::now();
  const auto h = decide(1, 1000, stamp0);
  EXPECT_EQ(h.action, "hover");
  EXPECT_EQ(h.tokens, (std::vector<std::uint8_t>{1, 1, 1}));
  EXPECT_EQ(h.header.stamp, stamp0);

  mapping_pub_.publish(bla::conversions::to_msg(kMapping));
  ros::WallDuration(0.5).sleep();  // the latched mapping reaches the node
  auto reference = bla::policy::BlaPolicy::load(model_);
  reference.set_mapping(kMapping);
  for (std::uint64_t i = 0; i < 5; ++i) {
    const ros::Time stamp = ros::Time::now();
    const std::uint64_t end = 2000 + 125 * i;
    const auto a = decide(10 + i, end, stamp);
    const auto want = reference.decide(tokens_msg(10 + i, end, stamp).embeddings.data());
    EXPECT_EQ(a.header.stamp, stamp) << "the stamp must be the window's, not the publication time";
    EXPECT_EQ(a.window_end_sample, end);
    EXPECT_EQ(a.tokens, std::vector<std::uint8_t>(want.tokens.begin(), want.tokens.end()));
    EXPECT_EQ(a.action, want.action ? acts::action_name(*want.action) : "unlisted");
    EXPECT_EQ(a.mi_class, bla::conversions::class_field(want.matched_class));
    EXPECT_EQ(a.mapping_index, acts::mapping_index(kMapping));
    EXPECT_GT(a.policy_ms, 0.0f);
  }

  // A new mapping is used for the next windows.
  mapping_pub_.publish(bla::conversions::to_msg(kOther));
  ASSERT_TRUE(wait_for(
      [&] {
        const auto a = decide(30, 3000 + rx_.size(), ros::Time::now());
        return a.mapping_index == acts::mapping_index(kOther);
      },
      10));
}

TEST_F(BlaPolicyNode, StaleAndMalformedInputIsNotActedOn) {
  mapping_pub_.publish(bla::conversions::to_msg(kMapping));
  ros::WallDuration(0.5).sleep();
  // Older than stale_after (1 s): hover, with the window's identity, no decision time.
  const ros::Time old = ros::Time::now() - ros::Duration(5.0);
  const auto s = decide(2, 5000, old);
  EXPECT_EQ(s.action, "hover");
  EXPECT_EQ(s.tokens, (std::vector<std::uint8_t>{1, 1, 1}));
  EXPECT_EQ(s.header.stamp, old);
  EXPECT_EQ(s.policy_ms, 0.0f);
  EXPECT_EQ(s.mi_class, "feet");  // the class mapped to hover

  // Wrong sizes: dropped, nothing for that window, and the node carries on.
  auto bad = tokens_msg(3, 6000, ros::Time::now());
  bad.embeddings.resize(100);
  tokens_pub_.publish(bad);
  auto bad2 = tokens_msg(3, 6001, ros::Time::now());
  bad2.dim = 64;
  tokens_pub_.publish(bad2);
  const auto next = decide(4, 6002, ros::Time::now());
  EXPECT_GT(next.policy_ms, 0.0f);
  bla_drone::DroneAction none;
  EXPECT_FALSE(rx_.find(6000, none));
  EXPECT_FALSE(rx_.find(6001, none));

  // A mapping message that does not validate is ignored: the decisions keep the last one.
  auto invalid = bla::conversions::to_msg(kOther);
  invalid.actions[1] = "spin";
  mapping_pub_.publish(invalid);
  ros::WallDuration(0.5).sleep();
  EXPECT_EQ(decide(5, 6003, ros::Time::now()).mapping_index, acts::mapping_index(kMapping));
}

TEST_F(BlaPolicyNode, TheWatchdogHoversOnlyAfterHoverAfter) {
  mapping_pub_.publish(bla::conversions::to_msg(kMapping));
  ros::WallDuration(0.5).sleep();
  decide(6, 7000, ros::Time::now());
  const ros::WallTime last_input = ros::WallTime::now();
  const std::size_t from = rx_.size();
  // Nothing arrives before hover_after; then hover, repeatedly, with window_end_sample 0.
  ASSERT_TRUE(wait_for([&] { return rx_.size() >= from + 3; }, kHoverAfter + 5));
  std::lock_guard<std::mutex> lock(rx_.mutex);
  for (std::size_t i = from; i < rx_.actions.size(); ++i) {
    EXPECT_EQ(rx_.actions[i].window_end_sample, 0u);
    EXPECT_EQ(rx_.actions[i].action, "hover");
    EXPECT_EQ(rx_.actions[i].tokens, (std::vector<std::uint8_t>{1, 1, 1}));
  }
  const double first_after = (rx_.times[from] - last_input).toSec();
  EXPECT_GE(first_after, kHoverAfter - 0.05) << "the watchdog hovered before hover_after";
  EXPECT_LE(first_after, kHoverAfter + 0.5);
}

TEST(BlaPolicyStart, AModelThatDoesNotLoadIsFatal) {
  ros::NodeHandle nh;
  ros::param::set("/bad_model/bla_policy/model", std::string("/nonexistent/bla_model"));
  const std::string log = "/tmp/bla_policy_bad_model_" + std::to_string(::getpid()) + ".log";
  const int status =
      std::system(("ROS_NAMESPACE=/bad_model timeout 30 " + node_path("bla_policy") + " > " + log + " 2>&1").c_str());
  std::ifstream in(log);
  std::stringstream text;
  text << in.rdbuf();
  std::remove(log.c_str());
  ASSERT_TRUE(WIFEXITED(status)) << text.str();
  EXPECT_EQ(WEXITSTATUS(status), 1) << text.str();
  EXPECT_NE(text.str().find("/nonexistent/bla_model"), std::string::npos) << text.str();
}

}  // namespace

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "bla_policy_test");
  ros::NodeHandle nh;  // starts the node before the suites set parameters
  ros::AsyncSpinner spinner(2);
  spinner.start();
  const int rc = RUN_ALL_TESTS();
  spinner.stop();
  return rc;
}
