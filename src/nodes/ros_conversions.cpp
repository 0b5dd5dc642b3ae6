#include "bla_drone/ros/conversions.h"

#include <cmath>

#include "bla_drone/eeg/bci_iv_2a.h"

namespace bla::conversions {

void to_msg(const eeg::ChunkView& chunk, const std::vector<std::string>& labels, double sample_rate,
            const ros::Time& stamp, const std::string& frame_id, bla_drone::EegChunk& msg) {
  msg.header.stamp = stamp;
  msg.header.frame_id = frame_id;
  msg.first_sample = static_cast<std::uint64_t>(chunk.first_sample);
  msg.sample_rate = static_cast<float>(sample_rate);
  // The labels only change when the channel selection does, i.e. never within a replay.
  if (msg.channels != labels) msg.channels = labels;
  msg.n_samples = static_cast<std::uint32_t>(chunk.n_samples);
  const std::size_t n = static_cast<std::size_t>(chunk.n_samples) * chunk.n_channels;
  msg.data.assign(chunk.data, chunk.data + n);  // row-major chunk = sample-major message
}

eeg::SampleMatrix samples_from_msg(const bla_drone::EegChunk& msg) {
  const std::size_t cols = msg.channels.size();
  if (msg.data.size() != static_cast<std::size_t>(msg.n_samples) * cols)
    throw eeg::EegError("EegChunk at sample " + std::to_string(msg.first_sample) + ": " +
                        std::to_string(msg.data.size()) + " values for " +
                        std::to_string(msg.n_samples) + " samples x " + std::to_string(cols) +
                        " channels");
  eeg::SampleMatrix m(static_cast<Eigen::Index>(msg.n_samples), static_cast<Eigen::Index>(cols));
  std::copy(msg.data.begin(), msg.data.end(), m.data());
  return m;
}

bla_drone::EegEvent to_msg(const eeg::Event& event, double sample_rate, const ros::Time& stamp,
                           const std::string& frame_id) {
  bla_drone::EegEvent msg;
  msg.header.stamp = stamp;
  msg.header.frame_id = frame_id;
  msg.sample = static_cast<std::uint64_t>(std::max<std::int64_t>(0, event.sample));
  msg.code = event.code;
  msg.duration = static_cast<float>(event.duration / sample_rate);
  msg.label = event.text.empty() ? eeg::bci2a::event_description(event.code) : event.text;
  return msg;
}

bla_drone::EegEvent to_msg(const eeg::QualityWarning& warning, double sample_rate,
                           const ros::Time& stamp, const std::string& frame_id) {
  bla_drone::EegEvent msg;
  msg.header.stamp = stamp;
  msg.header.frame_id = frame_id;
  msg.sample = static_cast<std::uint64_t>(warning.sample);
  msg.code = warning.kind == eeg::QualityWarning::Kind::NonFinite ? bla_drone::EegEvent::WARNING_NAN
                                                                  : bla_drone::EegEvent::WARNING_FLAT;
  msg.duration = static_cast<float>(warning.n_samples / sample_rate);
  msg.label = warning.label;
  return msg;
}

eeg::Event from_msg(const bla_drone::EegEvent& msg, double sample_rate) {
  eeg::Event e;
  e.code = msg.code;
  e.sample = static_cast<std::int64_t>(msg.sample);
  e.duration = std::llround(msg.duration * sample_rate);
  e.text = msg.label;
  return e;
}

ros::Time to_ros_time(std::int64_t ns) {
  ros::Time t;
  t.fromNSec(static_cast<std::uint64_t>(std::max<std::int64_t>(0, ns)));
  return t;
}

std::int64_t to_ns(const ros::Time& t) { return static_cast<std::int64_t>(t.toNSec()); }

}  // namespace bla::conversions
