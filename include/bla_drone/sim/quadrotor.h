// The simulated quadrotor: the Bullet world it flies in (one rigid body, motors, rotor
// forces, drag, gusts, ground effect, ground contact) around the cascaded controller of
// controller.h that turns an action or a velocity command into rotor speeds under the
// safety rules. The model and the shared types are in model.h. No ROS: the node
// `quadrotor_sim` wraps this.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <memory>

#include "bla_drone/sim/model.h"

namespace bla::sim {

struct WorldConfig {
  double physics_rate = 240;        // Hz, fixed step, one thread
  std::uint64_t seed = 1;           // wind gusts
  double wind_mean = 0;             // m/s along +x world
  double wind_gust = 0;             // m/s standard deviation of gusts (0 = calm)
  bool ground_effect = true;
  double crash_speed = 2.0;         // m/s: touching the ground faster than this is a crash
};

class QuadrotorSim {
 public:
  QuadrotorSim(QuadrotorModel model, WorldConfig world = {}, ControlConfig control = {});
  ~QuadrotorSim();
  QuadrotorSim(const QuadrotorSim&) = delete;
  QuadrotorSim& operator=(const QuadrotorSim&) = delete;

  // Puts the drone at rest (rotors at hover speed when above the ground) and clears the
  // command, the trail of the controller and the wind to their seeded start.
  void reset(const Eigen::Vector3d& position, double yaw = 0);
  void set_action(const std::array<std::uint8_t, 3>& tokens);   // stamped at the current sim time
  void set_velocity_command(const VelocityCommand& command);
  // One physics tick of 1 / physics_rate seconds: controller, motors, forces, Bullet step.
  void step();
  // Steps until `seconds` more of simulated time have passed.
  void advance(double seconds);

  const State& state() const;
  FlightStatus status() const;
  const VelocityCommand& active_command() const;  // after timeout and fence rules
  bool command_timed_out() const;
  const QuadrotorModel& model() const;
  const ControlConfig& control() const;
  const WorldConfig& world() const;
  double dt() const;
  // Additions: what the controller is holding or flying towards, the air the drone is in,
  // and whether Bullet reports contact with the ground this tick.
  const Eigen::Vector3d& position_setpoint() const;  // world, m
  double yaw_setpoint() const;                       // rad
  Eigen::Vector3d wind_velocity() const;             // world, m/s
  bool in_ground_contact() const;
  // Whether the controller asked a rotor for more than it can give (or less than 0) this tick.
  bool rotor_saturated() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace bla::sim
