// mapping_server: holds the active class -> action mapping of the BLA policy and changes it
// on a free-text instruction. The instruction language and the register are in the core
// (bla/instruction.h, bla::policy::MappingRegister); this class reads the parameter, converts
// messages and publishes. src/nodes/mapping_server.cpp runs it.
//
// Topics (relative): subscribes bla/instruction (std_msgs/String, free text); publishes
// bla/mapping (bla_drone/Mapping, latched: the active mapping, once at start and after each
// accepted instruction) and bla/instruction_error (std_msgs/String, latched: one line per
// rejected instruction, `"<instruction>": <reason>`, both as common::excerpt gives them, up
// to 1,000 bytes, printable ASCII, so that a topic user who cannot see the log learns why
// nothing changed). Services: bla/set_mapping (bla_drone/SetMapping: ok, error = the
// parser's reason, mapping = the active one afterwards, unchanged when rejected) and
// bla/get_mapping (bla_drone/GetMapping).
//
// Private parameters: default_instruction ("left hand: fly forward; right hand: ascend;
// feet: hover; tongue: turn left"; one that does not parse is fatal, exit 1, with the
// reason) and max_changes_per_second (5; 0: no limit): instructions beyond it within a
// second are rejected ("too many instructions: ...") without being parsed. Every instruction
// is logged with who sent it (the publisher's or the service caller's node name), as an
// excerpt (common::excerpt: at most 80 bytes, binary as \xNN); rejections beyond 20 lines a
// second are not logged (each one still answers on bla/instruction_error and the service,
// and is counted).
//
// Restarts: the canonical text of the active mapping is kept in the private parameter
// ~last_instruction (set at start and after each accepted instruction). A node that starts
// and finds a non-empty ~last_instruction (roslaunch respawned it; parameters outlive the
// process) restores that mapping instead of default_instruction, logs that it did, and
// publishes it latched on bla/mapping. pipeline.launch sets ~last_instruction to "" when it
// starts, so a new launch begins with its `instruction` argument. A ~last_instruction that no
// longer parses is logged and the default used.
//
// /diagnostics ("mapping_server: instructions"): instructions accepted, instructions
// rejected (a fault), and the active mapping's index and text.
#pragma once

#include <diagnostic_updater/diagnostic_updater.h>
#include <ros/message_event.h>
#include <ros/node_handle.h>
#include <ros/service_callback_helper.h>
#include <std_msgs/String.h>

#include <cstddef>
#include <string>

#include "bla_drone/GetMapping.h"
#include "bla_drone/SetMapping.h"
#include "bla_drone/common/health.h"
#include "bla_drone/common/rate_limit.h"
#include "bla_drone/policy/live_policy.h"

namespace bla::nodes {

class MappingServerNode {
 public:
  // Topics and services on `nh`, the parameter from `pnh`. Publishes the default mapping.
  // Throws bla::policy::LiveError with the parser's reason when the default does not parse.
  MappingServerNode(ros::NodeHandle nh, ros::NodeHandle pnh);

 private:
  // `via` the topic or service, `who` the sender's node name.
  policy::MappingUpdate apply(const std::string& text, const char* via, const std::string& who);
  void publish();
  void on_instruction(const ros::MessageEvent<std_msgs::String const>& event);
  bool on_set(ros::ServiceEvent<bla_drone::SetMapping::Request, bla_drone::SetMapping::Response>& event);
  bool on_get(bla_drone::GetMapping::Request& req, bla_drone::GetMapping::Response& res);

  ros::NodeHandle nh_, pnh_;
  policy::MappingRegister register_;
  common::RateLimiter limiter_;
  ros::Publisher mapping_pub_, error_pub_;
  ros::Subscriber instruction_sub_;
  ros::ServiceServer set_srv_, get_srv_;
  using Kind = common::HealthCounters::Kind;
  common::HealthCounters health_;
  const std::size_t kAccepted = health_.add("instructions accepted", Kind::Info);
  const std::size_t kRejected = health_.add("instructions rejected", Kind::Fault);
  diagnostic_updater::Updater updater_;
  ros::WallTimer diagnostics_timer_;
  // Rejections: every one logged, up to 20 lines a second.
  common::LogThrottle rejected_log_{0, 20};
};

}  // namespace bla::nodes
