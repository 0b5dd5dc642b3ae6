// mapping_server: holds the active class -> action mapping of the BLA policy and changes it
// on a free-text instruction. The instruction language and the register are in the core
// (bla/instruction.h, bla::policy::MappingRegister); this file reads the parameter, converts
// messages and publishes.
//
// Topics (relative): subscribes bla/instruction (std_msgs/String, free text); publishes
// bla/mapping (bla_drone/Mapping, latched: the active mapping, once at start and after each
// accepted instruction) and bla/instruction_error (std_msgs/String, latched: one line per
// rejected instruction, `"<instruction>": <reason>`, so that a topic user who cannot see
// the log learns why nothing changed). Services: bla/set_mapping (bla_drone/SetMapping:
// ok, error = the parser's reason, mapping = the active one afterwards, unchanged when
// rejected) and bla/get_mapping (bla_drone/GetMapping).
//
// Private parameter: default_instruction ("left hand: fly forward; right hand: ascend;
// feet: hover; tongue: turn left"). One that does not parse is fatal (exit 1) with the reason.
#include <ros/ros.h>
#include <std_msgs/String.h>

#include <string>

#include "bla_drone/GetMapping.h"
#include "bla_drone/Mapping.h"
#include "bla_drone/policy/live_policy.h"
#include "bla_drone/ros/mapping_msgs.h"
#include "bla_drone/SetMapping.h"

namespace {

const char* kDefaultInstruction = "left hand: fly forward; right hand: ascend; feet: hover; tongue: turn left";

class MappingServer {
 public:
  MappingServer(ros::NodeHandle& nh, const std::string& default_instruction) : register_(default_instruction) {
    mapping_pub_ = nh.advertise<bla_drone::Mapping>("bla/mapping", 1, true);
    error_pub_ = nh.advertise<std_msgs::String>("bla/instruction_error", 10, true);
    instruction_sub_ = nh.subscribe("bla/instruction", 10, &MappingServer::on_instruction, this);
    set_srv_ = nh.advertiseService("bla/set_mapping", &MappingServer::on_set, this);
    get_srv_ = nh.advertiseService("bla/get_mapping", &MappingServer::on_get, this);
    publish();
    ROS_INFO("mapping_server: %s (mapping %u)", register_.state().instruction.c_str(), register_.state().index);
  }

 private:
  bla::policy::MappingUpdate apply(const std::string& text, const char* via) {
    const bla::policy::MappingUpdate u = register_.apply(text);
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

  void publish() { mapping_pub_.publish(bla::conversions::to_msg(register_.state())); }

  void on_instruction(const std_msgs::String::ConstPtr& msg) { apply(msg->data, "bla/instruction"); }

  bool on_set(bla_drone::SetMapping::Request& req, bla_drone::SetMapping::Response& res) {
    const bla::policy::MappingUpdate u = apply(req.instruction, "bla/set_mapping");
    res.ok = u.ok;
    res.error = u.error;
    res.mapping = bla::conversions::to_msg(u.state);
    return true;
  }

  bool on_get(bla_drone::GetMapping::Request&, bla_drone::GetMapping::Response& res) {
    res.mapping = bla::conversions::to_msg(register_.state());
    return true;
  }

  bla::policy::MappingRegister register_;
  ros::Publisher mapping_pub_, error_pub_;
  ros::Subscriber instruction_sub_;
  ros::ServiceServer set_srv_, get_srv_;
};

}  // namespace

int main(int argc, char** argv) {
  ros::init(argc, argv, "mapping_server");
  ros::NodeHandle nh;
  ros::NodeHandle pnh("~");
  try {
    std::string default_instruction;
    pnh.param<std::string>("default_instruction", default_instruction, kDefaultInstruction);
    MappingServer server(nh, default_instruction);
    ros::spin();
    return 0;
  } catch (const std::exception& e) {
    // A bad default instruction (with the parser's reason): there is no mapping to serve.
    ROS_FATAL("mapping_server: %s", e.what());
    return 1;
  }
}
