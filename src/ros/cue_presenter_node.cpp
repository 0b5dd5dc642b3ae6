#include "bla_drone/ros/cue_presenter_node.h"

#include <cv_bridge/cv_bridge.h>
#include <sensor_msgs/Image.h>
#include <sensor_msgs/image_encodings.h>

#ifdef BLA_HAVE_HIGHGUI
#include <opencv2/highgui.hpp>
#endif

#include <cmath>
#include <cstdlib>
#include <stdexcept>
#include <utility>

#include "bla_drone/EegEvent.h"
#include "bla_drone/dashboard/cue_view.h"
#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/replay.h"
#include "bla_drone/ros/conversions.h"
#include "bla_drone/ros/params.h"

namespace bla::nodes {

namespace {
constexpr const char* kWindow = "cue_presenter";
}

CuePresenterNode::CuePresenterNode(ros::NodeHandle nh, ros::NodeHandle pnh) : nh_(std::move(nh)), pnh_(std::move(pnh)) {
  const std::string cues_from = pnh_.param<std::string>("cues_from", "");
  if (!cues_from.empty()) {
    eeg::ReplayConfig config;
    config.source = cues_from;
    config.seed = static_cast<std::uint64_t>(pnh_.param("source_seed", 2025));
    const auto replay = eeg::Replay::open(config);
    const eeg::Recording& rec = replay->recording();
    schedule_ = eeg::cue_schedule_from_events(rec.events, rec.sample_rate, rec.source);
    from_recording_ = true;
  } else {
    eeg::CueParadigmOptions o;
    o.runs = pnh_.param("runs", o.runs);
    o.trials_per_run = pnh_.param("trials", o.trials_per_run);
    const int seed = pnh_.param("seed", 1);
    if (seed < 0) throw std::invalid_argument("parameter ~seed must be a non-negative integer");
    o.seed = static_cast<std::uint64_t>(seed);
    schedule_ = eeg::make_cue_schedule(o);
  }
  markers_ = eeg::cue_markers(schedule_);
  publish_events_ = ros_params::bool_param(pnh_, "publish_events", true);
  show_window_ = ros_params::bool_param(pnh_, "show_window", false);
  image_size_ = pnh_.param("image_size", 480);
  if (image_size_ < 64 || image_size_ > 4096) throw std::invalid_argument("parameter ~image_size must be in 64..4096");
  start_delay_ = ros_params::number_param(pnh_, "start_delay", 2.0);
  if (!(start_delay_ >= 0)) throw std::invalid_argument("parameter ~start_delay must be >= 0 s");
  const double rate = ros_params::number_param(pnh_, "rate", 60.0);
  if (!(rate >= 1 && rate <= 1000)) throw std::invalid_argument("parameter ~rate must be in 1..1000 Hz");
  pnh_.param<std::string>("frame_id", frame_id_, "");
#ifdef BLA_HAVE_HIGHGUI
  if (show_window_ && std::getenv("DISPLAY") == nullptr) {
    ROS_WARN("cue_presenter: ~show_window is set but there is no DISPLAY; cue/image only");
    show_window_ = false;
  }
  if (show_window_) cv::namedWindow(kWindow, cv::WINDOW_AUTOSIZE);
#else
  if (show_window_) ROS_WARN("cue_presenter: built without OpenCV highgui; cue/image only");
  show_window_ = false;
#endif
  event_pub_ = nh_.advertise<bla_drone::EegEvent>("eeg/events", 100);
  image_pub_ = nh_.advertise<sensor_msgs::Image>("cue/image", 2);
  raw_sub_ = nh_.subscribe("eeg/raw", 100, &CuePresenterNode::on_chunk, this);
  timer_ = nh_.createWallTimer(ros::WallDuration(1.0 / rate), [this](const ros::WallTimerEvent&) { tick(); });
  ROS_INFO("cue_presenter: %zu trials in %zu runs (%s), %.0f s", schedule_.trials.size(), schedule_.run_starts.size(),
           from_recording_ ? cues_from.c_str() : "seeded", schedule_.end);
}

CuePresenterNode::~CuePresenterNode() {
#ifdef BLA_HAVE_HIGHGUI
  if (show_window_) cv::destroyWindow(kWindow);
#endif
}

void CuePresenterNode::on_chunk(const bla_drone::EegChunk::ConstPtr& msg) {
  if (!(msg->sample_rate > 0)) return;
  clock_.observe(msg->first_sample, conversions::to_ns(msg->header.stamp), msg->sample_rate);
  if (started_) return;
  started_ = true;
  const double fs = msg->sample_rate;
  if (from_recording_) {
    origin_ = 0;  // the recording's own sample indices
  } else {
    origin_ = static_cast<std::int64_t>(msg->first_sample) + std::llround(start_delay_ * fs);
  }
  // Markers already in the past (a replay started part-way) are not shown or published.
  const std::int64_t now = static_cast<std::int64_t>(msg->first_sample);
  while (next_marker_ < markers_.size() && origin_ + std::llround(markers_[next_marker_].time * fs) < now)
    ++next_marker_;
  ROS_INFO("cue_presenter: acquisition at sample %lld, schedule origin at sample %lld", static_cast<long long>(now),
           static_cast<long long>(origin_));
}

void CuePresenterNode::tick() {
  if (!started_) return;
  const double fs = clock_.sample_rate();
  const std::int64_t now = clock_.sample_at(conversions::to_ns(ros::Time::now()));
  while (next_marker_ < markers_.size()) {
    const eeg::CueMarker& m = markers_[next_marker_];
    const std::int64_t sample = origin_ + std::llround(m.time * fs);
    if (sample > now) break;
    ++next_marker_;
    if (next_marker_ == markers_.size()) ROS_INFO("cue_presenter: the last cue of the schedule is out");
    if (!publish_events_) continue;
    bla_drone::EegEvent e;
    e.header.stamp = conversions::to_ros_time(clock_.stamp_of(sample));
    e.header.frame_id = frame_id_;
    e.sample = static_cast<std::uint64_t>(sample);
    e.code = m.code;
    e.duration = static_cast<float>(m.duration);
    e.label = eeg::bci2a::event_description(m.code);
    event_pub_.publish(e);
  }
  const eeg::CueFrame frame = eeg::cue_frame_at(schedule_, static_cast<double>(now - origin_) / fs);
  const int display = static_cast<int>(frame.display) * 8 + frame.class_index + 1;
  const ros::WallTime wall = ros::WallTime::now();
  const bool changed = display != last_display_ || frame.trial != last_trial_;
  if (!changed && (wall - last_image_).toSec() < 1.0) return;  // a still frame once a second
  last_display_ = display;
  last_trial_ = frame.trial;
  last_image_ = wall;
  const cv::Mat img = dashboard::render_cue(frame, image_size_);
  if (image_pub_.getNumSubscribers() > 0) {
    std_msgs::Header h;
    h.stamp = conversions::to_ros_time(clock_.stamp_of(now));
    h.frame_id = frame_id_;
    image_pub_.publish(cv_bridge::CvImage(h, sensor_msgs::image_encodings::BGR8, img).toImageMsg());
  }
#ifdef BLA_HAVE_HIGHGUI
  if (show_window_) {
    cv::imshow(kWindow, img);
    cv::waitKey(1);
  }
#endif
}

}  // namespace bla::nodes
