// The eeg_replay node; its topics, services and parameters are described in bla_drone/ros/eeg_replay_node.h.
#include <ros/ros.h>

#include "bla_drone/ros/eeg_replay_node.h"

int main(int argc, char** argv) {
  ros::init(argc, argv, "eeg_replay");
  ros::NodeHandle nh, pnh("~");
  try {
    bla::nodes::EegReplayNode node(nh, pnh);
    node.run();
    return 0;
  } catch (const std::exception& e) {
    // One line naming the problem; a node without its recording has nothing to fall back to.
    ROS_FATAL("eeg_replay: %s", e.what());
    return 1;
  }
}
