// rostest of quadrotor_sim with ~drive_clock: /clock runs faster than the wall clock by
// about ~speed, and odom is stamped in that simulated time.
#include <gtest/gtest.h>
#include <nav_msgs/Odometry.h>
#include <ros/ros.h>
#include <rosgraph_msgs/Clock.h>

#include <mutex>

namespace {

struct Received {
  std::mutex mutex;
  ros::Time clock;
  std::size_t n_clock = 0;
  ros::Time odom_stamp;
  void on_clock(const rosgraph_msgs::Clock::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    clock = m->clock;
    ++n_clock;
  }
  void on_odom(const nav_msgs::Odometry::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    odom_stamp = m->header.stamp;
  }
};

}  // namespace

TEST(SimClock, ClockRunsAtSpeedAndStampsFollowIt) {
  ros::NodeHandle nh;
  Received r;
  ros::Subscriber clock_sub = nh.subscribe("/clock", 100, &Received::on_clock, &r);
  ros::Subscriber odom_sub = nh.subscribe("odom", 10, &Received::on_odom, &r);
  ros::AsyncSpinner spinner(2);
  spinner.start();

  // Wait (wall time: sim time does not move until the node runs) for the first ticks.
  const ros::WallTime give_up = ros::WallTime::now() + ros::WallDuration(20.0);
  while (ros::WallTime::now() < give_up) {
    {
      std::lock_guard<std::mutex> lock(r.mutex);
      if (r.n_clock > 10 && !r.odom_stamp.isZero()) break;
    }
    ros::WallDuration(0.05).sleep();
  }
  ros::Time clock_start;
  {
    std::lock_guard<std::mutex> lock(r.mutex);
    ASSERT_GT(r.n_clock, 10u) << "no /clock from quadrotor_sim";
    ASSERT_FALSE(r.odom_stamp.isZero()) << "no odom";
    clock_start = r.clock;
  }
  const ros::WallTime wall_start = ros::WallTime::now();
  ros::WallDuration(3.0).sleep();
  const double wall = (ros::WallTime::now() - wall_start).toSec();
  std::lock_guard<std::mutex> lock(r.mutex);
  const double simulated = (r.clock - clock_start).toSec();
  const double factor = simulated / wall;
  std::printf("drive_clock at speed 5: %.2f s simulated in %.2f s wall (%.2fx)\n", simulated, wall, factor);
  // speed 5 asked; a loaded CI machine may fall behind, but never ahead.
  EXPECT_GT(factor, 2.5);
  EXPECT_LT(factor, 5.5);
  // odom is stamped in simulated time: within one publish period (and some latency) of /clock.
  EXPECT_NEAR((r.clock - r.odom_stamp).toSec(), 0.0, 0.5);
  // And the node's clock is what this process sees as ros::Time under use_sim_time.
  EXPECT_NEAR((ros::Time::now() - r.clock).toSec(), 0.0, 0.5);
}

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "sim_clock_rostest");
  return RUN_ALL_TESTS();
}
