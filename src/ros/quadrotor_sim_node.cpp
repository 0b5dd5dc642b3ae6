#include "bla_drone/ros/quadrotor_sim_node.h"

#include <ros/ros.h>
#include <rosgraph_msgs/Clock.h>
#include <visualization_msgs/MarkerArray.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <utility>

#include "bla_drone/actions/actions.h"
#include "bla_drone/common/clock.h"
#include "bla_drone/common/paths.h"
#include "bla_drone/ros/conversions.h"
#include "bla_drone/ros/diagnostics.h"
#include "bla_drone/ros/params.h"
#include "bla_drone/ros/rviz_view.h"

namespace bla::nodes {

namespace {

using ros_params::bool_param;
using ros_params::number_param;
using ros_params::vector_param;
using sim::SimError;

std::string tokens_text(const actions::Tokens& t) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "[%d,%d,%d]", t[0], t[1], t[2]);
  return buf;
}

}  // namespace

QuadrotorSimNode::Params QuadrotorSimNode::read_params(const ros::NodeHandle& pnh) {
  Params p;
  // Resolved only when not given, so that a URDF named by the launch file loads even where the
  // package's own data is not found.
  if (!pnh.getParam("urdf", p.urdf)) p.urdf = common::default_urdf_path();
  sim::WorldConfig& w = p.world;
  w.physics_rate = number_param(pnh, "physics_rate", w.physics_rate);
  XmlRpc::XmlRpcValue v;
  if (pnh.getParam("seed", v)) {
    if (v.getType() != XmlRpc::XmlRpcValue::TypeInt || static_cast<int>(v) < 0)
      throw SimError("parameter ~seed must be a non-negative integer");
    w.seed = static_cast<std::uint64_t>(static_cast<int>(v));
  }
  w.wind_mean = number_param(pnh, "wind_mean", w.wind_mean);
  w.wind_gust = number_param(pnh, "wind_gust", w.wind_gust);
  w.ground_effect = bool_param(pnh, "ground_effect", w.ground_effect);
  w.crash_speed = number_param(pnh, "crash_speed", w.crash_speed);

  sim::ControlConfig& c = p.control;
  c.action_speed = number_param(pnh, "action_speed", c.action_speed);
  c.action_climb_rate = number_param(pnh, "action_climb_rate", c.action_climb_rate);
  c.action_yaw_rate = number_param(pnh, "action_yaw_rate", c.action_yaw_rate);
  c.command_timeout = number_param(pnh, "command_timeout", c.command_timeout);
  c.max_tilt = number_param(pnh, "max_tilt", c.max_tilt);
  c.max_speed = number_param(pnh, "max_speed", c.max_speed);
  c.fence_min = vector_param(pnh, "fence_min", c.fence_min);
  c.fence_max = vector_param(pnh, "fence_max", c.fence_max);

  p.publish_rate = number_param(pnh, "publish_rate", p.publish_rate);
  if (pnh.getParam("speed", v) && v.getType() == XmlRpc::XmlRpcValue::TypeString) {
    if (static_cast<std::string>(v) != "max") throw SimError("parameter ~speed must be a number or \"max\"");
    p.speed = 0;
  } else {
    p.speed = number_param(pnh, "speed", p.speed);
  }
  p.drive_clock = bool_param(pnh, "drive_clock", p.drive_clock);
  p.start_position = vector_param(pnh, "start_position", p.start_position);
  p.start_yaw = number_param(pnh, "start_yaw", p.start_yaw);
  pnh.param<std::string>("world_frame", p.world_frame, p.world_frame);
  p.path_min_step = number_param(pnh, "path_min_step", p.path_min_step);
  p.path_max_length = static_cast<int>(number_param(pnh, "path_max_length", p.path_max_length));

  // The checks the core cannot make, as they concern pacing and publishing.
  if (!(w.physics_rate > 0)) throw SimError("parameter ~physics_rate must be > 0");
  if (!(p.publish_rate > 0) || p.publish_rate > w.physics_rate)
    throw SimError("parameter ~publish_rate must be in (0, physics_rate]");
  if (!(p.speed >= 0)) throw SimError("parameter ~speed must be >= 0 (0 = as fast as possible)");
  if (p.path_max_length < 1) throw SimError("parameter ~path_max_length must be >= 1");
  if ((c.fence_min.array() >= c.fence_max.array()).any())
    throw SimError("parameter ~fence_min must be below ~fence_max on every axis");
  if ((p.start_position.array() < c.fence_min.array()).any() || (p.start_position.array() > c.fence_max.array()).any())
    throw SimError("parameter ~start_position lies outside the geofence");
  return p;
}

