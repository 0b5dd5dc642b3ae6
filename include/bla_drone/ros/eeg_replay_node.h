// eeg_replay: streams a recording (a file, or a synthetic session made on the fly) on
// `eeg/raw` in chunks and its events on `eeg/events`, paced like an amplifier. All the logic
// is in bla::eeg::Replay (include/bla_drone/eeg/replay.h) and bla::common::Pacer
// (common/clock.h); this class reads the parameters, picks the clock and publishes.
// src/nodes/eeg_replay.cpp runs it.
//
// Private parameters: source ("synthetic:A01T" | path), speed (1; 0 or "max" = as fast as
// possible), chunk_size (10), loop (false), start_offset (0 s), channels (list or "C3,Cz";
// empty = all), seed (2025, synthetic sources), true_labels ("auto": an evaluation session's
// unknown cues get their true classes from the synthetic generator or from
// true_labels/<name>.mat beside the file; "none"; or a .mat path), flat_seconds (0.2), frame_id (""),
// wait_for_subscribers (0 s: how long to wait for a subscriber on both topics before the
// clock starts, so that a recorder or a test sees the first sample).
//
// Stamps: chunk = due time of its first sample, event = due time of its sample (see
// replay.h). With use_sim_time the deadlines are ROS times; otherwise they are steady-clock
// deadlines and the stamps the system time they correspond to. Unpaced (speed max), the
// stamp is the publication time: there is no due time to report.
#pragma once

#include <ros/node_handle.h>

#include <memory>
#include <string>

#include "bla_drone/eeg/replay.h"

namespace bla::nodes {

class EegReplayNode {
 public:
  // Topics on `nh`, parameters from `pnh`; opens the recording. Throws bla::eeg::ReplayError
  // (or the reader's error) naming the parameter or file at fault.
  EegReplayNode(ros::NodeHandle nh, ros::NodeHandle pnh);

  // Streams the recording at its pace until its end (or forever with ~loop), or until ROS
  // shuts down.
  void run();

 private:
  struct Params {
    eeg::ReplayConfig replay;
    std::string frame_id;
    double wait_for_subscribers = 0;
  };
  static Params read_params(const ros::NodeHandle& pnh);

  ros::NodeHandle nh_, pnh_;
  Params params_;
  std::unique_ptr<eeg::Replay> replay_;
  ros::Publisher raw_pub_, event_pub_;
};

}  // namespace bla::nodes
