// The live policy without ROS: the mapping register (what mapping_server holds) and the
// decision loop of the policy node (decide on fresh input, hover on stale or missing input,
// drop malformed input), with a scripted decider and with the real BlaPolicy.
#include "bla_drone/eval/live_score.h"
#include "bla_drone/policy/live_policy.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <limits>
#include <random>
#include <stdexcept>
#include <vector>

#include "bla_drone/actions/instruction.h"
#include "bla_fixture.h"

namespace fs = std::filesystem;
using namespace bla;
using actions::Action;
using policy::Outcome;

namespace {

const char* kDefault = "left hand: fly forward; right hand: ascend; feet: hover; tongue: turn left";
const actions::Mapping kDefaultMapping = {Action::Forward, Action::Ascend, Action::Hover, Action::TurnLeft};

std::string scratch(const std::string& name) {
  const auto dir = fs::temp_directory_path() / ("bla_live_policy_test_" + std::to_string(::getpid())) / name;
  fs::remove_all(dir);
  fs::create_directories(dir.parent_path());
  return dir.string();
}


policy::BrainWindow input_of(const std::vector<float>& t, double stamp, std::uint64_t end_sample = 875) {
  policy::BrainWindow in;
  in.tokens = t.data();
  in.n_values = t.size();
  in.n_tokens = 5;
  in.dim = 128;
  in.stamp = stamp;
  in.window_end_sample = end_sample;
  return in;
}

// Answers the action of the class whose index is the rounded first value of the tokens, so a
// test chooses the decision through its input; counts its calls.
class ScriptedDecider : public policy::Decider {
 public:
  int brain_tokens() const override { return 5; }
  int token_dim() const override { return 128; }
  void set_mapping(const actions::Mapping& m) override { mapping = m; }
  int class_probabilities() const override { return classes; }
  policy::PolicyDecision decide(const float* tokens, const float* probabilities) override {
    ++calls;
    last_probabilities = probabilities;
    if (fail) throw std::runtime_error("scripted failure");
    const int c = static_cast<int>(std::lround(tokens[0]));
    policy::PolicyDecision d;
    d.action = mapping[c];
    d.tokens = actions::action_tokens(mapping[c]);
    d.matched_class = c;
    d.mapping_index = actions::mapping_index(mapping);
    d.policy_ms = 1.5;
    return d;
  }
  actions::Mapping mapping{};
  int calls = 0;
  bool fail = false;
  int classes = 0;  // class probabilities read with the tokens
  const float* last_probabilities = nullptr;
};

struct Loop {
  ScriptedDecider* decider = nullptr;
  std::unique_ptr<policy::LivePolicy> policy;
};

Loop make_loop(double stale_after = 0.5, double hover_after = 2.0) {
  auto d = std::make_unique<ScriptedDecider>();
  Loop l;
  l.decider = d.get();
  policy::LiveConfig c;
  c.stale_after = stale_after;
  c.hover_after = hover_after;
  l.policy = std::make_unique<policy::LivePolicy>(std::move(d), c);
  return l;
}

std::vector<float> tokens_choosing(int cls) {
  std::vector<float> t(5 * 128, 0.25f);
  t[0] = static_cast<float>(cls);
  return t;
}

}  // namespace

// ---------------------------------------------------------------------------- mapping register

TEST(MappingRegister, StartsFromTheDefaultInCanonicalForm) {
  policy::MappingRegister reg("feet means hover and left hand go ahead, right hand up, tongue turn left");
  EXPECT_EQ(reg.state().mapping, kDefaultMapping);
  EXPECT_EQ(reg.state().instruction, kDefault);
  EXPECT_EQ(reg.state().index, actions::mapping_index(kDefaultMapping));
}

TEST(MappingRegister, ABadDefaultIsAnErrorCarryingTheReason) {
  try {
    policy::MappingRegister reg("left hand: forward; right hand: up; tongue: turn left");
    FAIL() << "no exception";
  } catch (const policy::LiveError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("feet has no action"), std::string::npos) << what;
    EXPECT_NE(what.find("default instruction"), std::string::npos) << what;
  }
}

