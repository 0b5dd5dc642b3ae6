// rostest of the node classes in this test's own process (node_classes.test starts only the
// master): bla::nodes::MappingServerNode and bla::nodes::BlaPolicyNode are constructed here
// from a NodeHandle and a private NodeHandle, as the node mains construct them, and spoken
// to through their topics and services. Checked: the server's latched mapping, an
// instruction accepted and one rejected (with the parser's reason) through bla/set_mapping,
// bla/get_mapping; the policy node (decoding restricted to the mapping) decides each window
// as the BlaPolicy does under the server's mapping, and follows a new mapping set on the
// server; a constructor that cannot start (a bad default instruction, a model that does not
// load) throws the error that the node's main logs as its fatal line.
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <std_msgs/String.h>
#include <unistd.h>

#include <filesystem>
#include <functional>
#include <mutex>
#include <string>
#include <vector>

#include "../unit/bla_fixture.h"
#include "bla_drone/BrainTokens.h"
#include "bla_drone/DroneAction.h"
#include "bla_drone/GetMapping.h"
#include "bla_drone/Mapping.h"
#include "bla_drone/SetMapping.h"
#include "bla_drone/actions/actions.h"
#include "bla_drone/policy/policy.h"
#include "bla_drone/ros/bla_policy_node.h"
#include "bla_drone/ros/mapping_msgs.h"
#include "bla_drone/ros/mapping_server_node.h"
#include "test_processes.h"

