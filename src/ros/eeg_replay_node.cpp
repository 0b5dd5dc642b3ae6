// eeg_replay: streams a recording (a file, or a synthetic session made on the fly) on
// `eeg/raw` in chunks and its events on `eeg/events`, paced like an amplifier. All the logic
// is in bla::eeg::Replay (include/bla_drone/eeg/replay.h) and bla::common::Pacer (common/clock.h); this file reads the
// parameters, picks the clock and publishes.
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
#include <ros/ros.h>

#include <cmath>
#include <memory>
#include <string>

#include "bla_drone/EegChunk.h"
#include "bla_drone/EegEvent.h"
#include "bla_drone/common/clock.h"
#include "bla_drone/eeg/replay.h"
#include "bla_drone/ros/conversions.h"
#include "bla_drone/ros/diagnostics.h"
#include "bla_drone/ros/params.h"

namespace {

using bla::ros_params::number_param;

using bla::eeg::ReplayError;

struct NodeParams {
  bla::eeg::ReplayConfig replay;
  std::string frame_id;
  double wait_for_subscribers = 0;
};

NodeParams read_params(const ros::NodeHandle& pnh) {
  NodeParams p;
  bla::eeg::ReplayConfig& c = p.replay;
  pnh.param<std::string>("source", c.source, c.source);
  pnh.param<std::string>("true_labels", c.true_labels, c.true_labels);

  XmlRpc::XmlRpcValue v;
  if (pnh.getParam("speed", v)) {
    if (v.getType() == XmlRpc::XmlRpcValue::TypeString)
      c.speed = bla::eeg::parse_speed(static_cast<std::string>(v));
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
      c.channels = bla::eeg::split_channel_list(static_cast<std::string>(v));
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

// Steady-clock deadlines, slept in slices so that Ctrl-C is honoured even at slow speeds.
class NodeSteadyClock : public bla::common::Clock {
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
  bla::common::SteadyClock steady_;
};

// ROS time (simulated under use_sim_time, from /clock).
class RosClock : public bla::common::Clock {
 public:
  std::int64_t now_ns() override { return bla::conversions::to_ns(ros::Time::now()); }
  bool sleep_until_ns(std::int64_t t) override {
    // sleepUntil returns false when time jumps backwards (a bag restarting): keep waiting.
    while (ros::ok())
      if (ros::Time::sleepUntil(bla::conversions::to_ros_time(t))) return true;
    return false;
  }
};

int run(ros::NodeHandle& nh, ros::NodeHandle& pnh) {
  const NodeParams params = read_params(pnh);
  const std::unique_ptr<bla::eeg::Replay> replay = bla::eeg::Replay::open(params.replay);
  const double rate = replay->sample_rate();

  ros::Publisher raw_pub = nh.advertise<bla_drone::EegChunk>("eeg/raw", 100);
  ros::Publisher event_pub = nh.advertise<bla_drone::EegEvent>("eeg/events", 100);
  ROS_INFO("eeg_replay: %s%s", replay->summary().c_str(), ros::Time::isSimTime() ? " (sim time)" : "");

  if (params.wait_for_subscribers > 0) {
    const ros::WallTime give_up = ros::WallTime::now() + ros::WallDuration(params.wait_for_subscribers);
    // Both topics: a recorder that has only connected to eeg/raw would miss early events.
    while (ros::ok() && (raw_pub.getNumSubscribers() == 0 || event_pub.getNumSubscribers() == 0) &&
           ros::WallTime::now() < give_up)
      ros::WallDuration(0.01).sleep();
  }

  const bool sim = ros::Time::isSimTime();
  if (sim) ros::Time::waitForValid();
  NodeSteadyClock steady;
  RosClock ros_clock;
  bla::common::Clock& clock = sim ? static_cast<bla::common::Clock&>(ros_clock) : steady;
  bla::common::Pacer pacer(clock, rate, params.replay.speed);
  pacer.start();
  // Steady deadlines are reported as the system (ROS wall) time they correspond to.
  const std::int64_t stamp_offset = sim ? 0 : bla::conversions::to_ns(ros::Time::now()) - pacer.t0_ns();
  const auto stamp_of = [&](std::int64_t stream_sample) {
    if (!pacer.paced()) return ros::Time::now();
    return bla::conversions::to_ros_time(pacer.due_ns(stream_sample) + stamp_offset);
  };

  bla_drone::EegChunk chunk_msg;
  bla::eeg::ReplayStep step;
  std::int64_t published = 0;
  // /diagnostics: samples should keep coming until the end; quality warnings (NaN bursts,
  // flat channels, gaps in the file) are faults of the data. The lag is how far the last
  // chunk went out after its last sample was due.
  using Kind = bla::common::HealthCounters::Kind;
  bla::common::HealthCounters health;
  const std::size_t samples_counter = health.add("samples published", Kind::Expected);
  const std::size_t warnings_counter = health.add("quality warnings", Kind::Fault);
  double lag_seconds = 0;
  diagnostic_updater::Updater updater;
  bla::conversions::add_health_status(updater, "stream", health,
                                      [&](diagnostic_updater::DiagnosticStatusWrapper& status) {
    status.add("lag behind schedule (s)", lag_seconds);
  });
  while (ros::ok() && replay->next(step)) {
    const bla::eeg::ChunkView& chunk = step.chunk;
    bool interrupted = false;
    pacer.wait_for(chunk.stream_sample + chunk.n_samples, &interrupted);  // last sample exists
    if (interrupted) break;
    bla::conversions::to_msg(chunk, replay->channel_labels(), rate, stamp_of(chunk.stream_sample),
                             params.frame_id, chunk_msg);
    raw_pub.publish(chunk_msg);
    if (pacer.paced())
      lag_seconds = static_cast<double>(clock.now_ns() - pacer.due_ns(chunk.stream_sample + chunk.n_samples)) * 1e-9;
    for (std::size_t i = 0; i < chunk.n_events; ++i) {
      const bla::eeg::Event& e = chunk.events[i];
      const std::int64_t stream_pos = chunk.stream_sample + (e.sample - chunk.first_sample);
      event_pub.publish(bla::conversions::to_msg(e, rate, stamp_of(stream_pos), params.frame_id));
    }
    for (const bla::eeg::QualityWarning& w : step.warnings) {
      ROS_WARN("eeg_replay: %s at sample %lld for %.3f s", w.label.c_str(),
               static_cast<long long>(w.sample), w.n_samples / rate);
      event_pub.publish(bla::conversions::to_msg(w, rate, stamp_of(w.stream_sample), params.frame_id));
    }
    published += chunk.n_samples;
    health.increment(samples_counter, chunk.n_samples);
    health.increment(warnings_counter, static_cast<std::int64_t>(step.warnings.size()));
    updater.update();  // publishes once per diagnostic period
  }
  if (ros::ok()) {
    ROS_INFO("eeg_replay: end of %s after %lld samples", replay->recording().source.c_str(),
             static_cast<long long>(published));
    // Give the transport a moment to deliver the last messages before the process ends.
    ros::WallDuration(0.5).sleep();
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  ros::init(argc, argv, "eeg_replay");
  ros::NodeHandle nh;
  ros::NodeHandle pnh("~");
  try {
    return run(nh, pnh);
  } catch (const std::exception& e) {
    // One line naming the problem; a node without its recording has nothing to fall back to.
    ROS_FATAL("eeg_replay: %s", e.what());
    return 1;
  }
}
