// A recording against the file it was acquired from: the round trip of the calibration loop
// (a file played by the datafile device or the replay, recorded by eeg_recorder). Channels are
// matched by label; samples row by row from `offset`; events by code at their samples.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "bla_drone/eeg/recording.h"

namespace bla::eeg {

struct RecordingComparison {
  std::int64_t offset = 0;            // source sample of the recording's first sample
  std::int64_t samples_compared = 0;  // rows compared (the shorter of the two from offset)
  std::int64_t samples_missing = 0;   // source rows after offset the recording lacks
  int channels_compared = 0;
  std::vector<std::string> channels_missing;  // source channels the recording lacks
  double worst_difference = 0;        // largest |recorded - source|, in the channel's unit
  double worst_in_steps = 0;          // the same in the recording's int16 steps (largest over channels)
  std::string worst_channel;
  int events_source = 0, events_matched = 0;
  int events_missing = 0;             // source events with no recorded event of that code at that sample
  int events_extra = 0;               // recorded events that match no source event
  std::int64_t worst_event_offset = 0;  // largest |recorded - source| sample of a matched pair
};

// `tolerance_samples`: how far from its source sample a recorded event may lie and still be
// matched (its offset is then reported). `offset`: the source sample the recording starts at;
// -1 finds it (the best match of the first samples among the source's first `max_offset` rows).
// Throws EegError when the rates differ or no channel label is shared.
RecordingComparison compare_recordings(const Recording& recorded, const Recording& source,
                                       std::int64_t offset = 0, std::int64_t tolerance_samples = 0,
                                       std::int64_t max_offset = 2500);

// The quantisation step of a channel the project's writers store as int16.
double int16_step(const Channel& channel);

}  // namespace bla::eeg
