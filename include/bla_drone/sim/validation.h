// One validation scenario of the simulated quadrotor, flown and judged: a fresh reset to the
// start, a settle in hover, then the action re-sent as a command stream while the motion is
// measured. It passes when the commanded axis moved the expected way by at least a threshold,
// the other axes stayed within a tolerance over the whole flight (the worst deviation), hover
// stayed put, and the drone is still flying. `bla validate-sim` runs it for every action of
// every mapping.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>

#include "bla_drone/sim/quadrotor.h"

namespace bla::sim {

// What the action should do: the seven named actions of bla/actions.h, by their motion (this
// library does not depend on that one).
enum class ExpectedMotion { Forward, Backward, TurnLeft, TurnRight, Ascend, Descend, Hover };

struct ScenarioThresholds {
  double min_move = 0.5;     // m along the commanded axis (forward/backward/ascend/descend)
  double min_turn = 0.5;     // rad of yaw (turns)
  double off_axis = 0.15;    // m on the other axes
  double off_yaw = 0.1;      // rad of yaw when not turning
  double hover_move = 0.1;   // m, hover
  double hover_yaw = 0.05;   // rad, hover
};

struct Scenario {
  std::array<std::uint8_t, 3> tokens{1, 1, 1};  // the action flown [horizontal, yaw, vertical]
  ExpectedMotion expected = ExpectedMotion::Hover;
  Eigen::Vector3d start{0, 0, 2};  // m, where the reset puts the drone
  double start_yaw = 0;            // rad
  double settle = 0.5;             // s of hover after the reset, before the command
  double seconds = 3;              // s of flight with the command
  double resend = 0.1;             // s between re-sends of the action (a policy node's stream)
};

struct ScenarioResult {
  double commanded = 0;  // signed displacement on the commanded axis (m or rad); hover: |move|
  double off_m = 0;      // worst off-axis position deviation over the flight, m
  double off_rad = 0;    // worst yaw deviation over the flight (not turning), rad
  bool pass = false;
  FlightStatus status = FlightStatus::Flying;  // at the end of the flight
};

// Resets `sim` (its world and control configuration as given) and flies `scenario`.
ScenarioResult fly_scenario(QuadrotorSim& sim, const Scenario& scenario, const ScenarioThresholds& thresholds = {});

}  // namespace bla::sim
