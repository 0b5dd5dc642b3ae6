// The instruction language: free text that assigns an action to each of the four
// motor-imagery classes ("left hand: fly forward; right hand: go up; feet means hover and
// tongue turn left"), parsed into a Mapping, validated, and rendered back canonically.
//
// Parsing works clause by clause (clauses end at ; , . newline "and" "then"): each clause
// names one class and one action, in either order, with filler words around them. Clauses
// with neither (a preamble such as "Control the drone using the following mapping:") may hold
// filler words only, so the paper's instruction template parses too.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "bla_drone/actions/actions.h"

namespace bla::actions {

struct ParsedInstruction {
  std::optional<Mapping> mapping;  // set when the text is a valid mapping
  std::string error;               // otherwise why not: "tongue is mapped twice", ...
  bool ok() const { return mapping.has_value(); }
};

// Instructions longer than this are refused (a mapping needs a few dozen words).
constexpr std::size_t kMaxInstructionLength = 1000;

// Strict: what people send. Text that is neither part of a mapping clause nor a plain filler
// word ("please", "then", the paper's preamble "Control the drone using the following
// mental-command mapping:") is refused, named: "unrecognised text 'do a backflip'".
// Lenient: such text is ignored (only for checking that generated training text with random
// distractor words still reads as its mapping).
enum class ParseMode { Strict, Lenient };

// Never throws; every failure is a one-line reason naming the class, action or words at
// fault: "unknown action 'spin' for tongue", "tongue is mapped twice", "feet has no
// action", "left hand and feet both map to hover (the four actions must differ)",
// "unrecognised text 'blah blah'", "the instruction is 1204 characters long (at most 1000)",
// "control character 0x07 at offset 12 ...".
ParsedInstruction parse_instruction(const std::string& text, ParseMode mode = ParseMode::Strict);

// Human names: "left hand", "right hand", "feet", "tongue"; "fly forward", "fly backward",
// "turn left", "turn right", "ascend", "descend", "hover".
std::string class_display_name(int class_index);
std::string action_display_name(Action a);

// The canonical one-line form: "left hand: fly forward; right hand: ascend; feet: hover;
// tongue: turn left". parse_instruction(canonical_instruction(m)) == m for all 840.
std::string canonical_instruction(const Mapping& m);

// What parse_instruction reads as class `c` ("left hand", "left fist", "lh", "both feet",
// "tongue", ...) and as action `a` ("fly forward" aside, the bare phrases: "ahead", "turn to
// the left", "yaw left", "left turn", "gain altitude", "stay in place", ...), as lower-case
// text: what a renderer draws from to stay inside the language.
const std::vector<std::string>& class_phrases_of(int c);  // empty outside 0..3
const std::vector<std::string>& action_phrases_of(Action a);

// The words parse_instruction reads in `text`: runs of ASCII letters and digits, lower case;
// everything else separates ("Left-hand: GO up!" -> left, hand, go, up).
std::vector<std::string> instruction_words(const std::string& text);

// Whether parse_instruction gives `word` (lower case, one word) a meaning: a word of a class
// or action phrase, a side ("left"), a body part or turn word that makes one, or a word that
// separates clauses ("and", "then"). Every other word is free text to the parser.
bool is_instruction_keyword(const std::string& word);

}  // namespace bla::actions
