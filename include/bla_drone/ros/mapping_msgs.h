// Conversions between the BLA types (mappings, policy decisions, brain tokens) and their
// messages, next to conversions.h: nodes and rostests convert here and nowhere else.
#pragma once

#include <ros/time.h>

#include <string>

#include "bla_drone/actions/actions.h"
#include "bla_drone/BrainTokens.h"
#include "bla_drone/DroneAction.h"
#include "bla_drone/Mapping.h"
#include "bla_drone/policy/live_policy.h"
#include "bla_drone/policy/policy.h"

namespace bla::conversions {

// instruction = the canonical text, classes = left_hand right_hand feet tongue, actions =
// their action names in class order, index = mapping_index.
bla_drone::Mapping to_msg(const actions::Mapping& mapping);
bla_drone::Mapping to_msg(const policy::MappingState& state);

// Back to a mapping. Throws std::invalid_argument naming the field at fault: classes not
// the four in order, an unknown action name, two classes on one action, or an index that
// disagrees with the actions.
actions::Mapping mapping_from_msg(const bla_drone::Mapping& msg);

// "left_hand" ... for 0..3, "" otherwise (the mi_class of a decision that matches none).
std::string class_field(int class_index);

// A decision as a DroneAction: tokens, the action's name or "unlisted", the matched class
// or "", mapping_index, policy_ms; header.stamp and window_end_sample are those of the EEG
// window it descends from (`stamp`, `window_end_sample`), never the time of publication.
void to_msg(const policy::PolicyDecision& decision, const ros::Time& stamp, std::uint64_t window_end_sample,
            bla_drone::DroneAction& msg);

// The brain tokens of a message as the live policy's input (a view of msg.embeddings).
policy::BrainWindow brain_window_from_msg(const bla_drone::BrainTokens& msg);

}  // namespace bla::conversions
