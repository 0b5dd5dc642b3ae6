// The mapping_server node; its topics, services and parameters are described in bla_drone/ros/mapping_server_node.h.
#include <ros/ros.h>

#include "bla_drone/ros/mapping_server_node.h"

int main(int argc, char** argv) {
  ros::init(argc, argv, "mapping_server");
  ros::NodeHandle nh, pnh("~");
  try {
    bla::nodes::MappingServerNode node(nh, pnh);
    ros::spin();
    return 0;
  } catch (const std::exception& e) {
    // A bad default instruction (with the parser's reason): there is no mapping to serve.
    ROS_FATAL("mapping_server: %s", e.what());
    return 1;
  }
}
