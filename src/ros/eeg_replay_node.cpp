#include "bla_drone/ros/eeg_replay_node.h"

#include <ros/ros.h>

#include <cmath>
#include <cstdint>
#include <string>
#include <utility>

#include "bla_drone/EegChunk.h"
#include "bla_drone/EegEvent.h"
#include "bla_drone/common/clock.h"
#include "bla_drone/ros/conversions.h"
#include "bla_drone/ros/diagnostics.h"
#include "bla_drone/ros/params.h"

namespace bla::nodes {

namespace {

using eeg::ReplayError;
using ros_params::number_param;

// Steady-clock deadlines, slept in slices so that Ctrl-C is honoured even at slow speeds.
class NodeSteadyClock : public common::Clock {
 public:
  std::int64_t now_ns() override { return steady_.now_ns(); }
  bool sleep_until_ns(std::int64_t t) override {
    constexpr std::int64_t kSlice = 100000000;  // 100 ms
    while (ros::ok()) {
      const std::int64_t now = steady_.now_ns();
      if (now >= t) return true;
      steady_.sleep_until_ns(t - now > kSlice ? now + kSlice : t);
    }
    return false;
  }

 private:
  common::SteadyClock steady_;
};

// ROS time (simulated under use_sim_time, from /clock).
class RosClock : public common::Clock {
 public:
  std::int64_t now_ns() override { return conversions::to_ns(ros::Time::now()); }
  bool sleep_until_ns(std::int64_t t) override {
    // sleepUntil returns false when time jumps backwards (a bag restarting): keep waiting.
    while (ros::ok())
      if (ros::Time::sleepUntil(conversions::to_ros_time(t))) return true;
    return false;
  }
};

}  // namespace

EegReplayNode::Params EegReplayNode::read_params(const ros::NodeHandle& pnh) {
  Params p;
  eeg::ReplayConfig& c = p.replay;
  pnh.param<std::string>("source", c.source, c.source);
  pnh.param<std::string>("true_labels", c.true_labels, c.true_labels);

  XmlRpc::XmlRpcValue v;
  if (pnh.getParam("speed", v)) {
    if (v.getType() == XmlRpc::XmlRpcValue::TypeString)
      c.speed = eeg::parse_speed(static_cast<std::string>(v));
    else
      c.speed = number_param(pnh, "speed", 1.0);
  }
  if (pnh.getParam("chunk_size", v)) {
    if (v.getType() != XmlRpc::XmlRpcValue::TypeInt)
      throw ReplayError("parameter ~chunk_size must be an integer");
    c.chunk_size = static_cast<int>(v);
  }
  if (pnh.getParam("loop", v)) {
    if (v.getType() != XmlRpc::XmlRpcValue::TypeBoolean) throw ReplayError("parameter ~loop must be true or false");
    c.loop = static_cast<bool>(v);
  }
  c.start_offset = number_param(pnh, "start_offset", 0.0);
  if (pnh.getParam("channels", v)) {
    if (v.getType() == XmlRpc::XmlRpcValue::TypeString) {
      c.channels = eeg::split_channel_list(static_cast<std::string>(v));
    } else if (v.getType() == XmlRpc::XmlRpcValue::TypeArray) {
      for (int i = 0; i < v.size(); ++i) {
        if (v[i].getType() != XmlRpc::XmlRpcValue::TypeString)
          throw ReplayError("parameter ~channels must be a list of channel labels");
        c.channels.push_back(static_cast<std::string>(v[i]));
      }
    } else {
      throw ReplayError("parameter ~channels must be a list or a comma-separated string");
    }
  }
  if (pnh.getParam("seed", v)) {
    if (v.getType() != XmlRpc::XmlRpcValue::TypeInt || static_cast<int>(v) < 0)
      throw ReplayError("parameter ~seed must be a non-negative integer");
    c.seed = static_cast<std::uint64_t>(static_cast<int>(v));
  }
  c.quality.flat_seconds = number_param(pnh, "flat_seconds", c.quality.flat_seconds);
  pnh.param<std::string>("frame_id", p.frame_id, "");
  p.wait_for_subscribers = number_param(pnh, "wait_for_subscribers", 0.0);
  return p;
}

EegReplayNode::EegReplayNode(ros::NodeHandle nh, ros::NodeHandle pnh)
    : nh_(std::move(nh)), pnh_(std::move(pnh)), params_(read_params(pnh_)), replay_(eeg::Replay::open(params_.replay)) {
  raw_pub_ = nh_.advertise<bla_drone::EegChunk>("eeg/raw", 100);
  event_pub_ = nh_.advertise<bla_drone::EegEvent>("eeg/events", 100);
  ROS_INFO("eeg_replay: %s%s", replay_->summary().c_str(), ros::Time::isSimTime() ? " (sim time)" : "");
}

void EegReplayNode::run() {
  const double rate = replay_->sample_rate();
  if (params_.wait_for_subscribers > 0) {
    const ros::WallTime give_up = ros::WallTime::now() + ros::WallDuration(params_.wait_for_subscribers);
    // Both topics: a recorder that has only connected to eeg/raw would miss early events.
    while (ros::ok() && (raw_pub_.getNumSubscribers() == 0 || event_pub_.getNumSubscribers() == 0) &&
           ros::WallTime::now() < give_up)
      ros::WallDuration(0.01).sleep();
  }

  const bool sim = ros::Time::isSimTime();
  if (sim) ros::Time::waitForValid();
  NodeSteadyClock steady;
  RosClock ros_clock;
  common::Clock& clock = sim ? static_cast<common::Clock&>(ros_clock) : steady;
  common::Pacer pacer(clock, rate, params_.replay.speed);
  pacer.start();
  // Steady deadlines are reported as the system (ROS wall) time they correspond to.
  const std::int64_t stamp_offset = sim ? 0 : conversions::to_ns(ros::Time::now()) - pacer.t0_ns();
  const auto stamp_of = [&](std::int64_t stream_sample) {
    if (!pacer.paced()) return ros::Time::now();
    return conversions::to_ros_time(pacer.due_ns(stream_sample) + stamp_offset);
  };

  bla_drone::EegChunk chunk_msg;
  eeg::ReplayStep step;
  std::int64_t published = 0;
  // /diagnostics: samples should keep coming until the end; quality warnings (NaN bursts,
  // flat channels, gaps in the file) are faults of the data. The lag is how far the last
  // chunk went out after its last sample was due.
  using Kind = common::HealthCounters::Kind;
  common::HealthCounters health;
  const std::size_t samples_counter = health.add("samples published", Kind::Expected);
  const std::size_t warnings_counter = health.add("quality warnings", Kind::Fault);
  double lag_seconds = 0;
  diagnostic_updater::Updater updater;
  conversions::add_health_status(updater, "stream", health, [&](diagnostic_updater::DiagnosticStatusWrapper& status) {
    status.add("lag behind schedule (s)", lag_seconds);
  });
  while (ros::ok() && replay_->next(step)) {
    const eeg::ChunkView& chunk = step.chunk;
    bool interrupted = false;
    pacer.wait_for(chunk.stream_sample + chunk.n_samples, &interrupted);  // last sample exists
    if (interrupted) break;
    conversions::to_msg(chunk, replay_->channel_labels(), rate, stamp_of(chunk.stream_sample), params_.frame_id,
                        chunk_msg);
    raw_pub_.publish(chunk_msg);
    if (pacer.paced())
      lag_seconds = static_cast<double>(clock.now_ns() - pacer.due_ns(chunk.stream_sample + chunk.n_samples)) * 1e-9;
    for (std::size_t i = 0; i < chunk.n_events; ++i) {
      const eeg::Event& e = chunk.events[i];
      const std::int64_t stream_pos = chunk.stream_sample + (e.sample - chunk.first_sample);
      event_pub_.publish(conversions::to_msg(e, rate, stamp_of(stream_pos), params_.frame_id));
    }
    for (const eeg::QualityWarning& w : step.warnings) {
      ROS_WARN("eeg_replay: %s at sample %lld for %.3f s", w.label.c_str(), static_cast<long long>(w.sample),
               w.n_samples / rate);
      event_pub_.publish(conversions::to_msg(w, rate, stamp_of(w.stream_sample), params_.frame_id));
    }
    published += chunk.n_samples;
    health.increment(samples_counter, chunk.n_samples);
    health.increment(warnings_counter, static_cast<std::int64_t>(step.warnings.size()));
    updater.update();  // publishes once per diagnostic period
  }
  if (ros::ok()) {
    ROS_INFO("eeg_replay: end of %s after %lld samples", replay_->recording().source.c_str(),
             static_cast<long long>(published));
    // Give the transport a moment to deliver the last messages before the process ends.
    ros::WallDuration(0.5).sleep();
  }
}

}  // namespace bla::nodes
