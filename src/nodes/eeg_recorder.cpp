// The eeg_recorder node; its topics and parameters are described in bla_drone/ros/eeg_recorder_node.h.
#include <ros/ros.h>

#include "bla_drone/ros/eeg_recorder_node.h"

int main(int argc, char** argv) {
  ros::init(argc, argv, "eeg_recorder");
  ros::NodeHandle nh, pnh("~");
  try {
    bla::nodes::EegRecorderNode node(nh, pnh);
    ros::spin();
    return 0;
  } catch (const std::exception& e) {
    // One line naming the problem (an existing file, a missing ~path).
    ROS_FATAL("eeg_recorder: %s", e.what());
    return 1;
  }
}
