// The BLA action vocabulary and the 840 class -> action mappings.
#include <gtest/gtest.h>

#include <set>
#include <stdexcept>

#include "bla_drone/actions/actions.h"

using namespace bla::actions;

TEST(Actions, TokensAsInThePaper) {
  // [horizontal, yaw, vertical]; 0 negative, 1 neutral, 2 positive (left yaw positive).
  EXPECT_EQ(action_tokens(Action::Forward), (Tokens{2, 1, 1}));
  EXPECT_EQ(action_tokens(Action::Backward), (Tokens{0, 1, 1}));
  EXPECT_EQ(action_tokens(Action::TurnLeft), (Tokens{1, 2, 1}));
  EXPECT_EQ(action_tokens(Action::TurnRight), (Tokens{1, 0, 1}));
  EXPECT_EQ(action_tokens(Action::Ascend), (Tokens{1, 1, 2}));
  EXPECT_EQ(action_tokens(Action::Descend), (Tokens{1, 1, 0}));
  EXPECT_EQ(action_tokens(Action::Hover), (Tokens{1, 1, 1}));
  EXPECT_EQ(all_actions().size(), 7u);
  for (const Action a : all_actions()) {
    EXPECT_EQ(action_from_tokens(action_tokens(a)), a);
    EXPECT_EQ(action_from_name(action_name(a)), a);
  }
  EXPECT_STREQ(action_name(Action::TurnLeft), "turn_left");
  EXPECT_FALSE(action_from_name("sideways").has_value());
}

TEST(Actions, UnlistedTokensGiveNothing) {
  int listed = 0;
  for (std::uint8_t h = 0; h < 3; ++h)
    for (std::uint8_t y = 0; y < 3; ++y)
      for (std::uint8_t v = 0; v < 3; ++v) listed += action_from_tokens({h, y, v}).has_value();
  EXPECT_EQ(listed, 7);
  EXPECT_FALSE(action_from_tokens({2, 2, 1}).has_value());
  EXPECT_FALSE(action_from_tokens({0, 0, 0}).has_value());
}

TEST(Mappings, All840AreDistinctAndRoundTrip) {
  std::set<Mapping> seen;
  for (int i = 0; i < kNumMappings; ++i) {
    const Mapping m = mapping_at(static_cast<std::uint16_t>(i));
    std::set<Action> distinct(m.begin(), m.end());
    EXPECT_EQ(distinct.size(), 4u) << "mapping " << i;
    EXPECT_EQ(mapping_index(m), i);
    seen.insert(m);
  }
  EXPECT_EQ(seen.size(), 840u);
  // Lexicographic order: the first and the last.
  EXPECT_EQ(mapping_at(0), (Mapping{Action::Forward, Action::Backward, Action::TurnLeft, Action::TurnRight}));
  EXPECT_EQ(mapping_at(839), (Mapping{Action::Hover, Action::Descend, Action::Ascend, Action::TurnRight}));
  EXPECT_THROW(mapping_at(840), std::out_of_range);
}

TEST(Mappings, DuplicateActionIsRejectedByName) {
  try {
    mapping_index({Action::Forward, Action::Ascend, Action::Ascend, Action::Hover});
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("ascend"), std::string::npos) << e.what();
  }
}