TEST(MappingRegister, AValidFreeTextBecomesTheCanonicalMapping) {
  policy::MappingRegister reg(kDefault);
  const auto u = reg.apply("left hand: fly backward; right hand: go up; feet means hover and tongue turn right");
  ASSERT_TRUE(u.ok) << u.error;
  EXPECT_TRUE(u.error.empty());
  EXPECT_TRUE(u.changed);
  const actions::Mapping expected = {Action::Backward, Action::Ascend, Action::Hover, Action::TurnRight};
  EXPECT_EQ(u.state.mapping, expected);
  EXPECT_EQ(u.state.index, actions::mapping_index(expected));
  EXPECT_EQ(u.state.instruction, "left hand: fly backward; right hand: ascend; feet: hover; tongue: turn right");
  EXPECT_EQ(reg.state().mapping, expected);
  // The same mapping again, in other words: accepted, not a change.
  const auto again = reg.apply(u.state.instruction);
  EXPECT_TRUE(again.ok);
  EXPECT_FALSE(again.changed);
}

TEST(MappingRegister, RejectionsKeepTheMappingAndCarryTheParsersReason) {
  policy::MappingRegister reg(kDefault);
  const std::vector<std::string> bad = {
      "left hand: forward; right hand: up; tongue: hover; tongue: turn left",  // mapped twice
      "left hand: forward; right hand: up; feet: hover; tongue: spin",        // unknown action
      "left hand: forward; right hand: up; feet:; tongue: turn left",         // no action
      "left hand: forward; right hand: up; feet: hover; tongue: hover",       // shared action
      "",
  };
  for (const auto& text : bad) {
    const auto u = reg.apply(text);
    EXPECT_FALSE(u.ok) << text;
    EXPECT_FALSE(u.changed) << text;
    // Exactly the parser's words, so users see one reason everywhere.
    EXPECT_EQ(u.error, actions::parse_instruction(text).error) << text;
    EXPECT_FALSE(u.error.empty()) << text;
    EXPECT_EQ(u.state.mapping, kDefaultMapping) << text;
    EXPECT_EQ(u.state.instruction, kDefault) << text;
    EXPECT_EQ(reg.state().mapping, kDefaultMapping) << text;
  }
  EXPECT_EQ(reg.apply(bad[0]).error, "tongue is mapped twice");
  EXPECT_NE(reg.apply(bad[1]).error.find("unknown action 'spin' for tongue"), std::string::npos);
  EXPECT_EQ(reg.apply(bad[2]).error, "feet has no action");
}

// ---------------------------------------------------------------------------- policy loop

TEST(LivePolicy, ConfigIsValidated) {
  policy::LiveConfig c;
  c.stale_after = 0;
  EXPECT_THROW(c.validate(), policy::LiveError);
  c.stale_after = 1;
  c.hover_after = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW(c.validate(), policy::LiveError);
  c.hover_after = 2;
  EXPECT_NO_THROW(c.validate());
  EXPECT_THROW(policy::LivePolicy(nullptr, c), policy::LiveError);
}

TEST(LivePolicy, FreshInputIsDecidedWithTheActiveMapping) {
  auto l = make_loop();
  l.policy->set_mapping(kDefaultMapping);
  EXPECT_EQ(l.decider->mapping, kDefaultMapping);
  const auto t = tokens_choosing(1);
  const auto r = l.policy->on_input(input_of(t, 10.0, 1234), 10.2);
  EXPECT_EQ(r.outcome, Outcome::Decided) << r.reason;
  EXPECT_TRUE(r.commands());
  EXPECT_EQ(r.window_end_sample, 1234u);
  EXPECT_NEAR(r.age, 0.2, 1e-9);
  ASSERT_TRUE(r.decision.action.has_value());
  EXPECT_EQ(*r.decision.action, Action::Ascend);
  EXPECT_EQ(r.decision.matched_class, 1);
  EXPECT_EQ(l.decider->calls, 1);
  EXPECT_EQ(l.policy->decisions(), 1u);

  // A new mapping takes effect on the next input.
  const actions::Mapping m2 = {Action::Descend, Action::TurnRight, Action::Forward, Action::Hover};
  l.policy->set_mapping(m2);
  const auto r2 = l.policy->on_input(input_of(t, 11.0), 11.0);
  ASSERT_TRUE(r2.decision.action.has_value());
  EXPECT_EQ(*r2.decision.action, Action::TurnRight);
  EXPECT_EQ(r2.decision.mapping_index, actions::mapping_index(m2));
  // An invalid mapping is refused before it reaches the decider.
  EXPECT_THROW(l.policy->set_mapping({Action::Hover, Action::Hover, Action::Forward, Action::Ascend}),
               std::invalid_argument);
  EXPECT_EQ(l.decider->mapping, m2);
}

