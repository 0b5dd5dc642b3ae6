// The quadrotor's controller on its own, with no physics: states are made up (or follow the
// setpoint exactly) and the rotor speed commands are checked for hover, the direction of
// each loop's answer (tilt, climb, yaw spin), the command rules (limits, timeout, hold), the
// geofence, the integral clamp and the mixer's saturation.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>

#include "bla_drone/common/paths.h"
#include "bla_drone/sim/controller.h"
#include "bla_drone/sim/model.h"

using namespace bla::sim;

namespace {

constexpr double kG = 9.81;
constexpr double kDt = 1.0 / 240;  // s, the simulator's default tick

const QuadrotorModel& default_model() {
  static const QuadrotorModel m = load_quadrotor_urdf(bla::common::default_urdf_path());
  return m;
}

// At rest, level, heading along +x.
State at_rest(const Eigen::Vector3d& position, double time = 0) {
  State s;
  s.position = position;
  s.time = time;
  return s;
}

// A controller holding `position` with the rotors at hover speed, as after a reset in the air.
QuadrotorController hovering_at(const Eigen::Vector3d& position, ControlConfig control = {},
                                ControllerParams params = {}) {
  QuadrotorController c(default_model(), control, params, kDt);
  c.reset(position, 0, default_model().hover_rotor_speed());
  return c;
}

// One tick of a flying drone at `state`.
std::array<double, 4> tick(QuadrotorController& c, const State& state) {
  c.update_command(state.time);
  return c.fly(state);
}

// [thrust N, torque x, y, z N m] of rotor speeds.
Eigen::Vector4d wrench_of(const QuadrotorController& c, const std::array<double, 4>& w) {
  return c.mixer() * Eigen::Vector4d(w[0] * w[0], w[1] * w[1], w[2] * w[2], w[3] * w[3]);
}

// Flies `ticks` ticks with the drone exactly on the setpoint (perfect tracking), re-sending
// `command` every tick; returns the largest setpoint coordinate seen on each axis.
Eigen::Vector3d fly_on_setpoint(QuadrotorController& c, State& s, const VelocityCommand& command, int ticks) {
  Eigen::Vector3d most = Eigen::Vector3d::Constant(-std::numeric_limits<double>::infinity());
  for (int i = 0; i < ticks; ++i) {
    c.set_command(command, s.time);
    tick(c, s);
    most = most.cwiseMax(c.position_setpoint());
    s.position = c.position_setpoint();
    s.velocity = c.velocity_setpoint();
    s.time += kDt;
  }
  return most;
}

}  // namespace

// Rotors 0..3: front left (CCW), rear left (CW), rear right (CCW), front right (CW).
TEST(QuadrotorController, TheModelsRotorLayout) {
  const QuadrotorModel& m = default_model();
  EXPECT_GT(m.rotors[0].position.x(), 0);
  EXPECT_GT(m.rotors[0].position.y(), 0);
  EXPECT_LT(m.rotors[1].position.x(), 0);
  EXPECT_GT(m.rotors[1].position.y(), 0);
  EXPECT_LT(m.rotors[2].position.x(), 0);
  EXPECT_LT(m.rotors[2].position.y(), 0);
  EXPECT_GT(m.rotors[3].position.x(), 0);
  EXPECT_LT(m.rotors[3].position.y(), 0);
  EXPECT_EQ(m.rotors[0].spin, 1);
  EXPECT_EQ(m.rotors[1].spin, -1);
  EXPECT_EQ(m.rotors[2].spin, 1);
  EXPECT_EQ(m.rotors[3].spin, -1);
  EXPECT_NEAR(m.center_of_mass.head<2>().norm(), 0.0, 1e-12);  // so hover is four equal speeds
}

TEST(QuadrotorController, HoverStateGivesHoverSpeeds) {
  QuadrotorController c = hovering_at({0, 0, 2});
  EXPECT_TRUE(c.command_timed_out());  // no command yet: hover
  const std::array<double, 4> w = tick(c, at_rest({0, 0, 2}));
  const double hover = default_model().hover_rotor_speed();
  for (double wi : w) EXPECT_NEAR(wi, hover, 1e-9 * hover);
  const Eigen::Vector4d f = wrench_of(c, w);
  EXPECT_NEAR(f[0], default_model().mass * kG, 1e-9);
  EXPECT_NEAR(f.tail<3>().norm(), 0.0, 1e-12);
  EXPECT_TRUE(c.active_command().hold);
  EXPECT_EQ(c.position_setpoint(), Eigen::Vector3d(0, 0, 2));
  EXPECT_DOUBLE_EQ(c.yaw_authority(), 1.0);
  EXPECT_FALSE(c.rotor_saturated());
}

