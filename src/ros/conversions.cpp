#include "bla_drone/ros/conversions.h"

#include <tf2_eigen/tf2_eigen.h>

#include <cmath>
#include <optional>
#include <utility>

#include "bla_drone/actions/actions.h"
#include "bla_drone/common/strings.h"
#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/window_stream.h"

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

void check_chunk(const bla_drone::EegChunk& msg) {
  const std::string where = "EegChunk at sample " + std::to_string(msg.first_sample);
  const std::size_t cols = msg.channels.size();
  if (cols == 0) throw eeg::EegError(where + ": no channels");
  if (cols > kMaxChunkChannels)
    throw eeg::EegError(where + ": " + std::to_string(cols) + " channels (at most " +
                        std::to_string(kMaxChunkChannels) + ")");
  if (msg.n_samples == 0) throw eeg::EegError(where + ": no samples");
  // n_samples < 2^32 and cols <= 512: the product cannot wrap.
  if (msg.data.size() != static_cast<std::size_t>(msg.n_samples) * cols)
    throw eeg::EegError(where + ": " + std::to_string(msg.data.size()) + " values for " +
                        std::to_string(msg.n_samples) + " samples x " + std::to_string(cols) + " channels");
  if (!std::isfinite(msg.sample_rate) || !(msg.sample_rate > 0) || msg.sample_rate > kMaxSampleRate)
    throw eeg::EegError(where + ": sample_rate " + std::to_string(msg.sample_rate) + " Hz (expected (0, " +
                        std::to_string(static_cast<int>(kMaxSampleRate)) + "] Hz)");
  if (msg.first_sample > static_cast<std::uint64_t>(eeg::kMaxSampleIndex))
    throw eeg::EegError(where + ": first_sample beyond " + std::to_string(eeg::kMaxSampleIndex));
}

eeg::SampleMatrix samples_from_msg(const bla_drone::EegChunk& msg) {
  check_chunk(msg);
  const std::size_t cols = msg.channels.size();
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

// ---------------------------------------------------------------------------- quadrotor

namespace bla::conversions {

std::array<std::uint8_t, 3> action_tokens_from_msg(const bla_drone::DroneAction& msg) {
  // uint8[] arrives as bytes; widen first so the core check sees the values as sent.
  const std::vector<int> tokens(msg.tokens.begin(), msg.tokens.end());
  sim::validate_action_tokens(tokens);
  const std::array<std::uint8_t, 3> t = {static_cast<std::uint8_t>(tokens[0]), static_cast<std::uint8_t>(tokens[1]),
                                         static_cast<std::uint8_t>(tokens[2])};
  const std::optional<actions::Action> is = actions::action_from_tokens(t);
  const std::string shown = "[" + std::to_string(t[0]) + "," + std::to_string(t[1]) + "," + std::to_string(t[2]) + "]";
  if (!msg.action.empty()) {
    if (msg.action == "unlisted") {
      if (is)
        throw sim::SimError("action 'unlisted' but tokens " + shown + " are " + actions::action_name(*is));
    } else {
      const std::optional<actions::Action> named = actions::action_from_name(msg.action);
      if (!named) throw sim::SimError("unknown action '" + common::excerpt(msg.action, 40) + "'");
      if (named != is)
        throw sim::SimError("action '" + msg.action + "' but tokens " + shown + " are " +
                            (is ? actions::action_name(*is) : std::string("unlisted")));
    }
  }
  if (!msg.mi_class.empty()) {
    bool known = false;
    for (int c = 0; c < eeg::bci2a::kNumClasses; ++c) known = known || msg.mi_class == eeg::bci2a::class_name(c);
    if (!known) throw sim::SimError("unknown mi_class '" + common::excerpt(msg.mi_class, 40) + "'");
  }
  if (msg.mapping_index >= actions::kNumMappings)
    throw sim::SimError("mapping_index " + std::to_string(msg.mapping_index) + " (expected 0.." +
                        std::to_string(actions::kNumMappings - 1) + ")");
  return t;
}

sim::VelocityCommand velocity_command_from_msg(const geometry_msgs::Twist& msg) {
  const std::array<std::pair<const char*, double>, 4> used = {{{"linear.x", msg.linear.x},
                                                               {"linear.y", msg.linear.y},
                                                               {"linear.z", msg.linear.z},
                                                               {"angular.z", msg.angular.z}}};
  for (const auto& [name, value] : used)
    if (!std::isfinite(value))
      throw sim::SimError(std::string("cmd_vel ") + name + " is " + std::to_string(value) + ", expected a finite number");
  sim::VelocityCommand c;
  c.forward = msg.linear.x;
  c.lateral = msg.linear.y;
  c.vertical = msg.linear.z;
  c.yaw_rate = msg.angular.z;
  c.hold = false;
  return c;
}

geometry_msgs::Pose to_pose(const sim::State& state) {
  geometry_msgs::Pose p;
  p.position = tf2::toMsg(state.position);
  p.orientation = tf2::toMsg(state.orientation.normalized());
  return p;
}

void to_msg(const sim::State& state, const ros::Time& stamp, const std::string& frame_id,
            const std::string& child_frame_id, nav_msgs::Odometry& msg) {
  msg.header.stamp = stamp;
  msg.header.frame_id = frame_id;
  msg.child_frame_id = child_frame_id;
  msg.pose.pose = to_pose(state);
  const Eigen::Vector3d v_body = state.orientation.normalized().conjugate() * state.velocity;
  tf2::toMsg(v_body, msg.twist.twist.linear);
  tf2::toMsg(state.angular_velocity, msg.twist.twist.angular);
  // Ground truth: a small diagonal says "exact" to consumers that read the covariance
  // (robot_localization rejects all-zero covariances as unset).
  msg.pose.covariance.fill(0.0);
  msg.twist.covariance.fill(0.0);
  for (int i = 0; i < 6; ++i) {
    msg.pose.covariance[static_cast<std::size_t>(i * 7)] = 1e-9;
    msg.twist.covariance[static_cast<std::size_t>(i * 7)] = 1e-9;
  }
}

geometry_msgs::TransformStamped to_transform(const sim::State& state, const ros::Time& stamp,
                                             const std::string& frame_id, const std::string& child_frame_id) {
  geometry_msgs::TransformStamped t;
  t.header.stamp = stamp;
  t.header.frame_id = frame_id;
  t.child_frame_id = child_frame_id;
  tf2::toMsg(state.position, t.transform.translation);
  t.transform.rotation = tf2::toMsg(state.orientation.normalized());
  return t;
}

void to_msg(const sim::State& state, const sim::QuadrotorModel& model, const ros::Time& stamp,
            sensor_msgs::JointState& msg) {
  msg.header.stamp = stamp;
  const std::size_t n = model.rotors.size();
  msg.name.resize(n);
  msg.position.resize(n);
  msg.velocity.resize(n);
  msg.effort.clear();
  for (std::size_t i = 0; i < n; ++i) {
    if (msg.name[i] != model.rotors[i].joint) msg.name[i] = model.rotors[i].joint;
    // Wrapped, so the angle stays exact in float consumers after hours of spinning.
    msg.position[i] = std::remainder(state.rotor_angles[i], 2.0 * M_PI);
    msg.velocity[i] = model.rotors[i].spin * state.rotor_speeds[i];
  }
}

}  // namespace bla::conversions
