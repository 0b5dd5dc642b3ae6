// rostest respawn (respawn.test: pipeline.launch with respawn, synthetic A01E at speed 4, no
// rviz, no dashboard). One run of the pipeline, four kills with SIGKILL, in turn:
//   1. mapping_server, after a non-default mapping was set through bla/set_mapping: back
//      (a new process publishing bla/mapping) within ~max_back s; bla/mapping (latched, as a
//      new subscriber sees it) and bla/get_mapping carry the mapping set before the kill, and
//      bla_policy decides with it;
//   2. bla_policy: back within ~max_back s; while it is down quadrotor_sim's command times
//      out and it hovers (its command marker says so); every window whose brain tokens
//      arrive once the new process has subscribed gets its bla/action;
//   3. eeg_encoder: back within ~max_back s, then brain tokens and actions again;
//   4. quadrotor_sim: back within ~max_back s, odometry again, from its start pose.
// "Back" is measured from the kill to the moment the master lists the node's new process
// (another pid) as the publisher of its output topic, which each node advertises after its
// model or URDF has loaded. The times are printed.
#include <gtest/gtest.h>
#include <nav_msgs/Odometry.h>
#include <ros/network.h>
#include <ros/ros.h>
#include <signal.h>
#include <visualization_msgs/MarkerArray.h>
#include <xmlrpcpp/XmlRpcClient.h>

#include <cmath>
#include <cstdio>
#include <functional>
#include <mutex>
#include <set>
#include <string>
#include <vector>

#include "bla_drone/BrainTokens.h"
#include "bla_drone/DroneAction.h"
#include "bla_drone/GetMapping.h"
#include "bla_drone/Mapping.h"
#include "bla_drone/SetMapping.h"
#include "bla_drone/ros/graph.h"
#include "test_processes.h"

namespace {

// Not the launch's default mapping on any class.
const char* kInstruction = "left hand means fly backward, right hand turn right, feet go up and tongue fly forward";

double now() { return ros::WallTime::now().toSec(); }

template <class T>
struct Stamped {
  T value;
  double received = 0;  // wall seconds
};

struct Received {
  std::mutex mutex;
  std::vector<Stamped<std::uint64_t>> tokens;  // window_end_sample
  std::vector<Stamped<bla_drone::DroneAction>> actions;
  std::vector<Stamped<bla_drone::Mapping>> mappings;
  std::vector<Stamped<nav_msgs::Odometry::_pose_type::_pose_type::_position_type>> odom;
  std::vector<Stamped<std::string>> commands;  // quadrotor_sim's command marker

  void on_tokens(const bla_drone::BrainTokens::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    tokens.push_back({m->window_end_sample, now()});
  }
  void on_action(const bla_drone::DroneAction::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    actions.push_back({*m, now()});
  }
  void on_mapping(const bla_drone::Mapping::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    mappings.push_back({*m, now()});
  }
  void on_odom(const nav_msgs::Odometry::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    odom.push_back({m->pose.pose.position, now()});
  }
  void on_markers(const visualization_msgs::MarkerArray::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    for (const auto& marker : m->markers)
      if (marker.ns == "command") commands.push_back({marker.text, now()});
  }

