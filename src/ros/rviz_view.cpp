#include "bla_drone/ros/rviz_view.h"

#include <tf2_eigen/tf2_eigen.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <utility>

namespace bla::rviz_view {

bool append_to_path(nav_msgs::Path& path, const geometry_msgs::PoseStamped& pose, double min_step,
                    std::size_t max_length) {
  if (!path.poses.empty()) {
    const geometry_msgs::Point& a = path.poses.back().pose.position;
    const geometry_msgs::Point& b = pose.pose.position;
    const double d = std::hypot(b.x - a.x, b.y - a.y, b.z - a.z);
    if (d < min_step) return false;
  }
  path.poses.push_back(pose);
  if (path.poses.size() > max_length)
    path.poses.erase(path.poses.begin(), path.poses.begin() + static_cast<std::ptrdiff_t>(path.poses.size() - max_length));
  path.header.stamp = pose.header.stamp;
  path.header.frame_id = pose.header.frame_id;
  return true;
}

visualization_msgs::Marker fence_marker(const Eigen::Vector3d& min, const Eigen::Vector3d& max,
                                        const ros::Time& stamp, const std::string& frame_id) {
  visualization_msgs::Marker m;
  m.header.stamp = stamp;
  m.header.frame_id = frame_id;
  m.ns = "geofence";
  m.id = 0;
  m.type = visualization_msgs::Marker::LINE_LIST;
  m.action = visualization_msgs::Marker::ADD;
  m.pose.orientation.w = 1.0;
  m.scale.x = 0.03;  // line width, m
  m.color.r = 1.0f;
  m.color.g = 0.55f;
  m.color.b = 0.0f;
  m.color.a = 0.8f;
  const auto corner = [&](int i) {
    return tf2::toMsg(Eigen::Vector3d((i & 1) ? max.x() : min.x(), (i & 2) ? max.y() : min.y(),
                                      (i & 4) ? max.z() : min.z()));
  };
  // An edge joins two corners that differ in exactly one coordinate bit.
  for (int i = 0; i < 8; ++i)
    for (int bit = 1; bit < 8; bit <<= 1)
      if (!(i & bit)) {
        m.points.push_back(corner(i));
        m.points.push_back(corner(i | bit));
      }
  return m;
}

visualization_msgs::Marker text_marker(const sim::State& state, sim::FlightStatus status, const std::string& text,
                                       double height, int id, const std::string& ns, const ros::Time& stamp,
                                       const std::string& frame_id) {
  visualization_msgs::Marker m;
  m.header.stamp = stamp;
  m.header.frame_id = frame_id;
  m.ns = ns;
  m.id = id;
  m.type = visualization_msgs::Marker::TEXT_VIEW_FACING;
  m.action = visualization_msgs::Marker::ADD;
  m.pose.position = tf2::toMsg(Eigen::Vector3d(state.position + height * Eigen::Vector3d::UnitZ()));
  m.pose.orientation.w = 1.0;
  m.scale.z = 0.1;  // text height, m
  m.color.a = 1.0f;
  m.color.r = 1.0f;
  m.color.g = status == sim::FlightStatus::Crashed ? 0.2f : 1.0f;
  m.color.b = status == sim::FlightStatus::Flying ? 1.0f : 0.2f;
  m.text = text;
  return m;
}

std::string describe_command(const std::string& last_source, const sim::VelocityCommand& active,
                             bool timed_out, double timeout) {
  char buf[160];
  if (timed_out) {
    std::snprintf(buf, sizeof buf, "hover (no command for %.1f s)", timeout);
    return buf;
  }
  std::string what;
  if (active.hold) {
    what = "hold";
  } else {
    const std::array<std::pair<const char*, double>, 4> axes = {
        {{"fwd", active.forward}, {"left", active.lateral}, {"up", active.vertical}, {"yaw", active.yaw_rate}}};
    for (const auto& [name, value] : axes) {
      if (value == 0.0) continue;
      std::snprintf(buf, sizeof buf, "%s%s %.2f", what.empty() ? "" : " ", name, value);
      what += buf;
    }
    if (what.empty()) what = "zero velocity";
  }
  return last_source.empty() ? what : last_source + ": " + what;
}

}  // namespace bla::rviz_view
