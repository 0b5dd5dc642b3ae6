// rostest of quadrotor_sim (started by quadrotor_sim.test with robot_state_publisher, in the
// namespace of this test): it comes up and publishes odom at publish_rate; each kind of
// command moves the drone on its axis and only there; malformed commands are reported and
// ignored; the tf tree to the rotors resolves; sim/reset returns it to the start. Every
// motion test starts from sim/reset, so the tests do not depend on each other's order.
#include <gtest/gtest.h>
#include <nav_msgs/Odometry.h>
#include <nav_msgs/Path.h>
#include <ros/ros.h>
#include <rosgraph_msgs/Log.h>
#include <sensor_msgs/JointState.h>
#include <std_srvs/Trigger.h>
#include <tf2_ros/buffer.h>
#include <tf2_ros/transform_listener.h>
#include <visualization_msgs/MarkerArray.h>

#include <cmath>
#include <cstdio>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "bla_drone/DroneAction.h"
#include "bla_drone/sim/quadrotor.h"

namespace {

using bla_drone::DroneAction;

struct Pose {
  double x = 0, y = 0, z = 0, yaw = 0;
};

Pose pose_of(const nav_msgs::Odometry& m) {
  const auto& p = m.pose.pose.position;
  const auto& q = m.pose.pose.orientation;
  return {p.x, p.y, p.z, std::atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))};
}

// What the node sent, kept by the callbacks of an AsyncSpinner.
struct Received {
  std::mutex mutex;
  nav_msgs::Odometry::ConstPtr odom;
  std::size_t n_odom = 0;
  sensor_msgs::JointState::ConstPtr joints;
  nav_msgs::Path::ConstPtr path;
  visualization_msgs::MarkerArray::ConstPtr markers;
  std::vector<std::string> warnings;  // WARN lines of the node on /rosout

  void on_odom(const nav_msgs::Odometry::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    odom = m;
    ++n_odom;
  }
  void on_joints(const sensor_msgs::JointState::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    joints = m;
  }
  void on_path(const nav_msgs::Path::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    path = m;
  }
  void on_markers(const visualization_msgs::MarkerArray::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    markers = m;
  }
  void on_log(const rosgraph_msgs::Log::ConstPtr& m) {
    if (m->level != rosgraph_msgs::Log::WARN || m->name.find("quadrotor_sim") == std::string::npos) return;
    std::lock_guard<std::mutex> lock(mutex);
    warnings.push_back(m->msg);
  }
  std::size_t odom_count() {
    std::lock_guard<std::mutex> lock(mutex);
    return n_odom;
  }
  Pose pose() {
    std::lock_guard<std::mutex> lock(mutex);
    return odom ? pose_of(*odom) : Pose{};
  }
};

// Shared by all tests: made in main() after ros::init.
struct Fixture {
  ros::NodeHandle nh;
  Received rx;
  ros::Subscriber odom_sub = nh.subscribe("odom", 100, &Received::on_odom, &rx);
  ros::Subscriber joint_sub = nh.subscribe("joint_states", 10, &Received::on_joints, &rx);
  ros::Subscriber path_sub = nh.subscribe("path", 1, &Received::on_path, &rx);
  ros::Subscriber marker_sub = nh.subscribe("markers", 1, &Received::on_markers, &rx);
  ros::Subscriber log_sub = nh.subscribe("/rosout", 100, &Received::on_log, &rx);
  ros::Publisher action_pub = nh.advertise<DroneAction>("bla/action", 10);
  ros::Publisher cmd_vel_pub = nh.advertise<geometry_msgs::Twist>("cmd_vel", 10);
  ros::ServiceClient reset_client = nh.serviceClient<std_srvs::Trigger>("sim/reset");
  bla::sim::QuadrotorModel model = bla::sim::load_quadrotor_urdf(BLA_SOURCE_DIR "/urdf/quadrotor.urdf");
};
Fixture* g = nullptr;

void sleep_s(double s) { ros::WallDuration(s).sleep(); }

bool wait_for_odom(double timeout_s) {
  const ros::WallTime give_up = ros::WallTime::now() + ros::WallDuration(timeout_s);
  while (g->rx.odom_count() == 0 && ros::WallTime::now() < give_up) sleep_s(0.05);
  return g->rx.odom_count() > 0;
}

