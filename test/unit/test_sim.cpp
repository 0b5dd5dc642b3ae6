// The quadrotor simulation: the model from the repository's URDF, hover, the seven actions,
// safety rules, determinism and the error messages.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <regex>
#include <sstream>

#include "bla_drone/actions/actions.h"
#include "bla_drone/common/paths.h"
#include "bla_drone/sim/quadrotor.h"

namespace fs = std::filesystem;
using namespace bla::sim;
namespace act = bla::actions;

namespace {

constexpr double kG = 9.81;
constexpr double kPi = 3.14159265358979323846;

const QuadrotorModel& default_model() {
  static const QuadrotorModel m = load_quadrotor_urdf(bla::common::default_urdf_path());
  return m;
}

double wrap(double a) { return std::atan2(std::sin(a), std::cos(a)); }

double tilt_of(const State& s) {
  return std::acos(std::clamp((s.orientation * Eigen::Vector3d::UnitZ()).z(), -1.0, 1.0));
}

// Flies `tokens`, re-sent every 0.1 s as a command stream would, for `seconds`.
struct Flight {
  Eigen::Vector3d start, end;
  double yaw_change = 0;  // unwrapped, rad
  double max_tilt = 0;
};
Flight fly(QuadrotorSim& sim, const act::Tokens& tokens, double seconds) {
  Flight f;
  f.start = sim.state().position;
  double yaw_prev = sim.state().yaw();
  const auto n = static_cast<int>(std::lround(seconds / sim.dt()));
  const int resend = static_cast<int>(std::lround(0.1 / sim.dt()));
  for (int i = 0; i < n; ++i) {
    if (i % resend == 0) sim.set_action(tokens);
    sim.step();
    const double y = sim.state().yaw();
    f.yaw_change += wrap(y - yaw_prev);
    yaw_prev = y;
    f.max_tilt = std::max(f.max_tilt, tilt_of(sim.state()));
  }
  f.end = sim.state().position;
  return f;
}

std::string read_text(const std::string& path) {
  std::ifstream in(path);
  std::stringstream b;
  b << in.rdbuf();
  return b.str();
}

std::string write_variant(const std::string& name, const std::string& text) {
  const fs::path dir = fs::temp_directory_path() / "bla_test_sim";
  fs::create_directories(dir);
  const fs::path p = dir / name;
  std::ofstream(p) << text;
  return p.string();
}

std::string error_of(const std::string& path) {
  try {
    load_quadrotor_urdf(path);
  } catch (const SimError& e) {
    return e.what();
  }
  return "";
}

}  // namespace

TEST(QuadrotorModel, LoadsTheRepositoryUrdf) {
  const QuadrotorModel& m = default_model();
  EXPECT_NEAR(m.mass, 0.90, 1e-9);
  EXPECT_EQ(m.base_link, "base_link");
  EXPECT_NEAR(m.thrust_coefficient, 4.5e-6, 1e-15);
  EXPECT_NEAR(m.torque_coefficient, 7.2e-8, 1e-15);
  EXPECT_DOUBLE_EQ(m.motor_time_constant_up, 0.0125);
  EXPECT_DOUBLE_EQ(m.motor_time_constant_down, 0.025);
  EXPECT_DOUBLE_EQ(m.max_rotor_speed, 1050);
  // Diagonal wheelbase ~0.35 m and thrust-to-weight 2-2.5.
  const double diagonal = (m.rotors[0].position - m.rotors[2].position).head<2>().norm();
  EXPECT_NEAR(diagonal, 0.354, 0.005);
  const double twr = 4 * m.thrust_coefficient * m.max_rotor_speed * m.max_rotor_speed / (m.mass * kG);
  EXPECT_GT(twr, 2.0);
  EXPECT_LT(twr, 2.5);
  // Inertia: base box + motors plus four discs, moved to the composite centre of mass.
  const double com_z = 0.04 * 0.039 / 0.9;  // the propellers sit 0.039 m above base_link
  EXPECT_NEAR(m.center_of_mass.z(), com_z, 1e-9);
  const double dz = 0.039 - com_z;
  EXPECT_NEAR(m.inertia(0, 0), 3.258e-3 + 0.86 * com_z * com_z + 4 * (3.025e-5 + 0.01 * (0.125 * 0.125 + dz * dz)), 1e-9);
  EXPECT_NEAR(m.inertia(2, 2), 7.3625e-3 + 4 * (6.05e-5 + 0.01 * 2 * 0.125 * 0.125), 1e-9);
  EXPECT_NEAR(m.inertia(0, 1), 0.0, 1e-12);
  int spin_sum = 0;
  for (int i = 0; i < 4; ++i) {
    EXPECT_EQ(m.rotors[i].link, "rotor_" + std::to_string(i));
    EXPECT_EQ(m.rotors[i].joint, "rotor_" + std::to_string(i) + "_joint");
    spin_sum += m.rotors[i].spin;
  }
  EXPECT_EQ(spin_sum, 0);
  EXPECT_NEAR(m.hover_rotor_speed(), 700.4, 0.5);
}