QuadrotorSimNode::QuadrotorSimNode(ros::NodeHandle nh, ros::NodeHandle pnh)
    : nh_(std::move(nh)),
      pnh_(std::move(pnh)),
      params_(read_params(pnh_)),
      sim_(sim::load_quadrotor_urdf(params_.urdf), params_.world, params_.control) {
  sim_.reset(params_.start_position, params_.start_yaw);
  odom_pub_ = nh_.advertise<nav_msgs::Odometry>("odom", 10);
  joint_pub_ = nh_.advertise<sensor_msgs::JointState>("joint_states", 10);
  path_pub_ = nh_.advertise<nav_msgs::Path>("path", 1, true);
  marker_pub_ = nh_.advertise<visualization_msgs::MarkerArray>("markers", 1, true);
  if (params_.drive_clock) clock_pub_ = nh_.advertise<rosgraph_msgs::Clock>("/clock", 10);
  action_sub_ = nh_.subscribe("bla/action", 10, &QuadrotorSimNode::on_action, this);
  cmd_vel_sub_ = nh_.subscribe("cmd_vel", 10, &QuadrotorSimNode::on_cmd_vel, this);
  reset_srv_ = nh_.advertiseService("sim/reset", &QuadrotorSimNode::on_reset, this);
  // /diagnostics: odometry should keep coming; physics that fell behind (backlog dropped),
  // ticks with a saturated rotor and ignored commands are faults.
  conversions::add_health_status(updater_, "flight", health_,
                                 [this](diagnostic_updater::DiagnosticStatusWrapper& status) {
    status.add("flight status", sim::to_string(sim_.status()));
    // true: no bla/action or cmd_vel for command_timeout, the drone hovers where it is.
    status.add("command timed out", sim_.command_timed_out());
  });
  ROS_INFO("quadrotor_sim: %s, %.3f kg, %.0f Hz physics, %.0f Hz publish, speed %s%s, start (%.2f, %.2f, %.2f)",
           params_.urdf.c_str(), sim_.model().mass, params_.world.physics_rate, params_.publish_rate,
           params_.speed > 0 ? std::to_string(params_.speed).c_str() : "max",
           params_.drive_clock ? ", driving /clock" : "", params_.start_position.x(), params_.start_position.y(),
           params_.start_position.z());
}

void QuadrotorSimNode::run() {
  const double dt = sim_.dt();
  // Absolute deadlines of physics ticks (the EEG replay's pacer), so lateness never adds up.
  common::SteadyClock clock;
  common::Pacer pacer(clock, params_.world.physics_rate, params_.speed);
  std::int64_t ticks = 0;
  const double publish_period = 1.0 / params_.publish_rate;
  // Path and markers change slowly and are large: about 10 Hz is plenty for rviz.
  const int slow_every = std::max(1, static_cast<int>(std::lround(params_.publish_rate / 10.0)));
  const ros::WallTime wall0 = ros::WallTime::now();
  clock_origin_ = ros::Time(wall0.sec, wall0.nsec);

  pacer.start();
  double next_publish = 0;
  long publishes = 0;
  publish(ros_stamp(), true);
  while (ros::ok()) {
    ros::spinOnce();  // commands and resets apply before the next tick
    try {
      sim_.step();
    } catch (const std::exception& e) {
      // Keep the node alive with a known state rather than a diverged one.
      ROS_ERROR("quadrotor_sim: physics step failed (%s); resetting to the start", e.what());
      reset_to_start();
    }
    elapsed_ += dt;
    if (sim_.rotor_saturated()) health_.increment(kSaturated);
    if (params_.drive_clock) {
      rosgraph_msgs::Clock c;
      c.clock = ros_stamp();
      clock_pub_.publish(c);
    }
    if (elapsed_ + 1e-9 >= next_publish) {
      next_publish += publish_period;
      publish(ros_stamp(), ++publishes % slow_every == 0);
    }
    if (!pacer.paced()) continue;
    ++ticks;
    // Far behind (a stalled machine): restart the schedule instead of sprinting.
    if (const std::int64_t dropped = pacer.drop_backlog(ticks, 250000000)) {
      health_.increment(kBehind);
      ROS_WARN_THROTTLE(5.0, "quadrotor_sim: %.0f ms behind real time x %.2f; dropping the backlog",
                        dropped * 1e-6, params_.speed);
    }
    updater_.update();  // publishes once per diagnostic period
    pacer.wait_for(ticks);
  }
}