Eigen::Vector3d start_position() {
  std::vector<double> v;
  if (!g->nh.getParam("quadrotor_sim/start_position", v) || v.size() != 3) return {0, 0, 1.5};
  return {v[0], v[1], v[2]};
}

std_srvs::Trigger reset_sim() {
  std_srvs::Trigger srv;
  EXPECT_TRUE(g->reset_client.waitForExistence(ros::Duration(10.0)));
  EXPECT_TRUE(g->reset_client.call(srv));
  EXPECT_TRUE(srv.response.success) << srv.response.message;
  sleep_s(0.4);  // a few odom messages from the start state
  return srv;
}

DroneAction action(std::vector<std::uint8_t> tokens, const std::string& name) {
  DroneAction a;
  a.header.stamp = ros::Time::now();
  a.tokens = std::move(tokens);
  a.action = name;
  return a;
}

// Publishes `msg` at 10 Hz for `seconds` (faster than the command timeout, as a policy would).
template <class Msg>
void publish_for(ros::Publisher& pub, const Msg& msg, double seconds) {
  const ros::WallTime end = ros::WallTime::now() + ros::WallDuration(seconds);
  while (ros::WallTime::now() < end && ros::ok()) {
    pub.publish(msg);
    sleep_s(0.1);
  }
}

void wait_for_subscriber(const ros::Publisher& pub) {
  const ros::WallTime give_up = ros::WallTime::now() + ros::WallDuration(10.0);
  while (pub.getNumSubscribers() == 0 && ros::WallTime::now() < give_up) sleep_s(0.05);
  ASSERT_GT(pub.getNumSubscribers(), 0u) << pub.getTopic() << " has no subscriber";
}

TEST(QuadrotorSim, PublishesOdomAtPublishRate) {
  ASSERT_TRUE(wait_for_odom(30.0)) << "no odom from quadrotor_sim";
  double rate = 50;
  g->nh.getParam("quadrotor_sim/publish_rate", rate);
  const std::size_t n0 = g->rx.odom_count();
  const ros::WallTime t0 = ros::WallTime::now();
  sleep_s(3.0);
  const double measured = static_cast<double>(g->rx.odom_count() - n0) / (ros::WallTime::now() - t0).toSec();
  std::printf("odom rate %.1f Hz (publish_rate %.1f)\n", measured, rate);
  EXPECT_NEAR(measured, rate, 0.15 * rate);

  std::lock_guard<std::mutex> lock(g->rx.mutex);
  EXPECT_EQ(g->rx.odom->header.frame_id, "world");
  EXPECT_EQ(g->rx.odom->child_frame_id, "base_link");
  ASSERT_TRUE(g->rx.joints);
  ASSERT_EQ(g->rx.joints->name.size(), 4u);
  for (std::size_t i = 0; i < 4; ++i) EXPECT_EQ(g->rx.joints->name[i], g->model.rotors[i].joint);
  ASSERT_TRUE(g->rx.markers);
  bool fence = false;
  for (const auto& m : g->rx.markers->markers)
    if (m.ns == "geofence") fence = m.type == visualization_msgs::Marker::LINE_LIST && m.points.size() == 24;
  EXPECT_TRUE(fence) << "no geofence box (a 24-point LINE_LIST) on markers";
}

TEST(QuadrotorSim, ForwardActionMovesAlongTheHeading) {
  ASSERT_TRUE(wait_for_odom(30.0));
  wait_for_subscriber(g->action_pub);
  reset_sim();
  const Pose p0 = g->rx.pose();
  publish_for(g->action_pub, action({2, 1, 1}, "forward"), 2.5);
  const Pose p1 = g->rx.pose();
  std::printf("forward: dx %.3f dy %.3f dz %.3f dyaw %.3f\n", p1.x - p0.x, p1.y - p0.y, p1.z - p0.z, p1.yaw - p0.yaw);
  EXPECT_GT(p1.x - p0.x, 0.3);  // heading 0 = +x world
  EXPECT_LT(std::abs(p1.y - p0.y), 0.15);
  EXPECT_LT(std::abs(p1.z - p0.z), 0.15);
  sleep_s(0.3);  // the next slow (10 Hz) publication
  std::lock_guard<std::mutex> lock(g->rx.mutex);
  ASSERT_TRUE(g->rx.path);
  EXPECT_GE(g->rx.path->poses.size(), 3u) << "the flown trail is not on path";
}