TEST(QuadrotorSim, HoverThrustEqualsWeight) {
  QuadrotorSim sim(default_model());
  sim.reset({0, 0, 2});
  sim.advance(3.0);
  double thrust = 0;
  for (double w : sim.state().rotor_speeds) thrust += default_model().thrust_coefficient * w * w;
  const double weight = default_model().mass * kG;
  EXPECT_NEAR(thrust / weight, 1.0, 0.01);
  EXPECT_LT((sim.state().position - Eigen::Vector3d(0, 0, 2)).norm(), 0.02);
  EXPECT_EQ(sim.status(), FlightStatus::Flying);
  EXPECT_TRUE(sim.command_timed_out());
}

TEST(QuadrotorSim, EachActionMovesOnlyItsAxis) {
  const ControlConfig control;
  for (const act::Action a : act::all_actions()) {
    SCOPED_TRACE(act::action_name(a));
    QuadrotorSim sim(default_model(), WorldConfig{}, control);
    sim.reset({0, 0, 2});
    sim.advance(0.5);
    const Flight f = fly(sim, act::action_tokens(a), 3.0);
    const Eigen::Vector3d d = f.end - f.start;
    switch (a) {
      case act::Action::Forward:
      case act::Action::Backward: {
        const double sign = a == act::Action::Forward ? 1 : -1;
        EXPECT_GT(sign * d.x(), 2.0);
        EXPECT_LT(std::abs(d.y()), 0.05);
        EXPECT_LT(std::abs(d.z()), 0.05);
        EXPECT_LT(std::abs(f.yaw_change), 0.05);
        break;
      }
      case act::Action::TurnLeft:
      case act::Action::TurnRight: {
        const double sign = a == act::Action::TurnLeft ? 1 : -1;
        EXPECT_GT(sign * f.yaw_change, 1.4);
        EXPECT_LT(d.norm(), 0.05);
        break;
      }
      case act::Action::Ascend:
      case act::Action::Descend: {
        const double sign = a == act::Action::Ascend ? 1 : -1;
        EXPECT_GT(sign * d.z(), 1.0);
        EXPECT_LT(d.head<2>().norm(), 0.05);
        EXPECT_LT(std::abs(f.yaw_change), 0.05);
        break;
      }
      case act::Action::Hover:
        EXPECT_LT(d.norm(), 0.03);
        EXPECT_LT(std::abs(f.yaw_change), 0.02);
        break;
    }
    EXPECT_EQ(sim.status(), FlightStatus::Flying);
  }
}

TEST(QuadrotorSim, ForwardFollowsTheHeading) {
  QuadrotorSim sim(default_model());
  sim.reset({0, 0, 2}, kPi / 2);  // facing +y (north in ENU)
  sim.advance(0.5);
  const Flight f = fly(sim, act::action_tokens(act::Action::Forward), 3.0);
  EXPECT_GT(f.end.y() - f.start.y(), 2.0);
  EXPECT_LT(std::abs(f.end.x() - f.start.x()), 0.05);
}

