// The cue_presenter node; its topics and parameters are described in bla_drone/ros/cue_presenter_node.h.
#include <ros/ros.h>

#include "bla_drone/ros/cue_presenter_node.h"

int main(int argc, char** argv) {
  ros::init(argc, argv, "cue_presenter");
  ros::NodeHandle nh, pnh("~");
  try {
    bla::nodes::CuePresenterNode node(nh, pnh);
    ros::spin();
    return 0;
  } catch (const std::exception& e) {
    // One line naming the problem (a bad parameter, an unreadable ~cues_from).
    ROS_FATAL("cue_presenter: %s", e.what());
    return 1;
  }
}
