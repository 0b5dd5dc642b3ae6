#include "bla_drone/actions/prompt.h"

#include <algorithm>
#include <array>
#include <cctype>
#include <stdexcept>

#include "bla_drone/actions/instruction.h"
#include "bla_drone/common/random.h"

namespace bla::actions {

namespace {

using SplitMix = common::SplitMix64;

// Synonyms used when rendering; every one is understood by parse_instruction.
const std::vector<std::string>& class_synonyms(int c) {
  static const std::array<std::vector<std::string>, kNumClasses> table = {{
      {"left hand", "left-hand", "left fist", "left arm"},
      {"right hand", "right-hand", "right fist", "right arm"},
      {"feet", "both feet", "foot", "legs"},
      {"tongue", "the tongue"},
  }};
  return table[static_cast<std::size_t>(c)];
}

const std::vector<std::string>& action_synonyms(Action a) {
  static const std::array<std::vector<std::string>, kNumActions> table = {{
      {"fly forward", "go forward", "move ahead", "advance"},
      {"fly backward", "go back", "reverse", "retreat", "move backwards"},
      {"turn left", "yaw left", "rotate to the left", "rotate counterclockwise"},
      {"turn right", "yaw right", "rotate to the right", "rotate clockwise"},
      {"ascend", "go up", "climb", "rise", "gain altitude"},
      {"descend", "go down", "sink", "lose altitude", "drop"},
      {"hover", "stay put", "hold position", "stay still", "hover in place"},
  }};
  return table[static_cast<std::size_t>(a)];
}

// One word or two for the terse style.
const std::vector<std::string>& terse_action(Action a) {
  static const std::array<std::vector<std::string>, kNumActions> table = {{
      {"forward", "ahead"},
      {"back", "backward"},
      {"left", "yaw left"},
      {"right", "yaw right"},
      {"up", "climb"},
      {"down", "sink"},
      {"hover", "stay"},
  }};
  return table[static_cast<std::size_t>(a)];
}

// The composed style's pieces. None of them uses a word of the verbose style's frame ("when",
// "you", "your", "imagine", "moving", "should"), so that a model trained without the verbose
// style has never read its frame (a test checks this).
const std::vector<std::string>& composed_class(int c) {
  static const std::array<std::vector<std::string>, kNumClasses> table = {{
      {"left hand", "left-hand", "left fist", "left arm", "LH", "Left hand", "left palm", "lefthand"},
      {"right hand", "right-hand", "right fist", "right arm", "RH", "Right hand", "right palm", "righthand"},
      {"feet", "both feet", "foot", "legs", "toes", "Feet", "leg"},
      {"tongue", "the tongue", "Tongue", "mouth"},
  }};
  return table[static_cast<std::size_t>(c)];
}

const std::vector<std::string>& composed_action(Action a) {
  static const std::array<std::vector<std::string>, kNumActions> table = {{
      {"fly forward", "go forward", "move ahead", "advance", "forward", "forwards", "ahead", "onward"},
      {"fly backward", "go back", "reverse", "retreat", "back", "backwards", "move back"},
      {"turn left", "yaw left", "rotate to the left", "counterclockwise", "turn to the left", "left turn"},
      {"turn right", "yaw right", "rotate to the right", "clockwise", "turn to the right", "right turn"},
      {"ascend", "go up", "climb", "rise", "gain altitude", "up", "take off", "upward"},
      {"descend", "go down", "sink", "lose altitude", "drop", "down", "lower", "downward"},
      {"hover", "stay put", "hold position", "hold still", "stand still", "do nothing", "wait", "stop"},
  }};
  return table[static_cast<std::size_t>(a)];
}

// Between a class and its action ("feet -> hover"), and between an action and its class
// ("hover for the feet").
const std::vector<std::string> kComposedClassFirst = {
    ": ", " -> ", " => ", " = ", " means ", " makes it ", " to ", " - ", " is ", " maps to ",
    " will ", " must ", ": please ", " lets it ", " gets it to ", " ", ": just "};
const std::vector<std::string> kComposedActionFirst = {
    " with ", " on ", " for ", " by ", " = ", ": ", " with the ", " for my ", " if i think of ",
    " is mapped to ", " on the "};
const std::vector<std::string> kComposedJoiners = {", ", "; ", ". ", "\n", " and ", " then ", " & ", ",\n"};
const std::vector<std::string> kComposedLead = {"please ", "now ", "then ", "so ", "just ", "i think of "};
const std::vector<std::string> kComposedPreamble = {"Mapping:\n", "Map my imagined movements as follows:\n",
                                                   "Motor imagery commands:\n", "Commands:\n"};

// The free style's pieces: the whole grammar parse_instruction reads, in words of its own
// (none of the verbose frame's, as for the composed style).
const std::vector<std::string> kFreeVerbs = {"", "", "", "fly ", "go ", "move ", "head ", "travel "};
const std::vector<std::string> kFreeClassFirst = {": ", " -> ", " = ", " => ", " ", " means ", " is ", " - ",
                                                  " to ", " makes it ", " will ", " lets it ", ": please "};
const std::vector<std::string> kFreeActionFirst = {" with ", " for ", " on ", " by ", " if i think of ",
                                                   " = ", ": ", " is mapped to ", " with my ", " if "};
const std::vector<std::string> kFreeJoiners = {", ", "; ", ". ", "\n", " and ", " then ", " | ", " while ", " & "};
const std::vector<std::string> kFreeStrongJoiners = {"; ", ". ", "\n", ".\n"};
const std::vector<std::string> kFreePreamble = {"Here is the control scheme. ", "Instructions for this flight:\n",
                                                "Use this scheme: ", "Brain control setup:\n", "Mental commands. "};
const std::vector<std::string> kFreeClosing = {" That is all.", "\nThanks.", " Good luck!", "."};

std::string capitalised(std::string s) {
  if (!s.empty() && s[0] >= 'a' && s[0] <= 'z') s[0] = static_cast<char>(s[0] - 'a' + 'A');
  return s;
}

const std::array<const char*, kNumClasses> kTerseClass = {"LH", "RH", "feet", "tongue"};
const std::array<const char*, kNumClasses> kPaperClass = {"Left-hand", "Right-hand", "Feet",
                                                          "Tongue"};

std::array<int, kNumClasses> shuffled_classes(SplitMix& rng) {
  std::array<int, kNumClasses> order = {0, 1, 2, 3};
  for (int i = kNumClasses - 1; i > 0; --i)
    std::swap(order[static_cast<std::size_t>(i)], order[rng.below(static_cast<std::size_t>(i) + 1)]);
  return order;
}

}  // namespace

const char* to_string(PromptLayout layout) {
  return layout == PromptLayout::Paper ? "paper" : "instruction_first";
}

PromptLayout prompt_layout_from_string(const std::string& name) {
  if (name == "paper") return PromptLayout::Paper;
  if (name == "instruction_first") return PromptLayout::InstructionFirst;
  throw std::invalid_argument("unknown prompt layout '" + name + "' (paper, instruction_first)");
}

std::string instruction_as_read(const std::string& instruction) {
  std::string out;
  bool space = false;
  for (char c : instruction) {
    if (c == ' ' || c == '\t' || c == '\r') {
      space = !out.empty() && out.back() != '\n';
      continue;
    }
    if (space && c != '\n') out += ' ';
    space = false;
    out += static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  }
  return out;
}

PromptText prompt_text(PromptLayout layout, const std::string& written) {
  const std::string instruction = instruction_as_read(written);
  if (layout == PromptLayout::Paper) {
    return {"", "Control the drone according to the brain signal and the following instructions:\n" +
                    instruction + "\nDrone action:"};
  }
  // Everything textual comes first, so that only the brain tokens (and the actions) are new
  // in each decision: the runtime computes 5 positions instead of 9 per window.
  return {"Control the drone according to the following instructions:\n" + instruction +
              "\nDrone action for this brain signal:",
          ""};
}

const std::vector<Phrasing>& all_phrasings() {
  static const std::vector<Phrasing> all = {Phrasing::Paper, Phrasing::Canonical, Phrasing::Arrows,
                                            Phrasing::Terse, Phrasing::Verbose,   Phrasing::Means,
                                            Phrasing::Composed, Phrasing::Free};
  return all;
}

const char* to_string(Phrasing p) {
  switch (p) {
    case Phrasing::Paper: return "paper";
    case Phrasing::Canonical: return "canonical";
    case Phrasing::Arrows: return "arrows";
    case Phrasing::Terse: return "terse";
    case Phrasing::Verbose: return "verbose";
    case Phrasing::Means: return "means";
    case Phrasing::Composed: return "composed";
    case Phrasing::Free: return "free";
  }
  return "?";
}

std::string phrasing_names() {
  std::string out;
  for (Phrasing p : all_phrasings()) out += (out.empty() ? "" : ", ") + std::string(to_string(p));
  return out;
}

Phrasing phrasing_from_string(const std::string& name) {
  for (Phrasing p : all_phrasings())
    if (name == to_string(p)) return p;
  throw std::invalid_argument("unknown phrasing '" + name + "' (" + phrasing_names() + ")");
}

std::string render_instruction(const Mapping& m, Phrasing p, std::uint64_t seed) {
  return render_instruction(m, p, seed, kAllClauses);
}

std::string render_instruction(const Mapping& m, Phrasing p, std::uint64_t seed, unsigned clauses) {
  if ((clauses & kAllClauses) == 0) throw std::invalid_argument("render_instruction: no clause to render");
  SplitMix rng(seed * 0x2545F4914F6CDD1DULL + static_cast<std::uint64_t>(p) + 1);
  const auto action_of = [&](int c) { return m[static_cast<std::size_t>(c)]; };
  const auto rendered = [&](int c) { return ((clauses >> c) & 1u) != 0; };
  std::string out;
  switch (p) {
    case Phrasing::Paper:
      out = "Control the drone using the following mental-command mapping:\n";
      for (int c = 0; c < kNumClasses; ++c)
        if (rendered(c))
          out += std::string("- ") + kPaperClass[static_cast<std::size_t>(c)] +
                 " imagery: " + action_display_name(action_of(c)) + "\n";
      out += "Execute the action associated with the current brain signal.";
      return out;
    case Phrasing::Canonical:
      if ((clauses & kAllClauses) == kAllClauses) return canonical_instruction(m);
      for (int c = 0; c < kNumClasses; ++c)
        if (rendered(c))
          out += (out.empty() ? "" : "; ") + class_display_name(c) + ": " + action_display_name(action_of(c));
      return out;
    case Phrasing::Arrows:
      for (int c : shuffled_classes(rng))
        if (rendered(c))
          out += (out.empty() ? "" : ", ") + rng.pick(class_synonyms(c)) + " -> " +
                 rng.pick(action_synonyms(action_of(c)));
      return out;
    case Phrasing::Terse:
      for (int c : shuffled_classes(rng))
        if (rendered(c))
          out += (out.empty() ? "" : ", ") + std::string(kTerseClass[static_cast<std::size_t>(c)]) +
                 " " + rng.pick(terse_action(action_of(c)));
      return out;
    case Phrasing::Verbose:
      for (int c : shuffled_classes(rng)) {
        if (!rendered(c)) continue;
        std::string part = class_synonyms(c)[0];
        if (c == 3) part = "tongue";
        out += (out.empty() ? "" : " ") + std::string("When you imagine moving your ") + part +
               ", the drone should " + rng.pick(action_synonyms(action_of(c))) + ".";
      }
      return out;
    case Phrasing::Means:
      for (int c : shuffled_classes(rng))
        if (rendered(c))
          out += (out.empty() ? "" : " and ") + rng.pick(class_synonyms(c)) + " means " +
               rng.pick(action_synonyms(action_of(c)));
      return out;
    case Phrasing::Free: {
      // One clause per class; a clause is one piece ("feet: hover",
      // "climb with the tongue") or, one time in four, two pieces split by a comma ("left
      // fist, go ahead"; "hover, feet"), and then the clauses are joined by a stronger mark
      // (";", ".", a line break), as people write it.
      std::vector<std::string> clauses_text;
      bool split_any = false;
      // People keep one order through an instruction: class first in all clauses (45 %),
      // action first in all (35 %), or either clause by clause (20 %).
      const std::size_t order = rng.below(20);
      for (int c : shuffled_classes(rng)) {
        if (!rendered(c)) continue;
        const std::vector<std::string>& who_all = class_phrases_of(c);
        const std::vector<std::string>& what_all = action_phrases_of(action_of(c));
        std::string who = rng.pick(who_all);
        if (rng.below(4) == 0) who = (rng.below(2) ? "the " : "my ") + who;
        const std::string what = rng.pick(kFreeVerbs) + rng.pick(what_all);
        const bool class_first = order < 9 || (order >= 16 && rng.below(2) == 0);
        const bool split = rng.below(4) == 0;
        split_any = split_any || split;
        std::string clause = split ? (class_first ? who + ", " + what : what + ", " + who)
                                   : class_first ? who + rng.pick(kFreeClassFirst) + what
                                                 : what + rng.pick(kFreeActionFirst) + who;
        if (rng.below(4) == 0) clause = capitalised(clause);
        clauses_text.push_back(clause);
      }
      const std::string joiner = rng.pick(split_any ? kFreeStrongJoiners : kFreeJoiners);
      if (rng.below(4) == 0) out = rng.pick(kFreePreamble);
      for (std::size_t i = 0; i < clauses_text.size(); ++i) out += (i ? joiner : "") + clauses_text[i];
      if (rng.below(5) == 0) out += rng.pick(kFreeClosing);
      return out;
    }
    case Phrasing::Composed: {
      if (rng.below(3) == 0) out = rng.pick(kComposedPreamble);
      const std::string joiner = rng.pick(kComposedJoiners);
      bool first = true;
      for (int c : shuffled_classes(rng)) {
        if (!rendered(c)) continue;
        std::string clause;
        if (rng.below(5) == 0) clause = rng.pick(kComposedLead);
        const std::string& who = rng.pick(composed_class(c));
        const std::string& what = rng.pick(composed_action(action_of(c)));
        clause += rng.below(10) < 7 ? who + rng.pick(kComposedClassFirst) + what
                                    : what + rng.pick(kComposedActionFirst) + who;
        if (rng.below(4) == 0) clause = capitalised(clause);
        out += (first ? "" : joiner) + clause;
        first = false;
      }
      if (rng.below(4) == 0) out += ".";
      return out;
    }
  }
  return out;
}

std::string insert_distractors(const std::string& instruction, const std::vector<std::string>& words,
                               std::uint64_t seed, double rate) {
  if (words.empty() || !(rate > 0)) return instruction;
  const ParsedInstruction original = parse_instruction(instruction, ParseMode::Lenient);
  if (!original.ok()) return instruction;
  // Gaps: the start and every space (a newline stays inside its piece: "...:\n- Left-hand").
  std::vector<std::string> pieces;
  std::size_t begin = 0;
  for (std::size_t i = 0; i <= instruction.size(); ++i) {
    if (i == instruction.size() || instruction[i] == ' ') {
      pieces.push_back(instruction.substr(begin, i - begin));
      begin = i + 1;
    }
  }
  SplitMix rng(seed * 0x9E3779B97F4A7C15ULL + 0x5851F42D4C957F2DULL);
  const auto chance = [&](double p) { return rng.uniform() < p; };
  for (int attempt = 0; attempt < 8; ++attempt) {
    std::string out;
    const auto add = [&](const std::string& piece) { out += (out.empty() ? "" : " ") + piece; };
    for (const std::string& piece : pieces) {
      if (chance(rate)) {
        add(rng.pick(words));
        if (chance(0.25)) add(rng.pick(words));
      }
      add(piece);
    }
    // Lenient: the distractor words are unknown on purpose.
    const ParsedInstruction parsed = parse_instruction(out, ParseMode::Lenient);
    if (parsed.ok() && *parsed.mapping == *original.mapping) return out;
  }
  return instruction;
}

}  // namespace bla::actions
