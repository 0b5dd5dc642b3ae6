// quadrotor_sim: flies the Bullet quadrotor of bla::sim (include/bla_drone/sim/quadrotor.h)
// from `bla/action` (bla_drone/DroneAction) or `cmd_vel` (geometry_msgs/Twist) and publishes
// what rviz and the rest of the pipeline need. The physics, the controller, the command
// timeout and the geofence are in the core; this file reads parameters, converts messages
// (bla_drone/ros/conversions.h, the rviz markers of rviz_view.h), paces the steps and
// publishes.
//
// Topics (relative): subscribes bla/action, cmd_vel; publishes odom (world -> base_link,
// twist in base_link), joint_states (rotor spin, for robot_state_publisher), path (the flown
// trail), markers (geofence, command text, status); /tf world -> base_link; /clock with
// ~drive_clock. Service sim/reset (std_srvs/Trigger): back to the start pose.
//
// Private parameters (defaults in config/quadrotor_sim.yaml): urdf (path; default the
// package's urdf/quadrotor.urdf), physics_rate (240 Hz), publish_rate (50 Hz), speed (1 =
// real time; 0 or "max" = as fast as possible), drive_clock (false), start_position ([0, 0,
// 1.5]: hovering, so a command makes it fly at once), start_yaw (0), world_frame ("world"),
// the controller (action_speed, action_climb_rate, action_yaw_rate, command_timeout,
// max_tilt, max_speed, fence_min, fence_max) and the world (seed, wind_mean, wind_gust,
// ground_effect, crash_speed), path_min_step (0.05 m), path_max_length (2000 poses).
//
// Clocks: the core is stepped one fixed tick at a time against steady-clock deadlines
// (dt / speed apart). Without ~drive_clock the stamps are ros::Time::now(). With
// ~drive_clock the node is the time source of a use_sim_time run: it publishes /clock =
// (wall time at start) + simulated seconds after every tick, and stamps with that time, so
// a run at speed 10 or "max" stays consistent for every subscriber.
#include <ros/ros.h>
#include <rosgraph_msgs/Clock.h>
#include <std_srvs/Trigger.h>
#include <tf2_ros/transform_broadcaster.h>
#include <visualization_msgs/MarkerArray.h>

#include <cmath>
#include <cstdio>
#include <memory>
#include <string>

#include "bla_drone/actions/actions.h"
#include "bla_drone/common/clock.h"
#include "bla_drone/common/paths.h"
#include "bla_drone/DroneAction.h"
#include "bla_drone/ros/conversions.h"
#include "bla_drone/ros/diagnostics.h"
#include "bla_drone/ros/params.h"
#include "bla_drone/ros/rviz_view.h"
#include "bla_drone/sim/quadrotor.h"

namespace {

using bla::ros_params::bool_param;
using bla::ros_params::number_param;
using bla::ros_params::vector_param;

using bla::sim::SimError;
namespace conv = bla::conversions;
namespace rviz_view = bla::rviz_view;

struct NodeParams {
  std::string urdf;  // default: the package's urdf/quadrotor.urdf
  bla::sim::WorldConfig world;
  bla::sim::ControlConfig control;
  double publish_rate = 50;
  double speed = 1;  // 0 = unpaced
  bool drive_clock = false;
  Eigen::Vector3d start_position{0, 0, 1.5};
  double start_yaw = 0;
  std::string world_frame = "world";
  double path_min_step = 0.05;
  int path_max_length = 2000;
};

NodeParams read_params(const ros::NodeHandle& pnh) {
  NodeParams p;
  // Resolved only when not given, so that a URDF named by the launch file loads even where the
  // package's own data is not found.
  if (!pnh.getParam("urdf", p.urdf)) p.urdf = bla::common::default_urdf_path();
  bla::sim::WorldConfig& w = p.world;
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

  bla::sim::ControlConfig& c = p.control;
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

std::string tokens_text(const bla::actions::Tokens& t) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "[%d,%d,%d]", t[0], t[1], t[2]);
  return buf;
}

class QuadrotorSimNode {
 public:
  QuadrotorSimNode(ros::NodeHandle& nh, NodeParams params)
      : params_(std::move(params)),
        sim_(bla::sim::load_quadrotor_urdf(params_.urdf), params_.world, params_.control) {
    sim_.reset(params_.start_position, params_.start_yaw);
    odom_pub_ = nh.advertise<nav_msgs::Odometry>("odom", 10);
    joint_pub_ = nh.advertise<sensor_msgs::JointState>("joint_states", 10);
    path_pub_ = nh.advertise<nav_msgs::Path>("path", 1, true);
    marker_pub_ = nh.advertise<visualization_msgs::MarkerArray>("markers", 1, true);
    if (params_.drive_clock) clock_pub_ = nh.advertise<rosgraph_msgs::Clock>("/clock", 10);
    action_sub_ = nh.subscribe("bla/action", 10, &QuadrotorSimNode::on_action, this);
    cmd_vel_sub_ = nh.subscribe("cmd_vel", 10, &QuadrotorSimNode::on_cmd_vel, this);
    reset_srv_ = nh.advertiseService("sim/reset", &QuadrotorSimNode::on_reset, this);
    // /diagnostics: odometry should keep coming; physics that fell behind (backlog dropped),
    // ticks with a saturated rotor and ignored commands are faults.
    conv::add_health_status(updater_, "flight", health_, [this](diagnostic_updater::DiagnosticStatusWrapper& status) {
      status.add("flight status", bla::sim::to_string(sim_.status()));
    });
    ROS_INFO("quadrotor_sim: %s, %.3f kg, %.0f Hz physics, %.0f Hz publish, speed %s%s, start (%.2f, %.2f, %.2f)",
             params_.urdf.c_str(), sim_.model().mass, params_.world.physics_rate, params_.publish_rate,
             params_.speed > 0 ? std::to_string(params_.speed).c_str() : "max",
             params_.drive_clock ? ", driving /clock" : "", params_.start_position.x(), params_.start_position.y(),
             params_.start_position.z());
  }

