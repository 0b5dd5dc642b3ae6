#include "bla_drone/actions/instruction.h"

#include <algorithm>
#include <array>
#include <cctype>
#include <cstdio>
#include <set>
#include <sstream>

#include "bla_drone/common/strings.h"

namespace bla::actions {

namespace {

using Words = std::vector<std::string>;

// ---------------------------------------------------------------- vocabulary
// Each phrase is a word sequence after normalisation (lower case, punctuation and hyphens
// as spaces, filler words removed). Longer phrases are tried first.

struct Phrase {
  Words words;
  int value;  // class index, or Action cast to int
};

const std::array<const char*, kNumClasses> kClassDisplay = {"left hand", "right hand", "feet",
                                                            "tongue"};

// Body parts after "left"/"right" that make the side a class rather than a direction.
const std::set<std::string> kHandWords = {"hand", "hands", "fist", "fists", "arm", "arms",
                                          "palm", "fingers"};

const std::vector<Phrase>& class_phrases() {
  static const std::vector<Phrase> phrases = {
      {{"lefthand"}, 0},  {{"lh"}, 0},        {{"righthand"}, 1}, {{"rh"}, 1},
      {{"both", "feet"}, 2}, {{"feet"}, 2},   {{"foot"}, 2},      {{"legs"}, 2},
      {{"leg"}, 2},       {{"toes"}, 2},      {{"tongue"}, 3},    {{"mouth"}, 3},
  };
  return phrases;
}

// Words that separate clauses inside a sentence ("feet means hover and tongue turn left").
const std::array<const char*, 4> kClauseSeparatorWords = {"and", "then", "while", "whereas"};

// Words that turn a following/preceding "left"/"right" into a rotation.
const std::set<std::string> kTurnWords = {"turn", "turns", "turning", "yaw", "yaws", "yawing",
                                          "rotate", "rotates", "rotating", "rotation", "spin",
                                          "spins", "spinning", "veer", "pivot", "swivel"};

const std::vector<Phrase>& action_phrases() {
  using A = Action;
  static const std::vector<Phrase> phrases = {
      {{"gain", "altitude"}, int(A::Ascend)},  {{"lose", "altitude"}, int(A::Descend)},
      {{"take", "off"}, int(A::Ascend)},       {{"hold", "position"}, int(A::Hover)},
      {{"stay", "put"}, int(A::Hover)},        {{"stand", "still"}, int(A::Hover)},
      {{"keep", "still"}, int(A::Hover)},      {{"stay", "still"}, int(A::Hover)},
      {{"hold", "still"}, int(A::Hover)},      {{"do", "nothing"}, int(A::Hover)},
      {{"stay", "in", "place"}, int(A::Hover)}, {{"in", "place"}, int(A::Hover)},
      {{"counterclockwise"}, int(A::TurnLeft)}, {{"anticlockwise"}, int(A::TurnLeft)},
      {{"ccw"}, int(A::TurnLeft)},             {{"clockwise"}, int(A::TurnRight)},
      {{"cw"}, int(A::TurnRight)},
      {{"forward"}, int(A::Forward)},          {{"forwards"}, int(A::Forward)},
      {{"ahead"}, int(A::Forward)},            {{"advance"}, int(A::Forward)},
      {{"advances"}, int(A::Forward)},         {{"onward"}, int(A::Forward)},
      {{"straight"}, int(A::Forward)},         {{"front"}, int(A::Forward)},
      {{"backward"}, int(A::Backward)},        {{"backwards"}, int(A::Backward)},
      {{"back"}, int(A::Backward)},            {{"reverse"}, int(A::Backward)},
      {{"retreat"}, int(A::Backward)},         {{"rearward"}, int(A::Backward)},
      {{"ascend"}, int(A::Ascend)},            {{"ascends"}, int(A::Ascend)},
      {{"ascent"}, int(A::Ascend)},            {{"up"}, int(A::Ascend)},
      {{"upward"}, int(A::Ascend)},            {{"upwards"}, int(A::Ascend)},
      {{"rise"}, int(A::Ascend)},              {{"rises"}, int(A::Ascend)},
      {{"climb"}, int(A::Ascend)},             {{"climbs"}, int(A::Ascend)},
      {{"higher"}, int(A::Ascend)},            {{"raise"}, int(A::Ascend)},
      {{"lift"}, int(A::Ascend)},              {{"elevate"}, int(A::Ascend)},
      {{"descend"}, int(A::Descend)},          {{"descends"}, int(A::Descend)},
      {{"descent"}, int(A::Descend)},          {{"down"}, int(A::Descend)},
      {{"downward"}, int(A::Descend)},         {{"downwards"}, int(A::Descend)},
      {{"sink"}, int(A::Descend)},             {{"sinks"}, int(A::Descend)},
      {{"drop"}, int(A::Descend)},             {{"drops"}, int(A::Descend)},
      {{"lower"}, int(A::Descend)},            {{"fall"}, int(A::Descend)},
      {{"hover"}, int(A::Hover)},              {{"hovers"}, int(A::Hover)},
      {{"hovering"}, int(A::Hover)},           {{"stay"}, int(A::Hover)},
      {{"hold"}, int(A::Hover)},               {{"stop"}, int(A::Hover)},
      {{"wait"}, int(A::Hover)},               {{"remain"}, int(A::Hover)},
      {{"idle"}, int(A::Hover)},               {{"nothing"}, int(A::Hover)},
      {{"freeze"}, int(A::Hover)},             {{"pause"}, int(A::Hover)},
      {{"halt"}, int(A::Hover)},               {{"still"}, int(A::Hover)},
      {{"stationary"}, int(A::Hover)},
  };
  return phrases;
}

// Words that carry no meaning here: dropped before matching, never reported as unknown.
const std::set<std::string> kFiller = {
    "the", "a", "an", "to", "of", "for", "with", "by", "on", "is", "are", "be", "means",
    "mean", "meaning", "maps", "map", "mapped", "mapping", "should", "will", "must", "shall",
    "can", "makes", "make", "let", "lets", "it", "drone", "quadrotor", "copter", "vehicle",
    "fly", "flies", "flying", "go", "goes", "going", "move", "moves", "moving", "head",
    "heads", "travel", "imagery", "imagined", "imagine", "imagining", "imagines", "think",
    "thinking", "motor", "movement", "movements", "mi", "class", "command", "commands",
    "action", "signal", "then", "so", "that", "this", "when", "if", "i", "you", "my",
    "your", "side", "direction", "please", "just", "always", "now", "its", "in", "at",
    "slowly", "quickly", "altitude", "height", "position", "place", "keep", "stays",
    "gets", "get", "become", "becomes", "->", "=", "=>", "-",
    // The words of preambles and closings (the paper's template, the styles' frames, what
    // people write around a mapping): "Control the drone using the following
    // mental-command mapping:", "Execute the action associated with the current brain
    // signal.", "Map my imagined movements as follows:", "Here is the control scheme.", ...
    "control", "controls", "using", "use", "following", "follows", "as", "mental", "according",
    "instruction", "instructions", "execute", "associated", "current", "brain", "here",
    "scheme", "setup", "flight", "all", "thanks", "thank", "good", "luck", "also", "each",
    "whenever", "time", "want", "would", "me", "we", "our", "mentally", "moved", "these",
    "which"};

// ---------------------------------------------------------------- text -> clauses

using bla::common::lower_ascii;

// Splits at clause separators; returns each clause's original text (for messages), as
// groups: the pieces of one punctuation-delimited clause that " and " / " then " cut apart.
std::vector<std::vector<std::string>> split_clauses(const std::string& text) {
  std::vector<std::string> clauses;
  std::string current;
  auto flush = [&] {
    clauses.push_back(current);
    current.clear();
  };
  for (char c : text) {
    if (c == ';' || c == ',' || c == '\n' || c == '.' || c == '|') {
      flush();
    } else {
      current += c;
    }
  }
  flush();
  // " and " / " then " / " & " also separate clauses: "feet means hover and tongue turn left".
  std::vector<std::vector<std::string>> out;
  for (const std::string& clause : clauses) {
    out.emplace_back();
    std::string rest = clause;
    for (;;) {
      const std::string low = lower_ascii(rest);
      std::size_t cut = std::string::npos, len = 0;
      static const std::vector<std::string> separators = [] {
        std::vector<std::string> all = {" & "};
        for (const char* word : kClauseSeparatorWords) all.push_back(std::string(" ") + word + " ");
        return all;
      }();
      for (const std::string& sep : separators) {
        const std::size_t at = low.find(sep);
        if (at != std::string::npos && at < cut) {
          cut = at;
          len = sep.size();
        }
      }
      if (cut == std::string::npos) break;
      out.back().push_back(rest.substr(0, cut));
      rest = rest.substr(cut + len);
    }
    out.back().push_back(rest);
  }
  return out;
}

// Lower-cased words of a clause: ASCII letters and digits, everything else a separator
// ("left-hand" -> "left hand", "Left_Hand:" -> "left hand", "hand→up" -> "hand up").
Words words_of(const std::string& clause) {
  Words words;
  std::string w;
  for (char c : clause) {
    const auto u = static_cast<unsigned char>(c);
    if (u < 0x80 && std::isalnum(u)) {
      w += static_cast<char>(std::tolower(u));
    } else if (!w.empty()) {
      words.push_back(w);
      w.clear();
    }
  }
  if (!w.empty()) words.push_back(w);
  return words;
}

std::string trimmed(const std::string& s) {
  const auto b = s.find_first_not_of(" \t\r-*:");
  if (b == std::string::npos) return "";
  const auto e = s.find_last_not_of(" \t\r");
  return s.substr(b, e - b + 1);
}

std::string join(const Words& w) {
  std::string out;
  for (const auto& x : w) out += (out.empty() ? "" : " ") + x;
  return out;
}

bool match_at(const Words& words, const std::vector<bool>& used, std::size_t at, const Words& phrase) {
  if (at + phrase.size() > words.size()) return false;
  for (std::size_t k = 0; k < phrase.size(); ++k)
    if (used[at + k] || words[at + k] != phrase[k]) return false;
  return true;
}

// What one clause says: the classes and actions it names and the words left over.
struct Clause {
  std::vector<int> classes;
  std::vector<Action> actions;
  Words unknown;
  // The first run of words that are neither read nor filler, with the filler inside it:
  // "also do a backflip" -> "do a backflip". Empty when every word is known.
  std::string unrecognised;
  std::string text;
};

}  // namespace

bool is_instruction_keyword(const std::string& word);

namespace {

Clause analyse(const std::string& text) {
  Clause clause;
  clause.text = trimmed(text);
  const Words words = words_of(text);
  std::vector<bool> used(words.size(), false);

  // 1. "left hand" / "right arm": the side followed by a body part is a class.
  for (std::size_t i = 0; i + 1 < words.size(); ++i) {
    if ((words[i] == "left" || words[i] == "right") && kHandWords.count(words[i + 1])) {
      clause.classes.push_back(words[i] == "left" ? 0 : 1);
      used[i] = used[i + 1] = true;
    }
  }
  // 2. Rotations: a turn word and a side, within two words of each other in either order
  //    ("turn left", "turn to the left", "left turn", "rotate towards the right").
  for (std::size_t i = 0; i < words.size(); ++i) {
    if (used[i] || !kTurnWords.count(words[i])) continue;
    // The side after the turn word first ("left: turn right"), then the one before it.
    std::vector<std::size_t> candidates;
    for (std::size_t j = i + 1; j < std::min(words.size(), i + 4); ++j) candidates.push_back(j);
    for (std::size_t d = 1; d <= 3 && d <= i; ++d) candidates.push_back(i - d);
    for (std::size_t j : candidates) {
      if (used[j] || (words[j] != "left" && words[j] != "right")) continue;
      clause.actions.push_back(words[j] == "left" ? Action::TurnLeft : Action::TurnRight);
      used[i] = used[j] = true;
      break;
    }
  }
  // 3. Other class names.
  for (std::size_t i = 0; i < words.size(); ++i) {
    for (const Phrase& p : class_phrases()) {
      if (!match_at(words, used, i, p.words)) continue;
      clause.classes.push_back(p.value);
      for (std::size_t k = 0; k < p.words.size(); ++k) used[i + k] = true;
      break;
    }
  }
  // 4. Action phrases, longest first (the table lists multi-word phrases before words).
  for (std::size_t i = 0; i < words.size(); ++i) {
    for (const Phrase& p : action_phrases()) {
      if (!match_at(words, used, i, p.words)) continue;
      clause.actions.push_back(static_cast<Action>(p.value));
      for (std::size_t k = 0; k < p.words.size(); ++k) used[i + k] = true;
      break;
    }
  }
  // 5. A bare side: the class when the clause has none yet ("left: forward"), otherwise
  //    the direction of a turn ("tongue: left").
  for (std::size_t i = 0; i < words.size(); ++i) {
    if (used[i] || (words[i] != "left" && words[i] != "right")) continue;
    if (clause.classes.empty()) {
      clause.classes.push_back(words[i] == "left" ? 0 : 1);
    } else {
      clause.actions.push_back(words[i] == "left" ? Action::TurnLeft : Action::TurnRight);
    }
    used[i] = true;
  }
  for (std::size_t i = 0; i < words.size(); ++i)
    if (!used[i] && !kFiller.count(words[i])) clause.unknown.push_back(words[i]);
  // Words of the language left over ("rotate" in "rotate clockwise") are not foreign text.
  const auto foreign_at = [&](std::size_t i) {
    return !used[i] && !kFiller.count(words[i]) && !is_instruction_keyword(words[i]);
  };
  const auto plain = [&](std::size_t i) {  // filler or a clause separator: trimmed off a span
    return kFiller.count(words[i]) ||
           std::find(kClauseSeparatorWords.begin(), kClauseSeparatorWords.end(), words[i]) !=
               kClauseSeparatorWords.end();
  };
  for (std::size_t f = 0; f < words.size(); ++f) {
    if (!foreign_at(f)) continue;
    // The run of words around it that the clause does not read ("also do a backflip"), from
    // its first word that is not plain filler to its last foreign word ("do a backflip").
    std::size_t first = f, last = f;
    while (first > 0 && !used[first - 1]) --first;
    while (first < f && plain(first)) ++first;
    for (std::size_t j = f + 1; j < words.size() && !used[j]; ++j)
      if (foreign_at(j)) last = j;
    clause.unrecognised = join(Words(words.begin() + static_cast<std::ptrdiff_t>(first),
                                     words.begin() + static_cast<std::ptrdiff_t>(last) + 1));
    break;
  }
  // The same action said twice in one clause ("stay still, hover") is one action.
  std::vector<Action> distinct;
  for (Action a : clause.actions)
    if (std::find(distinct.begin(), distinct.end(), a) == distinct.end()) distinct.push_back(a);
  clause.actions = distinct;
  return clause;
}

}  // namespace

std::string class_display_name(int class_index) {
  if (class_index < 0 || class_index >= kNumClasses) return "class " + std::to_string(class_index);
  return kClassDisplay[static_cast<std::size_t>(class_index)];
}

std::string action_display_name(Action a) {
  switch (a) {
    case Action::Forward: return "fly forward";
    case Action::Backward: return "fly backward";
    case Action::TurnLeft: return "turn left";
    case Action::TurnRight: return "turn right";
    case Action::Ascend: return "ascend";
    case Action::Descend: return "descend";
    case Action::Hover: return "hover";
  }
  return action_name(a);
}

const std::vector<std::string>& class_phrases_of(int c) {
  // Built once: renderers draw from these for every instruction.
  static const std::array<std::vector<std::string>, kNumClasses> table = [] {
    std::array<std::vector<std::string>, kNumClasses> t;
    for (const std::string& body : kHandWords) {
      t[0].push_back("left " + body);
      t[1].push_back("right " + body);
    }
    for (const Phrase& p : class_phrases()) t[static_cast<std::size_t>(p.value)].push_back(join(p.words));
    return t;
  }();
  static const std::vector<std::string> none;
  return c >= 0 && c < kNumClasses ? table[static_cast<std::size_t>(c)] : none;
}

const std::vector<std::string>& action_phrases_of(Action a) {
  static const std::array<std::vector<std::string>, kNumActions> table = [] {
    std::array<std::vector<std::string>, kNumActions> t;
    for (Action turn_action : {Action::TurnLeft, Action::TurnRight}) {
      const std::string side = turn_action == Action::TurnLeft ? "left" : "right";
      auto& out = t[static_cast<std::size_t>(turn_action)];
      for (const std::string& turn : kTurnWords) {
        out.push_back(turn + " " + side);
        out.push_back(turn + " to the " + side);
      }
      out.push_back(side + " turn");
    }
    for (const Phrase& p : action_phrases()) t[static_cast<std::size_t>(p.value)].push_back(join(p.words));
    return t;
  }();
  return table[static_cast<std::size_t>(a)];
}

std::vector<std::string> instruction_words(const std::string& text) { return words_of(text); }

bool is_instruction_keyword(const std::string& word) {
  static const std::set<std::string> keywords = [] {
    std::set<std::string> k = {"left", "right"};
    k.insert(kClauseSeparatorWords.begin(), kClauseSeparatorWords.end());
    k.insert(kHandWords.begin(), kHandWords.end());
    k.insert(kTurnWords.begin(), kTurnWords.end());
    for (const Phrase& p : class_phrases()) k.insert(p.words.begin(), p.words.end());
    for (const Phrase& p : action_phrases()) k.insert(p.words.begin(), p.words.end());
    return k;
  }();
  return keywords.count(word) > 0;
}

std::string canonical_instruction(const Mapping& m) {
  std::ostringstream out;
  for (int c = 0; c < kNumClasses; ++c)
    out << (c ? "; " : "") << class_display_name(c) << ": " << action_display_name(m[c]);
  return out.str();
}

ParsedInstruction parse_instruction(const std::string& text, ParseMode mode) {
  ParsedInstruction result;
  if (text.size() > kMaxInstructionLength) {
    result.error = "the instruction is " + std::to_string(text.size()) + " characters long (at most " +
                   std::to_string(kMaxInstructionLength) + ")";
    return result;
  }
  for (std::size_t i = 0; i < text.size(); ++i) {
    const auto u = static_cast<unsigned char>(text[i]);
    if ((u < 0x20 && u != '\n' && u != '\t' && u != '\r') || u == 0x7f) {
      char code[8];
      std::snprintf(code, sizeof code, "0x%02x", u);
      result.error = std::string("control character ") + code + " at offset " + std::to_string(i) +
                     " (an instruction is text: letters, punctuation, spaces, tabs and newlines)";
      return result;
    }
  }
  // Bytes that are no text at all ("\xff\xfe left hand: ..."): words are ASCII, any other
  // character separates them, so they would otherwise pass as separators.
  if (const std::size_t at = bla::common::invalid_utf8_at(text); at != std::string::npos) {
    result.error = "invalid UTF-8 at offset " + std::to_string(at) + " (an instruction is text)";
    return result;
  }
  const bool strict = mode == ParseMode::Strict;
  std::array<std::optional<Action>, kNumClasses> assigned;
  // Pieces cut at " and " that name no class belong to the piece before them
  // ("left hand: forward and up" is one clause with two actions).
  std::vector<std::string> pieces;
  for (const auto& group : split_clauses(text)) {
    std::string joined;
    for (const std::string& part : group) {
      if (!joined.empty() && analyse(part).classes.empty()) {
        joined += " and " + part;
      } else {
        if (!joined.empty()) pieces.push_back(joined);
        joined = part;
      }
    }
    pieces.push_back(joined);
  }
  // A piece naming only a class next to one naming only an action is one clause
  // ("When you imagine your left hand, the drone should fly forward.").
  std::vector<std::string> merged;
  for (std::size_t i = 0; i < pieces.size(); ++i) {
    if (i + 1 < pieces.size()) {
      const Clause a = analyse(pieces[i]), b = analyse(pieces[i + 1]);
      const bool class_then_action = !a.classes.empty() && a.actions.empty() &&
                                     b.classes.empty() && !b.actions.empty();
      const bool action_then_class = a.classes.empty() && !a.actions.empty() &&
                                     !b.classes.empty() && b.actions.empty();
      if (class_then_action || action_then_class) {
        merged.push_back(pieces[i] + ", " + pieces[i + 1]);
        ++i;
        continue;
      }
    }
    merged.push_back(pieces[i]);
  }
  std::vector<Clause> clauses;
  for (const std::string& piece : merged) clauses.push_back(analyse(piece));
  if (std::none_of(clauses.begin(), clauses.end(),
                   [](const Clause& c) { return !c.classes.empty() || !c.actions.empty(); })) {
    result.error = "no mapping found in the instruction (expected e.g. 'left hand: fly forward; "
                   "right hand: ascend; feet: hover; tongue: turn left')";
    return result;
  }
  for (const Clause& clause : clauses) {
    if (clause.classes.empty() && clause.actions.empty()) {
      // A preamble or closing sentence: plain filler words only ("Map my imagined movements
      // as follows:"); anything else is something the drone was asked and cannot do.
      if (strict && !clause.unrecognised.empty()) {
        result.error = "unrecognised text '" + clause.unrecognised + "'";
        return result;
      }
      continue;
    }
    if (clause.classes.empty()) {
      result.error = "no class for '" + clause.text +
                     "' (classes: left hand, right hand, feet, tongue)";
      return result;
    }
    if (clause.classes.size() > 1) {
      result.error = "'" + clause.text + "' names " + class_display_name(clause.classes[0]) +
                     " and " + class_display_name(clause.classes[1]) + " (one class per clause)";
      return result;
    }
    const int c = clause.classes[0];
    const std::string cname = class_display_name(c);
    if (clause.actions.empty()) {
      if (!clause.unknown.empty()) {
        result.error = "unknown action '" + join(clause.unknown) + "' for " + cname +
                       " (actions: forward, backward, turn left, turn right, ascend, descend, hover)";
      } else {
        result.error = cname + " has no action";
      }
      return result;
    }
    if (clause.actions.size() > 1) {
      result.error = cname + " has two actions in '" + clause.text + "': " +
                     action_display_name(clause.actions[0]) + " and " +
                     action_display_name(clause.actions[1]);
      return result;
    }
    if (strict && !clause.unrecognised.empty()) {
      result.error = "unrecognised text '" + clause.unrecognised + "' in '" + clause.text + "'";
      return result;
    }
    if (assigned[static_cast<std::size_t>(c)]) {
      result.error = cname + " is mapped twice";
      return result;
    }
    assigned[static_cast<std::size_t>(c)] = clause.actions[0];
  }
  for (int c = 0; c < kNumClasses; ++c) {
    if (!assigned[static_cast<std::size_t>(c)]) {
      result.error = class_display_name(c) + " has no action";
      return result;
    }
  }
  for (int a = 0; a < kNumClasses; ++a) {
    for (int b = a + 1; b < kNumClasses; ++b) {
      if (*assigned[static_cast<std::size_t>(a)] == *assigned[static_cast<std::size_t>(b)]) {
        result.error = class_display_name(a) + " and " + class_display_name(b) + " both map to " +
                       action_display_name(*assigned[static_cast<std::size_t>(a)]) +
                       " (the four actions must differ)";
        return result;
      }
    }
  }
  Mapping m{};
  for (int c = 0; c < kNumClasses; ++c) m[static_cast<std::size_t>(c)] = *assigned[static_cast<std::size_t>(c)];
  result.mapping = m;
  return result;
}

}  // namespace bla::actions