ros::Time QuadrotorSimNode::ros_stamp() const {
  if (!params_.drive_clock) return ros::Time::now();
  return clock_origin_ + ros::Duration(elapsed_);
}

void QuadrotorSimNode::on_action(const bla_drone::DroneAction::ConstPtr& msg) {
  try {
    const actions::Tokens tokens = conversions::action_tokens_from_msg(*msg);
    sim_.set_action(tokens);
    const auto action = actions::action_from_tokens(tokens);
    last_source_ = std::string(action ? actions::action_name(*action) : "unlisted") + " " + tokens_text(tokens);
    if (!msg->header.stamp.isZero())
      ROS_DEBUG("quadrotor_sim: %s, %.1f ms after its EEG window", last_source_.c_str(),
                (ros_stamp() - msg->header.stamp).toSec() * 1e3);
  } catch (const std::exception& e) {
    // A bad message must never take the drone down: it keeps its current command.
    health_.increment(kIgnored);
    if (ignored_log_.allow(e.what(), ros::WallTime::now().toNSec()))
      ROS_WARN("quadrotor_sim: ignoring bla/action (%lld ignored so far): %s",
               static_cast<long long>(health_.total(kIgnored)), e.what());
  }
}

void QuadrotorSimNode::on_cmd_vel(const geometry_msgs::Twist::ConstPtr& msg) {
  try {
    sim_.set_velocity_command(conversions::velocity_command_from_msg(*msg));
    last_source_ = "cmd_vel";
  } catch (const std::exception& e) {
    health_.increment(kIgnored);
    if (ignored_log_.allow(e.what(), ros::WallTime::now().toNSec()))
      ROS_WARN("quadrotor_sim: ignoring cmd_vel (%lld ignored so far): %s",
               static_cast<long long>(health_.total(kIgnored)), e.what());
  }
}

bool QuadrotorSimNode::on_reset(std_srvs::Trigger::Request&, std_srvs::Trigger::Response& res) {
  try {
    reset_to_start();
    char buf[160];
    std::snprintf(buf, sizeof buf, "reset to (%.2f, %.2f, %.2f) yaw %.2f rad, hovering", params_.start_position.x(),
                  params_.start_position.y(), params_.start_position.z(), params_.start_yaw);
    res.success = true;
    res.message = buf;
    ROS_INFO("quadrotor_sim: %s", buf);
  } catch (const std::exception& e) {
    res.success = false;
    res.message = std::string("reset failed: ") + e.what();
    ROS_ERROR("quadrotor_sim: %s", res.message.c_str());
  }
  return true;
}

void QuadrotorSimNode::reset_to_start() {
  sim_.reset(params_.start_position, params_.start_yaw);
  path_.poses.clear();
  last_source_.clear();
}

void QuadrotorSimNode::publish(const ros::Time& stamp, bool slow) {
  health_.increment(kOdometry);
  const sim::State& s = sim_.state();
  const std::string& base = sim_.model().base_link;
  conversions::to_msg(s, stamp, params_.world_frame, base, odom_);
  odom_pub_.publish(odom_);
  tf_.sendTransform(conversions::to_transform(s, stamp, params_.world_frame, base));
  conversions::to_msg(s, sim_.model(), stamp, joints_);
  joint_pub_.publish(joints_);

  geometry_msgs::PoseStamped pose;
  pose.header.stamp = stamp;
  pose.header.frame_id = params_.world_frame;
  pose.pose = odom_.pose.pose;
  const bool path_changed = rviz_view::append_to_path(path_, pose, params_.path_min_step,
                                                      static_cast<std::size_t>(params_.path_max_length));
  if (!slow) return;
  if (path_changed || path_.poses.empty()) {
    path_.header.stamp = stamp;
    path_.header.frame_id = params_.world_frame;
    path_pub_.publish(path_);
  }
  visualization_msgs::MarkerArray markers;
  markers.markers.push_back(
      rviz_view::fence_marker(params_.control.fence_min, params_.control.fence_max, stamp, params_.world_frame));
  const sim::FlightStatus status = sim_.status();
  markers.markers.push_back(rviz_view::text_marker(
      s, status,
      rviz_view::describe_command(last_source_, sim_.active_command(), sim_.command_timed_out(),
                                  params_.control.command_timeout),
      0.35, 0, "command", stamp, params_.world_frame));
  markers.markers.push_back(rviz_view::text_marker(s, status, sim::to_string(status), 0.5, 0, "status", stamp,
                                                   params_.world_frame));
  marker_pub_.publish(markers);
}

}  // namespace bla::nodes
