// rostest wrapper of scripts/rviz_screenshot, so that its verdict lands in build/test_results
// with the other tests (catkin_test_results reads only the XML files there). The script does
// the work; this test reports its check and fails with its exit status. A missing tool
// (exit 77: no Xvfb or ImageMagick) skips instead of failing, as on a machine without them
// the test says nothing about rviz.
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <sys/wait.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>

namespace {

TEST(RvizScreenshot, RobotModelIsDrawn) {
  const std::string out = BLA_SOURCE_DIR "/test/artifacts/rviz";
  // DISPLAY unset: the script starts its own Xvfb rather than drawing on a user's screen.
  const std::string cmd = "env -u DISPLAY " BLA_SOURCE_DIR "/scripts/rviz_screenshot --out '" + out + "' 2>&1";
  std::printf("running: %s\n", cmd.c_str());
  std::fflush(stdout);
  const int status = std::system(cmd.c_str());
  ASSERT_TRUE(WIFEXITED(status)) << "the script was killed";
  const int rc = WEXITSTATUS(status);
  if (rc == 77) GTEST_SKIP() << "Xvfb or ImageMagick missing";
  std::ifstream check(out + "/check.txt");
  std::stringstream text;
  text << check.rdbuf();
  std::printf("%s\nscreenshots: %s/robot.png %s/norobot.png\n", text.str().c_str(), out.c_str(), out.c_str());
  EXPECT_EQ(rc, 0) << "rviz_screenshot failed:\n" << text.str();
  EXPECT_NE(text.str().find("result: pass"), std::string::npos);
}

}  // namespace

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "rviz_screenshot_test");
  return RUN_ALL_TESTS();
}
