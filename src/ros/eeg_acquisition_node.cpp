#include "bla_drone/ros/eeg_acquisition_node.h"

#include <ros/ros.h>

#include <algorithm>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "bla_drone/EegChunk.h"
#include "bla_drone/EegEvent.h"
#include "bla_drone/common/clock.h"
#include "bla_drone/eeg/replay.h"
#include "bla_drone/ros/conversions.h"
#include "bla_drone/ros/diagnostics.h"
#include "bla_drone/ros/params.h"

namespace bla::nodes {

namespace {

using eeg::AcquisitionError;
using Kind = eeg::AcquisitionError::Kind;
using ros_params::number_param;

// Live data are stamped with the wall clock whatever use_sim_time says: the device runs on
// real time.
std::int64_t wall_ns() { return static_cast<std::int64_t>(ros::WallTime::now().toNSec()); }

int int_param(const ros::NodeHandle& pnh, const std::string& name, int fallback) {
  XmlRpc::XmlRpcValue v;
  if (!pnh.getParam(name, v)) return fallback;
  if (v.getType() != XmlRpc::XmlRpcValue::TypeInt)
    throw AcquisitionError(Kind::BadConfig, "parameter ~" + name + " must be an integer");
  return static_cast<int>(v);
}

}  // namespace

EegAcquisitionNode::Params EegAcquisitionNode::read_params(const ros::NodeHandle& pnh) {
  Params p;
  eeg::AcquisitionConfig& c = p.acquisition;
  if (!pnh.getParam("device", c.device) || c.device.empty())
    throw AcquisitionError(Kind::BadConfig,
                           "parameter ~device is required (an eegdev string such as datafile|path|FILE, "
                           "biosemi|numch|64, tobiia|host|HOST)");
  std::string groups;
  pnh.param<std::string>("channel_groups", groups, "");
  c.groups = eeg::parse_channel_groups(groups);
  c.chunk_size = int_param(pnh, "chunk_size", c.chunk_size);
  c.expected_channels = int_param(pnh, "expected_channels", 0);
  const int mask = int_param(pnh, "trigger_mask", static_cast<int>(c.trigger_mask));
  if (mask < 0) throw AcquisitionError(Kind::BadConfig, "parameter ~trigger_mask must be >= 0");
  c.trigger_mask = static_cast<std::uint32_t>(mask);
  p.flat_seconds = number_param(pnh, "flat_seconds", p.flat_seconds);
  pnh.param<std::string>("frame_id", p.frame_id, "");
  p.wait_for_subscribers = number_param(pnh, "wait_for_subscribers", 0.0);
  return p;
}

EegAcquisitionNode::EegAcquisitionNode(ros::NodeHandle nh, ros::NodeHandle pnh)
    : nh_(std::move(nh)),
      pnh_(std::move(pnh)),
      params_(read_params(pnh_)),
      acq_(eeg::Acquisition::open(params_.acquisition)) {
  raw_pub_ = nh_.advertise<bla_drone::EegChunk>("eeg/raw", 100);
  event_pub_ = nh_.advertise<bla_drone::EegEvent>("eeg/events", 100);
  ROS_INFO("eeg_acquisition: %s", acq_->summary().c_str());
}

void EegAcquisitionNode::run() {
  const double rate = acq_->sample_rate();
  const std::vector<std::string> labels = acq_->labels();
  if (params_.wait_for_subscribers > 0) {
    const ros::WallTime give_up = ros::WallTime::now() + ros::WallDuration(params_.wait_for_subscribers);
    while (ros::ok() && (raw_pub_.getNumSubscribers() == 0 || event_pub_.getNumSubscribers() == 0) &&
           ros::WallTime::now() < give_up)
      ros::WallDuration(0.01).sleep();
  }
  eeg::QualityOptions quality;
  quality.flat_seconds = params_.flat_seconds;
  eeg::QualityScanner scanner(labels, rate, quality);

  using HKind = common::HealthCounters::Kind;
  common::HealthCounters health;
  const std::size_t samples_counter = health.add("samples published", HKind::Expected);
  const std::size_t events_counter = health.add("trigger events", HKind::Info);
  const std::size_t warnings_counter = health.add("quality warnings", HKind::Fault);
  std::int64_t backlog = 0, max_backlog = 0;
  double delay_seconds = 0;
  diagnostic_updater::Updater updater;
  conversions::add_health_status(updater, "acquisition", health, [&](diagnostic_updater::DiagnosticStatusWrapper& s) {
    s.add("device", params_.acquisition.device);
    s.add("sample rate (Hz)", rate);
    s.add("backlog (samples)", backlog);
    s.add("max backlog (samples)", max_backlog);
    s.add("last sample to publication (s)", delay_seconds);
  });

  eeg::SampleClock clock(rate);
  const auto stamp_of = [&](std::int64_t sample) { return conversions::to_ros_time(clock.stamp_ns(sample)); };
  eeg::AcquiredChunk chunk;
  bla_drone::EegChunk msg;
  std::vector<eeg::QualityWarning> warnings;
  clock.start(wall_ns());
  acq_->start();
  while (ros::ok()) {
    if (!acq_->read(chunk)) break;
    const std::int64_t received = wall_ns();
    clock.observe(chunk.first_sample + chunk.n_samples, received);
    eeg::ChunkView view;
    view.first_sample = view.stream_sample = chunk.first_sample;
    view.n_samples = chunk.n_samples;
    view.n_channels = chunk.n_channels;
    view.data = chunk.data.data();
    view.events = chunk.events.data();
    view.n_events = chunk.events.size();
    conversions::to_msg(view, labels, rate, stamp_of(chunk.first_sample), params_.frame_id, msg);
    raw_pub_.publish(msg);
    for (const eeg::Event& e : chunk.events) {
      bla_drone::EegEvent ev = conversions::to_msg(e, rate, stamp_of(e.sample), params_.frame_id);
      event_pub_.publish(ev);
    }
    warnings.clear();
    scanner.scan(view, warnings);
    for (const eeg::QualityWarning& w : warnings) {
      ROS_WARN("eeg_acquisition: %s at sample %lld for %.3f s", w.label.c_str(), static_cast<long long>(w.sample),
               w.n_samples / rate);
      event_pub_.publish(conversions::to_msg(w, rate, stamp_of(w.sample), params_.frame_id));
    }
    backlog = chunk.backlog;
    max_backlog = std::max(max_backlog, backlog);
    delay_seconds = static_cast<double>(received - clock.stamp_ns(chunk.first_sample + chunk.n_samples - 1)) * 1e-9;
    health.increment(samples_counter, chunk.n_samples);
    health.increment(events_counter, static_cast<std::int64_t>(chunk.events.size()));
    health.increment(warnings_counter, static_cast<std::int64_t>(warnings.size()));
    updater.update();
  }
  acq_->stop();
  if (ros::ok()) {
    ROS_INFO("eeg_acquisition: end of stream after %lld samples (max backlog %lld)",
             static_cast<long long>(acq_->samples_read()), static_cast<long long>(max_backlog));
    ros::WallDuration(0.5).sleep();  // let the transport deliver the last messages
  }
}

}  // namespace bla::nodes
