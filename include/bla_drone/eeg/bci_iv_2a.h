// The conventions of BCI Competition IV dataset 2a, defined once for the whole project:
// montage, event codes, classes and the trial window.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "bla_drone/eeg/recording.h"

namespace bla::eeg::bci2a {

constexpr double kSampleRate = 250.0;
constexpr int kNumEegChannels = 22;
constexpr int kNumEogChannels = 3;
constexpr int kNumClasses = 4;
constexpr int kRunsPerSession = 6;
constexpr int kTrialsPerRun = 48;
constexpr int kTrialsPerSession = kRunsPerSession * kTrialsPerRun;  // 288

// EEG electrode names in file order (position 22 is written "EEG-Pz" in the real GDF files
// but is POz; we write POz).
extern const std::array<const char*, kNumEegChannels> kEegChannels;
extern const std::array<const char*, kNumEogChannels> kEogChannels;  // EOG-left, EOG-central, EOG-right

// Class names in label order (label 1..4 <-> index 0..3).
extern const std::array<const char*, kNumClasses> kClassNames;  // left_hand right_hand feet tongue

namespace code {
constexpr std::uint16_t kEyesOpen = 276;
constexpr std::uint16_t kEyesClosed = 277;
constexpr std::uint16_t kEyeMovements = 1072;
constexpr std::uint16_t kTrialStart = 768;
constexpr std::uint16_t kCueLeftHand = 769;
constexpr std::uint16_t kCueRightHand = 770;
constexpr std::uint16_t kCueFeet = 771;
constexpr std::uint16_t kCueTongue = 772;
constexpr std::uint16_t kCueUnknown = 783;
constexpr std::uint16_t kRejectedTrial = 1023;
constexpr std::uint16_t kNewRun = 32766;
}  // namespace code

// Trial timing in seconds from the trial start (768).
constexpr double kCueOnset = 2.0;
constexpr double kCueDuration = 1.25;
constexpr double kImageryEnd = 6.0;
// The rest of the Graz schedule: a randomised break after each trial, uniform in
// [kBreakMin, kBreakMax] s, and the quiet seconds a run starts (32766 -> first 768) and ends with.
constexpr double kBreakMin = 1.5;
constexpr double kBreakMax = 2.5;
constexpr double kRunLeadIn = 3.0;
constexpr double kRunTail = 2.0;
constexpr double kWindowStart = 2.5;  // the decoding window of the reference implementation
constexpr double kWindowLength = 3.5;
constexpr int kWindowSamples = 875;   // kWindowLength * kSampleRate
constexpr int kPatches = 5;           // the window is cut into 5 patches of 175 samples
constexpr int kPatchSamples = kWindowSamples / kPatches;

// Cue code <-> class index (0..3); -1 for anything else (783 included).
int class_of_cue(std::uint16_t code);
std::uint16_t cue_of_class(int class_index);
// "left_hand" etc.; throws std::out_of_range for an index outside 0..3.
std::string class_name(int class_index);
// Text for a GDF event code as BioSig names it ("Trial start", "Cue left hand", ...).
std::string event_description(std::uint16_t code);

}  // namespace bla::eeg::bci2a
