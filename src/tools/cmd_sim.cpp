// `bla validate-sim`: flies every action of every one of the 840 mappings (x 4 classes =
// 3,360 scenarios) in the Bullet quadrotor, each from the same settled hover, and checks
// direction and magnitude on the commanded axis and stillness on the others. This replaces
// the reference validation, which checked no direction, no yaw, and never reset the state.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <iomanip>
#include <iostream>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "bla_drone/bla/actions.h"
#include "bla_drone/common/paths.h"
#include "bla_drone/sim/quadrotor.h"
#include "cli.h"

using nlohmann::json;
namespace act = bla::actions;
namespace sim = bla::sim;

namespace {

struct Thresholds {
  double min_move = 0.5;     // m along the commanded axis (forward/backward/ascend/descend)
  double min_turn = 0.5;     // rad of yaw (turns)
  double off_axis = 0.15;    // m on the other axes
  double off_yaw = 0.1;      // rad of yaw when not turning
  double hover_move = 0.1;   // m, hover
  double hover_yaw = 0.05;   // rad, hover
};

struct Measured {
  double commanded = 0;  // signed displacement on the commanded axis (m or rad); hover: |move|
  double off_m = 0;      // worst off-axis position deviation over the flight, m
  double off_rad = 0;    // worst yaw deviation over the flight (not turning), rad
  bool pass = false;
  bla::sim::FlightStatus status = bla::sim::FlightStatus::Flying;
};

double wrap(double a) { return std::atan2(std::sin(a), std::cos(a)); }

// One scenario: fresh reset to the start, settle, then the action re-sent every `resend` s
// (a command stream, as the policy node gives) for `seconds`.
Measured fly(sim::QuadrotorSim& s, act::Action a, double settle, double seconds, double resend,
             const Thresholds& th) {
  s.reset(Eigen::Vector3d(0, 0, 2), 0);
  s.advance(settle);
  const Eigen::Vector3d p0 = s.state().position;
  const double yaw0 = s.state().yaw();
  const Eigen::Vector3d heading(std::cos(yaw0), std::sin(yaw0), 0), left(-std::sin(yaw0), std::cos(yaw0), 0);
  const act::Tokens tokens = act::action_tokens(a);
  const auto n = static_cast<long>(std::llround(seconds / s.dt()));
  const long every = std::max(1L, static_cast<long>(std::llround(resend / s.dt())));
  double yaw_change = 0, yaw_prev = yaw0;
  Measured m;
  double hover_move = 0;
  for (long i = 0; i < n; ++i) {
    if (i % every == 0) s.set_action(tokens);
    s.step();
    const double y = s.state().yaw();
    yaw_change += wrap(y - yaw_prev);
    yaw_prev = y;
    const Eigen::Vector3d d = s.state().position - p0;
    switch (a) {
      case act::Action::Forward:
      case act::Action::Backward:
        m.off_m = std::max({m.off_m, std::abs(d.dot(left)), std::abs(d.z())});
        m.off_rad = std::max(m.off_rad, std::abs(yaw_change));
        break;
      case act::Action::TurnLeft:
      case act::Action::TurnRight:
        m.off_m = std::max(m.off_m, d.norm());
        break;
      case act::Action::Ascend:
      case act::Action::Descend:
        m.off_m = std::max(m.off_m, d.head<2>().norm());
        m.off_rad = std::max(m.off_rad, std::abs(yaw_change));
        break;
      case act::Action::Hover:
        hover_move = std::max(hover_move, d.norm());
        m.off_m = hover_move;
        m.off_rad = std::max(m.off_rad, std::abs(yaw_change));
        break;
    }
  }
  const Eigen::Vector3d d = s.state().position - p0;
  m.status = s.status();
  const bool flying = m.status == sim::FlightStatus::Flying;
  switch (a) {
    case act::Action::Forward:
    case act::Action::Backward:
      m.commanded = (a == act::Action::Forward ? 1 : -1) * d.dot(heading);
      m.pass = m.commanded >= th.min_move && m.off_m <= th.off_axis && m.off_rad <= th.off_yaw;
      break;
    case act::Action::TurnLeft:
    case act::Action::TurnRight:
      m.commanded = (a == act::Action::TurnLeft ? 1 : -1) * yaw_change;
      m.pass = m.commanded >= th.min_turn && m.off_m <= th.off_axis;
      break;
    case act::Action::Ascend:
    case act::Action::Descend:
      m.commanded = (a == act::Action::Ascend ? 1 : -1) * d.z();
      m.pass = m.commanded >= th.min_move && m.off_m <= th.off_axis && m.off_rad <= th.off_yaw;
      break;
    case act::Action::Hover:
      m.commanded = hover_move;
      m.pass = hover_move < th.hover_move && m.off_rad < th.hover_yaw;
      break;
  }
  m.pass = m.pass && flying;
  return m;
}

struct Stats {
  long n = 0, passed = 0;
  double sum = 0, min = std::numeric_limits<double>::infinity(), max = -std::numeric_limits<double>::infinity();
  double off_m_sum = 0, off_m_min = std::numeric_limits<double>::infinity(), off_m_max = 0;
  double off_rad_sum = 0, off_rad_min = std::numeric_limits<double>::infinity(), off_rad_max = 0;
  void add(const Measured& m) {
    ++n;
    passed += m.pass;
    sum += m.commanded;
    min = std::min(min, m.commanded);
    max = std::max(max, m.commanded);
    off_m_sum += m.off_m;
    off_m_min = std::min(off_m_min, m.off_m);
    off_m_max = std::max(off_m_max, m.off_m);
    off_rad_sum += m.off_rad;
    off_rad_min = std::min(off_rad_min, m.off_rad);
    off_rad_max = std::max(off_rad_max, m.off_rad);
  }
  double mean() const { return n ? sum / static_cast<double>(n) : 0; }
};

const char* commanded_unit(act::Action a) {
  return a == act::Action::TurnLeft || a == act::Action::TurnRight ? "rad" : "m";
}

const char* commanded_what(act::Action a) {
  switch (a) {
    case act::Action::Forward: return "along heading";
    case act::Action::Backward: return "against heading";
    case act::Action::TurnLeft: return "yaw left";
    case act::Action::TurnRight: return "yaw right";
    case act::Action::Ascend: return "up";
    case act::Action::Descend: return "down";
    case act::Action::Hover: return "max drift";
  }
  return "";
}

}  // namespace