TEST(QuadrotorSim, AscendActionClimbs) {
  ASSERT_TRUE(wait_for_odom(30.0));
  wait_for_subscriber(g->action_pub);
  reset_sim();
  const Pose p0 = g->rx.pose();
  publish_for(g->action_pub, action({1, 1, 2}, "ascend"), 2.0);
  const Pose p1 = g->rx.pose();
  std::printf("ascend: dx %.3f dy %.3f dz %.3f\n", p1.x - p0.x, p1.y - p0.y, p1.z - p0.z);
  EXPECT_GT(p1.z - p0.z, 0.3);
  EXPECT_LT(std::hypot(p1.x - p0.x, p1.y - p0.y), 0.15);
}

TEST(QuadrotorSim, TurnLeftActionIncreasesYaw) {
  ASSERT_TRUE(wait_for_odom(30.0));
  wait_for_subscriber(g->action_pub);
  reset_sim();
  const Pose p0 = g->rx.pose();
  publish_for(g->action_pub, action({1, 2, 1}, "turn_left"), 2.0);
  const Pose p1 = g->rx.pose();
  std::printf("turn_left: dyaw %.3f, moved %.3f m\n", p1.yaw - p0.yaw,
              std::hypot(p1.x - p0.x, p1.y - p0.y, p1.z - p0.z));
  EXPECT_GT(p1.yaw - p0.yaw, 0.3);
  EXPECT_LT(std::hypot(p1.x - p0.x, p1.y - p0.y, p1.z - p0.z), 0.15);
}

TEST(QuadrotorSim, CmdVelMovesSidewaysAndTurns) {
  ASSERT_TRUE(wait_for_odom(30.0));
  wait_for_subscriber(g->cmd_vel_pub);
  reset_sim();
  Pose p0 = g->rx.pose();
  geometry_msgs::Twist left;
  left.linear.y = 0.8;  // actions never move sideways: only cmd_vel can
  publish_for(g->cmd_vel_pub, left, 2.0);
  Pose p1 = g->rx.pose();
  std::printf("cmd_vel left: dx %.3f dy %.3f dz %.3f\n", p1.x - p0.x, p1.y - p0.y, p1.z - p0.z);
  EXPECT_GT(p1.y - p0.y, 0.3);
  EXPECT_LT(std::abs(p1.x - p0.x), 0.15);
  EXPECT_LT(std::abs(p1.z - p0.z), 0.15);

  reset_sim();
  p0 = g->rx.pose();
  geometry_msgs::Twist right_turn;
  right_turn.angular.z = -0.6;
  publish_for(g->cmd_vel_pub, right_turn, 2.0);
  p1 = g->rx.pose();
  std::printf("cmd_vel turn right: dyaw %.3f\n", p1.yaw - p0.yaw);
  EXPECT_LT(p1.yaw - p0.yaw, -0.3);
}

