// The cascaded controller of the quadrotor and its safety rules, apart from the physics
// (quadrotor.cpp runs it each tick): command limits and timeout, reference model, geofence,
// velocity PI, attitude and body-rate loops, mixer with yaw giving way at saturation.
#include <algorithm>
#include <cmath>
#include <string>
#include <utility>

#include "bla_drone/sim/controller.h"

namespace bla::sim {

namespace {

constexpr double kGravity = 9.81;
constexpr double kPi = 3.14159265358979323846;

double wrap_angle(double a) {
  a = std::fmod(a + kPi, 2 * kPi);
  if (a < 0) a += 2 * kPi;
  return a - kPi;
}

Eigen::Vector3d vee(const Eigen::Matrix3d& m) { return {m(2, 1), m(0, 2), m(1, 0)}; }

struct Mixed {
  std::array<double, 4> rotor_speeds;  // rad/s
  double yaw_authority;                // share of the yaw torque kept
  bool saturated;                      // a rotor still clamped to 0..max_rotor_speed
};

// Thrust and torques -> rotor speeds; when a rotor would saturate, yaw gives way first.
// Local and called once, so the compiler inlines it into fly(): the multiply-adds it fuses
// across the two, and so the trajectories' last bits, depend on that.
Mixed mix(const Eigen::Matrix4d& mixer_inverse, double max_rotor_speed, double thrust, const Eigen::Vector3d& torque) {
  const double u_max = max_rotor_speed * max_rotor_speed;
  const Eigen::Vector4d full = mixer_inverse * Eigen::Vector4d(thrust, torque.x(), torque.y(), torque.z());
  const Eigen::Vector4d no_yaw = mixer_inverse * Eigen::Vector4d(thrust, torque.x(), torque.y(), 0);
  double scale = 1;
  for (int i = 0; i < 4; ++i) {
    const double d = full[i] - no_yaw[i];
    if (full[i] > u_max && d > 0) scale = std::min(scale, std::max(0.0, (u_max - no_yaw[i]) / d));
    if (full[i] < 0 && d < 0) scale = std::min(scale, std::max(0.0, -no_yaw[i] / d));
  }
  const Eigen::Vector4d u = no_yaw + scale * (full - no_yaw);
  Mixed out{{}, scale, false};
  for (int i = 0; i < 4; ++i) {
    out.saturated = out.saturated || u[i] < 0 || u[i] > u_max;
    out.rotor_speeds[static_cast<std::size_t>(i)] = std::sqrt(std::clamp(u[i], 0.0, u_max));
  }
  return out;
}

}  // namespace

QuadrotorController::QuadrotorController(QuadrotorModel model, ControlConfig control, ControllerParams params,
                                         double dt)
    : model_(std::move(model)), control_(control), params_(params), dt_(dt) {
  if (!(model_.mass > 0) || !(model_.thrust_coefficient > 0) || !(model_.torque_coefficient > 0) ||
      !(model_.max_rotor_speed > 0))
    throw SimError("quadrotor model " + model_.source + " lacks mass or rotor constants");
  for (int k = 0; k < 3; ++k)
    if (!(control_.fence_min[k] + 2 * control_.fence_margin < control_.fence_max[k]))
      throw SimError("geofence min must be below max on every axis");
  if (!(control_.max_tilt > 0 && control_.max_tilt < 1.4)) throw SimError("max_tilt must be in (0, 1.4) rad");
  if (!(dt_ > 0 && std::isfinite(dt_))) throw SimError("control tick dt " + std::to_string(dt_) + " s must be > 0");
  const double kf = model_.thrust_coefficient, km = model_.torque_coefficient;
  for (int i = 0; i < 4; ++i) {
    const Eigen::Vector3d r = model_.rotors[static_cast<std::size_t>(i)].position - model_.center_of_mass;
    mixer_(0, i) = kf;
    mixer_(1, i) = kf * r.y();    // r x (0, 0, f) = (y f, -x f, 0): thrust on the left (+y) gives +x torque
    mixer_(2, i) = -kf * r.x();   // thrust in front (+x) pitches the nose up, -y torque
    mixer_(3, i) = -model_.rotors[static_cast<std::size_t>(i)].spin * km;
  }
  if (std::abs(mixer_.determinant()) < 1e-30) throw SimError("rotor layout gives a singular mixer");
  mixer_inverse_ = mixer_.inverse();
  reset(Eigen::Vector3d::Zero(), 0, 0);
}

void QuadrotorController::reset(const Eigen::Vector3d& position, double yaw, double rotor_speed) {
  rotor_command_.fill(rotor_speed);
  command_ = VelocityCommand{};
  command_.hold = true;
  have_command_ = false;
  command_stamp_ = 0;
  active_ = command_;
  timed_out_ = true;
  p_ref_ = position;
  yaw_ref_ = wrap_angle(yaw);
  vel_integral_.setZero();
  v_ref_.setZero();
  holding_ = false;
  yaw_authority_ = 1;
  rotor_saturated_ = false;
}

// Clamps a command to the configured limits.
VelocityCommand QuadrotorController::limited(VelocityCommand c) const {
  const double h = std::hypot(c.forward, c.lateral);
  if (h > control_.max_speed) {
    c.forward *= control_.max_speed / h;
    c.lateral *= control_.max_speed / h;
  }
  c.vertical = std::clamp(c.vertical, -control_.max_speed, control_.max_speed);
  c.yaw_rate = std::clamp(c.yaw_rate, -control_.max_yaw_rate, control_.max_yaw_rate);
  if (!std::isfinite(c.forward) || !std::isfinite(c.lateral) || !std::isfinite(c.vertical) ||
      !std::isfinite(c.yaw_rate))
    c = VelocityCommand{0, 0, 0, 0, true};
  return c;
}

void QuadrotorController::set_command(const VelocityCommand& command, double time) {
  command_ = limited(command);
  have_command_ = true;
  command_stamp_ = time;
}

void QuadrotorController::update_command(double time) {
  timed_out_ = !have_command_ || time - command_stamp_ > control_.command_timeout + 1e-9;
  if (timed_out_) {
    active_ = VelocityCommand{};
    active_.hold = true;
  } else {
    active_ = command_;
  }
}

bool QuadrotorController::climb_commanded() const { return !active_.hold && active_.vertical > 0; }

void QuadrotorController::take_off(const State& state) {
  p_ref_ = state.position;
  yaw_ref_ = state.yaw();
  vel_integral_.setZero();
  v_ref_.setZero();
  holding_ = false;
}

const std::array<double, 4>& QuadrotorController::idle(const State& state, bool landed) {
  rotor_command_.fill(0.0);
  if (landed) {
    p_ref_ = state.position;
    yaw_ref_ = state.yaw();
  }
  vel_integral_.setZero();
  v_ref_.setZero();
  holding_ = false;
  return rotor_command_;
}

// Position/velocity/attitude/rate cascade -> rotor speed commands.
const std::array<double, 4>& QuadrotorController::fly(const State& state) {
  const Eigen::Vector3d& p = state.position;
  const Eigen::Matrix3d R = state.orientation.toRotationMatrix();
  const double yaw = state.yaw();
  const double dt = dt_;

  if (active_.hold && !holding_) {
    // Hover holds where it began.
    p_ref_ = p;
    yaw_ref_ = yaw;
  }
  holding_ = active_.hold;

  // Target velocity in the world from the body-level command, along the held heading.
  const double c = std::cos(yaw_ref_), s = std::sin(yaw_ref_);
  Eigen::Vector3d v_target = Eigen::Vector3d::Zero();
  double yaw_rate = 0;
  if (!active_.hold) {
    v_target = Eigen::Vector3d(active_.forward * c - active_.lateral * s, active_.forward * s + active_.lateral * c,
                               active_.vertical);
    yaw_rate = active_.yaw_rate;
  } else {
    v_ref_.setZero();
  }
  // Geofence: the target slows down so the setpoint stops at the fence and never leaves it.
  const double resting_height = model_.body_half_extents.z();
  Eigen::Vector3d fence_lo = control_.fence_min.array() + control_.fence_margin;
  // A floor at the ground: the ground stops the drone, so the setpoint may sink 0.1 m into
  // it and the drone touches down (at ~sqrt(2 * 1.0 * 0.1) = 0.45 m/s) and lands.
  if (control_.fence_min.z() <= resting_height) fence_lo.z() = resting_height - 0.1;
  const Eigen::Vector3d fence_hi = control_.fence_max.array() - control_.fence_margin;
  const double brake = params_.fence_brake;
  for (int k = 0; k < 3; ++k) {
    if (v_target[k] > 0) {
      const double room = std::max(0.0, fence_hi[k] - p_ref_[k]);
      v_target[k] = std::min(v_target[k], std::sqrt(2 * brake * room));
    } else if (v_target[k] < 0) {
      const double room = std::max(0.0, p_ref_[k] - fence_lo[k]);
      v_target[k] = std::max(v_target[k], -std::sqrt(2 * brake * room));
    }
  }
  // Reference model: the setpoint velocity follows the target through a first-order
  // filter with a bounded acceleration, whose acceleration is fed forward. A step in the
  // command would otherwise leave the drone (its tilt takes ~0.1 s) behind its setpoint
  // and overshoot; the filter's smooth end avoids the overshoot a plain slew has.
  const Eigen::Vector3d v_prev = v_ref_;
  const Eigen::Vector3d max_dv = params_.ref_accel * dt;
  v_ref_ += ((v_target - v_ref_) * (dt / params_.ref_time_constant)).cwiseMax(-max_dv).cwiseMin(max_dv);
  // Near a fence the braking profile bounds the setpoint velocity itself (the filter alone
  // would reach the fence still moving and stop dead there).
  for (int k = 0; k < 3; ++k) {
    if (v_ref_[k] > 0) v_ref_[k] = std::min(v_ref_[k], std::sqrt(2 * brake * std::max(0.0, fence_hi[k] - p_ref_[k])));
    if (v_ref_[k] < 0) v_ref_[k] = std::max(v_ref_[k], -std::sqrt(2 * brake * std::max(0.0, p_ref_[k] - fence_lo[k])));
  }
  p_ref_ += v_ref_ * dt;
  for (int k = 0; k < 3; ++k) {
    if (p_ref_[k] >= fence_hi[k]) {
      p_ref_[k] = fence_hi[k];
      v_ref_[k] = std::min(v_ref_[k], 0.0);
    }
    if (p_ref_[k] <= fence_lo[k]) {
      p_ref_[k] = fence_lo[k];
      v_ref_[k] = std::max(v_ref_[k], 0.0);
    }
  }
  const Eigen::Vector3d a_ff = (v_ref_ - v_prev) / dt;
  const Eigen::Vector3d lead = p_ref_ - p;
  if (lead.norm() > params_.leash) p_ref_ = p + lead * (params_.leash / lead.norm());
  yaw_ref_ = wrap_angle(yaw_ref_ + yaw_rate * dt);
  const Eigen::Vector3d& v_ff = v_ref_;
  // What is being flown, after the fence, in the command's own terms.
  active_.forward = v_ff.x() * c + v_ff.y() * s;
  active_.lateral = -v_ff.x() * s + v_ff.y() * c;
  active_.vertical = v_ff.z();
  active_.yaw_rate = yaw_rate;

  // Velocity loop (PI) around the position-corrected velocity setpoint.
  const Eigen::Vector3d v_des = v_ff + params_.pos_p.cwiseProduct(p_ref_ - p);
  const Eigen::Vector3d v_err = v_des - state.velocity;
  vel_integral_ = (vel_integral_ + v_err * dt).cwiseMax(-params_.integral_max).cwiseMin(params_.integral_max);
  Eigen::Vector3d a_des = params_.vel_p.cwiseProduct(v_err) + params_.vel_i.cwiseProduct(vel_integral_) + a_ff +
                          (model_.linear_drag / model_.mass) * v_des;
  a_des.z() = std::clamp(a_des.z(), -0.7 * kGravity, 1.0 * kGravity);
  // Tilt limit: the horizontal acceleration a thrust tilted by max_tilt can give.
  const double a_xy_max = (kGravity + a_des.z()) * std::tan(control_.max_tilt);
  const double a_xy = std::hypot(a_des.x(), a_des.y());
  if (a_xy > a_xy_max) {
    a_des.x() *= a_xy_max / a_xy;
    a_des.y() *= a_xy_max / a_xy;
  }
  const Eigen::Vector3d f_des = model_.mass * (a_des + Eigen::Vector3d(0, 0, kGravity));

  // Attitude: body z along the force, body x towards the heading.
  const Eigen::Vector3d z_des = f_des.normalized();
  const Eigen::Vector3d x_heading(std::cos(yaw_ref_), std::sin(yaw_ref_), 0);
  const Eigen::Vector3d y_des = z_des.cross(x_heading).normalized();
  Eigen::Matrix3d R_des;
  R_des.col(0) = y_des.cross(z_des);
  R_des.col(1) = y_des;
  R_des.col(2) = z_des;
  const double thrust = std::max(0.0, f_des.dot(R.col(2)));
  const Eigen::Vector3d e_R = 0.5 * vee(R_des.transpose() * R - R.transpose() * R_des);
  const Eigen::Vector3d omega_des =
      -params_.att_p.cwiseProduct(e_R) + R.transpose() * Eigen::Vector3d(0, 0, yaw_rate);
  // Body-rate loop (P) with the gyroscopic term.
  const Eigen::Vector3d& w = state.angular_velocity;
  const Eigen::Matrix3d& inertia = model_.inertia;
  const Eigen::Vector3d torque = inertia * params_.rate_p.cwiseProduct(omega_des - w) + w.cross(inertia * w);
  const Mixed mixed = mix(mixer_inverse_, model_.max_rotor_speed, thrust, torque);
  rotor_command_ = mixed.rotor_speeds;
  yaw_authority_ = mixed.yaw_authority;
  rotor_saturated_ = mixed.saturated;
  return rotor_command_;
}

}  // namespace bla::sim
