// Flying one validation scenario and judging the measured motion against the expected one.
#include <algorithm>
#include <cmath>

#include "bla_drone/sim/validation.h"

namespace bla::sim {

namespace {

double wrap(double a) { return std::atan2(std::sin(a), std::cos(a)); }

}  // namespace

ScenarioResult fly_scenario(QuadrotorSim& s, const Scenario& scenario, const ScenarioThresholds& th) {
  using M = ExpectedMotion;
  const M a = scenario.expected;
  s.reset(scenario.start, scenario.start_yaw);
  s.advance(scenario.settle);
  const Eigen::Vector3d p0 = s.state().position;
  const double yaw0 = s.state().yaw();
  const Eigen::Vector3d heading(std::cos(yaw0), std::sin(yaw0), 0), left(-std::sin(yaw0), std::cos(yaw0), 0);
  const auto n = static_cast<long>(std::llround(scenario.seconds / s.dt()));
  const long every = std::max(1L, static_cast<long>(std::llround(scenario.resend / s.dt())));
  double yaw_change = 0, yaw_prev = yaw0;
  ScenarioResult m;
  double hover_move = 0;
  for (long i = 0; i < n; ++i) {
    if (i % every == 0) s.set_action(scenario.tokens);
    s.step();
    const double y = s.state().yaw();
    yaw_change += wrap(y - yaw_prev);
    yaw_prev = y;
    const Eigen::Vector3d d = s.state().position - p0;
    switch (a) {
      case M::Forward:
      case M::Backward:
        m.off_m = std::max({m.off_m, std::abs(d.dot(left)), std::abs(d.z())});
        m.off_rad = std::max(m.off_rad, std::abs(yaw_change));
        break;
      case M::TurnLeft:
      case M::TurnRight:
        m.off_m = std::max(m.off_m, d.norm());
        break;
      case M::Ascend:
      case M::Descend:
        m.off_m = std::max(m.off_m, d.head<2>().norm());
        m.off_rad = std::max(m.off_rad, std::abs(yaw_change));
        break;
      case M::Hover:
        hover_move = std::max(hover_move, d.norm());
        m.off_m = hover_move;
        m.off_rad = std::max(m.off_rad, std::abs(yaw_change));
        break;
    }
  }
  const Eigen::Vector3d d = s.state().position - p0;
  m.status = s.status();
  const bool flying = m.status == FlightStatus::Flying;
  switch (a) {
    case M::Forward:
    case M::Backward:
      m.commanded = (a == M::Forward ? 1 : -1) * d.dot(heading);
      m.pass = m.commanded >= th.min_move && m.off_m <= th.off_axis && m.off_rad <= th.off_yaw;
      break;
    case M::TurnLeft:
    case M::TurnRight:
      m.commanded = (a == M::TurnLeft ? 1 : -1) * yaw_change;
      m.pass = m.commanded >= th.min_turn && m.off_m <= th.off_axis;
      break;
    case M::Ascend:
    case M::Descend:
      m.commanded = (a == M::Ascend ? 1 : -1) * d.z();
      m.pass = m.commanded >= th.min_move && m.off_m <= th.off_axis && m.off_rad <= th.off_yaw;
      break;
    case M::Hover:
      m.commanded = hover_move;
      m.pass = hover_move < th.hover_move && m.off_rad < th.hover_yaw;
      break;
  }
  m.pass = m.pass && flying;
  return m;
}

}  // namespace bla::sim
