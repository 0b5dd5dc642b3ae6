// The instruction language (phrasings a person would type, the paper's template, precise
// reasons for rejected instructions), the generated paraphrases and the prompt layouts.
#include <gtest/gtest.h>

#include <algorithm>
#include <cctype>
#include <set>
#include <string>
#include <vector>

#include "bla_drone/actions/instruction.h"
#include "bla_drone/actions/prompt.h"

namespace {

using bla::actions::Action;
using bla::actions::Mapping;
using bla::actions::parse_instruction;

Mapping parse_ok(const std::string& text) {
  const auto r = parse_instruction(text);
  EXPECT_TRUE(r.ok()) << "'" << text << "': " << r.error;
  return r.mapping.value_or(Mapping{});
}

// The lenient mode: what the training text with random distractor words is checked with.
Mapping parse_ok_lenient(const std::string& text) {
  const auto r = parse_instruction(text, bla::actions::ParseMode::Lenient);
  EXPECT_TRUE(r.ok()) << "'" << text << "': " << r.error;
  return r.mapping.value_or(Mapping{});
}

std::string parse_error(const std::string& text) {
  const auto r = parse_instruction(text);
  EXPECT_FALSE(r.ok()) << "'" << text << "' was accepted";
  return r.error;
}

const Mapping kExample = {Action::Forward, Action::Ascend, Action::Hover, Action::TurnLeft};

TEST(Instruction, IssueExampleAndSynonyms) {
  EXPECT_EQ(parse_ok("left hand: fly forward; right hand: go up; feet means hover and tongue turn left"),
            kExample);
  EXPECT_EQ(parse_ok("Left-hand -> forward, Right-Hand -> ascend, feet = stay put, tongue = yaw left"),
            kExample);
  EXPECT_EQ(parse_ok("tongue: rotate to the left\nfeet: hold position\nright fist: climb\nleft arm: ahead"),
            kExample);
  EXPECT_EQ(parse_ok("move forward with the left hand, rise with the right hand, do nothing with "
                     "both feet, counterclockwise with the tongue"),
            kExample);
  EXPECT_EQ(parse_ok("LH: forward | RH: up | feet: hover | tongue: left"), kExample);
  const Mapping other = {Action::TurnRight, Action::Backward, Action::Descend, Action::Ascend};
  EXPECT_EQ(parse_ok("left: turn right; right: back; foot: sink; mouth: take off"), other);
  EXPECT_EQ(parse_ok("imagine your tongue to gain altitude, the feet to lose altitude, "
                     "the right hand to reverse and the left hand to turn right"),
            other);
}

TEST(Instruction, PaperTemplateParses) {
  const std::string paper =
      "Control the drone using the following mental-command mapping:\n"
      "- Left-hand imagery: fly forward\n"
      "- Right-hand imagery: ascend\n"
      "- Feet imagery: hover\n"
      "- Tongue imagery: turn left\n"
      "Execute the action associated with the current brain signal.";
  EXPECT_EQ(parse_ok(paper), kExample);
}

TEST(Instruction, CanonicalRoundTripsAll840) {
  for (int i = 0; i < bla::actions::kNumMappings; ++i) {
    const Mapping m = bla::actions::mapping_at(static_cast<std::uint16_t>(i));
    const std::string text = bla::actions::canonical_instruction(m);
    const auto r = parse_instruction(text);
    ASSERT_TRUE(r.ok()) << text << ": " << r.error;
    EXPECT_EQ(*r.mapping, m) << text;
  }
  EXPECT_EQ(bla::actions::canonical_instruction(kExample),
            "left hand: fly forward; right hand: ascend; feet: hover; tongue: turn left");
}

TEST(Instruction, RejectionsNameTheFault) {
  EXPECT_EQ(parse_error("left hand: forward; right hand: up; feet: hover; tongue: spin"),
            "unknown action 'spin' for tongue (actions: forward, backward, turn left, turn right, "
            "ascend, descend, hover)");
  EXPECT_EQ(parse_error("left hand: forward; right hand: up; tongue: hover; tongue: turn left"),
            "tongue is mapped twice");
  EXPECT_EQ(parse_error("left hand: forward; right hand: up; tongue: turn left"), "feet has no action");
  EXPECT_EQ(parse_error("left hand: forward; right hand: up; feet:; tongue: turn left"),
            "feet has no action");
  EXPECT_EQ(parse_error("left hand: forward; right hand: up; feet: hover; tongue: hover"),
            "feet and tongue both map to hover (the four actions must differ)");
  EXPECT_EQ(parse_error("left hand: forward and up; right hand: down; feet: hover; tongue: back"),
            "left hand has two actions in 'left hand: forward and up': fly forward and ascend");
  EXPECT_NE(parse_error("go up; left hand: forward; right hand: down; feet: hover; tongue: back")
                .find("no class for 'go up'"),
            std::string::npos);
  EXPECT_NE(parse_error("").find("no mapping found"), std::string::npos);
  EXPECT_NE(parse_error("hello drone").find("no mapping found"), std::string::npos);
}

TEST(Instruction, TextThatIsNoMappingIsRefusedAndNamed) {
  // A clause naming neither a class nor an action, or foreign words inside a clause, are
  // things the drone was asked and cannot do: refused, the words quoted.
  EXPECT_EQ(parse_error("left hand: fly forward; blah blah; right hand: ascend; feet: hover; tongue: descend"),
            "unrecognised text 'blah blah'");
  EXPECT_EQ(parse_error("left hand: fly forward, right hand: ascend, feet: hover, tongue: descend, and also do a "
                        "backflip"),
            "unrecognised text 'do a backflip'");
  EXPECT_EQ(parse_error("tongue: descend and also do a backflip; left hand: fly forward; right hand: ascend; "
                        "feet: hover"),
            "unrecognised text 'do a backflip' in 'tongue: descend and also do a backflip'");
  EXPECT_EQ(parse_error("left hand: fly forward; right hand: ascend; feet: hover; tongue: descend. Then land on "
                        "the roof"),
            "unrecognised text 'land on the roof'");
  // The preamble, the paper's closing and plain fillers stay fine.
  const Mapping descend = {Action::Forward, Action::Ascend, Action::Hover, Action::Descend};
  EXPECT_EQ(parse_ok("Map my imagined movements as follows: please left hand: fly forward, then right hand: ascend, "
                     "feet: hover, tongue: descend"),
            descend);
  EXPECT_EQ(parse_ok("left hand: fly forward quickly; right hand: ascend; feet: hover; tongue: descend. That is all."),
            descend);
  // The lenient mode (training text with random distractor words) ignores foreign words.
  const auto lenient = parse_instruction("left hand: fly forward; blah blah; right hand: ascend; feet: hover; "
                                         "tongue: descend",
                                         bla::actions::ParseMode::Lenient);
  ASSERT_TRUE(lenient.ok()) << lenient.error;
  EXPECT_EQ(*lenient.mapping, descend);
}

TEST(Instruction, OverlongTextAndControlCharactersAreRefusedWithTheirReason) {
  std::string padded = "left hand: fly forward; right hand: ascend; feet: hover; tongue: descend";
  padded += std::string(bla::actions::kMaxInstructionLength - padded.size(), ' ');
  EXPECT_TRUE(parse_instruction(padded).ok()) << "exactly the limit is accepted";
  EXPECT_EQ(parse_error(padded + " "), "the instruction is 1001 characters long (at most 1000)");
  EXPECT_EQ(parse_error("left hand: fly forward\x07; right hand: ascend; feet: hover; tongue: descend"),
            "control character 0x07 at offset 22 (an instruction is text: letters, punctuation, spaces, tabs and "
            "newlines)");
  EXPECT_NE(parse_error(std::string("left hand: fly forward\0; right", 30)).find("control character 0x00 at offset 22"),
            std::string::npos);
  EXPECT_TRUE(parse_instruction("left hand:\tfly forward\r\nright hand: ascend\nfeet: hover\ntongue: descend").ok());
  EXPECT_EQ(parse_error("\xff\xfe left hand: fly forward; right hand: ascend; feet: hover; tongue: descend"),
            "invalid UTF-8 at offset 0 (an instruction is text)");
  EXPECT_TRUE(parse_instruction("left hand \xe2\x86\x92 fly forward; right hand \xe2\x86\x92 ascend; feet: hover; "
                                "tongue: descend").ok())
      << "well-formed UTF-8 (arrows) still separates words";
}

}  // namespace

