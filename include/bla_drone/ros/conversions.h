// The one boundary between the core EEG types and the bla_drone messages (as grid_map's
// GridMapRosConverter is for grid maps): nodes and rostests convert here and nowhere else.
#pragma once

#include <ros/time.h>

#include <string>
#include <vector>

#include "bla_drone/EegChunk.h"
#include "bla_drone/EegEvent.h"
#include "bla_drone/eeg/recording.h"
#include "bla_drone/eeg/replay.h"

namespace bla::conversions {

// Fills `msg` from a chunk (reusing its buffers: the replay loop allocates nothing after
// the first chunk). `labels` are the chunk's channel labels, `stamp` the acquisition time
// of its first sample.
void to_msg(const eeg::ChunkView& chunk, const std::vector<std::string>& labels, double sample_rate,
            const ros::Time& stamp, const std::string& frame_id, bla_drone::EegChunk& msg);

// (n_samples, channels) of a chunk message. Throws eeg::EegError when data.size() is not
// n_samples * channels.size().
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

}  // namespace bla::conversions
