// Mapping recordings of other montages and rates onto the 22-channel 250 Hz BCI IV 2a
// montage: channel selection by label and resampling.
#pragma once

#include <string>
#include <vector>

#include "bla_drone/eeg/recording.h"

namespace bla::eeg {

// A new recording with exactly `labels` as its channels, in that order, picked from `rec`
// by label (normalize_label: case, punctuation and "EEG-" prefixes ignored). Throws
// EegError listing every missing channel ("FILE: missing channels CPz, POz (have: ...)").
Recording select_channels(const Recording& rec, const std::vector<std::string>& labels);

// Band-limited resampling (windowed-sinc polyphase, anti-aliasing at the lower Nyquist) to
// `target_rate`; event samples are rescaled. Identity when the rates are equal.
Recording resample(const Recording& rec, double target_rate);

// select_channels(kEegChannels) + resample(250 Hz): the input the encoders expect. EOG
// channels of the source are kept when present, so that artefact tools still see them.
Recording to_bci2a_montage(const Recording& rec, bool keep_eog = true);

}  // namespace bla::eeg
