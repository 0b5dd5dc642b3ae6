#include "bla_drone/ros/mapping_server_node.h"

#include <ros/ros.h>

#include <string>
#include <utility>

#include "bla_drone/Mapping.h"
#include "bla_drone/actions/instruction.h"
#include "bla_drone/common/strings.h"
#include "bla_drone/ros/diagnostics.h"
#include "bla_drone/ros/mapping_msgs.h"

namespace bla::nodes {

namespace {

const char* kDefaultInstruction = "left hand: fly forward; right hand: ascend; feet: hover; tongue: turn left";

std::string default_instruction(const ros::NodeHandle& pnh) {
  std::string text;
  pnh.param<std::string>("default_instruction", text, kDefaultInstruction);
  return text;
}

int max_changes_per_second(const ros::NodeHandle& pnh) {
  int n = 5;
  pnh.param("max_changes_per_second", n, n);
  if (n < 0) throw policy::LiveError("max_changes_per_second must be >= 0 (0: no limit), got " + std::to_string(n));
  return n;
}

}  // namespace

MappingServerNode::MappingServerNode(ros::NodeHandle nh, ros::NodeHandle pnh)
    : nh_(std::move(nh)),
      pnh_(std::move(pnh)),
      register_(default_instruction(pnh_)),
      limiter_(max_changes_per_second(pnh_), 1'000'000'000) {
  mapping_pub_ = nh_.advertise<bla_drone::Mapping>("bla/mapping", 1, true);
  error_pub_ = nh_.advertise<std_msgs::String>("bla/instruction_error", 10, true);
  instruction_sub_ = nh_.subscribe("bla/instruction", 10, &MappingServerNode::on_instruction, this);
  set_srv_ = nh_.advertiseService("bla/set_mapping", &MappingServerNode::on_set, this);
  get_srv_ = nh_.advertiseService("bla/get_mapping", &MappingServerNode::on_get, this);
  // A respawned server: the mapping accepted before the restart, not the default.
  std::string last;
  if (pnh_.getParam("last_instruction", last) && !last.empty()) {
    const policy::MappingUpdate u = register_.apply(last);
    if (u.ok)
      ROS_INFO("mapping_server: restored mapping %u from ~last_instruction (accepted before a restart): %s",
               u.state.index, u.state.instruction.c_str());
    else
      ROS_WARN("mapping_server: ignoring ~last_instruction \"%s\": %s; starting with the default",
               common::excerpt(last).c_str(), u.error.c_str());
  }
  pnh_.setParam("last_instruction", register_.state().instruction);
  publish();
  conversions::add_health_status(updater_, "instructions", health_,
                                 [this](diagnostic_updater::DiagnosticStatusWrapper& status) {
    status.add("mapping index", register_.state().index);
    status.add("mapping", register_.state().instruction);
  });
  diagnostics_timer_ =
      nh_.createWallTimer(ros::WallDuration(0.5), [this](const ros::WallTimerEvent&) { updater_.update(); });
  ROS_INFO("mapping_server: %s (mapping %u)", register_.state().instruction.c_str(), register_.state().index);
}

policy::MappingUpdate MappingServerNode::apply(const std::string& text, const char* via, const std::string& who) {
  policy::MappingUpdate u;
  if (limiter_.allow(ros::WallTime::now().toNSec())) {
    u = register_.apply(text);
  } else {
    u.state = register_.state();
    u.error = "too many instructions: at most " + std::to_string(limiter_.max_events()) +
              " per second (max_changes_per_second)";
  }
  const std::string shown = common::excerpt(text);
  if (!u.ok) {
    health_.increment(kRejected);
    if (rejected_log_.allow(shown, ros::WallTime::now().toNSec()))
      ROS_WARN("mapping_server: rejected instruction from %s via %s \"%s\": %s; the mapping stays %s "
               "(%lld rejected so far)",
               who.c_str(), via, shown.c_str(), common::excerpt(u.error, 200).c_str(), u.state.instruction.c_str(),
               static_cast<long long>(health_.total(kRejected)));
    std_msgs::String e;
    // Whole up to the longest instruction the parser accepts, so the sender sees what it sent.
    e.data = "\"" + common::excerpt(text, actions::kMaxInstructionLength) + "\": " +
             common::excerpt(u.error, actions::kMaxInstructionLength);
    error_pub_.publish(e);
  } else {
    health_.increment(kAccepted);
    ROS_INFO("mapping_server: %s via %s \"%s\" -> %s (mapping %u)%s", who.c_str(), via, shown.c_str(),
             u.state.instruction.c_str(), u.state.index, u.changed ? "" : ", unchanged");
    pnh_.setParam("last_instruction", u.state.instruction);
    // Republished even when unchanged: a subscriber sees its instruction acknowledged.
    publish();
  }
  return u;
}

void MappingServerNode::publish() { mapping_pub_.publish(conversions::to_msg(register_.state())); }

void MappingServerNode::on_instruction(const ros::MessageEvent<std_msgs::String const>& event) {
  apply(event.getMessage()->data, "bla/instruction", event.getPublisherName());
}

bool MappingServerNode::on_set(
    ros::ServiceEvent<bla_drone::SetMapping::Request, bla_drone::SetMapping::Response>& event) {
  const auto& req = event.getRequest();
  auto& res = event.getResponse();
  const policy::MappingUpdate u = apply(req.instruction, "bla/set_mapping", event.getCallerName());
  res.ok = u.ok;
  res.error = u.error;
  res.mapping = conversions::to_msg(u.state);
  return true;
}

bool MappingServerNode::on_get(bla_drone::GetMapping::Request&, bla_drone::GetMapping::Response& res) {
  res.mapping = conversions::to_msg(register_.state());
  return true;
}

}  // namespace bla::nodes