TEST(QuadrotorSim, TurnLeftIsCounterClockwiseInEnu) {
  QuadrotorSim sim(default_model());
  sim.reset({0, 0, 2});
  sim.advance(0.2);
  fly(sim, act::action_tokens(act::Action::TurnLeft), 1.0);
  EXPECT_GT(sim.state().yaw(), 0.3);
  // Body x turned from +x towards +y.
  const Eigen::Vector3d x = sim.state().orientation * Eigen::Vector3d::UnitX();
  EXPECT_GT(x.y(), 0.3);
  EXPECT_GT(sim.state().angular_velocity.z(), 0.3);
}

TEST(QuadrotorSim, TimeoutFallsBackToHover) {
  QuadrotorSim sim(default_model());
  sim.reset({0, 0, 2});
  sim.advance(0.5);
  sim.set_action(act::action_tokens(act::Action::Forward));
  sim.advance(0.3);
  EXPECT_FALSE(sim.command_timed_out());
  EXPECT_FALSE(sim.active_command().hold);
  sim.advance(0.5);
  EXPECT_TRUE(sim.command_timed_out());
  EXPECT_TRUE(sim.active_command().hold);
  sim.advance(1.5);
  const Eigen::Vector3d held = sim.state().position;
  EXPECT_GT(held.x(), 0.1);  // it did move before the timeout
  EXPECT_LT(held.x(), 1.0);  // and stopped: ~0.5 s at <= 1 m/s plus braking
  sim.advance(2.0);
  EXPECT_LT((sim.state().position - held).norm(), 0.03);
  EXPECT_LT(sim.state().velocity.norm(), 0.02);
}

TEST(QuadrotorSim, VelocityCommandIncludesLateralAndTimesOut) {
  QuadrotorSim sim(default_model());
  sim.reset({0, 0, 2});
  sim.advance(0.5);
  VelocityCommand c;
  c.lateral = 1.0;
  for (int i = 0; i < 20; ++i) {
    sim.set_velocity_command(c);
    sim.advance(0.1);
  }
  EXPECT_GT(sim.state().position.y(), 1.2);
  EXPECT_LT(std::abs(sim.state().position.x()), 0.05);
  sim.advance(3.0);
  EXPECT_TRUE(sim.command_timed_out());
  EXPECT_LT(sim.state().velocity.norm(), 0.05);
}

TEST(QuadrotorSim, GeofenceHoldsAtTheFence) {
  ControlConfig control;
  control.fence_max.x() = 1.0;
  QuadrotorSim sim(default_model(), WorldConfig{}, control);
  sim.reset({0, 0, 2});
  sim.advance(0.5);
  double max_x = 0;
  for (int i = 0; i < 60; ++i) {
    sim.set_action(act::action_tokens(act::Action::Forward));
    sim.advance(0.1);
    max_x = std::max(max_x, sim.state().position.x());
  }
  EXPECT_LE(max_x, 1.0);
  EXPECT_GT(sim.state().position.x(), 1.0 - control.fence_margin - 0.03);
  EXPECT_LT(sim.state().velocity.norm(), 0.05);
  EXPECT_NEAR(sim.active_command().forward, 0.0, 1e-9);  // what is flown: nothing further

  // Descend to the floor (0.3 m): holds there, never below.
  double min_z = 10;
  for (int i = 0; i < 80; ++i) {
    sim.set_action(act::action_tokens(act::Action::Descend));
    sim.advance(0.1);
    min_z = std::min(min_z, sim.state().position.z());
  }
  EXPECT_GE(min_z, control.fence_min.z() - 0.02);
  EXPECT_NEAR(sim.state().position.z(), control.fence_min.z() + control.fence_margin, 0.03);
  EXPECT_EQ(sim.status(), FlightStatus::Flying);
}

