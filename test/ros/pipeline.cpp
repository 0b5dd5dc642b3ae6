// rostest of the whole pipeline (pipeline.test: eeg_replay of synthetic A01E at speed 8,
// eeg_encoder, mapping_server, bla_policy with respawn, dashboard, quadrotor_sim; no rviz).
// One test in phases, as they share one run of the pipeline:
//   1. the pipeline comes up: brain tokens (encode_ms > 0) and actions (policy_ms > 0);
//   2. an instruction on bla/instruction changes the mapping; the decisions made with it
//      follow it: the share of cue windows whose action is the new mapping's action of the
//      window's true class (joined on window_end_sample) is at least ~min_fidelity;
//   3. the drone moves in the direction of the commanded actions;
//   4. invalid instructions through the topic and the service are rejected with the reason
//      and the decisions keep the mapping;
//   5. bla_policy killed with SIGKILL is respawned and resumes publishing actions.
#include <diagnostic_msgs/DiagnosticArray.h>
#include <gtest/gtest.h>
#include <nav_msgs/Odometry.h>
#include <ros/network.h>
#include <ros/ros.h>
#include <signal.h>
#include <std_msgs/String.h>
#include <xmlrpcpp/XmlRpcClient.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <functional>
#include <cstdlib>
#include <sstream>
#include <fstream>
#include <map>
#include <mutex>
#include <string>
#include <vector>

#include "bla_drone/actions/actions.h"
#include "bla_drone/BrainTokens.h"
#include "bla_drone/DroneAction.h"
#include "bla_drone/GetMapping.h"
#include "bla_drone/Mapping.h"
#include "bla_drone/ros/mapping_msgs.h"
#include "bla_drone/SetMapping.h"
#include "bla_drone/ros/graph.h"
#include "test_processes.h"

namespace {

namespace acts = bla::actions;
using acts::Action;

// The mapping the test switches to: different from the default for every class, and with
// motions the odometry shows (no hover, so every cue window commands a motion).
const char* kInstruction = "left hand means fly backward, right hand turn right, feet go up and tongue fly forward";
const acts::Mapping kMapping = {Action::Backward, Action::TurnRight, Action::Ascend, Action::Forward};

struct Window {
  int true_class = -1;
  int predicted_class = -1;  // the encoder head's argmax
  std::string kind;
  float encode_ms = 0;
};

struct ActionRecord {
  bla_drone::DroneAction msg;
  ros::WallTime received;
};

struct OdomRecord {
  ros::WallTime received;
  double x = 0, y = 0, z = 0, yaw = 0;
};

struct Received {
  std::mutex mutex;
  std::map<std::uint64_t, Window> windows;  // by window_end_sample
  std::size_t n_tokens = 0;
  float min_encode_ms = 1e9f;
  std::vector<ActionRecord> actions;
  std::vector<OdomRecord> odom;
  std::vector<bla_drone::Mapping> mappings;
  std::vector<std::string> errors;

  void on_tokens(const bla_drone::BrainTokens::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    windows[m->window_end_sample] = {m->true_class, m->predicted_class, m->window_kind, m->encode_ms};
    ++n_tokens;
    min_encode_ms = std::min(min_encode_ms, m->encode_ms);
  }
  void on_action(const bla_drone::DroneAction::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    actions.push_back({*m, ros::WallTime::now()});
  }
  void on_odom(const nav_msgs::Odometry::ConstPtr& m) {
    const auto& p = m->pose.pose.position;
    const auto& q = m->pose.pose.orientation;
    std::lock_guard<std::mutex> lock(mutex);
    odom.push_back({ros::WallTime::now(), p.x, p.y, p.z,
                    std::atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))});
  }
  void on_mapping(const bla_drone::Mapping::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    mappings.push_back(*m);
  }
  void on_error(const std_msgs::String::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    errors.push_back(m->data);
  }

  // Actions decided on a window (the watchdog's hovers have window_end_sample 0).
  std::size_t decided_since(std::size_t from) {
    std::lock_guard<std::mutex> lock(mutex);
    std::size_t n = 0;
    for (std::size_t i = from; i < actions.size(); ++i) n += actions[i].msg.window_end_sample > 0;
    return n;
  }
  std::size_t n_actions() {
    std::lock_guard<std::mutex> lock(mutex);
    return actions.size();
  }
  std::size_t n_errors() {
    std::lock_guard<std::mutex> lock(mutex);
    return errors.size();
  }
  std::string last_error() {
    std::lock_guard<std::mutex> lock(mutex);
    return errors.empty() ? "" : errors.back();
  }
  bool has_mapping(std::uint16_t index) {
    std::lock_guard<std::mutex> lock(mutex);
    return !mappings.empty() && mappings.back().index == index;
  }
  // Decided actions with this mapping on cue windows of known class, since `from`.
  std::size_t cue_decisions(std::size_t from, std::uint16_t index) {
    std::lock_guard<std::mutex> lock(mutex);
    std::size_t n = 0;
    for (std::size_t i = from; i < actions.size(); ++i) {
      const auto& a = actions[i].msg;
      const auto w = windows.find(a.window_end_sample);
      n += a.window_end_sample > 0 && a.mapping_index == index && w != windows.end() && w->second.kind == "cue" &&
           w->second.true_class >= 0;
    }
    return n;
  }
};