  void run() {
    const double dt = sim_.dt();
    // Absolute deadlines of physics ticks (the EEG replay's pacer), so lateness never adds up.
    bla::common::SteadyClock clock;
    bla::common::Pacer pacer(clock, params_.world.physics_rate, params_.speed);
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

 private:
  ros::Time ros_stamp() const {
    if (!params_.drive_clock) return ros::Time::now();
    return clock_origin_ + ros::Duration(elapsed_);
  }

  void on_action(const bla_drone::DroneAction::ConstPtr& msg) {
    try {
      const bla::actions::Tokens tokens = conv::action_tokens_from_msg(*msg);
      sim_.set_action(tokens);
      const auto action = bla::actions::action_from_tokens(tokens);
      last_source_ = std::string(action ? bla::actions::action_name(*action) : "unlisted") + " " + tokens_text(tokens);
      if (!msg->header.stamp.isZero())
        ROS_DEBUG("quadrotor_sim: %s, %.1f ms after its EEG window", last_source_.c_str(),
                  (ros_stamp() - msg->header.stamp).toSec() * 1e3);
    } catch (const std::exception& e) {
      // A bad message must never take the drone down: it keeps its current command.
      health_.increment(kIgnored);
      ROS_WARN("quadrotor_sim: ignoring bla/action (action \"%s\"): %s", msg->action.c_str(), e.what());
    }
  }

  void on_cmd_vel(const geometry_msgs::Twist::ConstPtr& msg) {
    try {
      sim_.set_velocity_command(conv::velocity_command_from_msg(*msg));
      last_source_ = "cmd_vel";
    } catch (const std::exception& e) {
      health_.increment(kIgnored);
      ROS_WARN("quadrotor_sim: ignoring cmd_vel: %s", e.what());
    }
  }

  bool on_reset(std_srvs::Trigger::Request&, std_srvs::Trigger::Response& res) {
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

  void reset_to_start() {
    sim_.reset(params_.start_position, params_.start_yaw);
    path_.poses.clear();
    last_source_.clear();
  }

  void publish(const ros::Time& stamp, bool slow) {
    health_.increment(kOdometry);
    const bla::sim::State& s = sim_.state();
    const std::string& base = sim_.model().base_link;
    conv::to_msg(s, stamp, params_.world_frame, base, odom_);
    odom_pub_.publish(odom_);
    tf_.sendTransform(conv::to_transform(s, stamp, params_.world_frame, base));
    conv::to_msg(s, sim_.model(), stamp, joints_);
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
    const bla::sim::FlightStatus status = sim_.status();
    markers.markers.push_back(rviz_view::text_marker(
        s, status,
        rviz_view::describe_command(last_source_, sim_.active_command(), sim_.command_timed_out(),
                               params_.control.command_timeout),
        0.35, 0, "command", stamp, params_.world_frame));
    markers.markers.push_back(rviz_view::text_marker(s, status, bla::sim::to_string(status), 0.5, 0, "status", stamp,
                                                params_.world_frame));
    marker_pub_.publish(markers);
  }

  NodeParams params_;
  bla::sim::QuadrotorSim sim_;
  ros::Publisher odom_pub_, joint_pub_, path_pub_, marker_pub_, clock_pub_;
  ros::Subscriber action_sub_, cmd_vel_sub_;
  ros::ServiceServer reset_srv_;
  tf2_ros::TransformBroadcaster tf_;
  nav_msgs::Odometry odom_;
  sensor_msgs::JointState joints_;
  nav_msgs::Path path_;
  std::string last_source_;
  double elapsed_ = 0;  // simulated seconds since start, never reset (the /clock must not go back)
  ros::Time clock_origin_;
  using Kind = bla::common::HealthCounters::Kind;
  bla::common::HealthCounters health_;
  const std::size_t kOdometry = health_.add("odometry published", Kind::Expected);
  const std::size_t kSaturated = health_.add("ticks with a saturated rotor", Kind::Fault);
  const std::size_t kBehind = health_.add("physics backlogs dropped", Kind::Fault);
  const std::size_t kIgnored = health_.add("commands ignored", Kind::Fault);
  diagnostic_updater::Updater updater_;
};

}  // namespace

int main(int argc, char** argv) {
  ros::init(argc, argv, "quadrotor_sim");
  ros::NodeHandle nh;
  ros::NodeHandle pnh("~");
  try {
    QuadrotorSimNode node(nh, read_params(pnh));
    node.run();
    return 0;
  } catch (const std::exception& e) {
    // One line naming the problem (bad parameter, unreadable URDF): nothing to fall back to.
    ROS_FATAL("quadrotor_sim: %s", e.what());
    return 1;
  }
}
