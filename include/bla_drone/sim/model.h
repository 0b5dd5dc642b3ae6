// The quadrotor's model (from urdf/quadrotor.urdf) and the terms that the Bullet world
// (quadrotor.h) and the controller (controller.h) share: the measured state, the flight
// status, the velocity command, the control limits and the action -> command rule. No
// Bullet and no ROS; the functions are defined in src/sim/model.cpp.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "bla_drone/common/error.h"

namespace bla::sim {

class SimError : public bla::Error {
 public:
  using bla::Error::Error;
};

struct Rotor {
  std::string link;           // URDF link of the propeller, e.g. "rotor_0"
  std::string joint;          // its continuous joint (joint_states names)
  Eigen::Vector3d position;   // in base_link, m
  int spin = 1;               // +1 counter-clockwise seen from above (reaction torque -z), -1 clockwise
};

// Everything the physics and the controller need, parsed from the URDF (urdfdom for links,
// joints, mass and inertia; the <bla_rotor> extension element for rotor constants).
struct QuadrotorModel {
  std::string base_link = "base_link";
  double mass = 0;                          // kg, all links
  Eigen::Matrix3d inertia = Eigen::Matrix3d::Zero();  // kg m^2 about the centre of mass, body axes
  Eigen::Vector3d body_half_extents{0.15, 0.15, 0.05};  // collision box, m
  std::array<Rotor, 4> rotors;
  double thrust_coefficient = 0;            // N / (rad/s)^2
  double torque_coefficient = 0;            // N m / (rad/s)^2 (yaw drag)
  double motor_time_constant_up = 0.0125;   // s
  double motor_time_constant_down = 0.025;  // s
  double max_rotor_speed = 0;               // rad/s
  double linear_drag = 0;                   // N / (m/s), body drag
  // Additions: the composite centre of mass in base_link (the Bullet body's frame sits
  // there), the propeller radius (ground effect) and the file the model came from.
  Eigen::Vector3d center_of_mass = Eigen::Vector3d::Zero();  // in base_link, m
  double rotor_radius = 0.11;               // m
  std::string source;                       // URDF path
  double hover_rotor_speed() const;         // rad/s at which 4 rotors carry the weight
};

// Throws SimError naming the file and the element at fault.
QuadrotorModel load_quadrotor_urdf(const std::string& path);

// ENU world, body x forward, y left, z up; yaw positive to the left (counter-clockwise).
struct State {
  Eigen::Vector3d position = Eigen::Vector3d::Zero();
  Eigen::Quaterniond orientation = Eigen::Quaterniond::Identity();
  Eigen::Vector3d velocity = Eigen::Vector3d::Zero();          // world frame
  Eigen::Vector3d angular_velocity = Eigen::Vector3d::Zero();  // body frame
  std::array<double, 4> rotor_speeds{};                        // rad/s
  std::array<double, 4> rotor_angles{};                        // rad, for joint_states
  double time = 0;                                             // s since reset
  double yaw() const;
};

enum class FlightStatus { Flying, Landed, Crashed };
const char* to_string(FlightStatus s);

// What the drone is asked to do, in the body-level terms of the action tokens.
struct VelocityCommand {
  double forward = 0;    // m/s along the heading (body x projected on the ground)
  double lateral = 0;    // m/s to the left (cmd_vel only; actions never move sideways)
  double vertical = 0;   // m/s up
  double yaw_rate = 0;   // rad/s, left positive
  bool hold = false;     // hover: hold the position and heading where the command began
};

struct ControlConfig {
  double action_speed = 1.0;        // m/s of forward/backward
  double action_climb_rate = 0.5;   // m/s of ascend/descend
  double action_yaw_rate = 0.6;     // rad/s of turn left/right
  double command_timeout = 0.5;     // s without a command -> hover
  double max_tilt = 0.5;            // rad
  double max_speed = 3.0;           // m/s, clamp of any velocity command
  double max_yaw_rate = 2.0;        // rad/s, clamp of any yaw-rate command (addition)
  // Geofence: the drone holds at the fence; setpoints that would leave it are clamped.
  Eigen::Vector3d fence_min{-20, -20, 0.3};  // z = altitude floor
  Eigen::Vector3d fence_max{20, 20, 10.0};   // z = ceiling
  // Addition: the setpoint stays this far inside the fence, so the drone's own overshoot
  // while braking (a few cm) does not cross it.
  double fence_margin = 0.05;       // m
};

// Checks an action: exactly three tokens, each 0..2. Throws SimError with the reason
// ("action has 2 tokens, expected 3", "token 1 is 5, expected 0..2").
void validate_action_tokens(const std::vector<int>& tokens);
// The velocity command of an action [horizontal, yaw, vertical] under `config`
// ([1,1,1] = hold).
VelocityCommand command_from_action(const std::array<std::uint8_t, 3>& tokens, const ControlConfig& config);

}  // namespace bla::sim