using bla_test::wait_for;

using bla::ros_graph::node_pid;

double param(const char* name, double fallback) {
  double v = fallback;
  ros::param::param<double>(std::string("~") + name, v, fallback);
  return v;
}

TEST(Pipeline, FlyWithTheInstructedMapping) {
  ros::NodeHandle nh;
  Received rx;
  ros::Subscriber tokens_sub = nh.subscribe("bla/brain_tokens", 100, &Received::on_tokens, &rx);
  ros::Subscriber action_sub = nh.subscribe("bla/action", 100, &Received::on_action, &rx);
  ros::Subscriber odom_sub = nh.subscribe("odom", 100, &Received::on_odom, &rx);
  ros::Subscriber mapping_sub = nh.subscribe("bla/mapping", 10, &Received::on_mapping, &rx);
  ros::Subscriber error_sub = nh.subscribe("bla/instruction_error", 10, &Received::on_error, &rx);
  ros::Publisher instruction_pub = nh.advertise<std_msgs::String>("bla/instruction", 10, true);
  const std::size_t min_windows = static_cast<std::size_t>(param("min_windows", 40));
  const double min_fidelity = param("min_fidelity", 0.5);

  // 1. Up and deciding (models load, the replay waits for the encoder).
  ASSERT_TRUE(wait_for([&] { return rx.decided_since(0) >= 3; }, 120)) << "no decided bla/action";
  ASSERT_TRUE(ros::service::waitForService("bla/set_mapping", ros::Duration(10)));
  auto set_client = nh.serviceClient<bla_drone::SetMapping>("bla/set_mapping");
  auto get_client = nh.serviceClient<bla_drone::GetMapping>("bla/get_mapping");

  // 2. The instruction, on the topic.
  const std::uint16_t index = acts::mapping_index(kMapping);
  std_msgs::String instr;
  instr.data = kInstruction;
  instruction_pub.publish(instr);
  ASSERT_TRUE(wait_for([&] { return rx.has_mapping(index); }, 10)) << "bla/mapping did not change";
  // Decisions with the new mapping start once bla_policy has it; count from there.
  const std::size_t start = rx.n_actions();
  ASSERT_TRUE(wait_for([&] { return rx.cue_decisions(start, index) >= min_windows; }, 240))
      << "only " << rx.cue_decisions(start, index) << " decisions on cue windows with the new mapping";
  const std::size_t end = rx.n_actions();

  std::vector<ActionRecord> actions;
  std::map<std::uint64_t, Window> windows;
  std::vector<OdomRecord> odom;
  {
    std::lock_guard<std::mutex> lock(rx.mutex);
    actions.assign(rx.actions.begin() + static_cast<long>(start), rx.actions.begin() + static_cast<long>(end));
    windows = rx.windows;
    odom = rx.odom;
    EXPECT_GT(rx.min_encode_ms, 0.0f) << "a BrainTokens message has encode_ms <= 0";
    EXPECT_GT(rx.n_tokens, 0u);
  }
  // followed: the action is the new mapping's for the true class (the floor is on this);
  // as_encoder: ... for the class the encoder head predicted (how well the LM follows the
  // instruction given what the brain tokens show, apart from the encoder's errors).
  std::size_t cue = 0, followed = 0, as_encoder = 0, unlisted = 0, decided = 0;
  double policy_ms = 0, latency_ms = 0;
  std::array<std::array<int, acts::kNumActions + 1>, acts::kNumClasses> confusion{};
  for (const auto& rec : actions) {
    const auto& a = rec.msg;
    if (a.window_end_sample == 0) continue;  // the watchdog's hover
    ++decided;
    EXPECT_GT(a.policy_ms, 0.0f) << "window " << a.window_end_sample << ": policy_ms " << a.policy_ms;
    EXPECT_EQ(a.tokens.size(), 3u);
    EXPECT_FALSE(a.header.stamp.isZero());
    policy_ms += a.policy_ms;
    latency_ms += (ros::Time(rec.received.sec, rec.received.nsec) - a.header.stamp).toSec() * 1e3;
    EXPECT_EQ(a.mapping_index, index) << "a decision after the mapping changed used mapping " << a.mapping_index;
    unlisted += a.action == "unlisted";
    const auto w = windows.find(a.window_end_sample);
    ASSERT_NE(w, windows.end()) << "bla/action for window " << a.window_end_sample << " without its brain tokens";
    if (w->second.kind != "cue" || w->second.true_class < 0) continue;
    ++cue;
    const std::string want = acts::action_name(kMapping[w->second.true_class]);
    followed += a.action == want;
    const int pc = w->second.predicted_class;
    as_encoder += pc >= 0 && pc < acts::kNumClasses && a.action == acts::action_name(kMapping[pc]);
    const auto got = acts::action_from_name(a.action);
    ++confusion[w->second.true_class][got ? static_cast<int>(*got) : acts::kNumActions];
    // mi_class names the class whose mapped action this is.
    if (got) {
      for (int c = 0; c < acts::kNumClasses; ++c)
        if (kMapping[c] == *got) EXPECT_EQ(a.mi_class, bla::conversions::class_field(c));
    }
  }
  const double fidelity = cue > 0 ? static_cast<double>(followed) / cue : 0.0;
  std::printf("pipeline: %zu decisions after the instruction, %zu on cue windows; %zu follow the mapping "
              "(fidelity %.3f, floor %.2f), %zu that of the encoder's predicted class; %zu unlisted; mean policy "
              "%.1f ms, mean window-to-action %.1f ms\n",
              decided, cue, followed, fidelity, min_fidelity, as_encoder, unlisted,
              policy_ms / std::max<std::size_t>(decided, 1), latency_ms / std::max<std::size_t>(decided, 1));
  std::printf("pipeline: true class -> action counts (forward backward turn_left turn_right ascend descend hover "
              "unlisted):\n");
  for (int c = 0; c < acts::kNumClasses; ++c) {
    std::printf("  %-10s", bla::conversions::class_field(c).c_str());
    for (int v : confusion[c]) std::printf(" %3d", v);
    std::printf("\n");
  }
  EXPECT_GE(cue, min_windows);
  EXPECT_GE(fidelity, min_fidelity);
  if (param("restricted", 0.0) > 0.5) {
    // Restricted decoding: only the new mapping's four actions can come out.
    EXPECT_EQ(unlisted, 0u);
    for (const auto& rec : actions) {
      if (rec.msg.window_end_sample == 0) continue;
      const auto got = acts::action_from_name(rec.msg.action);
      ASSERT_TRUE(got.has_value()) << rec.msg.action;
      EXPECT_NE(std::find(kMapping.begin(), kMapping.end(), *got), kMapping.end())
          << "window " << rec.msg.window_end_sample << ": " << rec.msg.action << " is not in the new mapping";
    }
  }

  // 2b. The live decisions on session E equal, one for one, what `bla eval` decides offline
  // for the same trials, mapping and phrasing (the runtime on the generator's unquantised
  // session, the encoder on the training session's alignment reference as the live one).
  if (param("compare_with_eval", 0.0) > 0.5) {
    std::string model;
    ASSERT_TRUE(ros::param::get("~model", model)) << "compare_with_eval needs ~model";
    const std::string csv = "/tmp/bla_pipeline_eval_" + std::to_string(::getpid()) + ".csv";
    const std::string command = std::string(BLA_TOOL) + " eval --model " + model +
                                " --data synthetic --alignment trained --mapping '" + kInstruction + "'" +
                                (param("restricted", 0.0) > 0.5 ? " --restrict" : "") + " --decisions " + csv +
                                " > " + csv + ".log 2>&1";
    ASSERT_EQ(std::system(command.c_str()), 0) << command;
    std::map<std::int64_t, std::string> offline;  // window_end_sample -> action
    {
      std::ifstream in(csv);
      std::string line;
      std::getline(in, line);  // header
      while (std::getline(in, line)) {
        std::vector<std::string> f;
        std::stringstream ss(line);
        for (std::string item; std::getline(ss, item, ',');) f.push_back(item);
        if (f.size() >= 8 && f[0] == "E") offline[std::stoll(f[2])] = f[7];
      }
    }
    ASSERT_GT(offline.size(), 200u) << "bla eval wrote " << offline.size() << " session-E decisions";
    std::size_t joined = 0, equal = 0, exact = 0;
    std::string first_mismatch;
    for (const auto& rec : actions) {
      const auto& a = rec.msg;
      const auto w = windows.find(a.window_end_sample);
      if (a.window_end_sample == 0 || w == windows.end() || w->second.kind != "cue") continue;
      // The live window ends on the same sample (a sample of slack for rounding).
      auto it = offline.lower_bound(static_cast<std::int64_t>(a.window_end_sample) - 1);
      if (it == offline.end() || std::llabs(it->first - static_cast<std::int64_t>(a.window_end_sample)) > 1) continue;
      ++joined;
      if (a.action == it->second) {
        ++equal;
      } else if (first_mismatch.empty()) {
        first_mismatch = "window " + std::to_string(a.window_end_sample) + ": live " + a.action + ", bla eval " +
                         it->second;
      }
      exact += w->second.true_class >= 0 && a.action == acts::action_name(kMapping[w->second.true_class]);
    }
    const double live_exact = joined ? static_cast<double>(exact) / joined : 0.0;
    std::printf("pipeline: %zu live cue decisions joined with bla eval's, %zu equal; live exact accuracy %.3f "
                "(chance 0.25)\n",
                joined, equal, live_exact);
    EXPECT_GE(joined, min_windows);
    EXPECT_EQ(equal, joined) << first_mismatch;
    EXPECT_GE(live_exact, param("min_exact", 0.0));
    std::remove(csv.c_str());
    std::remove((csv + ".log").c_str());
  }

  // 3. Motion: each decided command is held for quadrotor_sim's command_timeout (0.5 s), and
  // cue windows come about 1 s apart at speed 8, so the pose 0.6 s after a command shows it.
  // The tokens say what to expect on each axis (an unlisted triple too): horizontal 2 / 0 =
  // forward / backward, yaw 2 / 0 = left / right, vertical 2 / 0 = up / down.
  std::size_t checked = 0, agreed = 0;
  auto pose_at = [&](ros::WallTime t) -> const OdomRecord* {
    for (const auto& o : odom)
      if (o.received >= t) return &o;
    return nullptr;
  };
  for (std::size_t i = 0; i < actions.size(); ++i) {
    const auto& a = actions[i].msg;
    if (a.window_end_sample == 0 || a.tokens.size() != 3) continue;
    const int h = a.tokens[0] - 1, yaw = a.tokens[1] - 1, v = a.tokens[2] - 1;  // -1, 0, +1
    if (h == 0 && yaw == 0 && v == 0) continue;  // hover
    const ros::WallTime t0 = actions[i].received, t1 = t0 + ros::WallDuration(0.6);
    if (i + 1 < actions.size() && actions[i + 1].received < t1) continue;  // overtaken by the next command
    const OdomRecord* p0 = pose_at(t0);
    const OdomRecord* p1 = pose_at(t1);
    if (!p0 || !p1) continue;
    // At the floor or ceiling of the geofence a vertical command cannot be seen.
    if ((v < 0 && p0->z < 0.6) || (v > 0 && p0->z > 9.5)) continue;
    const double dx = p1->x - p0->x, dy = p1->y - p0->y, dz = p1->z - p0->z;
    const double fwd = std::cos(p0->yaw) * dx + std::sin(p0->yaw) * dy;
    const double dyaw = std::remainder(p1->yaw - p0->yaw, 2 * M_PI);
    bool ok = true;
    if (h != 0) ok = ok && h * fwd > 0.05;
    if (yaw != 0) ok = ok && yaw * dyaw > 0.05;
    if (v != 0) ok = ok && v * dz > 0.03;
    ++checked;
    agreed += ok;
  }
  std::printf("pipeline: %zu of %zu isolated motion commands moved the drone their way\n", agreed, checked);
  // A model that answers (almost) only hover gives nothing to check; the fidelity floor
  // above is what fails for such a model.
  if (checked >= 5) {
    EXPECT_GE(agreed, static_cast<std::size_t>(std::ceil(0.8 * checked)));
  } else {
    std::printf("pipeline: fewer than 5 isolated motion commands: the flight is not checked\n");
  }

  // 4. Invalid instructions, on the topic and through the service: rejected with the reason.
  const std::size_t errors_before = rx.n_errors();
  instr.data = "left hand: forward; right hand: up; tongue: hover; tongue: turn left";
  instruction_pub.publish(instr);
  ASSERT_TRUE(wait_for([&] { return rx.n_errors() > errors_before; }, 5)) << "no bla/instruction_error";
  EXPECT_NE(rx.last_error().find("tongue is mapped twice"), std::string::npos) << rx.last_error();
  bla_drone::SetMapping set;
  set.request.instruction = "left hand: forward; right hand: up; feet: hover; tongue: spin";
  ASSERT_TRUE(set_client.call(set));
  EXPECT_FALSE(set.response.ok);
  EXPECT_NE(set.response.error.find("unknown action 'spin' for tongue"), std::string::npos) << set.response.error;
  EXPECT_EQ(set.response.mapping.index, index);
  bla_drone::GetMapping get;
  ASSERT_TRUE(get_client.call(get));
  EXPECT_EQ(get.response.mapping.index, index);
  const std::size_t after_invalid = rx.n_actions();
  ASSERT_TRUE(wait_for([&] { return rx.decided_since(after_invalid) >= 3; }, 30));
  {
    std::lock_guard<std::mutex> lock(rx.mutex);
    for (std::size_t i = after_invalid; i < rx.actions.size(); ++i)
      EXPECT_EQ(rx.actions[i].msg.mapping_index, index) << "the mapping changed after an invalid instruction";
  }

  // 5. bla_policy killed: roslaunch respawns it, and it resumes with the latched mapping.
  const int pid = node_pid("/bla_policy");
  ASSERT_GT(pid, 0) << "no pid for /bla_policy";
  ASSERT_EQ(::kill(pid, SIGKILL), 0);
  ASSERT_TRUE(wait_for([&] { return node_pid("/bla_policy") != pid && node_pid("/bla_policy") > 0; }, 60))
      << "bla_policy was not respawned";
  const std::size_t after_kill = rx.n_actions();
  ASSERT_TRUE(wait_for([&] { return rx.decided_since(after_kill) >= 3; }, 90))
      << "no decisions after bla_policy was respawned";
  {
    std::lock_guard<std::mutex> lock(rx.mutex);
    EXPECT_EQ(rx.actions.back().msg.mapping_index, index) << "the respawned policy lost the mapping";
  }
  std::printf("pipeline: bla_policy (pid %d) killed, respawned as pid %d, deciding again\n", pid,
              node_pid("/bla_policy"));
}

