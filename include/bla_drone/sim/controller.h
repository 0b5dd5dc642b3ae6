// The quadrotor's cascaded flight controller, without physics: the command rules (limits,
// timeout -> hover, hover holds where it began), a reference model (setpoint filter with
// bounded acceleration, leash), the geofence, a velocity PI loop, an attitude loop, a
// body-rate loop and the mixer. Each tick it reads a measured State and gives four rotor
// speed commands. QuadrotorSim (quadrotor.h) runs it inside its Bullet world; the tests run
// it on states they make up. No Bullet.
#pragma once

#include <Eigen/Core>
#include <array>

#include "bla_drone/sim/model.h"

namespace bla::sim {

// Gains per axis x, y, z of the world for the translational loops and body x, y, z for
// attitude and rate. Chosen as a cascade with each loop ~2-3x faster than the one outside
// it and the rate loop below the motors' 1/0.025 s = 40 rad/s.
struct ControllerParams {
  Eigen::Vector3d pos_p{1.2, 1.2, 1.5};      // 1/s: position error -> velocity
  Eigen::Vector3d vel_p{3.0, 3.0, 4.0};      // 1/s: velocity error -> acceleration
  Eigen::Vector3d vel_i{0.5, 0.5, 2.0};      // 1/s^2
  Eigen::Vector3d att_p{12.0, 12.0, 3.0};    // 1/s: attitude error -> body rate
  Eigen::Vector3d rate_p{30.0, 30.0, 8.0};   // 1/s: rate error -> angular acceleration
  double integral_max = 2.0;                 // m/s of accumulated velocity error per axis
  Eigen::Vector3d ref_accel{2.5, 2.5, 2.0};  // m/s^2, most acceleration of the setpoint
  double ref_time_constant = 0.3;            // s, setpoint velocity filter
  double fence_brake = 1.0;                  // m/s^2: setpoint deceleration towards a fence
  double leash = 1.0;                        // m: the setpoint never runs further ahead
};

class QuadrotorController {
 public:
  // `dt`: the control tick, s. Throws SimError when the model lacks mass or rotor constants,
  // the geofence is empty on an axis, max_tilt is outside (0, 1.4) rad, dt is not positive
  // or the rotor layout gives a singular mixer. Starts as after reset() at the origin.
  QuadrotorController(QuadrotorModel model, ControlConfig control, ControllerParams params, double dt);

  // Forgets the command and the trail: holds `position` and `yaw` (rad), rotors commanded at
  // `rotor_speed` (rad/s) until the next tick.
  void reset(const Eigen::Vector3d& position, double yaw, double rotor_speed);
  // A command received at `time` (s), clamped to the limits of the ControlConfig; a
  // non-finite one becomes hover.
  void set_command(const VelocityCommand& command, double time);
  // The timeout rule at `time` (s): the active command is the last one, or hover when none
  // came within command_timeout.
  void update_command(double time);
  // Whether the active command climbs: a landed drone takes off on it.
  bool climb_commanded() const;
  // Starts the trail at the drone: it holds where `state` is, integral and setpoint velocity
  // cleared (take-off from the ground).
  void take_off(const State& state);
  // One tick of a flying drone at `state`: the cascade from the active command to rotor
  // speed commands (rad/s). active_command() then holds what is flown after the fence.
  const std::array<double, 4>& fly(const State& state);
  // One tick with the rotors off (landed or crashed): the trail is cleared, and a landed
  // drone's setpoint stays where it sits.
  const std::array<double, 4>& idle(const State& state, bool landed);

  const std::array<double, 4>& rotor_command() const { return rotor_command_; }  // rad/s
  const VelocityCommand& active_command() const { return active_; }  // after timeout and fence rules
  bool command_timed_out() const { return timed_out_; }
  const Eigen::Vector3d& position_setpoint() const { return p_ref_; }   // world, m
  const Eigen::Vector3d& velocity_setpoint() const { return v_ref_; }   // world, m/s (reference model)
  double yaw_setpoint() const { return yaw_ref_; }                      // rad
  const Eigen::Vector3d& velocity_integral() const { return vel_integral_; }  // m/s per world axis
  // The mixer's last tick: the share of the yaw torque kept (1 = all; below 1 a rotor would
  // have left 0..max_rotor_speed and yaw gave way), and whether a rotor was still clamped.
  double yaw_authority() const { return yaw_authority_; }
  bool rotor_saturated() const { return rotor_saturated_; }

  const QuadrotorModel& model() const { return model_; }
  const ControlConfig& control() const { return control_; }
  const ControllerParams& params() const { return params_; }
  double dt() const { return dt_; }
  // [thrust N, torque x, y, z N m] = mixer * [rotor speed^2 (rad/s)^2].
  const Eigen::Matrix4d& mixer() const { return mixer_; }

 private:
  VelocityCommand limited(VelocityCommand c) const;

  QuadrotorModel model_;
  ControlConfig control_;
  ControllerParams params_;
  double dt_;
  Eigen::Matrix4d mixer_;
  Eigen::Matrix4d mixer_inverse_;  // [T, tau_x, tau_y, tau_z] -> rotor speed^2

  VelocityCommand command_;
  bool have_command_ = false;
  double command_stamp_ = 0;
  VelocityCommand active_;
  bool timed_out_ = true;

  Eigen::Vector3d p_ref_ = Eigen::Vector3d::Zero();
  Eigen::Vector3d v_ref_ = Eigen::Vector3d::Zero();
  double yaw_ref_ = 0;
  Eigen::Vector3d vel_integral_ = Eigen::Vector3d::Zero();
  bool holding_ = false;
  std::array<double, 4> rotor_command_{};
  double yaw_authority_ = 1;
  bool rotor_saturated_ = false;
};

}  // namespace bla::sim
