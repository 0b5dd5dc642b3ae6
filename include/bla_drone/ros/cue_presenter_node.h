// cue_presenter: the Graz motor-imagery paradigm of BCI IV 2a on screen. It renders the cue
// screen (bla::dashboard::render_cue: blank, fixation cross, arrow) on `cue/image`
// (sensor_msgs/Image, for rviz's Image panel) and, when ~show_window is true and a display
// exists, in its own OpenCV window; and it publishes the schedule's events on `eeg/events`:
// 32766 at each run, 768 at each trial (duration 6 s), 769..772 at each cue (1.25 s), or 783
// when the class is unknown.
//
// Clock: it subscribes to `eeg/raw` and follows the acquisition clock
// (bla::eeg::AcquisitionClock: chunk first_sample and stamps). The schedule starts at the
// first chunk (+ ~start_delay); a marker is due at its sample, origin + round(t * rate). A
// display tick (~rate Hz) shows the frame of the sample being acquired now and publishes the
// markers that have come due, each with `sample` = its scheduled sample and stamp = that
// sample's acquisition time. So an event's sample is exact, and the screen changes at most
// one tick (1 / ~rate s) after it; nothing is shown before the first chunk.
//
// Private parameters: runs (6), trials (48 per run, a multiple of 4), seed (1), start_delay
// (2 s), cues_from ("": draw the schedule from the seed; or a recording, any ~source that
// eeg_replay accepts, e.g. a GDF path or "synthetic:A01T": its 768 / cue / 32766 events
// become the schedule, at their own sample indices, so that a recorded session replayed as
// the device shows the cues that match the signal), publish_events (true; false when the
// source publishes the same events itself, as eeg_replay does for the file it replays),
// rate (60 Hz), image_size (480), show_window (false), frame_id ("").
#pragma once

#include <ros/ros.h>

#include <cstdint>
#include <string>
#include <vector>

#include "bla_drone/EegChunk.h"
#include "bla_drone/eeg/acquisition_clock.h"
#include "bla_drone/eeg/cue_paradigm.h"

namespace bla::nodes {

class CuePresenterNode {
 public:
  // Throws std::exception (eeg::EegError, std::invalid_argument) naming the parameter or file.
  CuePresenterNode(ros::NodeHandle nh, ros::NodeHandle pnh);
  ~CuePresenterNode();

 private:
  void on_chunk(const bla_drone::EegChunk::ConstPtr& msg);
  void tick();

  ros::NodeHandle nh_, pnh_;
  eeg::CueSchedule schedule_;
  std::vector<eeg::CueMarker> markers_;
  bool from_recording_ = false;
  bool publish_events_ = true;
  bool show_window_ = false;
  int image_size_ = 480;
  double start_delay_ = 2.0;
  std::string frame_id_;
  eeg::AcquisitionClock clock_;
  bool started_ = false;
  std::int64_t origin_ = 0;       // acquisition sample of schedule time 0
  std::size_t next_marker_ = 0;
  int last_display_ = -1, last_trial_ = -2;
  ros::WallTime last_image_;
  ros::Subscriber raw_sub_;
  ros::Publisher event_pub_, image_pub_;
  ros::WallTimer timer_;
};

}  // namespace bla::nodes
