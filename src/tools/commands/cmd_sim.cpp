// `bla validate-sim`: flies every action of every one of the 840 mappings (x 4 classes =
// 3,360 scenarios) in the Bullet quadrotor, each from the same settled hover, and checks
// direction and magnitude on the commanded axis and stillness on the others (one scenario:
// sim/validation.h; here the options, the loop, the table and the JSON). This replaces the
// reference validation, which checked no direction, no yaw, and never reset the state.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <iomanip>
#include <iostream>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "bla_drone/actions/actions.h"
#include "bla_drone/common/paths.h"
#include "bla_drone/sim/quadrotor.h"
#include "bla_drone/sim/validation.h"
#include "support/cli.h"

using nlohmann::json;
namespace act = bla::actions;
namespace sim = bla::sim;

namespace {

// The motion each named action should give.
sim::ExpectedMotion expected_motion(act::Action a) {
  switch (a) {
    case act::Action::Forward: return sim::ExpectedMotion::Forward;
    case act::Action::Backward: return sim::ExpectedMotion::Backward;
    case act::Action::TurnLeft: return sim::ExpectedMotion::TurnLeft;
    case act::Action::TurnRight: return sim::ExpectedMotion::TurnRight;
    case act::Action::Ascend: return sim::ExpectedMotion::Ascend;
    case act::Action::Descend: return sim::ExpectedMotion::Descend;
    case act::Action::Hover: return sim::ExpectedMotion::Hover;
  }
  return sim::ExpectedMotion::Hover;
}

struct Stats {
  long n = 0, passed = 0;
  double sum = 0, min = std::numeric_limits<double>::infinity(), max = -std::numeric_limits<double>::infinity();
  double off_m_sum = 0, off_m_min = std::numeric_limits<double>::infinity(), off_m_max = 0;
  double off_rad_sum = 0, off_rad_min = std::numeric_limits<double>::infinity(), off_rad_max = 0;
  void add(const sim::ScenarioResult& m) {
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
  const sim::ScenarioThresholds d;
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
  sim::ScenarioThresholds th;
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
  sim::Scenario scenario;
  scenario.settle = settle;
  scenario.seconds = seconds;
  scenario.resend = resend;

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
      scenario.tokens = act::action_tokens(a);
      scenario.expected = expected_motion(a);
      const sim::ScenarioResult m = sim::fly_scenario(s, scenario, th);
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
    j["start"] = {scenario.start.x(), scenario.start.y(), scenario.start.z()};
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
