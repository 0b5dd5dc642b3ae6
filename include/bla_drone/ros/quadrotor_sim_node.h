// quadrotor_sim: flies the Bullet quadrotor of bla::sim (include/bla_drone/sim/quadrotor.h)
// from `bla/action` (bla_drone/DroneAction) or `cmd_vel` (geometry_msgs/Twist) and publishes
// what rviz and the rest of the pipeline need. The physics, the controller, the command
// timeout and the geofence are in the core; this class reads parameters, converts messages
// (bla_drone/ros/conversions.h, the rviz markers of rviz_view.h), paces the steps and
// publishes. src/nodes/quadrotor_sim.cpp runs it.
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
#pragma once

#include <diagnostic_updater/diagnostic_updater.h>
#include <geometry_msgs/Twist.h>
#include <nav_msgs/Odometry.h>
#include <nav_msgs/Path.h>
#include <ros/node_handle.h>
#include <sensor_msgs/JointState.h>
#include <std_srvs/Trigger.h>
#include <tf2_ros/transform_broadcaster.h>

#include <Eigen/Core>
#include <cstddef>
#include <string>

#include "bla_drone/DroneAction.h"
#include "bla_drone/common/health.h"
#include "bla_drone/common/rate_limit.h"
#include "bla_drone/sim/quadrotor.h"

namespace bla::nodes {

class QuadrotorSimNode {
 public:
  // Topics and the service on `nh`, parameters from `pnh`; loads the URDF and places the
  // drone at the start pose. Throws bla::sim::SimError (or the parameter reader's error)
  // naming the parameter or file at fault.
  QuadrotorSimNode(ros::NodeHandle nh, ros::NodeHandle pnh);

  // Steps the physics, handles callbacks between ticks and publishes, until ROS shuts down.
  void run();

 private:
  struct Params {
    std::string urdf;  // default: the package's urdf/quadrotor.urdf
    sim::WorldConfig world;
    sim::ControlConfig control;
    double publish_rate = 50;
    double speed = 1;  // 0 = unpaced
    bool drive_clock = false;
    Eigen::Vector3d start_position{0, 0, 1.5};
    double start_yaw = 0;
    std::string world_frame = "world";
    double path_min_step = 0.05;
    int path_max_length = 2000;
  };
  static Params read_params(const ros::NodeHandle& pnh);

  ros::Time ros_stamp() const;
  void on_action(const bla_drone::DroneAction::ConstPtr& msg);
  void on_cmd_vel(const geometry_msgs::Twist::ConstPtr& msg);
  bool on_reset(std_srvs::Trigger::Request&, std_srvs::Trigger::Response& res);
  void reset_to_start();
  void publish(const ros::Time& stamp, bool slow);

  ros::NodeHandle nh_, pnh_;
  Params params_;
  sim::QuadrotorSim sim_;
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
  using Kind = common::HealthCounters::Kind;
  common::HealthCounters health_;
  const std::size_t kOdometry = health_.add("odometry published", Kind::Expected);
  const std::size_t kSaturated = health_.add("ticks with a saturated rotor", Kind::Fault);
  const std::size_t kBehind = health_.add("physics backlogs dropped", Kind::Fault);
  const std::size_t kIgnored = health_.add("commands ignored", Kind::Fault);
  diagnostic_updater::Updater updater_;
  // Ignored commands: each new reason logged at once, the same one every 2 s, at most 10 a second.
  common::LogThrottle ignored_log_{2'000'000'000, 10};
};

}  // namespace bla::nodes