namespace {

namespace fs = std::filesystem;
namespace acts = bla::actions;
using acts::Action;

const char* kDefaultText = "left hand: backward; right hand: descend; feet: turn right; tongue: hover";
const char* kDefaultCanonical = "left hand: fly backward; right hand: descend; feet: turn right; tongue: hover";
const char* kFreeText = "left hand: fly forward; right hand: go up; feet means hover and tongue turn left";
const char* kFreeTextCanonical = "left hand: fly forward; right hand: ascend; feet: hover; tongue: turn left";
const acts::Mapping kDefault = {Action::Backward, Action::Descend, Action::TurnRight, Action::Hover};
const acts::Mapping kFree = {Action::Forward, Action::Ascend, Action::Hover, Action::TurnLeft};

using bla_test::wait_for;

// What the nodes published, kept by the callbacks of the spinner.
struct Received {
  std::mutex mutex;
  std::vector<bla_drone::Mapping> mappings;
  std::vector<std::string> errors;
  std::vector<bla_drone::DroneAction> actions;
  void on_mapping(const bla_drone::Mapping::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    mappings.push_back(*m);
  }
  void on_error(const std_msgs::String::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    errors.push_back(m->data);
  }
  void on_action(const bla_drone::DroneAction::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    actions.push_back(*m);
  }
  bool last_mapping(bla_drone::Mapping& out) {
    std::lock_guard<std::mutex> lock(mutex);
    if (mappings.empty()) return false;
    out = mappings.back();
    return true;
  }
  std::vector<std::string> all_errors() {
    std::lock_guard<std::mutex> lock(mutex);
    return errors;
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

bla_drone::SetMapping::Response set_mapping(const std::string& ns, const std::string& text) {
  bla_drone::SetMapping srv;
  srv.request.instruction = text;
  EXPECT_TRUE(ros::service::call(ns + "/bla/set_mapping", srv)) << "bla/set_mapping call failed";
  return srv.response;
}

TEST(MappingServerNodeInProcess, ServesTheMappingAndChangesItOnAnInstruction) {
  const std::string ns = "/in_process_server";
  ros::param::set(ns + "/mapping_server/default_instruction", std::string(kDefaultText));
  ros::NodeHandle nh(ns);
  Received rx;
  ros::Subscriber mapping_sub = nh.subscribe("bla/mapping", 10, &Received::on_mapping, &rx);
  ros::Subscriber error_sub = nh.subscribe("bla/instruction_error", 10, &Received::on_error, &rx);

  bla::nodes::MappingServerNode server(nh, ros::NodeHandle(ns + "/mapping_server"));
  ros::AsyncSpinner spinner(1);  // one thread, as ros::spin: the node's callbacks never overlap
  spinner.start();

  // The default, latched: it reaches a subscriber that was there before the server.
  bla_drone::Mapping m;
  ASSERT_TRUE(wait_for([&] { return rx.last_mapping(m); }, 10)) << "no latched bla/mapping";
  EXPECT_EQ(m.instruction, kDefaultCanonical);
  EXPECT_EQ(m.index, acts::mapping_index(kDefault));
  EXPECT_EQ(m.actions, (std::vector<std::string>{"backward", "descend", "turn_right", "hover"}));

  // Free text through the service: the canonical mapping, on the service and on the topic.
  const auto ok = set_mapping(ns, kFreeText);
  EXPECT_TRUE(ok.ok) << ok.error;
  EXPECT_EQ(ok.mapping.instruction, kFreeTextCanonical);
  EXPECT_EQ(ok.mapping.index, acts::mapping_index(kFree));
  EXPECT_TRUE(wait_for([&] { return rx.last_mapping(m) && m.index == acts::mapping_index(kFree); }, 5))
      << "bla/mapping was not republished with the new mapping";
  EXPECT_EQ(m.instruction, kFreeTextCanonical);

  // Rejected: the parser's reason on the service and on bla/instruction_error; no change.
  const std::string bad = "left hand: forward; right hand: up; feet:; tongue: turn left";
  const auto rejected = set_mapping(ns, bad);
  EXPECT_FALSE(rejected.ok);
  EXPECT_EQ(rejected.error, "feet has no action");
  EXPECT_EQ(rejected.mapping.index, acts::mapping_index(kFree));
  EXPECT_TRUE(wait_for([&] { return !rx.all_errors().empty(); }, 5)) << "nothing on bla/instruction_error";
  EXPECT_EQ(rx.all_errors().back(), "\"" + bad + "\": feet has no action");

  bla_drone::GetMapping get;
  ASSERT_TRUE(ros::service::call(ns + "/bla/get_mapping", get));
  EXPECT_EQ(get.response.mapping.instruction, kFreeTextCanonical);
  EXPECT_EQ(get.response.mapping.index, acts::mapping_index(kFree));
}

TEST(MappingServerNodeInProcess, ABadDefaultInstructionThrowsTheParsersReason) {
  const std::string ns = "/in_process_bad_default";
  ros::param::set(ns + "/mapping_server/default_instruction",
                  std::string("left hand: forward; right hand: up; tongue: turn left"));
  try {
    bla::nodes::MappingServerNode server(ros::NodeHandle(ns), ros::NodeHandle(ns + "/mapping_server"));
    ADD_FAILURE() << "the server started without a mapping";
  } catch (const std::exception& e) {
    EXPECT_NE(std::string(e.what()).find("feet has no action"), std::string::npos) << e.what();
  }
}

class BlaPolicyNodeInProcess : public testing::Test {
 protected:
  static void SetUpTestSuite() {
    model_ = (fs::temp_directory_path() / ("node_classes_rostest_" + std::to_string(::getpid()))).string();
    bla::test::write_random_bla(model_);
  }
  static void TearDownTestSuite() { fs::remove_all(model_); }

  static bla_drone::BrainTokens tokens_msg(std::uint64_t seed, std::uint64_t end_sample) {
    bla_drone::BrainTokens m;
    m.header.stamp = ros::Time::now();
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

  static std::string model_;
};

std::string BlaPolicyNodeInProcess::model_;

TEST_F(BlaPolicyNodeInProcess, DecidesEachWindowAsThePolicyDoesUnderTheServersMapping) {
  const std::string ns = "/in_process_pipeline";
  ros::param::set(ns + "/mapping_server/default_instruction", std::string(kFreeText));
  ros::param::set(ns + "/bla_policy/model", model_);
  ros::param::set(ns + "/bla_policy/hover_after", 30.0);  // no watchdog hovers during the test
  // Decoding restricted to the mapping's four actions: every decision names one of them,
  // so which mapping the node follows shows in each action.
  ros::param::set(ns + "/bla_policy/restrict_to_mapping", true);
  ros::NodeHandle nh(ns);
  Received rx;
  ros::Subscriber action_sub = nh.subscribe("bla/action", 100, &Received::on_action, &rx);
  ros::Publisher tokens_pub = nh.advertise<bla_drone::BrainTokens>("bla/brain_tokens", 10);

  // Both in this process, as two node mains would run them, on one spinner thread.
  bla::nodes::MappingServerNode server(nh, ros::NodeHandle(ns + "/mapping_server"));
  bla::nodes::BlaPolicyNode policy_node(nh, ros::NodeHandle(ns + "/bla_policy"));
  ros::AsyncSpinner spinner(1);
  spinner.start();
  ASSERT_TRUE(wait_for([&] { return tokens_pub.getNumSubscribers() > 0; }, 10));

  std::uint64_t end = 1000;
  // Publishes one window and returns the action decided for it.
  const auto decide = [&](std::uint64_t seed, bla_drone::DroneAction& out) {
    end += 125;
    tokens_pub.publish(tokens_msg(seed, end));
    return wait_for([&] { return rx.find(end, out); }, 10);
  };
  // The server's latched mapping reaches the policy node: decisions under kFree.
  bla_drone::DroneAction a;
  ASSERT_TRUE(wait_for([&] { return decide(1, a) && a.mapping_index == acts::mapping_index(kFree); }, 20))
      << "the policy node never decided under the server's mapping";

  bla::policy::PolicyOptions options;
  options.restrict_to_mapping = true;
  auto reference = bla::policy::BlaPolicy::load(model_, options);
  // The node's decision on window `seed` is the reference's, and names an action of `mapping`
  // with the class mapped to it.
  const auto expect_decision = [&](std::uint64_t seed, const acts::Mapping& mapping) {
    ASSERT_TRUE(decide(seed, a)) << "no action for window " << end;
    const auto want = reference.decide(bla::test::random_tokens(seed).data());
    ASSERT_TRUE(want.action && want.matched_class >= 0) << "restricted decoding gave an unmapped triple";
    EXPECT_EQ(a.window_end_sample, end);
    EXPECT_EQ(a.tokens, std::vector<std::uint8_t>(want.tokens.begin(), want.tokens.end()));
    EXPECT_EQ(a.action, acts::action_name(*want.action));
    EXPECT_EQ(a.mi_class, bla::conversions::class_field(want.matched_class));
    EXPECT_EQ(a.action, acts::action_name(mapping[static_cast<std::size_t>(want.matched_class)]));
    EXPECT_EQ(a.mapping_index, acts::mapping_index(mapping));
    EXPECT_GT(a.policy_ms, 0.0f);
  };
  reference.set_mapping(kFree);
  for (std::uint64_t seed = 10; seed < 14; ++seed) expect_decision(seed, kFree);

  // A new instruction on the server: the policy node's next decisions follow it.
  ASSERT_TRUE(set_mapping(ns, kDefaultText).ok);
  ASSERT_TRUE(wait_for([&] { return decide(20, a) && a.mapping_index == acts::mapping_index(kDefault); }, 10))
      << "the policy node did not follow the server's new mapping";
  reference.set_mapping(kDefault);
  for (std::uint64_t seed = 21; seed < 24; ++seed) expect_decision(seed, kDefault);
}

TEST_F(BlaPolicyNodeInProcess, AModelThatDoesNotLoadThrowsNamingIt) {
  const std::string ns = "/in_process_bad_model";
  ros::param::set(ns + "/bla_policy/model", std::string("/nonexistent/bla_model"));
  try {
    bla::nodes::BlaPolicyNode node(ros::NodeHandle(ns), ros::NodeHandle(ns + "/bla_policy"));
    ADD_FAILURE() << "the policy node started without a model";
  } catch (const std::exception& e) {
    EXPECT_NE(std::string(e.what()).find("/nonexistent/bla_model"), std::string::npos) << e.what();
  }
}

}  // namespace

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "node_classes_test");
  ros::NodeHandle nh;  // starts the node before the tests set parameters
  return RUN_ALL_TESTS();
}
