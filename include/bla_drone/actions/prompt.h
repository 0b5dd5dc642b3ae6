// The BLA prompt, defined once: how an instruction is phrased (the paper's template and a
// family of paraphrases generated from the action table and the 840 mappings) and where the
// brain tokens go relative to the text (the prompt layout). Training, evaluation and the
// live policy all build their prompts here.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "bla_drone/actions/actions.h"

namespace bla::actions {

// Where the brain tokens sit.
//   Paper:            [brain] "Control the drone according to the brain signal and the
//                     following instructions:\n{instruction}\nDrone action:" [3 actions]
//                     — the reference code's order.
//   InstructionFirst: "Control the drone according to the following instructions:\n
//                     {instruction}\nDrone action for this brain signal:" [brain] [3 actions]
//                     — all the text is a prefix the runtime caches across windows, so a
//                     decision computes only the 5 brain positions and 2 decode steps.
enum class PromptLayout { Paper, InstructionFirst };

const char* to_string(PromptLayout layout);  // "paper", "instruction_first"
// Throws std::invalid_argument listing the accepted names.
PromptLayout prompt_layout_from_string(const std::string& name);

// The instruction as the LM reads it: ASCII lower case, runs of spaces and tabs as one space,
// none at the ends of a line ("  Left Hand:\tFLY forward " -> "left hand: fly forward"), so
// that the case and spacing a person types make no difference to the model.
std::string instruction_as_read(const std::string& instruction);

// The text around the brain tokens: prompt = before_brain + [brain tokens] + after_brain,
// then the action tokens. Each part is tokenized on its own; the instruction goes in as
// instruction_as_read gives it.
struct PromptText {
  std::string before_brain;
  std::string after_brain;
};
PromptText prompt_text(PromptLayout layout, const std::string& instruction);

// Ways of phrasing an instruction. Every phrasing of every mapping parses back to that
// mapping with parse_instruction (a test checks all 840 x all styles).
enum class Phrasing {
  Paper,      // the paper's template: header, "- Left-hand imagery: fly forward" lines, closing
  Canonical,  // "left hand: fly forward; right hand: ascend; feet: hover; tongue: turn left"
  Arrows,     // "tongue -> turn left, feet -> hover, ..." (class order shuffled)
  Terse,      // "LH forward, RH up, feet hover, tongue left" style, synonyms drawn at random
  Verbose,    // "When you imagine moving your left hand, the drone should fly forward. ..."
  Means,      // "feet means hover and left hand means go ahead and ..." (shuffled, synonyms)
  Composed,   // composed at random: clause order, class or action first, connectors, joiners,
              // fillers, a preamble; "Mapping: hover for the legs; Left fist makes it climb, ..."
  Free,       // the instruction language's whole grammar, its every class and action phrase:
              // either order, a clause in one piece or split at a comma ("Left fist, go ahead.
              // descend if i think of the tongue. ..."), joiners, a preamble, a closing
};
constexpr int kNumPhrasings = 8;
const std::vector<Phrasing>& all_phrasings();
const char* to_string(Phrasing p);  // "paper", "canonical", "arrows", "terse", "verbose", "means", "composed", "free"
Phrasing phrasing_from_string(const std::string& name);  // throws std::invalid_argument
std::string phrasing_names();  // "paper, canonical, ..., free": for help texts and messages

// Renders `m` in style `p`. Styles with random choices (class order, synonyms) draw them
// from `seed`: the same (mapping, style, seed) gives the same text on every machine.
std::string render_instruction(const Mapping& m, Phrasing p, std::uint64_t seed = 0);

// Only the clauses of the classes in `clauses` (bit c = class c; kAllClauses = the whole
// instruction, the same text as above): partial instructions for a training curriculum.
constexpr unsigned kAllClauses = 0xF;
std::string render_instruction(const Mapping& m, Phrasing p, std::uint64_t seed, unsigned clauses);

// A training augmentation: `instruction` with words drawn from `words` inserted at its word
// gaps (each gap with probability `rate`: one word, sometimes two), so that a model learns
// that the words around the classes and actions carry no meaning, whatever they are. The
// text parses to the same mapping as `instruction` (a draw that does not is drawn again, up
// to 8 times, then `instruction` is returned unchanged); an `instruction` that is no whole
// mapping (a curriculum's partial one) is returned unchanged. `words` should hold no word
// with a meaning to the parser (is_instruction_keyword). Deterministic in `seed`.
std::string insert_distractors(const std::string& instruction, const std::vector<std::string>& words,
                               std::uint64_t seed, double rate);

}  // namespace bla::actions
