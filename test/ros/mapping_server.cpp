// rostest of mapping_server (started by mapping_server.test in the namespace of this test,
// with the default "left hand: backward; right hand: descend; feet: turn right; tongue:
// hover"): a free-text instruction through the topic and through the service becomes the
// canonical mapping and its index; invalid ones are rejected with the parser's reason on
// the service and on bla/instruction_error and leave the mapping as it was; bla/mapping is
// latched for late subscribers; a bad default stops the node with its reason; a burst beyond
// max_changes_per_second is refused with its reason and the sender is named in the log.
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <rosgraph_msgs/Log.h>
#include <std_msgs/String.h>
#include <sys/wait.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <functional>
#include <mutex>
#include <sstream>
#include <string>
#include <vector>

#include "bla_drone/actions/actions.h"
#include "bla_drone/GetMapping.h"
#include "bla_drone/Mapping.h"
#include "bla_drone/SetMapping.h"
#include "test_processes.h"

namespace {

using bla::actions::Action;
using bla_drone::Mapping;

const char* kDefaultCanonical = "left hand: fly backward; right hand: descend; feet: turn right; tongue: hover";
const char* kFreeText = "left hand: fly forward; right hand: go up; feet means hover and tongue turn left";
const char* kFreeTextCanonical = "left hand: fly forward; right hand: ascend; feet: hover; tongue: turn left";

struct Invalid {
  std::string text, reason;
};
const std::vector<Invalid> kInvalid = {
    {"left hand: forward; right hand: up; tongue: hover; tongue: turn left", "tongue is mapped twice"},
    {"left hand: forward; right hand: up; feet: hover; tongue: spin",
     "unknown action 'spin' for tongue (actions: forward, backward, turn left, turn right, ascend, descend, hover)"},
    {"left hand: forward; right hand: up; feet:; tongue: turn left", "feet has no action"},
};

std::uint16_t index_of(Action a, Action b, Action c, Action d) { return bla::actions::mapping_index({a, b, c, d}); }

// Everything the server published, kept by the callbacks of an AsyncSpinner.
struct Received {
  std::mutex mutex;
  std::vector<Mapping> mappings;
  std::vector<std::string> errors;
  void on_mapping(const Mapping::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    mappings.push_back(*m);
  }
  void on_error(const std_msgs::String::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    errors.push_back(m->data);
  }
  std::size_t n_mappings() {
    std::lock_guard<std::mutex> lock(mutex);
    return mappings.size();
  }
  std::size_t n_errors() {
    std::lock_guard<std::mutex> lock(mutex);
    return errors.size();
  }
  Mapping last_mapping() {
    std::lock_guard<std::mutex> lock(mutex);
    return mappings.empty() ? Mapping{} : mappings.back();
  }
  std::string last_error() {
    std::lock_guard<std::mutex> lock(mutex);
    return errors.empty() ? std::string() : errors.back();
  }
};

using bla_test::wait_for;

class MappingServerTest : public testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(ros::service::waitForService("bla/set_mapping", ros::Duration(20))) << "no bla/set_mapping";
    ASSERT_TRUE(ros::service::waitForService("bla/get_mapping", ros::Duration(5))) << "no bla/get_mapping";
    set_ = nh_.serviceClient<bla_drone::SetMapping>("bla/set_mapping");
    get_ = nh_.serviceClient<bla_drone::GetMapping>("bla/get_mapping");
    mapping_sub_ = nh_.subscribe("bla/mapping", 10, &Received::on_mapping, &received_);
    error_sub_ = nh_.subscribe("bla/instruction_error", 10, &Received::on_error, &received_);
    instruction_pub_ = nh_.advertise<std_msgs::String>("bla/instruction", 10);
    // The latched mapping arrives on connection; the topic is then known to work.
    ASSERT_TRUE(wait_for([&] { return received_.n_mappings() > 0; }, 10)) << "no latched bla/mapping";
    ASSERT_TRUE(wait_for([&] { return instruction_pub_.getNumSubscribers() > 0; }, 10));
    // Back to the default, so the tests do not depend on each other's order.
    // The server republishes an accepted instruction even when it changes nothing: wait for
    // that message, so that it cannot arrive during the test.
    const std::size_t before = received_.n_mappings();
    ASSERT_TRUE(call_set(kDefaultCanonical).ok);
    ASSERT_TRUE(wait_for([&] { return received_.n_mappings() > before; }, 5));
    ASSERT_EQ(received_.last_mapping().instruction, kDefaultCanonical);
  }

  bla_drone::SetMapping::Response call_set(const std::string& text) {
    bla_drone::SetMapping srv;
    srv.request.instruction = text;
    EXPECT_TRUE(set_.call(srv)) << "bla/set_mapping call failed";
    return srv.response;
  }
  Mapping call_get() {
    bla_drone::GetMapping srv;
    EXPECT_TRUE(get_.call(srv)) << "bla/get_mapping call failed";
    return srv.response.mapping;
  }
  void publish_instruction(const std::string& text) {
    std_msgs::String m;
    m.data = text;
    instruction_pub_.publish(m);
  }

  ros::NodeHandle nh_;
  Received received_;
  ros::ServiceClient set_, get_;
  ros::Subscriber mapping_sub_, error_sub_;
  ros::Publisher instruction_pub_;
};