TEST(QuadrotorController, ForwardCommandPitchesTheNoseDown) {
  QuadrotorController c = hovering_at({0, 0, 2});
  VelocityCommand forward;
  forward.forward = 1.0;
  c.set_command(forward, 0);
  const std::array<double, 4> w = tick(c, at_rest({0, 0, 2}));
  // Leaning towards +x needs a +y (nose-down) torque: the rear rotors speed up.
  EXPECT_GT(w[1] - w[0], 5.0);
  EXPECT_GT(w[2] - w[3], 5.0);
  EXPECT_NEAR(w[1], w[2], 1e-6 * w[1]);  // no roll
  const Eigen::Vector4d f = wrench_of(c, w);
  EXPECT_GT(f[2], 0.0);
  EXPECT_NEAR(f[1], 0.0, 1e-9);
  // The setpoint started moving along the heading at the reference model's acceleration.
  EXPECT_NEAR(c.velocity_setpoint().x(), ControllerParams{}.ref_accel.x() * kDt, 1e-12);
  EXPECT_GT(c.active_command().forward, 0.0);
  EXPECT_FALSE(c.active_command().hold);

  // Backward: the front rotors speed up instead.
  QuadrotorController b = hovering_at({0, 0, 2});
  VelocityCommand backward;
  backward.forward = -1.0;
  b.set_command(backward, 0);
  const std::array<double, 4> wb = tick(b, at_rest({0, 0, 2}));
  EXPECT_GT(wb[0] - wb[1], 5.0);
  EXPECT_GT(wb[3] - wb[2], 5.0);
}

TEST(QuadrotorController, ForwardFollowsTheHeldHeading) {
  // Facing +y, forward is +y in the world: still a nose-down pitch in the body, no roll (a
  // lean towards world +x would be a roll to the right).
  const double yaw = std::acos(-1.0) / 2;
  QuadrotorController c(default_model(), ControlConfig{}, ControllerParams{}, kDt);
  c.reset({0, 0, 2}, yaw, default_model().hover_rotor_speed());
  State s = at_rest({0, 0, 2});
  s.orientation = Eigen::Quaterniond(Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()));
  VelocityCommand forward;
  forward.forward = 1.0;
  c.set_command(forward, 0);
  const std::array<double, 4> w = tick(c, s);
  EXPECT_NEAR(c.velocity_setpoint().x(), 0.0, 1e-15);
  EXPECT_GT(c.velocity_setpoint().y(), 0.0);
  EXPECT_GT(w[1] - w[0], 5.0);
  EXPECT_GT(w[2] - w[3], 5.0);
  EXPECT_NEAR(w[1], w[2], 1e-6 * w[1]);
}

TEST(QuadrotorController, ClimbCommandRaisesAllFour) {
  QuadrotorController c = hovering_at({0, 0, 2});
  VelocityCommand climb;
  climb.vertical = 0.5;
  c.set_command(climb, 0);
  const std::array<double, 4> w = tick(c, at_rest({0, 0, 2}));
  const double hover = default_model().hover_rotor_speed();
  for (double wi : w) EXPECT_GT(wi, hover + 1.0);
  EXPECT_GT(wrench_of(c, w)[0], default_model().mass * kG * 1.01);
  EXPECT_TRUE(c.climb_commanded());  // a landed drone would take off on it

  QuadrotorController d = hovering_at({0, 0, 2});
  VelocityCommand descend;
  descend.vertical = -0.5;
  d.set_command(descend, 0);
  for (double wi : tick(d, at_rest({0, 0, 2}))) EXPECT_LT(wi, hover - 1.0);
  EXPECT_FALSE(d.climb_commanded());
}

