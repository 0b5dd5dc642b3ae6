// The pipeline monitor of scripts/soak; its topics and parameters are described in bla_drone/ros/pipeline_monitor_node.h.
#include <ros/ros.h>

#include "bla_drone/ros/pipeline_monitor_node.h"

int main(int argc, char** argv) {
  ros::init(argc, argv, "pipeline_monitor");
  ros::NodeHandle nh, pnh("~");
  try {
    bla::nodes::PipelineMonitorNode node(nh, pnh);
    ros::spin();
    return 0;  // the destructor writes the final report
  } catch (const std::exception& e) {
    ROS_FATAL("pipeline_monitor: %s", e.what());
    return 1;
  }
}