void expect_mapping(const Mapping& m, const std::string& canonical, const std::vector<std::string>& actions,
                    std::uint16_t index) {
  EXPECT_EQ(m.instruction, canonical);
  EXPECT_EQ(m.classes, (std::vector<std::string>{"left_hand", "right_hand", "feet", "tongue"}));
  EXPECT_EQ(m.actions, actions);
  EXPECT_EQ(m.index, index);
}

void expect_default(const Mapping& m) {
  expect_mapping(m, kDefaultCanonical, {"backward", "descend", "turn_right", "hover"},
                 index_of(Action::Backward, Action::Descend, Action::TurnRight, Action::Hover));
}

void expect_free_text(const Mapping& m) {
  expect_mapping(m, kFreeTextCanonical, {"forward", "ascend", "hover", "turn_left"},
                 index_of(Action::Forward, Action::Ascend, Action::Hover, Action::TurnLeft));
}

TEST_F(MappingServerTest, TheDefaultIsServedAndLatched) {
  expect_default(call_get());
  expect_default(received_.last_mapping());
}

TEST_F(MappingServerTest, AFreeTextInstructionOnTheTopicBecomesTheCanonicalMapping) {
  const std::size_t before = received_.n_mappings();
  publish_instruction(kFreeText);
  ASSERT_TRUE(wait_for([&] { return received_.n_mappings() > before; }, 5)) << "no new bla/mapping";
  expect_free_text(received_.last_mapping());
  expect_free_text(call_get());
}

TEST_F(MappingServerTest, AFreeTextInstructionThroughTheServiceBecomesTheCanonicalMapping) {
  const std::size_t before = received_.n_mappings();
  const auto res = call_set(kFreeText);
  EXPECT_TRUE(res.ok);
  EXPECT_EQ(res.error, "");
  expect_free_text(res.mapping);
  expect_free_text(call_get());
  ASSERT_TRUE(wait_for([&] { return received_.n_mappings() > before; }, 5)) << "no new bla/mapping";
  expect_free_text(received_.last_mapping());
}

TEST_F(MappingServerTest, InvalidInstructionsThroughTheServiceAreRejectedWithTheReason) {
  for (const auto& bad : kInvalid) {
    const std::size_t mappings_before = received_.n_mappings();
    const auto res = call_set(bad.text);
    EXPECT_FALSE(res.ok) << bad.text;
    EXPECT_EQ(res.error, bad.reason) << bad.text;
    expect_default(res.mapping);
    expect_default(call_get());
    // The rejection is on the topic too, and no mapping is published.
    ASSERT_TRUE(wait_for([&] { return received_.last_error() == "\"" + bad.text + "\": " + bad.reason; }, 5))
        << "last bla/instruction_error: " << received_.last_error();
    EXPECT_EQ(received_.n_mappings(), mappings_before) << bad.text;
  }
}

TEST_F(MappingServerTest, InvalidInstructionsOnTheTopicAreRejectedWithTheReason) {
  for (const auto& bad : kInvalid) {
    const std::size_t errors_before = received_.n_errors();
    const std::size_t mappings_before = received_.n_mappings();
    publish_instruction(bad.text);
    ASSERT_TRUE(wait_for([&] { return received_.n_errors() > errors_before; }, 5)) << "no error for " << bad.text;
    EXPECT_EQ(received_.last_error(), "\"" + bad.text + "\": " + bad.reason);
    ros::WallDuration(0.2).sleep();
    EXPECT_EQ(received_.n_mappings(), mappings_before) << bad.text;
    expect_default(call_get());
  }
}

TEST_F(MappingServerTest, ALateSubscriberSeesTheLatestMapping) {
  ASSERT_TRUE(call_set(kFreeText).ok);
  Received late;
  ros::Subscriber sub = nh_.subscribe("bla/mapping", 10, &Received::on_mapping, &late);
  ASSERT_TRUE(wait_for([&] { return late.n_mappings() > 0; }, 5)) << "no latched bla/mapping";
  EXPECT_EQ(late.n_mappings(), 1u);
  expect_free_text(late.last_mapping());
}