TEST(QuadrotorSim, MalformedCommandsAreReportedAndIgnored) {
  ASSERT_TRUE(wait_for_odom(30.0));
  wait_for_subscriber(g->action_pub);
  reset_sim();
  {
    std::lock_guard<std::mutex> lock(g->rx.mutex);
    g->rx.warnings.clear();
  }
  const Pose p0 = g->rx.pose();
  publish_for(g->action_pub, action({3, 1}, "forward"), 0.6);     // 2 tokens, one out of range
  publish_for(g->action_pub, action({2, 5, 1}, "forward"), 0.6);  // 3 tokens, one out of range
  publish_for(g->action_pub, action({}, ""), 0.3);
  geometry_msgs::Twist bad;
  bad.linear.x = std::nan("");
  publish_for(g->cmd_vel_pub, bad, 0.3);
  const std::size_t n_before = g->rx.odom_count();
  sleep_s(1.0);
  const Pose p1 = g->rx.pose();
  const double moved = std::hypot(p1.x - p0.x, p1.y - p0.y, p1.z - p0.z);
  std::printf("malformed commands: moved %.3f m, yaw %.3f rad\n", moved, p1.yaw - p0.yaw);
  EXPECT_GT(g->rx.odom_count() - n_before, 20u) << "odom stopped: the node died or stalled";
  EXPECT_LT(moved, 0.1) << "the drone did not keep hovering";
  EXPECT_LT(std::abs(p1.yaw - p0.yaw), 0.05);

  std::lock_guard<std::mutex> lock(g->rx.mutex);
  bool two_tokens = false, out_of_range = false, nan = false;
  for (const auto& w : g->rx.warnings) {
    two_tokens |= w.find("2 tokens") != std::string::npos;
    out_of_range |= w.find("token 1 is 5") != std::string::npos;
    nan |= w.find("cmd_vel") != std::string::npos && w.find("linear.x") != std::string::npos;
  }
  std::string all;
  for (const auto& w : g->rx.warnings) all += "  " + w + "\n";
  EXPECT_TRUE(two_tokens) << "no warning naming the token count; warnings:\n" << all;
  EXPECT_TRUE(out_of_range) << "no warning naming the bad token; warnings:\n" << all;
  EXPECT_TRUE(nan) << "no warning naming the NaN cmd_vel field; warnings:\n" << all;
}

TEST(QuadrotorSim, TfTreeReachesTheRotors) {
  ASSERT_TRUE(wait_for_odom(30.0));
  tf2_ros::Buffer buffer;
  tf2_ros::TransformListener listener(buffer);
  for (const auto& rotor : g->model.rotors) {
    std::string err;
    EXPECT_TRUE(buffer.canTransform("world", rotor.link, ros::Time(0), ros::Duration(10.0), &err))
        << "world -> " << rotor.link << ": " << err;
  }
  // world -> base_link is the odometry pose.
  const geometry_msgs::TransformStamped t = buffer.lookupTransform("world", "base_link", ros::Time(0));
  const Pose p = g->rx.pose();
  EXPECT_NEAR(t.transform.translation.x, p.x, 0.05);
  EXPECT_NEAR(t.transform.translation.y, p.y, 0.05);
  EXPECT_NEAR(t.transform.translation.z, p.z, 0.05);
  // base_link -> rotor_0 is the URDF's joint origin (z rotation only: the prop spins).
  const geometry_msgs::TransformStamped r =
      buffer.lookupTransform("base_link", g->model.rotors[0].link, ros::Time(0));
  EXPECT_NEAR(r.transform.translation.x, g->model.rotors[0].position.x(), 1e-3);
  EXPECT_NEAR(r.transform.translation.y, g->model.rotors[0].position.y(), 1e-3);
}

TEST(QuadrotorSim, ResetReturnsToTheStart) {
  ASSERT_TRUE(wait_for_odom(30.0));
  wait_for_subscriber(g->action_pub);
  publish_for(g->action_pub, action({2, 2, 2}, "unlisted"), 1.5);  // away and turned
  const Pose away = g->rx.pose();
  const Eigen::Vector3d start = start_position();
  EXPECT_GT(std::hypot(away.x - start.x(), away.y - start.y(), away.z - start.z()), 0.2);
  const std_srvs::Trigger srv = reset_sim();
  std::printf("reset: \"%s\"\n", srv.response.message.c_str());
  EXPECT_NE(srv.response.message.find("reset"), std::string::npos) << srv.response.message;
  const Pose p = g->rx.pose();
  EXPECT_NEAR(p.x, start.x(), 0.05);
  EXPECT_NEAR(p.y, start.y(), 0.05);
  EXPECT_NEAR(p.z, start.z(), 0.05);
  EXPECT_NEAR(p.yaw, 0.0, 0.05);
}

}  // namespace

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "quadrotor_sim_test");
  Fixture fixture;
  g = &fixture;
  ros::AsyncSpinner spinner(2);
  spinner.start();
  const int rc = RUN_ALL_TESTS();
  spinner.stop();
  g = nullptr;
  return rc;
}
