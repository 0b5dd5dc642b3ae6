// eeg_recorder: writes `eeg/raw` and `eeg/events` to a GDF 2.20 file with
// bla::eeg::GdfStreamWriter (eeg/io.h), flushing as it goes so that a crash loses at most
// one flush period of data. The file starts at the first chunk received; sample i of the file
// is acquisition sample first_sample + i, and an event's position is its `sample` minus that
// origin, so events stay on the samples the source gave them. A gap in first_sample is filled
// with NaN (int16: the lowest digital value) so later samples keep their positions; chunks
// that go back are dropped. Data-quality warnings (codes >= 0xF000) are not written. It
// subscribes to eeg/events once eeg/raw is connected (see the constructor).
// src/nodes/eeg_recorder.cpp runs it.
//
// Private parameters: path (required; its folder is created; an existing file is never
// overwritten: the node exits with an error naming it), subject (the GDF patient code, e.g. "A01"), session (the
// GDF recording field, e.g. "calibration T"), flush_period (0.5 s: flushed when that much
// wall time or that much signal has passed, whichever first), samples_per_record (0 = a
// tenth of a second), sample_type ("int16" | "float32"), physical_range (500 uV: int16
// channels span +-physical_range, a step of physical_range / 32767.5), max_gap (60 s: a larger
// jump in first_sample ends the recording with an error).
#pragma once

#include <ros/ros.h>

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "bla_drone/EegChunk.h"
#include "bla_drone/EegEvent.h"
#include "bla_drone/common/health.h"
#include "bla_drone/eeg/io.h"

namespace diagnostic_updater {
class Updater;
}

namespace bla::nodes {

class EegRecorderNode {
 public:
  // Throws eeg::EegError naming the parameter or the file (which exists) at fault.
  EegRecorderNode(ros::NodeHandle nh, ros::NodeHandle pnh);
  ~EegRecorderNode();  // closes the file

  std::int64_t samples_written() const { return writer_ ? writer_->samples_appended() : 0; }

 private:
  struct Params {
    std::string path, subject, session;
    double flush_period = 0.5;
    int samples_per_record = 0;
    eeg::GdfWriteOptions::SampleType sample_type = eeg::GdfWriteOptions::SampleType::Int16;
    double physical_range = 500.0;
    double max_gap = 60.0;
  };
  static Params read_params(const ros::NodeHandle& pnh);
  void on_chunk(const bla_drone::EegChunk::ConstPtr& msg);
  void on_event(const bla_drone::EegEvent::ConstPtr& msg);
  void add_event(const bla_drone::EegEvent& msg);
  void flush();
  void stop(const std::string& why);

  ros::NodeHandle nh_, pnh_;
  Params params_;
  std::unique_ptr<eeg::GdfStreamWriter> writer_;
  bool stopped_ = false;
  std::uint64_t origin_ = 0;       // acquisition index of the file's first sample
  std::uint64_t next_sample_ = 0;  // acquisition index expected next
  double sample_rate_ = 0;
  std::vector<std::string> channels_;
  std::vector<bla_drone::EegEvent> early_events_;  // before the first chunk
  std::int64_t flushed_at_samples_ = 0;
  ros::Subscriber raw_sub_, event_sub_;
  ros::WallTimer flush_timer_, connect_timer_;
  common::HealthCounters health_;
  std::size_t samples_counter_ = 0, events_counter_ = 0, gaps_counter_ = 0, dropped_counter_ = 0;
  std::unique_ptr<diagnostic_updater::Updater> updater_;
};

}  // namespace bla::nodes
