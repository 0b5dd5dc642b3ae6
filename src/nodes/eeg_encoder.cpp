// The eeg_encoder node; its topics, services and parameters are described in bla_drone/ros/eeg_encoder_node.h.
#include <ros/ros.h>

#include "bla_drone/ros/eeg_encoder_node.h"

int main(int argc, char** argv) {
  ros::init(argc, argv, "eeg_encoder");
  ros::NodeHandle nh, pnh("~");
  try {
    bla::nodes::EegEncoderNode node(nh, pnh);
    ros::spin();
    return 0;
  } catch (const std::exception& e) {
    // Bad parameters or an unreadable model: nothing to fall back to.
    ROS_FATAL("eeg_encoder: %s", e.what());
    return 1;
  }
}