BLA_COMMAND(run_validate_sim, "validate-sim", "fly all 840 mappings x 4 classes in the Bullet quadrotor and check each") {
  bla::tools::ArgParser args(
      "validate-sim",
      "Flies the action of every class under every mapping (840 x 4 = 3,360 scenarios) headless,\n"
      "each from the same settled hover at (0, 0, 2) m, and checks it: the commanded axis moves the\n"
      "right way by at least the threshold and the other axes stay within the tolerance (the worst\n"
      "deviation over the flight); hover stays put. Exits 1 on any failure, listing them.");
  const Thresholds d;
  args.option("urdf", "FILE", "quadrotor model", bla::common::default_urdf_path())
      .option("seconds", "S", "flight time per scenario after settling", "3")
      .option("settle", "S", "hover time after the reset before the command", "0.5")
      .option("rate", "HZ", "physics rate (240..1000 recommended)", "240")
      .option("resend", "S", "interval at which the action is re-sent (the command stream)", "0.1")
      .option("min-move", "M", "forward/backward/ascend/descend: least displacement", std::to_string(d.min_move))
      .option("min-turn", "RAD", "turns: least yaw change", std::to_string(d.min_turn))
      .option("off-axis", "M", "largest off-axis position deviation", std::to_string(d.off_axis))
      .option("off-yaw", "RAD", "largest yaw deviation when not turning", std::to_string(d.off_yaw))
      .option("hover-move", "M", "hover: largest drift", std::to_string(d.hover_move))
      .option("hover-yaw", "RAD", "hover: largest yaw drift", std::to_string(d.hover_yaw))
      .option("wind", "M/S", "mean wind along +x (0 = calm)", "0")
      .option("gust", "M/S", "gust standard deviation (0 = none)", "0")
      .option("seed", "N", "wind seed", "1")
      .option("json", "FILE", "write the results as JSON");
  if (!args.parse(argc, argv)) return 0;
  Thresholds th;
  th.min_move = args.get_double("min-move");
  th.min_turn = args.get_double("min-turn");
  th.off_axis = args.get_double("off-axis");
  th.off_yaw = args.get_double("off-yaw");
  th.hover_move = args.get_double("hover-move");
  th.hover_yaw = args.get_double("hover-yaw");
  const double seconds = args.get_double("seconds"), settle = args.get_double("settle");
  const double rate = args.get_double("rate"), resend = args.get_double("resend");
  if (!(seconds > 0 && seconds <= 60)) throw bla::tools::UsageError("--seconds must be in (0, 60]");
  if (!(settle >= 0 && settle <= 60)) throw bla::tools::UsageError("--settle must be in [0, 60]");
  if (!(rate >= 50 && rate <= 10000)) throw bla::tools::UsageError("--rate must be in 50..10000 Hz");
  if (!(resend > 0)) throw bla::tools::UsageError("--resend must be > 0");
  for (double v : {th.min_move, th.min_turn, th.off_axis, th.off_yaw, th.hover_move, th.hover_yaw})
    if (!(v > 0)) throw bla::tools::UsageError("thresholds must be > 0");
  const long seed = args.get_int("seed");
  if (seed < 0) throw bla::tools::UsageError("--seed must be >= 0");

  const sim::QuadrotorModel model = sim::load_quadrotor_urdf(args.get("urdf"));
  sim::WorldConfig world;
  world.physics_rate = rate;
  world.wind_mean = args.get_double("wind");
  world.wind_gust = args.get_double("gust");
  world.seed = static_cast<std::uint64_t>(seed);
  sim::ControlConfig control;
  sim::QuadrotorSim s(model, world, control);

  std::cout << "bla validate-sim: " << act::kNumMappings << " mappings x " << act::kNumClasses << " classes, "
            << seconds << " s each at " << rate << " Hz (" << model.source << ", " << model.mass << " kg)\n";
  const char* kClasses[] = {"left_hand", "right_hand", "feet", "tongue"};
  std::vector<Stats> stats(act::kNumActions);
  json failures = json::array();
  long total = 0, passed = 0;
  const auto t0 = std::chrono::steady_clock::now();
  const int n_total = act::kNumMappings * act::kNumClasses;
  for (int mi = 0; mi < act::kNumMappings; ++mi) {
    const act::Mapping mapping = act::mapping_at(static_cast<std::uint16_t>(mi));
    for (int c = 0; c < act::kNumClasses; ++c) {
      const act::Action a = mapping[static_cast<std::size_t>(c)];
      const Measured m = fly(s, a, settle, seconds, resend, th);
      stats[static_cast<std::size_t>(a)].add(m);
      ++total;
      passed += m.pass;
      if (!m.pass) {
        failures.push_back({{"mapping", mi}, {"class", kClasses[c]}, {"action", act::action_name(a)},
                            {"commanded", m.commanded}, {"off_axis_m", m.off_m}, {"off_yaw_rad", m.off_rad},
                            {"status", sim::to_string(m.status)}});
      }
      if (total % 120 == 0 || total == n_total)
        std::cerr << "\r  scenario " << total << "/" << n_total << ", " << (total - passed) << " failed" << std::flush;
    }
  }
  std::cerr << "\n";
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const double steps = static_cast<double>(total) * std::llround((settle + seconds) * rate);

  std::cout << "\n  " << std::left << std::setw(11) << "action" << std::setw(20) << "commanded axis" << std::right
            << std::setw(6) << "n" << std::setw(6) << "pass" << std::setw(9) << "mean" << std::setw(9) << "min"
            << std::setw(9) << "max" << std::setw(12) << "off max m" << std::setw(14) << "off max rad" << "\n";
  json per_action = json::array();
  for (const act::Action a : act::all_actions()) {
    const Stats& st = stats[static_cast<std::size_t>(a)];
    std::cout << "  " << std::left << std::setw(11) << act::action_name(a) << std::setw(20)
              << (std::string(commanded_what(a)) + " " + commanded_unit(a)) << std::right << std::setw(6) << st.n
              << std::setw(6) << st.passed << std::fixed << std::setprecision(3) << std::setw(9) << st.mean()
              << std::setw(9) << st.min << std::setw(9) << st.max << std::setw(12) << st.off_m_max << std::setw(14)
              << st.off_rad_max << "\n";
    per_action.push_back({{"action", act::action_name(a)},
                          {"scenarios", st.n},
                          {"passed", st.passed},
                          {"commanded_axis", commanded_what(a)},
                          {"unit", commanded_unit(a)},
                          {"commanded", {{"mean", st.mean()}, {"min", st.min}, {"max", st.max}}},
                          {"off_axis_m", {{"mean", st.n ? st.off_m_sum / st.n : 0}, {"min", st.off_m_min}, {"max", st.off_m_max}}},
                          {"off_yaw_rad", {{"mean", st.n ? st.off_rad_sum / st.n : 0}, {"min", st.off_rad_min}, {"max", st.off_rad_max}}}});
  }
  std::cout << std::setprecision(2) << "\n  " << passed << "/" << total << " scenarios passed in " << wall << " s ("
            << std::setprecision(0) << steps / wall << " physics steps/s, "
            << std::setprecision(0) << steps / rate / wall << "x real time)\n";
  if (!failures.empty()) {
    std::cout << "\n  failing scenarios (mapping, class, action, measured):\n";
    std::size_t shown = 0;
    for (const auto& f : failures) {
      if (++shown > 50) {
        std::cout << "  ... and " << failures.size() - 50 << " more (see --json)\n";
        break;
      }
      std::cout << std::setprecision(3) << "    mapping " << f["mapping"].get<int>() << ", "
                << f["class"].get<std::string>() << ", " << f["action"].get<std::string>() << ": commanded "
                << f["commanded"].get<double>() << ", off-axis " << f["off_axis_m"].get<double>() << " m, yaw "
                << f["off_yaw_rad"].get<double>() << " rad, " << f["status"].get<std::string>() << "\n";
    }
  }
  if (args.has("json")) {
    json j;
    j["urdf"] = model.source;
    j["mass_kg"] = model.mass;
    j["physics_rate_hz"] = rate;
    j["seconds"] = seconds;
    j["settle_s"] = settle;
    j["resend_s"] = resend;
    j["start"] = {0, 0, 2};
    j["wind"] = {{"mean", world.wind_mean}, {"gust", world.wind_gust}, {"seed", seed}};
    j["thresholds"] = {{"min_move_m", th.min_move}, {"min_turn_rad", th.min_turn}, {"off_axis_m", th.off_axis},
                       {"off_yaw_rad", th.off_yaw}, {"hover_move_m", th.hover_move}, {"hover_yaw_rad", th.hover_yaw}};
    j["scenarios"] = total;
    j["passed"] = passed;
    j["failed"] = total - passed;
    j["per_action"] = per_action;
    j["failures"] = failures;
    j["wall_s"] = wall;
    j["steps_per_s"] = steps / wall;
    bla::tools::write_json_file(j, args.get("json"));
  }
  return passed == total ? 0 : 1;
}
