// The quadrotor_sim node; its topics, services and parameters are described in bla_drone/ros/quadrotor_sim_node.h.
#include <ros/ros.h>

#include "bla_drone/ros/quadrotor_sim_node.h"

int main(int argc, char** argv) {
  ros::init(argc, argv, "quadrotor_sim");
  ros::NodeHandle nh, pnh("~");
  try {
    bla::nodes::QuadrotorSimNode node(nh, pnh);
    node.run();
    return 0;
  } catch (const std::exception& e) {
    // One line naming the problem (bad parameter, unreadable URDF): nothing to fall back to.
    ROS_FATAL("quadrotor_sim: %s", e.what());
    return 1;
  }
}
