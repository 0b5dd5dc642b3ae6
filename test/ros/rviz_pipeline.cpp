// rostest wrapper of scripts/rviz_screenshot on pipeline.launch (through
// rviz_pipeline_scene.launch), so that its verdict lands in build/test_results with the other
// tests. The script does the work; this test reports its check, fails with its exit status,
// and checks that bla_policy decided on EEG windows while the screenshots were taken (the
// picture is of a working pipeline, not of an idle drone). A missing tool (exit 77: no Xvfb
// or ImageMagick) skips instead of failing.
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <sys/wait.h>

#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>

#include <sensor_msgs/Image.h>

#include "bla_drone/DroneAction.h"

namespace {

std::atomic<int> decisions{0};
std::atomic<int> dashboard_frames{0};

void on_dashboard(const sensor_msgs::Image::ConstPtr& m) {
  if (m->width > 0 && m->height > 0) ++dashboard_frames;
}

// The window as users see it: config/pipeline.rviz (3-D view and the Dashboard image panel),
// not full screen, on a virtual display of its own. Exit 77 when Xvfb or import is missing.
const char* kViewScript = R"(
set -u
for tool in Xvfb import roslaunch; do command -v "$tool" >/dev/null || exit 77; done
n=140
while [ -e "/tmp/.X$n-lock" ] || [ -e "/tmp/.X11-unix/X$n" ]; do n=$((n + 1)); done
Xvfb ":$n" -screen 0 1280x900x24 -nolisten tcp >"$OUT/view.xvfb.log" 2>&1 &
xvfb=$!
for _ in $(seq 50); do [ -e "/tmp/.X11-unix/X$n" ] && break; sleep 0.1; done
export DISPLAY=":$n" LIBGL_ALWAYS_SOFTWARE=1
roslaunch bla_drone rviz_pipeline_scene.launch >"$OUT/view.launch.log" 2>&1 &
launch=$!
sleep 35
rc=0
kill -0 "$launch" 2>/dev/null || rc=1
import -window root "$OUT/view.png" || rc=1
kill -INT "$launch" 2>/dev/null; wait "$launch" 2>/dev/null
kill "$xvfb" 2>/dev/null
exit $rc
)";

void on_action(const bla_drone::DroneAction::ConstPtr& m) {
  if (m->window_end_sample > 0) ++decisions;  // not the watchdog's hover
}

TEST(RvizPipeline, TheDroneOfThePipelineIsDrawn) {
  ros::NodeHandle nh;
  ros::Subscriber sub = nh.subscribe("bla/action", 100, on_action);
  std::string model;
  ros::param::param<std::string>("~model", model, "");
  const std::string out = BLA_SOURCE_DIR "/test/artifacts/rviz/pipeline";
  // DISPLAY unset: the script starts its own Xvfb. pipeline.launch takes its model from
  // BLA_MODEL. The models take a few seconds to load and rviz several more with software
  // GL: wait 30 s before each screenshot.
  const std::string cmd = "env -u DISPLAY" + (model.empty() ? std::string() : " BLA_MODEL='" + model + "'") +
                          " " BLA_SOURCE_DIR "/scripts/rviz_screenshot --launch bla_drone rviz_pipeline_scene.launch --wait 30"
                          " --out '" + out + "' 2>&1";
  std::printf("running: %s\n", cmd.c_str());
  std::fflush(stdout);
  const int status = std::system(cmd.c_str());
  ASSERT_TRUE(WIFEXITED(status)) << "the script was killed";
  const int rc = WEXITSTATUS(status);
  if (rc == 77) GTEST_SKIP() << "Xvfb or ImageMagick missing";
  std::ifstream check(out + "/check.txt");
  std::stringstream text;
  text << check.rdbuf();
  std::printf("%s\nscreenshots: %s/robot.png %s/norobot.png; %d decisions on bla/action meanwhile\n",
              text.str().c_str(), out.c_str(), out.c_str(), decisions.load());
  EXPECT_EQ(rc, 0) << "rviz_screenshot failed:\n" << text.str();
  EXPECT_NE(text.str().find("result: pass"), std::string::npos);
  EXPECT_GT(decisions.load(), 0) << "bla_policy made no decision during the screenshots";
}

TEST(RvizPipeline, TheDashboardIsShownNextToTheFlight) {
  ros::NodeHandle nh;
  ros::Subscriber sub = nh.subscribe("bla/dashboard", 10, on_dashboard);
  std::string model;
  ros::param::param<std::string>("~model", model, "");
  const std::string out = BLA_SOURCE_DIR "/test/artifacts/rviz/pipeline";
  const std::string cmd = "env -u DISPLAY OUT='" + out + "'" +
                          (model.empty() ? std::string() : " BLA_MODEL='" + model + "'") + " bash -c '" +
                          std::string(kViewScript) + "' 2>&1";
  const int status = std::system(cmd.c_str());
  ASSERT_TRUE(WIFEXITED(status)) << "the screenshot was killed";
  if (WEXITSTATUS(status) == 77) GTEST_SKIP() << "Xvfb or ImageMagick missing";
  EXPECT_EQ(WEXITSTATUS(status), 0) << "see " << out << "/view.launch.log";
  std::printf("screenshot: %s/view.png; %d bla/dashboard frames meanwhile\n", out.c_str(), dashboard_frames.load());
  EXPECT_GT(dashboard_frames.load(), 0) << "no bla/dashboard image while rviz showed the pipeline";
}

}  // namespace

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "rviz_pipeline_test");
  ros::AsyncSpinner spinner(1);
  spinner.start();
  const int rc = RUN_ALL_TESTS();
  spinner.stop();
  return rc;
}