TEST(QuadrotorSim, TiltLimitIsRespected) {
  ControlConfig control;
  control.max_tilt = 0.3;
  QuadrotorSim sim(default_model(), WorldConfig{}, control);
  sim.reset({0, 0, 3});
  sim.advance(0.5);
  double max_tilt = 0;
  VelocityCommand c;
  for (int i = 0; i < 400; ++i) {
    c.forward = (i / 100) % 2 == 0 ? 3.0 : -3.0;  // hard reversals at full speed
    sim.set_velocity_command(c);
    sim.advance(0.01);
    max_tilt = std::max(max_tilt, tilt_of(sim.state()));
  }
  EXPECT_GT(max_tilt, 0.2);  // it did lean hard
  EXPECT_LT(max_tilt, control.max_tilt + 0.05);
}

TEST(QuadrotorSim, SameSeedIsBitIdenticalWithWind) {
  WorldConfig w;
  w.wind_mean = 1.0;
  w.wind_gust = 1.5;
  auto run = [&](std::uint64_t seed) {
    WorldConfig wc = w;
    wc.seed = seed;
    QuadrotorSim sim(default_model(), wc);
    sim.reset({0, 0, 2});
    std::vector<double> trace;
    for (int i = 0; i < 720; ++i) {
      if (i % 24 == 0) sim.set_action(act::action_tokens(i < 360 ? act::Action::Forward : act::Action::TurnLeft));
      sim.step();
      const State& s = sim.state();
      trace.insert(trace.end(), {s.position.x(), s.position.y(), s.position.z(), s.orientation.w(),
                                 s.orientation.z(), s.rotor_speeds[0]});
    }
    return trace;
  };
  const auto a = run(7), b = run(7), c = run(8);
  ASSERT_EQ(a.size(), b.size());
  EXPECT_EQ(0, std::memcmp(a.data(), b.data(), a.size() * sizeof(double)));
  EXPECT_NE(0, std::memcmp(a.data(), c.data(), a.size() * sizeof(double)));
  // And a reset of the same simulator reproduces a fresh one.
  QuadrotorSim sim(default_model(), [&] { WorldConfig wc = w; wc.seed = 7; return wc; }());
  sim.reset({5, 5, 5});
  sim.advance(1.0);
  sim.reset({0, 0, 2});
  std::vector<double> again;
  for (int i = 0; i < 720; ++i) {
    if (i % 24 == 0) sim.set_action(act::action_tokens(i < 360 ? act::Action::Forward : act::Action::TurnLeft));
    sim.step();
    const State& s = sim.state();
    again.insert(again.end(), {s.position.x(), s.position.y(), s.position.z(), s.orientation.w(),
                               s.orientation.z(), s.rotor_speeds[0]});
  }
  EXPECT_EQ(0, std::memcmp(a.data(), again.data(), a.size() * sizeof(double)));
}

TEST(QuadrotorSim, WindPushesButTheControllerHolds) {
  WorldConfig w;
  w.wind_mean = 2.0;
  w.wind_gust = 0.5;
  QuadrotorSim sim(default_model(), w);
  sim.reset({0, 0, 2});
  sim.advance(8.0);
  EXPECT_LT((sim.state().position - Eigen::Vector3d(0, 0, 2)).norm(), 0.3);
  EXPECT_EQ(sim.status(), FlightStatus::Flying);
}

TEST(QuadrotorSim, LandedOnTheGroundTakesOffAndLands) {
  ControlConfig control;
  control.fence_min.z() = 0.0;  // no altitude floor: descending lands
  QuadrotorSim sim(default_model(), WorldConfig{}, control);
  sim.reset({0, 0, 0});
  EXPECT_EQ(sim.status(), FlightStatus::Landed);
  sim.advance(1.0);
  EXPECT_EQ(sim.status(), FlightStatus::Landed);
  EXPECT_NEAR(sim.state().position.z(), default_model().body_half_extents.z(), 0.01);
  for (int i = 0; i < 30; ++i) {
    sim.set_action(act::action_tokens(act::Action::Ascend));
    sim.advance(0.1);
  }
  EXPECT_EQ(sim.status(), FlightStatus::Flying);
  EXPECT_GT(sim.state().position.z(), 1.0);
  for (int i = 0; i < 60; ++i) {
    sim.set_action(act::action_tokens(act::Action::Descend));
    sim.advance(0.1);
  }
  EXPECT_EQ(sim.status(), FlightStatus::Landed);
  EXPECT_TRUE(sim.in_ground_contact());
}

