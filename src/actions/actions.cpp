#include "bla_drone/actions/actions.h"

#include <stdexcept>

namespace bla::actions {

namespace {

struct ActionInfo {
  Action action;
  const char* name;
  Tokens tokens;
};

// The table of the paper: [horizontal, yaw, vertical], 1 = neutral.
constexpr std::array<ActionInfo, kNumActions> kTable = {{
    {Action::Forward, "forward", {2, 1, 1}},
    {Action::Backward, "backward", {0, 1, 1}},
    {Action::TurnLeft, "turn_left", {1, 2, 1}},
    {Action::TurnRight, "turn_right", {1, 0, 1}},
    {Action::Ascend, "ascend", {1, 1, 2}},
    {Action::Descend, "descend", {1, 1, 0}},
    {Action::Hover, "hover", {1, 1, 1}},
}};

const ActionInfo& info(Action a) { return kTable.at(static_cast<std::size_t>(a)); }

}  // namespace

const std::array<Action, kNumActions>& all_actions() {
  static const std::array<Action, kNumActions> actions = [] {
    std::array<Action, kNumActions> out{};
    for (std::size_t i = 0; i < kTable.size(); ++i) out[i] = kTable[i].action;
    return out;
  }();
  return actions;
}

const char* action_name(Action a) { return info(a).name; }

std::optional<Action> action_from_name(const std::string& name) {
  for (const auto& entry : kTable)
    if (name == entry.name) return entry.action;
  return std::nullopt;
}

Tokens action_tokens(Action a) { return info(a).tokens; }

std::optional<Action> action_from_tokens(const Tokens& t) {
  for (const auto& entry : kTable)
    if (entry.tokens == t) return entry.action;
  return std::nullopt;
}

std::uint16_t mapping_index(const Mapping& m) {
  // Lehmer code: the action of class c is ranked among the actions not used by classes < c.
  std::uint16_t index = 0;
  int remaining = kNumActions;
  for (int c = 0; c < kNumClasses; ++c) {
    int rank = static_cast<int>(m[c]);
    for (int prev = 0; prev < c; ++prev) {
      if (m[prev] == m[c])
        throw std::invalid_argument(std::string("action ") + action_name(m[c]) + " is mapped twice");
      if (m[prev] < m[c]) --rank;
    }
    index = static_cast<std::uint16_t>(index * remaining + rank);
    --remaining;
  }
  // The mixed-radix number above runs over 7*6*5*4 = 840 values.
  return index;
}

Mapping mapping_at(std::uint16_t index) {
  if (index >= kNumMappings)
    throw std::out_of_range("mapping index " + std::to_string(index) + " is not in 0..839");
  std::array<int, kNumClasses> ranks{};
  int value = index;
  for (int c = kNumClasses - 1; c >= 0; --c) {
    const int radix = kNumActions - c;
    ranks[c] = value % radix;
    value /= radix;
  }
  std::array<bool, kNumActions> used{};
  Mapping m{};
  for (int c = 0; c < kNumClasses; ++c) {
    int rank = ranks[c];
    for (int a = 0; a < kNumActions; ++a) {
      if (used[a]) continue;
      if (rank-- == 0) {
        used[a] = true;
        m[c] = static_cast<Action>(a);
        break;
      }
    }
  }
  return m;
}

}  // namespace bla::actions