// Each node of the pipeline reports its health on /diagnostics: its counters, the one that
// should keep growing among them, while the pipeline runs.
TEST(Pipeline, EveryNodeReportsItsHealthOnDiagnostics) {
  ros::NodeHandle nh;
  std::mutex mutex;
  std::map<std::string, std::map<std::string, std::string>> latest;  // status name -> key -> value
  std::map<std::string, unsigned char> levels;
  ros::Subscriber sub = nh.subscribe<diagnostic_msgs::DiagnosticArray>(
      "/diagnostics", 100, [&](const diagnostic_msgs::DiagnosticArray::ConstPtr& msg) {
        std::lock_guard<std::mutex> lock(mutex);
        for (const auto& status : msg->status) {
          levels[status.name] = status.level;
          for (const auto& kv : status.values) latest[status.name][kv.key] = kv.value;
        }
      });
  // status name (node: task) -> the counter that must have grown
  const std::map<std::string, std::string> expected = {{"eeg_replay: stream", "samples published"},
                                                       {"eeg_encoder: windows", "windows encoded"},
                                                       {"bla_policy: decisions", "decisions"},
                                                       {"quadrotor_sim: flight", "odometry published"}};
  const auto counted = [&] {
    std::lock_guard<std::mutex> lock(mutex);
    for (const auto& [name, key] : expected) {
      const auto it = latest.find(name);
      if (it == latest.end() || it->second.count(key) == 0 || std::atoll(it->second.at(key).c_str()) <= 0)
        return false;
    }
    return true;
  };
  EXPECT_TRUE(wait_for(counted, 30)) << "not every node reported a growing counter on /diagnostics";
  std::lock_guard<std::mutex> lock(mutex);
  for (const auto& [name, key] : expected) {
    ASSERT_TRUE(latest.count(name)) << name << " never reported";
    std::printf("pipeline: %s: %s = %s (level %d)\n", name.c_str(), key.c_str(), latest[name][key].c_str(),
                levels[name]);
  }
  // The encoder drops no chunk on a well-formed replay, and the simulator flies the whole time.
  EXPECT_EQ(latest["eeg_encoder: windows"]["chunks dropped"], "0");
  EXPECT_EQ(latest["quadrotor_sim: flight"]["flight status"], "flying");
}

}  // namespace

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "pipeline_test");
  ros::AsyncSpinner spinner(2);
  spinner.start();
  const int rc = RUN_ALL_TESTS();
  spinner.stop();
  return rc;
}
