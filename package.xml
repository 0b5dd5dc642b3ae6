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

  <!-- ROS -->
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
  <depend>diagnostic_updater</depend>
  <depend>diagnostic_msgs</depend>
  <depend>rosgraph_msgs</depend>
  <depend>tf2</depend>
  <depend>tf2_ros</depend>
  <depend>tf2_eigen</depend>
  <depend>cv_bridge</depend>
  <exec_depend>robot_state_publisher</exec_depend>
  <exec_depend>rviz</exec_depend>

  <!-- core libraries (Debian package names, as scripts/setup installs them) -->
  <depend>eigen</depend>
  <depend>urdfdom</depend>
  <depend>bullet</depend>
  <depend>tinyxml2</depend>
  <depend>biosig</depend>
  <depend>libmatio-dev</depend>
  <!-- EEG acquisition devices (eeg_acquisition): eegdev and its free plugins (biosemi, tobiia,
       datafile, which plays xdffileio-readable files) -->
  <depend>libeegdev-dev</depend>
  <exec_depend>eegdev-plugins-free</exec_depend>
  <test_depend>libxdffileio-dev</test_depend>
  <depend>zlib</depend>
  <depend>nlohmann-json-dev</depend>
  <depend>libpcre2-dev</depend>
  <depend>libutf8proc-dev</depend>
  <depend>libopencv-dev</depend>
  <!-- optional: training and the LibTorch reference tests (built when found), OpenBLAS
       for its matrix products, the `bla bench` harness -->
  <build_depend>libtorch-dev</build_depend>
  <exec_depend>libopenblas0-pthread</exec_depend>
  <build_depend>libbenchmark-dev</build_depend>

  <!-- tests: rostests, independent readers of the files we write (BioSig, MNE), rviz
       screenshots under a virtual display, the llama.cpp and tokenizer references (npm) -->
  <test_depend>rostest</test_depend>
  <test_depend>gtest</test_depend>
  <test_depend>libgmock-dev</test_depend>
  <test_depend>roslaunch</test_depend>
  <test_depend>rostopic</test_depend>
  <test_depend>rosservice</test_depend>
  <test_depend>rosnode</test_depend>
  <test_depend>biosig-tools</test_depend>
  <test_depend>python3-mne</test_depend>
  <test_depend>python3-numpy</test_depend>
  <test_depend>python3-scipy</test_depend>
  <test_depend>xvfb</test_depend>
  <test_depend>imagemagick</test_depend>
  <test_depend>nodejs</test_depend>
  <test_depend>catkin_lint</test_depend>
</package>