TEST(QuadrotorController, YawRateCommandSpeedsUpTheRotorsSpinningTheOtherWay) {
  // A counter-clockwise (left) yaw comes from the reaction torque of the clockwise rotors.
  QuadrotorController c = hovering_at({0, 0, 2});
  VelocityCommand left;
  left.yaw_rate = 0.6;
  c.set_command(left, 0);
  std::array<double, 4> w = tick(c, at_rest({0, 0, 2}));
  EXPECT_GT(w[1] - w[0], 1.0);  // CW rear left over CCW front left
  EXPECT_GT(w[3] - w[2], 1.0);  // CW front right over CCW rear right
  EXPECT_NEAR(w[1], w[3], 1e-6 * w[1]);
  EXPECT_GT(wrench_of(c, w)[3], 0.0);
  EXPECT_NEAR(c.yaw_setpoint(), 0.6 * kDt, 1e-15);
  EXPECT_NEAR(wrench_of(c, w)[0], default_model().mass * kG, 1e-6);  // yaw leaves the thrust alone

  QuadrotorController r = hovering_at({0, 0, 2});
  VelocityCommand right;
  right.yaw_rate = -0.6;
  r.set_command(right, 0);
  w = tick(r, at_rest({0, 0, 2}));
  EXPECT_GT(w[0] - w[1], 1.0);
  EXPECT_GT(w[2] - w[3], 1.0);
  EXPECT_LT(wrench_of(r, w)[3], 0.0);
}

TEST(QuadrotorController, CommandsAreClampedToTheLimits) {
  ControlConfig control;
  QuadrotorController c = hovering_at({0, 0, 2}, control);
  VelocityCommand fast{6.0, 8.0, -9.0, 5.0, false};
  c.set_command(fast, 0);
  c.update_command(0);
  EXPECT_NEAR(c.active_command().forward, control.max_speed * 0.6, 1e-12);
  EXPECT_NEAR(c.active_command().lateral, control.max_speed * 0.8, 1e-12);
  EXPECT_DOUBLE_EQ(c.active_command().vertical, -control.max_speed);
  EXPECT_DOUBLE_EQ(c.active_command().yaw_rate, control.max_yaw_rate);
  // A non-finite command is hover.
  c.set_command(VelocityCommand{std::nan(""), 0, 0, 0, false}, 0.1);
  c.update_command(0.1);
  EXPECT_TRUE(c.active_command().hold);
  EXPECT_FALSE(c.command_timed_out());
}

TEST(QuadrotorController, CommandTimeoutHoldsWhereTheDroneIs) {
  ControlConfig control;
  QuadrotorController c = hovering_at({0, 0, 2}, control);
  VelocityCommand forward;
  forward.forward = 1.0;
  c.set_command(forward, 0);
  State s = at_rest({0, 0, 2});
  tick(c, s);
  EXPECT_FALSE(c.command_timed_out());
  EXPECT_FALSE(c.active_command().hold);

  // Still within the timeout at exactly command_timeout after the command.
  s.time = control.command_timeout;
  s.position = {0.3, 0.01, 2.0};
  tick(c, s);
  EXPECT_FALSE(c.command_timed_out());
  EXPECT_GT(c.position_setpoint().x(), 0.0);

  // Past it: hover, held where the drone is when the hover begins.
  s.time = control.command_timeout + 0.01;
  s.position = {0.4, 0.02, 2.05};
  s.orientation = Eigen::Quaterniond(Eigen::AngleAxisd(0.2, Eigen::Vector3d::UnitZ()));
  tick(c, s);
  EXPECT_TRUE(c.command_timed_out());
  EXPECT_TRUE(c.active_command().hold);
  EXPECT_EQ(c.position_setpoint(), s.position);
  EXPECT_NEAR(c.yaw_setpoint(), 0.2, 1e-12);
  EXPECT_EQ(c.velocity_setpoint(), Eigen::Vector3d::Zero());

  // The hold stays where it began while the drone drifts.
  const Eigen::Vector3d held = c.position_setpoint();
  s.time += kDt;
  s.position = {0.45, 0.0, 2.0};
  tick(c, s);
  EXPECT_EQ(c.position_setpoint(), held);

  // A new command ends the timeout.
  c.set_command(forward, s.time);
  tick(c, s);
  EXPECT_FALSE(c.command_timed_out());
}