TEST(QuadrotorSim, HittingTheGroundFastIsACrashAndResetRecovers) {
  // With the floor at the ground the controller touches down at ~0.4 m/s; a crash speed
  // below that makes the touch-down a crash.
  ControlConfig c;
  c.fence_min.z() = 0.0;
  WorldConfig w;
  w.crash_speed = 0.15;
  QuadrotorSim dive(default_model(), w, c);
  dive.reset({0, 0, 3});
  VelocityCommand down;
  down.vertical = -3.0;
  for (int i = 0; i < 60 && dive.status() == FlightStatus::Flying; ++i) {
    dive.set_velocity_command(down);
    dive.advance(0.05);
  }
  EXPECT_EQ(dive.status(), FlightStatus::Crashed);
  EXPECT_STREQ(to_string(dive.status()), "crashed");
  dive.set_action(act::action_tokens(act::Action::Ascend));  // ignored while crashed
  dive.advance(1.0);
  EXPECT_EQ(dive.status(), FlightStatus::Crashed);
  EXPECT_LT(dive.state().position.z(), 0.2);
  dive.reset({0, 0, 2});
  EXPECT_EQ(dive.status(), FlightStatus::Flying);
  dive.advance(1.0);
  EXPECT_EQ(dive.status(), FlightStatus::Flying);
  EXPECT_NEAR(dive.state().position.z(), 2.0, 0.02);
}

TEST(Actions, MalformedTokensAreRejected) {
  EXPECT_NO_THROW(validate_action_tokens({2, 1, 1}));
  try {
    validate_action_tokens({1, 3, 1});
    FAIL();
  } catch (const SimError& e) {
    EXPECT_NE(std::string(e.what()).find("token 1 is 3"), std::string::npos) << e.what();
  }
  try {
    validate_action_tokens({1, 1});
    FAIL();
  } catch (const SimError& e) {
    EXPECT_NE(std::string(e.what()).find("2 tokens"), std::string::npos) << e.what();
  }
  EXPECT_THROW(validate_action_tokens({-1, 1, 1}), SimError);
  EXPECT_THROW(command_from_action({1, 1, 7}, ControlConfig{}), SimError);
  const VelocityCommand h = command_from_action({1, 1, 1}, ControlConfig{});
  EXPECT_TRUE(h.hold);
  const VelocityCommand l = command_from_action({1, 2, 1}, ControlConfig{});
  EXPECT_GT(l.yaw_rate, 0);
  EXPECT_FALSE(l.hold);
}

