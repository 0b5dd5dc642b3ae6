<?xml version="1.0"?>
<package format="3">
  <name>bla_drone</name>
  <version>0.1.0</version>
  <description>
    Brain-Language-Action drone: motor-imagery EEG, a language-model policy that reads a
    plain-text control instruction, and a Bullet-simulated quadrotor, as ROS 1 nodes and
    plain C++ core libraries.
  </description>
  <maintainer email="maintainers@bla-drone.org">bla_drone maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>catkin</buildtool_depend>

  <depend>roscpp</depend>
  <depend>std_msgs</depend>
  <depend>rosbag</depend>
  <build_depend>message_generation</build_depend>
  <exec_depend>message_runtime</exec_depend>
  <depend>geometry_msgs</depend>
  <depend>nav_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>visualization_msgs</depend>
  <depend>std_srvs</depend>
  <depend>tf2</depend>
  <depend>tf2_ros</depend>
  <depend>urdfdom</depend>
  <depend>bullet</depend>
  <depend>tinyxml2</depend>
  <exec_depend>robot_state_publisher</exec_depend>
  <exec_depend>rviz</exec_depend>
  <depend>eigen</depend>
  <depend>biosig</depend>
  <depend>libmatio-dev</depend>
  <depend>nlohmann-json-dev</depend>
  <test_depend>rostest</test_depend>
  <test_depend>gtest</test_depend>
</package>
