#include <stdexcept>

#include "bla_drone/actions/instruction.h"
#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/ros/mapping_msgs.h"

namespace bla::conversions {

namespace acts = bla::actions;

std::string class_field(int class_index) {
  if (class_index < 0 || class_index >= acts::kNumClasses) return "";
  return eeg::bci2a::class_name(class_index);
}

bla_drone::Mapping to_msg(const acts::Mapping& mapping) { return to_msg(policy::make_mapping_state(mapping)); }

bla_drone::Mapping to_msg(const policy::MappingState& state) {
  bla_drone::Mapping msg;
  msg.instruction = state.instruction;
  msg.index = state.index;
  for (int c = 0; c < acts::kNumClasses; ++c) {
    msg.classes.push_back(class_field(c));
    msg.actions.push_back(acts::action_name(state.mapping[c]));
  }
  return msg;
}

acts::Mapping mapping_from_msg(const bla_drone::Mapping& msg) {
  if (msg.classes.size() != acts::kNumClasses || msg.actions.size() != acts::kNumClasses)
    throw std::invalid_argument("mapping has " + std::to_string(msg.classes.size()) + " classes and " +
                                std::to_string(msg.actions.size()) + " actions, expected 4 of each");
  acts::Mapping m{};
  for (int c = 0; c < acts::kNumClasses; ++c) {
    if (msg.classes[c] != class_field(c))
      throw std::invalid_argument("mapping classes[" + std::to_string(c) + "] is '" + msg.classes[c] +
                                  "', expected '" + class_field(c) + "'");
    const auto a = acts::action_from_name(msg.actions[c]);
    if (!a) throw std::invalid_argument("mapping actions[" + std::to_string(c) + "] '" + msg.actions[c] +
                                        "' is not an action name");
    m[c] = *a;
  }
  std::uint16_t index = 0;
  try {
    index = acts::mapping_index(m);
  } catch (const std::invalid_argument&) {
    throw std::invalid_argument("mapping gives one action to two classes (" + acts::canonical_instruction(m) + ")");
  }
  if (index != msg.index)
    throw std::invalid_argument("mapping index " + std::to_string(msg.index) + " disagrees with its actions (index " +
                                std::to_string(index) + ")");
  return m;
}

void to_msg(const policy::PolicyDecision& d, const ros::Time& stamp, std::uint64_t window_end_sample,
            bla_drone::DroneAction& msg) {
  msg.header.stamp = stamp;
  msg.window_end_sample = window_end_sample;
  msg.tokens.assign(d.tokens.begin(), d.tokens.end());
  msg.action = d.action ? acts::action_name(*d.action) : "unlisted";
  msg.mi_class = class_field(d.matched_class);
  msg.mapping_index = d.mapping_index;
  msg.policy_ms = static_cast<float>(d.policy_ms);
}

policy::BrainWindow brain_window_from_msg(const bla_drone::BrainTokens& msg) {
  policy::BrainWindow in;
  in.tokens = msg.embeddings.data();
  in.n_values = msg.embeddings.size();
  in.n_tokens = msg.n_tokens;
  in.dim = msg.dim;
  in.stamp = msg.header.stamp.toSec();
  in.window_end_sample = msg.window_end_sample;
  in.probabilities = msg.class_probabilities.data();
  in.n_probabilities = msg.class_probabilities.size();
  return in;
}

}  // namespace bla::conversions
