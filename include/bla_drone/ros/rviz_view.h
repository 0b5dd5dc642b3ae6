// What quadrotor_sim shows in rviz besides the robot model: the flown trail (nav_msgs/Path),
// the geofence and the text above the drone (visualization_msgs/Marker). Presentation, kept
// apart from the message converters of conversions.h: nothing here is read back by a node.
#pragma once

#include <geometry_msgs/PoseStamped.h>
#include <nav_msgs/Path.h>
#include <ros/time.h>
#include <visualization_msgs/Marker.h>

#include <Eigen/Core>
#include <cstddef>
#include <string>

#include "bla_drone/sim/quadrotor.h"

namespace bla::rviz_view {

// Appends `pose` to the trail when it lies at least `min_step` metres from the last point
// (a hovering drone adds nothing) and drops the oldest points beyond `max_length`.
// Returns whether the path changed.
bool append_to_path(nav_msgs::Path& path, const geometry_msgs::PoseStamped& pose, double min_step,
                    std::size_t max_length);

// The geofence as the twelve edges of its box (a LINE_LIST).
visualization_msgs::Marker fence_marker(const Eigen::Vector3d& min, const Eigen::Vector3d& max,
                                        const ros::Time& stamp, const std::string& frame_id);

// Text shown above the drone: `text` at `height` metres above it, coloured by status
// (white flying, yellow landed, red crashed).
visualization_msgs::Marker text_marker(const sim::State& state, sim::FlightStatus status, const std::string& text,
                                       double height, int id, const std::string& ns, const ros::Time& stamp,
                                       const std::string& frame_id);

// One line describing what the drone is doing: the last command it was given (an action's
// name and tokens, or "cmd_vel") and what it follows after the timeout and fence rules,
// e.g. "forward [2,1,1]: fwd 1.00 m/s" or "hover (no command for 0.5 s)".
std::string describe_command(const std::string& last_source, const sim::VelocityCommand& active,
                             bool timed_out, double timeout);

}  // namespace bla::rviz_view