TEST(LivePolicy, StaleInputHoversWithoutDeciding) {
  auto l = make_loop(0.5);
  l.policy->set_mapping(kDefaultMapping);
  const auto t = tokens_choosing(0);
  const auto r = l.policy->on_input(input_of(t, 10.0, 99), 10.51);
  EXPECT_EQ(r.outcome, Outcome::HoverStale);
  EXPECT_TRUE(r.commands());
  EXPECT_EQ(l.decider->calls, 0);
  EXPECT_EQ(r.decision.tokens, actions::action_tokens(Action::Hover));
  ASSERT_TRUE(r.decision.action.has_value());
  EXPECT_EQ(*r.decision.action, Action::Hover);
  EXPECT_EQ(r.decision.matched_class, 2);  // feet is mapped to hover
  EXPECT_EQ(r.decision.mapping_index, actions::mapping_index(kDefaultMapping));
  EXPECT_EQ(r.decision.policy_ms, 0.0);
  EXPECT_EQ(r.window_end_sample, 99u);
  EXPECT_NE(r.reason.find("stale_after"), std::string::npos) << r.reason;
  // Just inside the limit it decides.
  EXPECT_EQ(l.policy->on_input(input_of(t, 10.0), 10.49).outcome, Outcome::Decided);
  EXPECT_EQ(l.decider->calls, 1);

  // With no class mapped to hover the hover matches none.
  l.policy->set_mapping({Action::Forward, Action::Backward, Action::Ascend, Action::Descend});
  const auto r2 = l.policy->on_input(input_of(t, 10.0), 12.0);
  EXPECT_EQ(r2.outcome, Outcome::HoverStale);
  EXPECT_EQ(r2.decision.matched_class, -1);
}

TEST(LivePolicy, MalformedInputIsDroppedWithTheReason) {
  auto l = make_loop();
  l.policy->set_mapping(kDefaultMapping);
  auto t = tokens_choosing(0);
  auto in = input_of(t, 1.0);
  in.n_tokens = 4;
  auto r = l.policy->on_input(in, 1.0);
  EXPECT_EQ(r.outcome, Outcome::Dropped);
  EXPECT_FALSE(r.commands());
  EXPECT_NE(r.reason.find("4 x 128"), std::string::npos) << r.reason;

  in = input_of(t, 1.0);
  in.n_values = 100;  // the header says 5 x 128, the buffer is shorter
  r = l.policy->on_input(in, 1.0);
  EXPECT_EQ(r.outcome, Outcome::Dropped);
  EXPECT_NE(r.reason.find("100 values"), std::string::npos) << r.reason;

  t[130] = std::numeric_limits<float>::infinity();
  r = l.policy->on_input(input_of(t, 1.0), 1.0);
  EXPECT_EQ(r.outcome, Outcome::Dropped);
  EXPECT_NE(r.reason.find("row 1, column 2"), std::string::npos) << r.reason;
  EXPECT_EQ(l.decider->calls, 0);

  // A failing decider is reported, not thrown.
  l.decider->fail = true;
  r = l.policy->on_input(input_of(tokens_choosing(0), 1.0), 1.0);
  EXPECT_EQ(r.outcome, Outcome::Dropped);
  EXPECT_NE(r.reason.find("scripted failure"), std::string::npos) << r.reason;
}

