// The action vocabulary of the BLA model and the 840 class -> action mappings, defined once.
//
// An action is three ACT tokens [horizontal, yaw, vertical]; token 0 = negative, 1 = neutral,
// 2 = positive (forward, left yaw, up). Seven actions are named; the four motor-imagery
// classes take four distinct ones: P(7, 4) = 840 mappings.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

namespace bla::actions {

constexpr int kNumTokens = 3;       // horizontal, yaw, vertical
constexpr int kTokenValues = 3;     // ACT_0, ACT_1, ACT_2
constexpr int kNumActions = 7;
constexpr int kNumClasses = 4;
constexpr int kNumMappings = 840;   // 7 * 6 * 5 * 4

using Tokens = std::array<std::uint8_t, kNumTokens>;

enum class Action : std::uint8_t { Forward, Backward, TurnLeft, TurnRight, Ascend, Descend, Hover };

// All seven, in the order above.
const std::array<Action, kNumActions>& all_actions();
// "forward", "backward", "turn_left", "turn_right", "ascend", "descend", "hover".
const char* action_name(Action a);
std::optional<Action> action_from_name(const std::string& name);
Tokens action_tokens(Action a);
// The named action with these tokens, or nothing ("unlisted", e.g. [2,2,1]).
std::optional<Action> action_from_tokens(const Tokens& t);

// A mapping: the action of each class, in class order (left_hand, right_hand, feet, tongue).
using Mapping = std::array<Action, kNumClasses>;

// The index 0..839 of a mapping in lexicographic order of (action of class 0, 1, 2, 3) over
// the action order above; throws std::invalid_argument if two classes share an action.
std::uint16_t mapping_index(const Mapping& m);
// The inverse; throws std::out_of_range for an index past 839.
Mapping mapping_at(std::uint16_t index);

}  // namespace bla::actions