TEST(QuadrotorModel, BadUrdfNamesTheFileAndElement) {
  const std::string missing = "/nonexistent/dir/quadrotor.urdf";
  EXPECT_NE(error_of(missing).find(missing), std::string::npos);

  const std::string text = read_text(bla::common::default_urdf_path());
  ASSERT_FALSE(text.empty());
  // No <bla_rotor> for rotor_3_joint.
  const std::string no_rotor =
      write_variant("no_rotor.urdf", std::regex_replace(text, std::regex("<bla_rotor joint=\"rotor_3_joint\"[^>]*/>"), ""));
  std::string e = error_of(no_rotor);
  EXPECT_NE(e.find(no_rotor), std::string::npos) << e;
  EXPECT_NE(e.find("<bla_rotor"), std::string::npos) << e;
  EXPECT_NE(e.find("rotor_3_joint"), std::string::npos) << e;

  // No <bla_rotors> constants.
  const std::string no_constants =
      write_variant("no_constants.urdf", std::regex_replace(text, std::regex("<bla_rotors [^>]*/>"), ""));
  e = error_of(no_constants);
  EXPECT_NE(e.find(no_constants), std::string::npos) << e;
  EXPECT_NE(e.find("<bla_rotors>"), std::string::npos) << e;

  // Three rotors: drop rotor_3's joint, link and element.
  std::string three = std::regex_replace(text, std::regex("<bla_rotor joint=\"rotor_3_joint\"[^>]*/>"), "");
  three = std::regex_replace(three, std::regex("<joint name=\"rotor_3_joint\"[\\s\\S]*?</joint>"), "");
  three = std::regex_replace(three, std::regex("<link name=\"rotor_3\">[\\s\\S]*?</link>"), "");
  const std::string three_path = write_variant("three.urdf", three);
  e = error_of(three_path);
  EXPECT_NE(e.find(three_path), std::string::npos) << e;
  EXPECT_NE(e.find("found 3 rotors"), std::string::npos) << e;
  EXPECT_NE(e.find("<bla_rotor>"), std::string::npos) << e;

  // A bad constant names the attribute.
  const std::string bad_kf = write_variant(
      "bad_kf.urdf", std::regex_replace(text, std::regex("thrust_coefficient=\"[^\"]*\""), "thrust_coefficient=\"-1\""));
  e = error_of(bad_kf);
  EXPECT_NE(e.find("thrust_coefficient"), std::string::npos) << e;

  // Not XML at all.
  const std::string junk = write_variant("junk.urdf", "<robot name=\"x\"><link name=");
  e = error_of(junk);
  EXPECT_NE(e.find(junk), std::string::npos) << e;
}

// Nesting urdfdom's parser takes quadratic time on (30,000 levels: 6 s) is refused before it
// parses, naming the line; a chain of links deeper than the model walks names the file (the
// error used to say only "URDF link chain too deep").
TEST(QuadrotorModel, DeepNestingAndLongLinkChainsNameTheFile) {
  const std::string text = read_text(bla::common::default_urdf_path());
  const std::size_t robot_end = text.find('>', text.find("<robot")) + 1;
  std::string nest;
  for (int i = 0; i < 30000; ++i) nest += "<a>";
  for (int i = 0; i < 30000; ++i) nest += "</a>";
  const std::string deep = write_variant("deep.urdf", std::string(text).insert(robot_end, nest));
  std::string e = error_of(deep);
  EXPECT_NE(e.find(deep + ": XML elements nested more than 64 deep at line"), std::string::npos) << e;
  // 64 levels of elements (and comments and quoted '>' on the way) are only XML.
  std::string shallow = "<!-- <a><a> --><x v=\"a>b\">";
  for (int i = 0; i < 62; ++i) shallow += "<a>";
  for (int i = 0; i < 62; ++i) shallow += "</a>";
  shallow += "</x>";
  EXPECT_NO_THROW(load_quadrotor_urdf(write_variant("shallow.urdf", std::string(text).insert(robot_end, shallow))));

  std::string chain;
  for (int i = 0; i < 70; ++i) {
    const std::string parent = i == 0 ? "base_link" : "chain_" + std::to_string(i - 1);
    chain += "<link name=\"chain_" + std::to_string(i) +
             "\"><inertial><mass value=\"0.001\"/><inertia ixx=\"1e-6\" ixy=\"0\" ixz=\"0\" iyy=\"1e-6\" "
             "iyz=\"0\" izz=\"1e-6\"/></inertial></link><joint name=\"chain_j" + std::to_string(i) +
             "\" type=\"fixed\"><parent link=\"" + parent + "\"/><child link=\"chain_" + std::to_string(i) +
             "\"/></joint>\n";
  }
  const std::string chained = write_variant("chain.urdf", std::string(text).insert(robot_end, chain));
  e = error_of(chained);
  EXPECT_NE(e.find(chained + ": the chain of links above"), std::string::npos) << e;
  EXPECT_NE(e.find("more than 64 deep"), std::string::npos) << e;
}