TEST(QuadrotorController, GeofenceStopsTheSetpointInsideTheFence) {
  ControlConfig control;
  control.fence_max.x() = 1.0;
  QuadrotorController c = hovering_at({0, 0, 2}, control);
  State s = at_rest({0, 0, 2});
  VelocityCommand forward;
  forward.forward = 3.0;
  const Eigen::Vector3d most = fly_on_setpoint(c, s, forward, 4 * 240);
  const double edge = control.fence_max.x() - control.fence_margin;
  EXPECT_LE(most.x(), edge);
  EXPECT_NEAR(c.position_setpoint().x(), edge, 1e-3);
  EXPECT_NEAR(c.active_command().forward, 0.0, 1e-3);  // what is flown: nothing further
  EXPECT_NEAR(c.position_setpoint().y(), 0.0, 1e-12);

  // Down to the altitude floor, never below it.
  VelocityCommand down;
  down.vertical = -3.0;
  double lowest = 10;
  for (int i = 0; i < 4 * 240; ++i) {
    fly_on_setpoint(c, s, down, 1);
    lowest = std::min(lowest, c.position_setpoint().z());
  }
  const double floor = control.fence_min.z() + control.fence_margin;
  EXPECT_GE(lowest, floor);
  EXPECT_NEAR(c.position_setpoint().z(), floor, 1e-3);
}

TEST(QuadrotorController, ASetpointOutsideTheFenceIsPulledOntoIt) {
  ControlConfig control;
  control.fence_max.x() = 1.0;
  QuadrotorController c = hovering_at({1.2, 0, 2}, control);
  VelocityCommand forward;
  forward.forward = 1.0;
  c.set_command(forward, 0);
  tick(c, at_rest({1.2, 0, 2}));
  EXPECT_DOUBLE_EQ(c.position_setpoint().x(), control.fence_max.x() - control.fence_margin);
  EXPECT_LE(c.velocity_setpoint().x(), 0.0);
}

TEST(QuadrotorController, AFloorAtTheGroundLetsTheSetpointSinkToTouchDown) {
  ControlConfig control;
  control.fence_min.z() = 0.0;
  QuadrotorController c = hovering_at({0, 0, 1}, control);
  State s = at_rest({0, 0, 1});
  VelocityCommand down;
  down.vertical = -0.5;
  for (int i = 0; i < 6 * 240; ++i) fly_on_setpoint(c, s, down, 1);
  // 0.1 m below the resting height, so the drone touches down and lands.
  EXPECT_NEAR(c.position_setpoint().z(), default_model().body_half_extents.z() - 0.1, 1e-9);
}

TEST(QuadrotorController, TheLeashKeepsTheSetpointNearTheDrone) {
  QuadrotorController c = hovering_at({0, 0, 2});
  VelocityCommand forward;
  forward.forward = 3.0;
  State s = at_rest({0, 0, 2});
  for (int i = 0; i < 5 * 240; ++i) {  // the drone never moves
    c.set_command(forward, s.time);
    tick(c, s);
    s.time += kDt;
  }
  EXPECT_NEAR((c.position_setpoint() - s.position).norm(), ControllerParams{}.leash, 1e-9);
}

TEST(QuadrotorController, TheVelocityIntegralIsClamped) {
  for (const double limit : {2.0, 0.5}) {
    SCOPED_TRACE(limit);
    ControllerParams params;
    params.integral_max = limit;
    QuadrotorController c = hovering_at({0, 0, 2}, ControlConfig{}, params);
    State s = at_rest({0, 0, 2});
    s.velocity = {10, -10, 10};  // a velocity error that never goes away
    for (int i = 0; i < 240; ++i) {
      tick(c, s);
      s.time += kDt;
    }
    EXPECT_EQ(c.velocity_integral(), Eigen::Vector3d(-limit, limit, -limit));
  }
  // Below the clamp it is the sum of the error times dt.
  QuadrotorController c = hovering_at({0, 0, 2});
  State s = at_rest({0, 0, 2});
  s.velocity = {0.1, 0, 0};
  for (int i = 0; i < 24; ++i) tick(c, s);
  EXPECT_NEAR(c.velocity_integral().x(), -0.1 * 24 * kDt, 1e-12);
}