  // The first element of `v` received after `t`, if any.
  template <class T>
  const Stamped<T>* first_after(const std::vector<Stamped<T>>& v, double t) {
    for (const auto& x : v)
      if (x.received > t) return &x;
    return nullptr;
  }
};

using bla_test::wait_for;

using bla::ros_graph::node_pid;

// Whether the master lists `node` as a publisher (which = 0) or subscriber (1) of `topic`.
bool registered(const std::string& node, const std::string& topic, int which) {
  XmlRpc::XmlRpcValue args, result, payload;
  args[0] = ros::this_node::getName();
  if (!ros::master::execute("getSystemState", args, result, payload, false)) return false;
  XmlRpc::XmlRpcValue& entries = payload[which];
  for (int i = 0; i < entries.size(); ++i) {
    if (static_cast<std::string>(entries[i][0]) != topic) continue;
    for (int j = 0; j < entries[i][1].size(); ++j)
      if (static_cast<std::string>(entries[i][1][j]) == node) return true;
  }
  return false;
}

struct Restart {
  int old_pid = -1, new_pid = -1;
  double killed = 0;  // wall seconds
  double back = -1;   // seconds from the kill to the new process publishing `topic`; -1 never
};

// Kills `node` with SIGKILL and waits (up to `patience` s) for another process of that name
// to publish `topic`.
Restart kill_and_wait(const std::string& node, const std::string& topic, double patience) {
  Restart r;
  r.old_pid = node_pid(node);
  if (r.old_pid <= 0) return r;
  if (::kill(r.old_pid, SIGKILL) != 0) return r;
  r.killed = now();
  const bool back = wait_for(
      [&] {
        const int pid = node_pid(node);
        if (pid <= 0 || pid == r.old_pid || !registered(node, topic, 0)) return false;
        r.new_pid = pid;
        return true;
      },
      patience);
  if (back) r.back = now() - r.killed;
  std::printf("respawn: %s (pid %d) killed, back as pid %d publishing %s after %.2f s\n", node.c_str(), r.old_pid,
              r.new_pid, topic.c_str(), r.back);
  std::fflush(stdout);
  return r;
}

double param(const char* name, double fallback) {
  double v = fallback;
  ros::param::param<double>(std::string("~") + name, v, fallback);
  return v;
}

TEST(Respawn, EveryNodeComesBackWithItsState) {
  ros::NodeHandle nh;
  Received rx;
  ros::Subscriber tokens_sub = nh.subscribe("bla/brain_tokens", 100, &Received::on_tokens, &rx);
  ros::Subscriber action_sub = nh.subscribe("bla/action", 100, &Received::on_action, &rx);
  ros::Subscriber mapping_sub = nh.subscribe("bla/mapping", 10, &Received::on_mapping, &rx);
  ros::Subscriber odom_sub = nh.subscribe("odom", 100, &Received::on_odom, &rx);
  ros::Subscriber marker_sub = nh.subscribe("markers", 100, &Received::on_markers, &rx);
  const double max_back = param("max_back", 3.0);
  const auto decided_after = [&](double t, int index) {
    std::lock_guard<std::mutex> lock(rx.mutex);
    for (const auto& a : rx.actions)
      if (a.received > t && a.value.window_end_sample > 0 && (index < 0 || a.value.mapping_index == index)) return true;
    return false;
  };

  // Up and deciding (the models load, the replay waits for the encoder).
  const double t_start = now();
  ASSERT_TRUE(wait_for([&] { return decided_after(0, -1); }, 150)) << "no decided bla/action";
  std::printf("respawn: pipeline deciding %.1f s after the test started\n", now() - t_start);

  // A mapping other than the default, through the service.
  auto set_client = nh.serviceClient<bla_drone::SetMapping>("bla/set_mapping");
  bla_drone::SetMapping set;
  set.request.instruction = kInstruction;
  ASSERT_TRUE(set_client.call(set));
  ASSERT_TRUE(set.response.ok) << set.response.error;
  const bla_drone::Mapping mapping = set.response.mapping;
  {
    std::lock_guard<std::mutex> lock(rx.mutex);
    ASSERT_FALSE(rx.mappings.empty());
    ASSERT_NE(rx.mappings.front().value.index, mapping.index) << "the test's mapping is the default one";
  }

  // 1. mapping_server.
  const Restart ms = kill_and_wait("/mapping_server", "/bla/mapping", 30);
  ASSERT_GT(ms.back, 0) << "mapping_server did not come back";
  EXPECT_LE(ms.back, max_back) << "mapping_server back after " << ms.back << " s";
  ASSERT_TRUE(wait_for([&] {
    std::lock_guard<std::mutex> lock(rx.mutex);
    return rx.first_after(rx.mappings, ms.killed) != nullptr;
  }, 5)) << "no bla/mapping from the new mapping_server";
  {
    std::lock_guard<std::mutex> lock(rx.mutex);
    const auto* m = rx.first_after(rx.mappings, ms.killed);
    EXPECT_EQ(m->value.index, mapping.index) << "restored " << m->value.instruction;
    EXPECT_EQ(m->value.instruction, mapping.instruction);
    std::printf("respawn: mapping_server republished mapping %u %.2f s after the kill\n", m->value.index,
                m->received - ms.killed);
  }
  bla_drone::GetMapping get;
  ASSERT_TRUE(ros::service::waitForService("bla/get_mapping", ros::Duration(5)));
  ASSERT_TRUE(ros::service::call("bla/get_mapping", get));
  EXPECT_EQ(get.response.mapping.index, mapping.index);
  EXPECT_EQ(get.response.mapping.instruction, mapping.instruction);
  EXPECT_TRUE(wait_for([&] { return decided_after(ms.killed, mapping.index); }, 30))
      << "bla_policy made no decision with the restored mapping";

  // 2. bla_policy.
  const Restart bp = kill_and_wait("/bla_policy", "/bla/action", 30);
  ASSERT_GT(bp.back, 0) << "bla_policy did not come back";
  EXPECT_LE(bp.back, max_back) << "bla_policy back after " << bp.back << " s";
  ASSERT_TRUE(wait_for([&] { return registered("/bla_policy", "/bla/brain_tokens", 1); }, 10));
  // Brain tokens from here on must each get an action (the connection to the encoder is made
  // right after the subscription's registration; a second is ample for it).
  const double t_listening = now() + 1.0;
  {
    // The sim hovered while no action came: its command timed out before the new process
    // published anything.
    std::lock_guard<std::mutex> lock(rx.mutex);
    const auto* first_action = rx.first_after(rx.actions, bp.killed);
    const double until = first_action ? first_action->received : now();
    bool hovered = false;
    for (const auto& c : rx.commands)
      hovered = hovered || (c.received > bp.killed && c.received < until && c.value.rfind("hover (no command", 0) == 0);
    EXPECT_TRUE(hovered) << "quadrotor_sim did not report hovering while bla_policy was down";
    std::size_t lost = 0;
    for (const auto& t : rx.tokens) lost += t.received > bp.killed && t.received < t_listening;
    std::printf("respawn: %zu window(s) arrived while bla_policy was down or connecting\n", lost);
  }
  const auto tokens_between = [&](double from, double to) {
    std::lock_guard<std::mutex> lock(rx.mutex);
    std::vector<std::uint64_t> out;
    for (const auto& x : rx.tokens)
      if (x.received > from && x.received < to) out.push_back(x.value);
    return out;
  };
  const auto tokens_after = [&](double from) { return tokens_between(from, now() + 3600.0); };
  ASSERT_TRUE(wait_for([&] { return tokens_after(t_listening).size() >= 3; }, 40)) << "no brain tokens";
  // The windows that have arrived by now; each decision takes a few ms, so 2 s later every
  // one of them has its action (windows arriving meanwhile are not judged: theirs may still
  // be on the way).
  const double judged_until = now();
  ros::WallDuration(2.0).sleep();
  {
    const std::vector<std::uint64_t> windows = tokens_between(t_listening, judged_until);
    std::lock_guard<std::mutex> lock(rx.mutex);
    std::set<std::uint64_t> answered;
    for (const auto& a : rx.actions)
      if (a.received > bp.killed) answered.insert(a.value.window_end_sample);
    std::size_t missing = 0;
    for (const std::uint64_t w : windows)
      if (!answered.count(w)) {
        ++missing;
        ADD_FAILURE() << "window " << w << " got no bla/action from the respawned bla_policy";
      }
    std::printf("respawn: %zu of %zu windows after bla_policy's return got an action\n", windows.size() - missing,
                windows.size());
  }
  EXPECT_TRUE(decided_after(bp.killed, mapping.index)) << "the respawned bla_policy lost the mapping";

  // 3. eeg_encoder.
  const Restart ee = kill_and_wait("/eeg_encoder", "/bla/brain_tokens", 30);
  ASSERT_GT(ee.back, 0) << "eeg_encoder did not come back";
  EXPECT_LE(ee.back, max_back) << "eeg_encoder back after " << ee.back << " s";
  EXPECT_TRUE(wait_for([&] { return !tokens_after(ee.killed + ee.back).empty(); }, 30))
      << "no brain tokens from the respawned eeg_encoder";
  EXPECT_TRUE(wait_for([&] { return decided_after(ee.killed + ee.back, mapping.index); }, 10))
      << "no decision on the respawned encoder's windows";
  {
    std::lock_guard<std::mutex> lock(rx.mutex);
    if (const auto* t = rx.first_after(rx.tokens, ee.killed))
      std::printf("respawn: first window of the respawned eeg_encoder %.2f s after the kill\n", t->received - ee.killed);
  }

  // 4. quadrotor_sim: back at its start pose (the flight is not restored), odometry again.
  const Restart qs = kill_and_wait("/quadrotor_sim", "/odom", 30);
  ASSERT_GT(qs.back, 0) << "quadrotor_sim did not come back";
  EXPECT_LE(qs.back, max_back) << "quadrotor_sim back after " << qs.back << " s";
  ASSERT_TRUE(wait_for([&] {
    std::lock_guard<std::mutex> lock(rx.mutex);
    return rx.first_after(rx.odom, qs.killed) != nullptr;
  }, 5)) << "no odometry from the respawned quadrotor_sim";
  {
    std::lock_guard<std::mutex> lock(rx.mutex);
    const auto* o = rx.first_after(rx.odom, qs.killed);
    EXPECT_NEAR(o->value.x, 0.0, 0.2);
    EXPECT_NEAR(o->value.y, 0.0, 0.2);
    EXPECT_NEAR(o->value.z, 1.5, 0.2);
    std::printf("respawn: quadrotor_sim odometry again %.2f s after the kill, at (%.2f, %.2f, %.2f)\n",
                o->received - qs.killed, o->value.x, o->value.y, o->value.z);
  }
  EXPECT_TRUE(ros::service::waitForService("sim/reset", ros::Duration(5)));
  std::printf("respawn: back after (s): mapping_server %.2f, bla_policy %.2f, eeg_encoder %.2f, quadrotor_sim %.2f; "
              "test %.1f s\n",
              ms.back, bp.back, ee.back, qs.back, now() - t_start);
}

}  // namespace

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "respawn_rostest");
  ros::AsyncSpinner spinner(2);
  spinner.start();
  const int rc = RUN_ALL_TESTS();
  spinner.stop();
  ros::shutdown();
  return rc;
}
