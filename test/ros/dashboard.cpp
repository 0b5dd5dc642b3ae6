// rostest of the dashboard node: frames on bla/dashboard have the configured size and
// encoding, come at about the configured rate, move with the EEG, and show what arrives on
// bla/brain_tokens and bla/mapping (the region of the probability bars and the mapping text
// change once the test publishes them).
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <sensor_msgs/Image.h>

#include <atomic>
#include <mutex>
#include <vector>

#include "bla_drone/BrainTokens.h"
#include "bla_drone/EegChunk.h"
#include "bla_drone/Mapping.h"

namespace {

struct Frames {
  std::mutex mutex;
  std::vector<sensor_msgs::Image::ConstPtr> images;
  std::vector<ros::WallTime> times;
  void on_image(const sensor_msgs::Image::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    images.push_back(m);
    times.push_back(ros::WallTime::now());
  }
  std::size_t size() {
    std::lock_guard<std::mutex> lock(mutex);
    return images.size();
  }
  sensor_msgs::Image::ConstPtr last() {
    std::lock_guard<std::mutex> lock(mutex);
    return images.empty() ? nullptr : images.back();
  }
};

// Pixels that differ between two frames inside the rectangle [x0, x1) x [y0, y1).
int differing(const sensor_msgs::Image& a, const sensor_msgs::Image& b, int x0, int y0, int x1, int y1) {
  int n = 0;
  for (int y = y0; y < y1; ++y)
    for (int x = x0; x < x1; ++x) {
      const std::size_t i = static_cast<std::size_t>(y) * a.step + static_cast<std::size_t>(x) * 3;
      if (a.data[i] != b.data[i] || a.data[i + 1] != b.data[i + 1] || a.data[i + 2] != b.data[i + 2]) ++n;
    }
  return n;
}

bool wait_frames(Frames& f, std::size_t n, double seconds) {
  const ros::WallTime give_up = ros::WallTime::now() + ros::WallDuration(seconds);
  while (f.size() < n && ros::WallTime::now() < give_up && ros::ok()) ros::WallDuration(0.02).sleep();
  return f.size() >= n;
}

TEST(Dashboard, PublishesFramesThatFollowTheStreams) {
  ros::NodeHandle nh;
  Frames frames;
  ros::Subscriber sub = nh.subscribe("bla/dashboard", 50, &Frames::on_image, &frames);
  ros::Publisher tokens_pub = nh.advertise<bla_drone::BrainTokens>("bla/brain_tokens", 5);
  ros::Publisher mapping_pub = nh.advertise<bla_drone::Mapping>("bla/mapping", 1, true);
  ros::AsyncSpinner spinner(1);
  spinner.start();

  std::atomic<int> chunks{0};
  ros::Subscriber raw = nh.subscribe<bla_drone::EegChunk>(
      "eeg/raw", 100, [&chunks](const bla_drone::EegChunk::ConstPtr&) { ++chunks; });
  ASSERT_TRUE(wait_frames(frames, 1, 30.0)) << "no frame on bla/dashboard";
  // The replay synthesizes its session first: wait for a second of EEG.
  const ros::WallTime eeg_limit = ros::WallTime::now() + ros::WallDuration(30.0);
  while (chunks < 25 && ros::WallTime::now() < eeg_limit && ros::ok()) ros::WallDuration(0.02).sleep();
  ASSERT_GE(chunks, 25) << "no EEG on eeg/raw";
  const std::size_t start = frames.size();
  ASSERT_TRUE(wait_frames(frames, start + 10, 10.0));
  {
    std::lock_guard<std::mutex> lock(frames.mutex);
    const double span = (frames.times[start + 9] - frames.times[start]).toSec();
    EXPECT_NEAR(9 / span, 5.0, 1.0) << "frame rate";
    for (std::size_t i = start; i < frames.images.size(); ++i) {
      const sensor_msgs::Image& m = *frames.images[i];
      ASSERT_EQ(m.width, 800u);
      ASSERT_EQ(m.height, 450u);
      ASSERT_EQ(m.encoding, "bgr8");
      ASSERT_EQ(m.step, 800u * 3);
      ASSERT_EQ(m.data.size(), static_cast<std::size_t>(m.step) * m.height);
    }
    // The EEG (left half) scrolls from frame to frame.
    const sensor_msgs::Image& a = *frames.images[start];
    const sensor_msgs::Image& b = *frames.images[start + 9];
    EXPECT_GT(differing(a, b, 0, 30, 480, 260), 1000);
  }

  // Brain tokens and a mapping: the right half (bars, mapping text) changes.
  const sensor_msgs::Image::ConstPtr before = frames.last();
  bla_drone::BrainTokens t;
  t.n_tokens = 5;
  t.dim = 128;
  t.embeddings.assign(640, 0.f);
  t.class_probabilities = {0.05f, 0.8f, 0.1f, 0.05f};
  t.predicted_class = 1;
  t.true_class = 1;
  t.window_kind = "cue";
  t.encode_ms = 3.5f;
  bla_drone::Mapping m;
  m.classes = {"left_hand", "right_hand", "feet", "tongue"};
  m.actions = {"forward", "backward", "ascend", "descend"};
  m.index = 3;
  m.instruction = "left hand: fly forward; right hand: fly backward; feet: ascend; tongue: descend";
  const ros::WallTime give_up = ros::WallTime::now() + ros::WallDuration(5.0);
  while (tokens_pub.getNumSubscribers() == 0 && ros::WallTime::now() < give_up)
    ros::WallDuration(0.02).sleep();
  tokens_pub.publish(t);
  mapping_pub.publish(m);
  const std::size_t n = frames.size();
  ASSERT_TRUE(wait_frames(frames, n + 3, 5.0));
  const sensor_msgs::Image::ConstPtr after = frames.last();
  EXPECT_GT(differing(*before, *after, 500, 30, 800, 200), 500) << "probability bars did not change";
  EXPECT_GT(differing(*before, *after, 500, 210, 800, 320), 300) << "mapping text did not appear";
  spinner.stop();
}

}  // namespace

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "dashboard_test");
  return RUN_ALL_TESTS();
}
