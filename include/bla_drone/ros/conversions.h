// The one boundary between the core types (EEG, quadrotor) and the ROS messages (as
// grid_map's GridMapRosConverter is for grid maps): nodes and rostests convert here and
// nowhere else. What quadrotor_sim shows in rviz (trail, markers) is in rviz_view.h.
#pragma once

#include <geometry_msgs/Pose.h>
#include <geometry_msgs/TransformStamped.h>
#include <geometry_msgs/Twist.h>
#include <nav_msgs/Odometry.h>
#include <ros/time.h>
#include <sensor_msgs/JointState.h>

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "bla_drone/DroneAction.h"
#include "bla_drone/EegChunk.h"
#include "bla_drone/EegEvent.h"
#include "bla_drone/eeg/recording.h"
#include "bla_drone/eeg/replay.h"
#include "bla_drone/sim/quadrotor.h"

namespace bla::conversions {

// Fills `msg` from a chunk (reusing its buffers: the replay loop allocates nothing after
// the first chunk). `labels` are the chunk's channel labels, `stamp` the acquisition time
// of its first sample.
void to_msg(const eeg::ChunkView& chunk, const std::vector<std::string>& labels, double sample_rate,
            const ros::Time& stamp, const std::string& frame_id, bla_drone::EegChunk& msg);

// Bounds of a chunk that no acquisition reaches.
constexpr std::size_t kMaxChunkChannels = 512;
constexpr double kMaxSampleRate = 100000.0;  // Hz

// Whether a chunk message can be read at all, before anything is allocated for it. Throws
// eeg::EegError naming the field: no channels or more than kMaxChunkChannels, no samples,
// data.size() not n_samples * channels.size() (n_samples 2^31 with a few values), a
// sample_rate that is not a finite number in (0, kMaxSampleRate] Hz, first_sample beyond
// eeg::kMaxSampleIndex. What depends on the stream (its rate, its channel set, samples that
// go back or jump, the stamps) is eeg::WindowStream's to judge.
void check_chunk(const bla_drone::EegChunk& msg);

// (n_samples, channels) of a chunk message, after check_chunk (its eeg::EegError).
eeg::SampleMatrix samples_from_msg(const bla_drone::EegChunk& msg);

// A recording event; `label` is its text, or BioSig's description of the code when the
// recording gave none. Duration converted from samples to seconds.
bla_drone::EegEvent to_msg(const eeg::Event& event, double sample_rate, const ros::Time& stamp,
                           const std::string& frame_id = "");

// A data-quality warning: code WARNING_NAN or WARNING_FLAT, sample = first affected row.
bla_drone::EegEvent to_msg(const eeg::QualityWarning& warning, double sample_rate,
                           const ros::Time& stamp, const std::string& frame_id = "");

// Back to a core event (duration rounded to samples); text = label.
eeg::Event from_msg(const bla_drone::EegEvent& msg, double sample_rate);

// Nanoseconds of a clock reading -> ros::Time, and back.
ros::Time to_ros_time(std::int64_t ns);
std::int64_t to_ns(const ros::Time& t);

// ---------------------------------------------------------------------------- quadrotor

// The three tokens of an action message, checked by sim::validate_action_tokens, and the
// fields that describe them: action must be "" (tokens alone, as a hand-made message), the
// name of the action the tokens are ("forward" for [2, 1, 1]) or "unlisted" for tokens
// that are no listed action; mi_class "" or a class name (left_hand ...); mapping_index
// below actions::kNumMappings (840). Throws sim::SimError naming the problem ("action has 2
// tokens, expected 3", "token 0 is 3, ...", "action 'forward' but tokens [0,1,1] are
// backward").
std::array<std::uint8_t, 3> action_tokens_from_msg(const bla_drone::DroneAction& msg);

// A Twist in the body-level terms of the simulator: linear.x forward, linear.y left,
// linear.z up, angular.z yaw rate (left positive); the other fields are ignored, as a
// quadrotor cannot follow them. Throws sim::SimError on a NaN or infinite field in use.
sim::VelocityCommand velocity_command_from_msg(const geometry_msgs::Twist& msg);

geometry_msgs::Pose to_pose(const sim::State& state);

// Odometry in REP 105 terms: pose in `frame_id` (world), twist in `child_frame_id` (body),
// so the world-frame velocity of the state is rotated into the body frame.
void to_msg(const sim::State& state, const ros::Time& stamp, const std::string& frame_id,
            const std::string& child_frame_id, nav_msgs::Odometry& msg);

// world -> base_link.
geometry_msgs::TransformStamped to_transform(const sim::State& state, const ros::Time& stamp,
                                             const std::string& frame_id, const std::string& child_frame_id);

// Rotor joints (names from the model, i.e. the URDF) with their spin angles (wrapped to
// [-pi, pi)) and signed speeds, for robot_state_publisher. Reuses the message's buffers.
void to_msg(const sim::State& state, const sim::QuadrotorModel& model, const ros::Time& stamp,
            sensor_msgs::JointState& msg);

}  // namespace bla::conversions