TEST(QuadrotorController, SaturatedRotorsStayWithinTheirSpeedRange) {
  // A hard roll-rate error: the left rotors go to full speed, the right ones stop.
  QuadrotorController c = hovering_at({0, 0, 2});
  State s = at_rest({0, 0, 2});
  s.angular_velocity = {-40, 0, 0};
  const std::array<double, 4> w = tick(c, s);
  const double max = default_model().max_rotor_speed;
  EXPECT_DOUBLE_EQ(w[0], max);
  EXPECT_DOUBLE_EQ(w[1], max);
  EXPECT_DOUBLE_EQ(w[2], 0.0);
  EXPECT_DOUBLE_EQ(w[3], 0.0);
  EXPECT_TRUE(c.rotor_saturated());
}

TEST(QuadrotorController, YawGivesWayFirstWhenRotorsWouldSaturate) {
  // A hard yaw-rate error asks for more differential than the rotors have: the yaw share
  // shrinks until one rotor is exactly at full speed or stopped, and the thrust is kept.
  QuadrotorController c = hovering_at({0, 0, 2});
  State s = at_rest({0, 0, 2});
  s.angular_velocity = {0, 0, -30};
  const std::array<double, 4> w = tick(c, s);
  const double max = default_model().max_rotor_speed;
  EXPECT_GT(c.yaw_authority(), 0.0);
  EXPECT_LT(c.yaw_authority(), 0.5);
  const double hi = *std::max_element(w.begin(), w.end()), lo = *std::min_element(w.begin(), w.end());
  EXPECT_LE(hi, max);
  EXPECT_GE(lo, 0.0);
  EXPECT_TRUE(std::abs(hi - max) < 1e-6 * max || lo < 1e-6 * max) << hi << " " << lo;
  const Eigen::Vector4d f = wrench_of(c, w);
  EXPECT_NEAR(f[0], default_model().mass * kG, 1e-6);
  EXPECT_GT(f[3], 0.0);  // still the right way: against the clockwise spin
  EXPECT_GT(w[1], w[0]);
}

TEST(QuadrotorController, IdleStopsTheRotorsAndTakeOffStartsAtTheDrone) {
  QuadrotorController c = hovering_at({0, 0, 2});
  VelocityCommand climb;
  climb.vertical = 0.5;
  c.set_command(climb, 0);
  State s = at_rest({1, 2, 0.05});
  c.update_command(0);
  for (double wi : c.idle(s, true)) EXPECT_EQ(wi, 0.0);
  EXPECT_EQ(c.position_setpoint(), s.position);  // a landed drone's setpoint sits on it
  EXPECT_EQ(c.velocity_integral(), Eigen::Vector3d::Zero());
  c.idle(at_rest({5, 5, 0.05}), false);  // crashed: the setpoint is left where it was
  EXPECT_EQ(c.position_setpoint(), s.position);
  ASSERT_TRUE(c.climb_commanded());
  c.take_off(s);
  const std::array<double, 4> w = c.fly(s);
  EXPECT_NEAR(c.position_setpoint().x(), 1.0, 1e-12);
  for (double wi : w) EXPECT_GT(wi, default_model().hover_rotor_speed());
}

TEST(QuadrotorController, BadConfigurationsAreRejected) {
  ControlConfig tilt;
  tilt.max_tilt = 1.5;
  EXPECT_THROW(QuadrotorController(default_model(), tilt, ControllerParams{}, kDt), SimError);
  ControlConfig fence;
  fence.fence_min.x() = 5;
  fence.fence_max.x() = 5.05;
  EXPECT_THROW(QuadrotorController(default_model(), fence, ControllerParams{}, kDt), SimError);
  EXPECT_THROW(QuadrotorController(default_model(), ControlConfig{}, ControllerParams{}, 0.0), SimError);
  QuadrotorModel massless = default_model();
  massless.mass = 0;
  try {
    QuadrotorController(massless, ControlConfig{}, ControllerParams{}, kDt);
    FAIL();
  } catch (const SimError& e) {
    EXPECT_NE(std::string(e.what()).find("lacks mass"), std::string::npos) << e.what();
  }
  QuadrotorModel coplanar = default_model();
  for (Rotor& r : coplanar.rotors) r.position.y() = 0;  // no roll authority
  EXPECT_THROW(QuadrotorController(coplanar, ControlConfig{}, ControllerParams{}, kDt), SimError);
}
