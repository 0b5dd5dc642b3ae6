// The eeg_acquisition node; its topics and parameters are described in bla_drone/ros/eeg_acquisition_node.h.
#include <ros/ros.h>

#include "bla_drone/ros/eeg_acquisition_node.h"

int main(int argc, char** argv) {
  ros::init(argc, argv, "eeg_acquisition");
  ros::NodeHandle nh, pnh("~");
  try {
    bla::nodes::EegAcquisitionNode node(nh, pnh);
    node.run();
    return 0;
  } catch (const std::exception& e) {
    // One line naming the problem (device, plugin, file, counts); without its device the
    // node has nothing to publish.
    ROS_FATAL("eeg_acquisition: %s", e.what());
    return 1;
  }
}