// ---------------------------------------------------------------- phrasings and layouts

namespace {

TEST(Phrasing, EveryStyleOfEveryMappingParsesBack) {
  int distinct_texts = 0;
  for (int i = 0; i < bla::actions::kNumMappings; ++i) {
    const Mapping m = bla::actions::mapping_at(static_cast<std::uint16_t>(i));
    for (bla::actions::Phrasing p : bla::actions::all_phrasings()) {
      for (std::uint64_t seed = 0; seed < 3; ++seed) {
        const std::string text = bla::actions::render_instruction(m, p, seed);
        const auto r = parse_instruction(text);
        ASSERT_TRUE(r.ok()) << bla::actions::to_string(p) << " '" << text << "': " << r.error;
        ASSERT_EQ(*r.mapping, m) << text;
        if (seed > 0 && text != bla::actions::render_instruction(m, p, 0)) ++distinct_texts;
      }
    }
  }
  // The random styles really vary with the seed (6 of 8 styles draw order or synonyms).
  EXPECT_GT(distinct_texts, 840 * 6);
}

TEST(Phrasing, DeterministicAndPaperTemplateExact) {
  const Mapping m = kExample;
  EXPECT_EQ(bla::actions::render_instruction(m, bla::actions::Phrasing::Terse, 7),
            bla::actions::render_instruction(m, bla::actions::Phrasing::Terse, 7));
  EXPECT_EQ(bla::actions::render_instruction(m, bla::actions::Phrasing::Paper),
            "Control the drone using the following mental-command mapping:\n"
            "- Left-hand imagery: fly forward\n- Right-hand imagery: ascend\n"
            "- Feet imagery: hover\n- Tongue imagery: turn left\n"
            "Execute the action associated with the current brain signal.");
  for (const char* name : {"paper", "canonical", "arrows", "terse", "verbose", "means", "composed"})
    EXPECT_STREQ(bla::actions::to_string(bla::actions::phrasing_from_string(name)), name);
  EXPECT_THROW(bla::actions::phrasing_from_string("poem"), std::invalid_argument);
}

// The composed style is what a model trained without the verbose style reads instead: it
// must never contain the verbose style's frame, or "held out" would be a fiction. It also
// has to vary in the ways it claims: both clause orders, several joiners, preambles.
std::string lowered(const std::string& text) {
  std::string out;
  for (char ch : text) out += static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
  return out;
}

// The first word of the verbose style's frame in `text` (as the parser reads words), or "".
std::string frame_word_in(const std::string& text) {
  static const std::set<std::string> frame = {"when", "you", "your", "imagine", "moving", "should"};
  for (const std::string& w : bla::actions::instruction_words(text))
    if (frame.count(w)) return w;
  return "";
}

TEST(Phrasing, ComposedAndFreeVaryAndNeverUseTheVerboseFrame) {
  using bla::actions::Phrasing;
  std::set<std::string> texts;
  int action_first = 0, with_preamble = 0, multi_line = 0, split = 0;
  for (int i = 0; i < bla::actions::kNumMappings; ++i) {
    const Mapping m = bla::actions::mapping_at(static_cast<std::uint16_t>(i));
    // Free: a clause split at a comma ("left fist, go ahead") is a piece without an action.
    for (std::uint64_t k = 0; k < 4; ++k) {
      // The choices depend on the seed alone: a seed per (mapping, k) for variety.
      const std::string text = bla::actions::render_instruction(m, Phrasing::Free, 4 * static_cast<std::uint64_t>(i) + k);
      const std::string lower = lowered(text);
      ASSERT_EQ(frame_word_in(text), "") << text;
      for (int c = 0; c < bla::actions::kNumClasses; ++c)
        for (const std::string& who : bla::actions::class_phrases_of(c))
          if (lower.find(who + ", ") != std::string::npos) ++split;
    }
    for (std::uint64_t seed = 0; seed < 20; ++seed) {
      const std::string text = bla::actions::render_instruction(m, Phrasing::Composed, seed);
      texts.insert(text);
      const std::string lower = lowered(text);
      ASSERT_EQ(frame_word_in(text), "") << text;
      // Connectors that only ever follow an action ("hover if i think of the feet").
      if (lower.find(" if i think of ") != std::string::npos || lower.find(" is mapped to ") != std::string::npos)
        ++action_first;
      if (lower.find("mapping:") != std::string::npos || lower.find("commands:") != std::string::npos ||
          lower.find("follows:") != std::string::npos)
        ++with_preamble;
      if (text.find('\n') != std::string::npos) ++multi_line;
    }
  }
  EXPECT_GT(texts.size(), 840u * 19);  // practically every seed gives a new text
  EXPECT_GT(action_first, 840 * 20 / 10);
  EXPECT_GT(with_preamble, 840 * 20 / 5);
  EXPECT_GT(multi_line, 840 * 20 / 5);
  EXPECT_GT(split, 840 * 4 * 4 / 10);  // a quarter of clauses split, a share of them class first
}

TEST(Instruction, KeywordsAreTheWordsTheParserReads) {
  using bla::actions::is_instruction_keyword;
  for (const char* w : {"left", "right", "hand", "fist", "feet", "legs", "tongue", "mouth", "turn", "yaw", "forward",
                        "back", "up", "down", "altitude", "hover", "still", "and", "then", "lh"})
    EXPECT_TRUE(is_instruction_keyword(w)) << w;
  for (const char* w : {"the", "drone", "when", "imagine", "data", "public", "blue", "please", "Left"})
    EXPECT_FALSE(is_instruction_keyword(w)) << w;
  // A word that is no keyword changes no lenient parse (the strict one names it).
  const std::string noisy = "left hand data fly forward; right hand public ascend; feet blue hover; tongue turn left";
  EXPECT_EQ(parse_ok_lenient(noisy), kExample);
  EXPECT_EQ(parse_error(noisy), "unrecognised text 'data' in 'left hand data fly forward'");
}

TEST(Phrasing, DistractorsKeepTheMappingAndLandInWordGaps) {
  using bla::actions::insert_distractors;
  using bla::actions::Phrasing;
  const std::vector<std::string> words = {"data", "public", "blue", "over", "people"};
  int changed = 0, inserted = 0, gaps = 0;
  for (int i = 0; i < bla::actions::kNumMappings; i += 7) {
    const Mapping m = bla::actions::mapping_at(static_cast<std::uint16_t>(i));
    for (Phrasing p : bla::actions::all_phrasings()) {
      const std::string text = bla::actions::render_instruction(m, p, static_cast<std::uint64_t>(i));
      const std::string noisy = insert_distractors(text, words, static_cast<std::uint64_t>(i), 0.2);
      EXPECT_EQ(parse_ok_lenient(noisy), m) << noisy;
      EXPECT_EQ(noisy, insert_distractors(text, words, static_cast<std::uint64_t>(i), 0.2));  // deterministic
      // Removing the inserted words gives the text back: nothing else moved.
      std::string rest, word;
      std::vector<std::string> kept;
      for (char ch : noisy + " ") {
        if (ch != ' ') {
          word += ch;
          continue;
        }
        if (std::find(words.begin(), words.end(), word) != words.end()) {
          ++inserted;
        } else {
          kept.push_back(word);
        }
        word.clear();
      }
      for (const auto& k : kept) rest += (rest.empty() ? "" : " ") + k;
      EXPECT_EQ(rest, text);
      gaps += static_cast<int>(kept.size());
      changed += noisy != text;
    }
  }
  EXPECT_GT(changed, 0);
  // About a fifth of the gaps get one word (a quarter of those a second one).
  EXPECT_GT(inserted, gaps * 15 / 100);
  EXPECT_LT(inserted, gaps * 35 / 100);
  EXPECT_EQ(insert_distractors("left hand: forward", words, 1, 0.5), "left hand: forward");  // no whole mapping
  const std::string canonical = bla::actions::canonical_instruction(kExample);
  EXPECT_EQ(insert_distractors(canonical, words, 1, 0.0), canonical);
  EXPECT_EQ(insert_distractors(canonical, {}, 1, 0.5), canonical);
  // A draw that breaks a class apart ("left data hand") is drawn again: every text parses.
  for (std::uint64_t seed = 0; seed < 200; ++seed)
    EXPECT_EQ(parse_ok_lenient(insert_distractors(canonical, words, seed, 0.9)), kExample);
}

TEST(PromptLayout, InstructionFirstPutsTheInstructionInThePrefix) {
  using bla::actions::PromptLayout;
  const auto paper = bla::actions::prompt_text(PromptLayout::Paper, "INSTR");
  EXPECT_EQ(paper.before_brain, "");
  EXPECT_EQ(paper.after_brain,
            "Control the drone according to the brain signal and the following instructions:\n"
            "instr\nDrone action:");
  const auto first = bla::actions::prompt_text(PromptLayout::InstructionFirst, "INSTR");
  EXPECT_NE(first.before_brain.find("instr"), std::string::npos);
  EXPECT_EQ(first.after_brain.find("instr"), std::string::npos);
  EXPECT_EQ(first.after_brain, "");  // nothing but the brain tokens is new per decision
  // Case and spacing do not reach the model.
  EXPECT_EQ(bla::actions::instruction_as_read("  Left Hand:\tFLY  forward \n  - Feet:  Hover  "),
            "left hand: fly forward\n- feet: hover");
  EXPECT_EQ(bla::actions::prompt_text(PromptLayout::InstructionFirst, "LEFT HAND:  Forward").before_brain,
            bla::actions::prompt_text(PromptLayout::InstructionFirst, "left hand: forward").before_brain);
  EXPECT_EQ(bla::actions::prompt_layout_from_string("instruction_first"), PromptLayout::InstructionFirst);
  EXPECT_THROW(bla::actions::prompt_layout_from_string("brain_last"), std::invalid_argument);
}

}  // namespace