TEST(LivePolicy, WithoutAMappingItHovers) {
  auto l = make_loop();
  const auto t = tokens_choosing(0);
  const auto r = l.policy->on_input(input_of(t, 1.0), 1.0);
  EXPECT_EQ(r.outcome, Outcome::HoverNoMapping);
  EXPECT_EQ(r.decision.tokens, actions::action_tokens(Action::Hover));
  EXPECT_EQ(l.decider->calls, 0);
}

TEST(LivePolicy, TheWatchdogHoversOnlyAfterTheTimeout) {
  auto l = make_loop(0.5, 2.0);
  l.policy->set_mapping(kDefaultMapping);
  l.policy->start(100.0);
  EXPECT_FALSE(l.policy->on_timer(100.5));
  EXPECT_FALSE(l.policy->on_timer(101.99));
  auto h = l.policy->on_timer(102.0);
  ASSERT_TRUE(h.has_value());
  EXPECT_EQ(h->outcome, Outcome::HoverMissing);
  EXPECT_EQ(h->decision.tokens, actions::action_tokens(Action::Hover));
  EXPECT_EQ(h->window_end_sample, 0u);
  EXPECT_NE(h->reason.find("hover_after"), std::string::npos) << h->reason;
  // It keeps commanding hover while the input is missing.
  EXPECT_TRUE(l.policy->on_timer(103.0).has_value());

  // An input restarts the count, stale or not.
  const auto t = tokens_choosing(0);
  EXPECT_EQ(l.policy->on_input(input_of(t, 90.0), 103.0).outcome, Outcome::HoverStale);
  EXPECT_FALSE(l.policy->on_timer(104.9));
  EXPECT_TRUE(l.policy->on_timer(105.0).has_value());
  EXPECT_EQ(l.policy->on_input(input_of(t, 105.0), 105.1).outcome, Outcome::Decided);
  EXPECT_FALSE(l.policy->on_timer(107.0));
  // Malformed input does not count as input: the drone must not fly on garbage.
  auto bad = input_of(t, 107.0);
  bad.dim = 64;
  EXPECT_EQ(l.policy->on_input(bad, 107.0).outcome, Outcome::Dropped);
  EXPECT_TRUE(l.policy->on_timer(107.2).has_value());
}

TEST(LivePolicy, ClassProbabilitiesAreCheckedWhenThePolicyReadsThem) {
  auto l = make_loop();
  l.policy->set_mapping(kDefaultMapping);
  const auto t = tokens_choosing(1);
  // A decider without probabilities ignores them.
  auto in = input_of(t, 1.0);
  EXPECT_EQ(l.policy->on_input(in, 1.0).outcome, Outcome::Decided);
  EXPECT_EQ(l.decider->last_probabilities, nullptr);

  l.decider->classes = 4;
  auto r = l.policy->on_input(in, 1.0);  // none given
  EXPECT_EQ(r.outcome, Outcome::Dropped);
  EXPECT_NE(r.reason.find("reads 4 class probabilities"), std::string::npos) << r.reason;
  const std::vector<float> good = {0.1f, 0.6f, 0.2f, 0.1f};
  in.probabilities = good.data();
  in.n_probabilities = good.size();
  r = l.policy->on_input(in, 1.0);
  ASSERT_EQ(r.outcome, Outcome::Decided) << r.reason;
  EXPECT_EQ(l.decider->last_probabilities, good.data());

  const int calls = l.decider->calls;
  const std::vector<float> three = {0.5f, 0.25f, 0.25f};
  in.probabilities = three.data();
  in.n_probabilities = three.size();
  EXPECT_EQ(l.policy->on_input(in, 1.0).outcome, Outcome::Dropped);
  const std::vector<float> nan = {0.5f, std::nanf(""), 0.25f, 0.25f};
  in.probabilities = nan.data();
  in.n_probabilities = nan.size();
  r = l.policy->on_input(in, 1.0);
  EXPECT_EQ(r.outcome, Outcome::Dropped);
  EXPECT_NE(r.reason.find("class probability 1"), std::string::npos) << r.reason;
  const std::vector<float> unnormalised = {0.5f, 0.5f, 0.5f, 0.5f};
  in.probabilities = unnormalised.data();
  r = l.policy->on_input(in, 1.0);
  EXPECT_EQ(r.outcome, Outcome::Dropped);
  EXPECT_NE(r.reason.find("sum to 2"), std::string::npos) << r.reason;
  EXPECT_EQ(l.decider->calls, calls);  // none of them reached the decider
}

