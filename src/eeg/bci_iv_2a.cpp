#include "bla_drone/eeg/bci_iv_2a.h"

#include <stdexcept>

namespace bla::eeg::bci2a {

const std::array<const char*, kNumEegChannels> kEegChannels = {
    "Fz", "FC3", "FC1", "FCz", "FC2", "FC4", "C5",  "C3", "C1", "Cz", "C2",
    "C4", "C6",  "CP3", "CP1", "CPz", "CP2", "CP4", "P1", "Pz", "P2", "POz"};
const std::array<const char*, kNumEogChannels> kEogChannels = {"EOG-left", "EOG-central",
                                                               "EOG-right"};
const std::array<const char*, kNumClasses> kClassNames = {"left_hand", "right_hand", "feet",
                                                          "tongue"};

int class_of_cue(std::uint16_t c) {
  if (c >= code::kCueLeftHand && c <= code::kCueTongue) return c - code::kCueLeftHand;
  return -1;
}

std::uint16_t cue_of_class(int class_index) {
  if (class_index < 0 || class_index >= kNumClasses)
    throw std::out_of_range("class index " + std::to_string(class_index) + " is not in 0..3");
  return static_cast<std::uint16_t>(code::kCueLeftHand + class_index);
}

std::string class_name(int class_index) {
  if (class_index < 0 || class_index >= kNumClasses)
    throw std::out_of_range("class index " + std::to_string(class_index) + " is not in 0..3");
  return kClassNames[class_index];
}

std::string event_description(std::uint16_t c) {
  switch (c) {
    case code::kEyesOpen: return "Idling EEG (eyes open)";
    case code::kEyesClosed: return "Idling EEG (eyes closed)";
    case code::kEyeMovements: return "Eye movements";
    case code::kTrialStart: return "Start of a trial";
    case code::kCueLeftHand: return "Cue onset left (class 1)";
    case code::kCueRightHand: return "Cue onset right (class 2)";
    case code::kCueFeet: return "Cue onset foot (class 3)";
    case code::kCueTongue: return "Cue onset tongue (class 4)";
    case code::kCueUnknown: return "Cue unknown";
    case code::kRejectedTrial: return "Rejected trial";
    case code::kNewRun: return "Start of a new run";
    default: return "Event " + std::to_string(c);
  }
}

}  // namespace bla::eeg::bci2a
