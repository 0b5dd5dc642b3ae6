// The bla_policy node; its topics, services and parameters are described in bla_drone/ros/bla_policy_node.h.
#include <ros/ros.h>

#include "bla_drone/ros/bla_policy_node.h"

int main(int argc, char** argv) {
  ros::init(argc, argv, "bla_policy");
  ros::NodeHandle nh, pnh("~");
  try {
    bla::nodes::BlaPolicyNode node(nh, pnh);
    ros::spin();
    return 0;
  } catch (const std::exception& e) {
    // A bad parameter or a model folder that does not load: nothing to decide with.
    ROS_FATAL("bla_policy: %s", e.what());
    return 1;
  }
}
