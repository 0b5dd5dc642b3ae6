// One validation scenario in the Bullet quadrotor (sim/validation.h): an action flown and
// judged against the motion expected of it passes, the same flight judged against another
// motion fails, and the thresholds and the flight status decide.
#include <gtest/gtest.h>

#include <cmath>

#include "bla_drone/common/paths.h"
#include "bla_drone/sim/quadrotor.h"
#include "bla_drone/sim/validation.h"

using namespace bla::sim;

namespace {

const QuadrotorModel& default_model() {
  static const QuadrotorModel m = load_quadrotor_urdf(bla::common::default_urdf_path());
  return m;
}

Scenario scenario_of(std::array<std::uint8_t, 3> tokens, ExpectedMotion expected) {
  Scenario s;
  s.tokens = tokens;
  s.expected = expected;
  return s;
}

constexpr std::array<std::uint8_t, 3> kForward{2, 1, 1}, kTurnLeft{1, 2, 1}, kDescend{1, 1, 0}, kHover{1, 1, 1};

}  // namespace

TEST(Validation, ForwardFlownAsForwardPasses) {
  QuadrotorSim sim(default_model());
  const ScenarioResult r = fly_scenario(sim, scenario_of(kForward, ExpectedMotion::Forward));
  EXPECT_TRUE(r.pass);
  EXPECT_GT(r.commanded, 2.0);  // ~1 m/s for 3 s, less the start
  EXPECT_LT(r.commanded, 3.0);
  EXPECT_LT(r.off_m, 0.05);
  EXPECT_LT(r.off_rad, 0.02);
  EXPECT_EQ(r.status, FlightStatus::Flying);
  // Reset each time: the same scenario gives the same bits.
  const ScenarioResult again = fly_scenario(sim, scenario_of(kForward, ExpectedMotion::Forward));
  EXPECT_EQ(r.commanded, again.commanded);
  EXPECT_EQ(r.off_m, again.off_m);
}

TEST(Validation, ForwardJudgedAsAnotherMotionFails) {
  QuadrotorSim sim(default_model());
  const ScenarioResult back = fly_scenario(sim, scenario_of(kForward, ExpectedMotion::Backward));
  EXPECT_FALSE(back.pass);
  EXPECT_LT(back.commanded, -2.0);  // it moved, the wrong way
  const ScenarioResult up = fly_scenario(sim, scenario_of(kForward, ExpectedMotion::Ascend));
  EXPECT_FALSE(up.pass);
  EXPECT_GT(up.off_m, 2.0);  // horizontal motion is off-axis for a climb
  const ScenarioResult still = fly_scenario(sim, scenario_of(kForward, ExpectedMotion::Hover));
  EXPECT_FALSE(still.pass);
  EXPECT_GT(still.commanded, 2.0);  // the drift
}

TEST(Validation, TurnAndHoverAreJudgedByYawAndDrift) {
  QuadrotorSim sim(default_model());
  const ScenarioResult turn = fly_scenario(sim, scenario_of(kTurnLeft, ExpectedMotion::TurnLeft));
  EXPECT_TRUE(turn.pass);
  EXPECT_NEAR(turn.commanded, 0.6 * 3.0, 0.3);  // rad: 0.6 rad/s for 3 s
  const ScenarioResult right = fly_scenario(sim, scenario_of(kTurnLeft, ExpectedMotion::TurnRight));
  EXPECT_FALSE(right.pass);
  EXPECT_NEAR(right.commanded, -turn.commanded, 1e-12);
  const ScenarioResult hover = fly_scenario(sim, scenario_of(kHover, ExpectedMotion::Hover));
  EXPECT_TRUE(hover.pass);
  EXPECT_LT(hover.commanded, 0.01);
  // A turn is not a hover: its yaw drift is far over the hover tolerance.
  const ScenarioResult turning = fly_scenario(sim, scenario_of(kTurnLeft, ExpectedMotion::Hover));
  EXPECT_FALSE(turning.pass);
  EXPECT_GT(turning.off_rad, 1.0);
}

TEST(Validation, ThresholdsDecide) {
  QuadrotorSim sim(default_model());
  ScenarioThresholds far;
  far.min_move = 5.0;  // more than 3 s at 1 m/s can give
  EXPECT_FALSE(fly_scenario(sim, scenario_of(kForward, ExpectedMotion::Forward), far).pass);
  ScenarioThresholds tight;
  tight.off_axis = 1e-6;
  EXPECT_FALSE(fly_scenario(sim, scenario_of(kForward, ExpectedMotion::Forward), tight).pass);
}

TEST(Validation, ForwardIsMeasuredAlongTheStartHeading) {
  QuadrotorSim sim(default_model());
  Scenario s = scenario_of(kForward, ExpectedMotion::Forward);
  s.start = {3, -2, 4};
  s.start_yaw = std::acos(-1.0) / 2;  // facing +y
  const ScenarioResult r = fly_scenario(sim, s);
  EXPECT_TRUE(r.pass);
  EXPECT_GT(sim.state().position.y() - s.start.y(), 2.0);
  EXPECT_NEAR(sim.state().position.x(), s.start.x(), 0.05);
}

TEST(Validation, APassNeedsTheDroneStillFlying) {
  // With no altitude floor a descent from 1 m lands within the 3 s: it moved down far enough,
  // but a landed drone does not pass.
  ControlConfig control;
  control.fence_min.z() = 0.0;
  QuadrotorSim sim(default_model(), WorldConfig{}, control);
  Scenario s = scenario_of(kDescend, ExpectedMotion::Descend);
  s.start = {0, 0, 1};
  const ScenarioResult r = fly_scenario(sim, s);
  EXPECT_EQ(r.status, FlightStatus::Landed);
  EXPECT_GT(r.commanded, 0.5);
  EXPECT_FALSE(r.pass);
}