TEST(MappingServerRateLimit, ABurstBeyondTheLimitIsRefusedAndTheSenderIsLogged) {
  // limited/limited_server allows 3 instructions per second (mapping_server.test).
  ros::NodeHandle nh;
  std::mutex mutex;
  std::vector<std::string> log_lines;
  ros::Subscriber log_sub = nh.subscribe<rosgraph_msgs::Log>(
      "/rosout", 100, [&](const rosgraph_msgs::Log::ConstPtr& m) {
        std::lock_guard<std::mutex> lock(mutex);
        if (m->name == "/drone/limited/limited_server") log_lines.push_back(m->msg);
      });
  ASSERT_TRUE(ros::service::waitForService("limited/bla/set_mapping", ros::Duration(20)));
  ros::ServiceClient set = nh.serviceClient<bla_drone::SetMapping>("limited/bla/set_mapping");
  ros::WallDuration(1.1).sleep();  // a fresh window
  const std::vector<std::string> burst = {
      kFreeText, kDefaultCanonical, "left hand: up; right hand: down; feet: hover; tongue: back",
      kFreeText, kFreeText, kFreeText};
  std::vector<bla_drone::SetMapping::Response> answers;
  const ros::WallTime start = ros::WallTime::now();
  for (const auto& text : burst) {
    bla_drone::SetMapping srv;
    srv.request.instruction = text;
    ASSERT_TRUE(set.call(srv));
    answers.push_back(srv.response);
  }
  ASSERT_LT((ros::WallTime::now() - start).toSec(), 1.0) << "the burst took a second: the window moved on";
  for (int i = 0; i < 3; ++i) EXPECT_TRUE(answers[i].ok) << i << ": " << answers[i].error;
  for (int i = 3; i < 6; ++i) {
    EXPECT_FALSE(answers[i].ok) << i;
    EXPECT_EQ(answers[i].error, "too many instructions: at most 3 per second (max_changes_per_second)");
    // The mapping is the last accepted one (the third instruction's).
    EXPECT_EQ(answers[i].mapping.actions, (std::vector<std::string>{"ascend", "descend", "hover", "backward"}));
  }
  // A second later instructions are accepted again.
  ros::WallDuration(1.1).sleep();
  bla_drone::SetMapping again;
  again.request.instruction = kFreeText;
  ASSERT_TRUE(set.call(again));
  EXPECT_TRUE(again.response.ok) << again.response.error;
  // Each instruction is logged with who sent it and how.
  const std::string sender = ros::this_node::getName() + " via bla/set_mapping";
  EXPECT_TRUE(wait_for(
      [&] {
        std::lock_guard<std::mutex> lock(mutex);
        int accepted = 0, refused = 0;
        for (const auto& line : log_lines) {
          if (line.find(sender) == std::string::npos) continue;
          accepted += line.find("rejected") == std::string::npos;
          refused += line.find("too many instructions") != std::string::npos;
        }
        return accepted >= 4 && refused >= 3;
      },
      10))
      << "log lines naming " << sender << " missing";
}

TEST(MappingServerStart, ABadDefaultStopsTheNodeWithTheReason) {
  // Set as a string on the master: on a command line the text would be read as YAML.
  ros::NodeHandle nh;
  const std::string ns = "/bad_default";
  ros::param::set(ns + "/mapping_server/default_instruction",
                  std::string("left hand: forward; right hand: up; tongue: turn left"));
  const std::string log = "/tmp/mapping_server_bad_default_" + std::to_string(::getpid()) + ".log";
  // The nodes are built next to each other; the build names eeg_replay's path.
  const std::string replay = BLA_EEG_REPLAY;
  const std::string node = replay.substr(0, replay.rfind('/') + 1) + "mapping_server";
  const std::string cmd = "ROS_NAMESPACE=" + ns + " timeout 30 " + node + " > " + log + " 2>&1";
  const int status = std::system(cmd.c_str());
  std::ifstream in(log);
  std::stringstream text;
  text << in.rdbuf();
  std::remove(log.c_str());
  ASSERT_TRUE(WIFEXITED(status)) << text.str();
  EXPECT_EQ(WEXITSTATUS(status), 1) << text.str();
  EXPECT_NE(text.str().find("feet has no action"), std::string::npos) << text.str();
}

}  // namespace

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "mapping_server_test");
  ros::AsyncSpinner spinner(2);
  spinner.start();
  const int rc = RUN_ALL_TESTS();
  spinner.stop();
  return rc;
}