TEST(LivePolicy, TheWatchdogCountsFromItsFirstCallWithoutStart) {
  auto l = make_loop(0.5, 1.0);
  EXPECT_FALSE(l.policy->on_timer(50.0));
  EXPECT_FALSE(l.policy->on_timer(50.9));
  EXPECT_TRUE(l.policy->on_timer(51.0).has_value());
}

// ---------------------------------------------------------------------------- the real policy

TEST(LivePolicy, WithTheBlaPolicyItDecidesAsThePolicyDoes) {
  const auto dir = bla::test::write_random_bla(scratch("random"));
  auto reference = policy::BlaPolicy::load(dir);
  reference.set_mapping(kDefaultMapping);

  auto decider = std::make_unique<policy::BlaDecider>(policy::BlaPolicy::load(dir));
  EXPECT_EQ(decider->brain_tokens(), 5);
  EXPECT_EQ(decider->token_dim(), 128);
  policy::LivePolicy loop(std::move(decider), policy::LiveConfig{});
  // No mapping yet: the policy itself would throw; the loop hovers.
  const auto t0 = bla::test::random_tokens(1);
  EXPECT_EQ(loop.on_input(input_of(t0, 0.0), 0.0).outcome, Outcome::HoverNoMapping);
  loop.set_mapping(kDefaultMapping);
  for (std::uint64_t seed = 1; seed <= 6; ++seed) {
    const auto t = bla::test::random_tokens(seed);
    const auto want = reference.decide(t.data());
    const auto r = loop.on_input(input_of(t, 5.0, 875 * seed), 5.1);
    ASSERT_EQ(r.outcome, Outcome::Decided) << r.reason;
    EXPECT_EQ(r.decision.tokens, want.tokens) << "seed " << seed;
    EXPECT_EQ(r.decision.matched_class, want.matched_class);
    EXPECT_EQ(r.decision.mapping_index, actions::mapping_index(kDefaultMapping));
    EXPECT_GT(r.decision.policy_ms, 0.0);
  }
  // Restricted decoding: every decision is one of the mapping's four actions.
  auto& bla_decider = static_cast<policy::BlaDecider&>(loop.decider());
  bla_decider.policy().set_restrict_to_mapping(true);
  for (std::uint64_t seed = 10; seed < 16; ++seed) {
    const auto t = bla::test::random_tokens(seed);
    const auto r = loop.on_input(input_of(t, 5.0), 5.0);
    ASSERT_EQ(r.outcome, Outcome::Decided) << r.reason;
    ASSERT_TRUE(r.decision.action.has_value());
    ASSERT_GE(r.decision.matched_class, 0);
    EXPECT_EQ(kDefaultMapping[r.decision.matched_class], *r.decision.action);
  }
  fs::remove_all(fs::path(dir).parent_path());
}

