// eeg_acquisition: live EEG from an eegdev device on `eeg/raw`, exactly as eeg_replay
// publishes a recording (same EegChunk: labels, microvolts, first_sample, stamp = acquisition
// time of the first sample), and the device's trigger changes on `eeg/events`. The device
// work is in bla::eeg::Acquisition (include/bla_drone/eeg/acquisition.h); this class reads
// the parameters, stamps and publishes. src/nodes/eeg_acquisition.cpp runs it.
//
// Private parameters: device (eegdev string, required: "datafile|path|/data/A01E.gdf",
// "biosemi|numch|64", "tobiia|host|10.0.0.2"), channel_groups ("" = every data channel;
// "eeg,sensor" or "eeg:0:22,sensor:0:3"), chunk_size (10), expected_channels (0 = any; else
// opening fails unless the groups give exactly this many), trigger_mask (65535),
// flat_seconds (0.2, the quality scanner's), frame_id (""), wait_for_subscribers (0 s, before
// acquisition starts).
//
// Stamps: bla::eeg::SampleClock -- the ROS time at start plus first_sample / rate, moved back
// only if a chunk arrives before that mapping allows. Events carry the stamp of their sample.
// /diagnostics: samples published, quality warnings, backlog (samples left in eegdev's buffer
// after a read) and the delay of the last chunk behind its last sample's acquisition time.
// A sample overrun or a lost device ends the node with a FATAL line giving the counts.
#pragma once

#include <ros/node_handle.h>

#include <memory>
#include <string>

#include "bla_drone/eeg/acquisition.h"

namespace bla::nodes {

class EegAcquisitionNode {
 public:
  // Opens the device. Throws bla::eeg::AcquisitionError naming the parameter or device at fault.
  EegAcquisitionNode(ros::NodeHandle nh, ros::NodeHandle pnh);

  // Acquires and publishes until the device ends (a datafile's end) or ROS shuts down.
  // Throws AcquisitionError on an overrun or a lost device.
  void run();

 private:
  struct Params {
    eeg::AcquisitionConfig acquisition;
    double flat_seconds = 0.2;
    std::string frame_id;
    double wait_for_subscribers = 0;
  };
  static Params read_params(const ros::NodeHandle& pnh);

  ros::NodeHandle nh_, pnh_;
  Params params_;
  std::unique_ptr<eeg::Acquisition> acq_;
  ros::Publisher raw_pub_, event_pub_;
};

}  // namespace bla::nodes
