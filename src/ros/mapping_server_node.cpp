#include "bla_drone/ros/mapping_server_node.h"

#include <ros/ros.h>

#include <string>
#include <utility>

#include "bla_drone/Mapping.h"
#include "bla_drone/ros/mapping_msgs.h"

namespace bla::nodes {

namespace {

const char* kDefaultInstruction = "left hand: fly forward; right hand: ascend; feet: hover; tongue: turn left";

std::string default_instruction(const ros::NodeHandle& pnh) {
  std::string text;
  pnh.param<std::string>("default_instruction", text, kDefaultInstruction);
  return text;
}

}  // namespace

MappingServerNode::MappingServerNode(ros::NodeHandle nh, ros::NodeHandle pnh)
    : nh_(std::move(nh)), pnh_(std::move(pnh)), register_(default_instruction(pnh_)) {
  mapping_pub_ = nh_.advertise<bla_drone::Mapping>("bla/mapping", 1, true);
  error_pub_ = nh_.advertise<std_msgs::String>("bla/instruction_error", 10, true);
  instruction_sub_ = nh_.subscribe("bla/instruction", 10, &MappingServerNode::on_instruction, this);
  set_srv_ = nh_.advertiseService("bla/set_mapping", &MappingServerNode::on_set, this);
  get_srv_ = nh_.advertiseService("bla/get_mapping", &MappingServerNode::on_get, this);
  publish();
  ROS_INFO("mapping_server: %s (mapping %u)", register_.state().instruction.c_str(), register_.state().index);
}

policy::MappingUpdate MappingServerNode::apply(const std::string& text, const char* via) {
  const policy::MappingUpdate u = register_.apply(text);
  if (!u.ok) {
    ROS_WARN("mapping_server: rejected instruction from %s \"%s\": %s; the mapping stays %s", via, text.c_str(),
             u.error.c_str(), u.state.instruction.c_str());
    std_msgs::String e;
    e.data = "\"" + text + "\": " + u.error;
    error_pub_.publish(e);
  } else {
    ROS_INFO("mapping_server: %s \"%s\" -> %s (mapping %u)%s", via, text.c_str(), u.state.instruction.c_str(),
             u.state.index, u.changed ? "" : ", unchanged");
    // Republished even when unchanged: a subscriber sees its instruction acknowledged.
    publish();
  }
  return u;
}

void MappingServerNode::publish() { mapping_pub_.publish(conversions::to_msg(register_.state())); }

void MappingServerNode::on_instruction(const std_msgs::String::ConstPtr& msg) { apply(msg->data, "bla/instruction"); }

bool MappingServerNode::on_set(bla_drone::SetMapping::Request& req, bla_drone::SetMapping::Response& res) {
  const policy::MappingUpdate u = apply(req.instruction, "bla/set_mapping");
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