TEST(LivePolicy, EveryBundledModelLoadsAndDecides) {
  // One per synthetic subject: the shared LM and projector (../lm) with the subject's encoder
  // (../../eeg_inception_A0<s>), reading the decoded class from the probabilities. Each
  // routes every class to its action under the default mapping (the live paper template).
  for (int subject = 1; subject <= 9; ++subject) {
    const std::string dir = policy::bundled_model_dir(subject);
    ASSERT_TRUE(fs::exists(fs::path(dir) / "bla.json")) << dir;
    auto decider = std::make_unique<policy::BlaDecider>(policy::BlaPolicy::load(dir));
    EXPECT_EQ(decider->class_probabilities(), 4) << dir;
    const auto encoder = policy::load_encoder(dir);
    EXPECT_EQ(encoder.config().window_samples(), 875) << dir;
    policy::LivePolicy loop(std::move(decider), policy::LiveConfig{});
    loop.set_mapping(kDefaultMapping);
    const auto t = bla::test::random_tokens(3);
    auto in = input_of(t, 1.0);
    const std::vector<float> p = {0.1f, 0.1f, 0.7f, 0.1f};
    in.probabilities = p.data();
    in.n_probabilities = p.size();
    const auto r = loop.on_input(in, 1.0);
    ASSERT_EQ(r.outcome, Outcome::Decided) << dir << ": " << r.reason;
    for (auto v : r.decision.tokens) EXPECT_LE(v, 2);
    EXPECT_GT(r.decision.policy_ms, 0.0);
    for (int c = 0; c < 4; ++c) {
      std::vector<float> q(4, 0.1f);
      q[static_cast<std::size_t>(c)] = 0.7f;
      auto window = input_of(t, 2.0 + c, 875 * static_cast<std::uint64_t>(c + 2));
      window.probabilities = q.data();
      window.n_probabilities = q.size();
      const auto routed = loop.on_input(window, 2.0 + c);
      ASSERT_EQ(routed.outcome, Outcome::Decided) << dir << ": " << routed.reason;
      ASSERT_TRUE(routed.decision.action.has_value()) << dir << " class " << c;
      EXPECT_EQ(*routed.decision.action, kDefaultMapping[static_cast<std::size_t>(c)]) << dir << " class " << c;
    }
  }
  EXPECT_THROW(policy::bundled_model_dir(10), std::invalid_argument);
}

namespace {

TEST(LiveScore, CountsExactAndFidelityOnCueWindowsOfKnownClass) {
  eval::LiveScore s;
  EXPECT_EQ(s.scored(), 0);
  EXPECT_NE(s.summary().find("no decision"), std::string::npos);
  // Window 100: true left hand, decoded left hand; the action is the mapping's: exact, faithful.
  s.on_window(100, true, 0, 0);
  s.on_decision(100, kDefaultMapping, Action::Forward);
  // Window 200: true right hand, decoded feet; the action follows the decoded class.
  s.on_window(200, true, 1, 2);
  s.on_decision(200, kDefaultMapping, Action::Hover);
  // Window 300: true tongue, decoded tongue; an unlisted triple is neither.
  s.on_window(300, true, 3, 3);
  s.on_decision(300, kDefaultMapping, std::nullopt);
  // Not counted: a sliding window, a cue of unknown class, a decision on no known window,
  // and a second decision on window 100.
  s.on_window(400, false, 0, 0);
  s.on_decision(400, kDefaultMapping, Action::Forward);
  s.on_window(500, true, -1, 0);
  s.on_decision(500, kDefaultMapping, Action::Forward);
  s.on_decision(999, kDefaultMapping, Action::Forward);
  s.on_decision(100, kDefaultMapping, Action::Forward);
  EXPECT_EQ(s.scored(), 3);
  EXPECT_NEAR(s.exact(), 1.0 / 3.0, 1e-12);
  EXPECT_NEAR(s.fidelity(), 2.0 / 3.0, 1e-12);
  EXPECT_NE(s.summary().find("exact 33 % of 3 cue windows (chance 25 %), fidelity 67 %"), std::string::npos)
      << s.summary();
}

TEST(LiveScore, ADecisionThatArrivesBeforeItsWindowIsScoredWhenTheWindowComes) {
  eval::LiveScore s;
  // On two topics the action can overtake the tokens it descends from.
  s.on_decision(100, kDefaultMapping, Action::Forward);  // left hand -> forward
  EXPECT_EQ(s.scored(), 0);
  s.on_window(100, true, 0, 1);
  EXPECT_EQ(s.scored(), 1);
  EXPECT_NEAR(s.exact(), 1.0, 1e-12);
  EXPECT_NEAR(s.fidelity(), 0.0, 1e-12);  // decoded right hand would have ascended
  // An early decision on what turns out to be a sliding window is dropped, not scored later.
  s.on_decision(200, kDefaultMapping, Action::Forward);
  s.on_window(200, false, 0, 0);
  s.on_window(200, true, 0, 0);
  EXPECT_EQ(s.scored(), 1);
}

}  // namespace
