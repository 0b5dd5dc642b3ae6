#include "bla_drone/bla/prompt.h"

#include <algorithm>
#include <array>
#include <stdexcept>

#include "bla_drone/bla/instruction.h"
#include "bla_drone/bla/splitmix.h"

namespace bla::actions {

namespace {

using SplitMix = SplitMix64;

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

PromptText prompt_text(PromptLayout layout, const std::string& instruction) {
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
                                            Phrasing::Terse, Phrasing::Verbose,   Phrasing::Means};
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
  }
  return "?";
}

Phrasing phrasing_from_string(const std::string& name) {
  for (Phrasing p : all_phrasings())
    if (name == to_string(p)) return p;
  throw std::invalid_argument("unknown phrasing '" + name +
                              "' (paper, canonical, arrows, terse, verbose, means)");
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
  }
  return out;
}

}  // namespace bla::actions
