// The instruction language: free text that assigns an action to each of the four
// motor-imagery classes ("left hand: fly forward; right hand: go up; feet means hover and
// tongue turn left"), parsed into a Mapping, validated, and rendered back canonically.
//
// Parsing works clause by clause (clauses end at ; , . newline "and" "then"): each clause
// names one class and one action, in either order, with filler words around them. Clauses
// with neither (a preamble such as "Control the drone using the following mapping:") are
// ignored, so the paper's instruction template parses too.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "bla_drone/bla/actions.h"

namespace bla::actions {

struct ParsedInstruction {
  std::optional<Mapping> mapping;  // set when the text is a valid mapping
  std::string error;               // otherwise why not: "tongue is mapped twice", ...
  bool ok() const { return mapping.has_value(); }
};

// Never throws; every failure is a one-line reason naming the class, action or words at
// fault: "unknown action 'spin' for tongue", "tongue is mapped twice", "feet has no
// action", "left hand and feet both map to hover (the four actions must differ)", ...
ParsedInstruction parse_instruction(const std::string& text);

// Human names: "left hand", "right hand", "feet", "tongue"; "fly forward", "fly backward",
// "turn left", "turn right", "ascend", "descend", "hover".
std::string class_display_name(int class_index);
std::string action_display_name(Action a);

// The canonical one-line form: "left hand: fly forward; right hand: ascend; feet: hover;
// tongue: turn left". parse_instruction(canonical_instruction(m)) == m for all 840.
std::string canonical_instruction(const Mapping& m);

}  // namespace bla::actions
