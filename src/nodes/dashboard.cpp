// The dashboard node; its topics, services and parameters are described in bla_drone/ros/dashboard_node.h.
#include <ros/ros.h>

#include "bla_drone/ros/dashboard_node.h"

int main(int argc, char** argv) {
  ros::init(argc, argv, "dashboard");
  ros::NodeHandle nh, pnh("~");
  try {
    bla::nodes::DashboardNode node(nh, pnh);
    ros::spin();
    return 0;
  } catch (const std::exception& e) {
    // A bad parameter: nothing to draw with.
    ROS_FATAL("dashboard: %s", e.what());
    return 1;
  }
}
