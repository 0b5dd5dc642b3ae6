// The soak run's account (eval/soak.h): trials decided, gaps, drift, latency per stage and
// memory growth, from events fed by hand.
#include <gtest/gtest.h>

#include <string>

#include "bla_drone/eval/soak.h"

using bla::eval::SoakAccount;
using bla::eval::SoakReport;

namespace {

constexpr double kRate = 250.0;

// A 10x replay of `trials` trials 8 s apart: chunks of 25 samples on time, each trial's cue
// window (ending 6 s after its start) encoded 5 ms after its last sample and decided 3 ms later,
// except the trials listed in `undecided`.
SoakAccount replay(int trials, std::initializer_list<int> undecided = {}) {
  SoakAccount a(10.0);
  const std::uint64_t trial_samples = 8 * 250;
  const std::uint64_t total = trials * trial_samples;
  for (std::uint64_t s = 0; s < total; s += 25) a.on_chunk(s, 25, kRate, 100.0 + s / kRate / 10.0);
  for (int t = 0; t < trials; ++t) {
    const std::uint64_t start = t * trial_samples;
    a.on_trial_start(start);
    const std::uint64_t end = start + 1500;
    const double stamp = 100.0 + end / kRate / 10.0;
    a.on_window(end, true, stamp, stamp + 0.005, 4.0);
    bool skip = false;
    for (int u : undecided) skip = skip || u == t;
    if (!skip) a.on_decision(end, stamp, stamp + 0.008, 2.5);
  }
  return a;
}

}  // namespace

TEST(SoakAccount, EveryTrialDecidedAndLatencyPerStage) {
  const SoakReport r = replay(12).report();
  EXPECT_EQ(r.trials, 12);
  EXPECT_EQ(r.cue_windows, 12);
  EXPECT_EQ(r.cue_windows_decided, 12);
  EXPECT_EQ(r.trials_without_decision, 0);
  EXPECT_EQ(r.decisions, 12);
  EXPECT_EQ(r.chunk_gaps, 0);
  EXPECT_NEAR(r.window_to_tokens_ms.p50, 5.0, 1e-6);
  EXPECT_NEAR(r.tokens_to_action_ms.p99, 3.0, 1e-6);
  EXPECT_NEAR(r.window_to_action_ms.max, 8.0, 1e-6);
  EXPECT_NEAR(r.encode_ms.mean, 4.0, 1e-9);
  EXPECT_NEAR(r.policy_ms.p50, 2.5, 1e-9);
  EXPECT_NEAR(r.session_seconds, 96.0, 1e-9);
  EXPECT_NEAR(r.wall_seconds, 9.59, 1e-6);  // the last chunk starts 25 samples before the end
  EXPECT_NEAR(r.drift_max_ms, 0.0, 1e-6);
}

TEST(SoakAccount, UndecidedTrialsGapsAndDriftAreCounted) {
  SoakAccount a = replay(6, {2, 5});
  a.on_decision(0, 0, 200.0, 0.0);  // the watchdog's hover descends from no window
  // A chunk that skips 50 samples and comes 40 ms late against the sample clock.
  const std::uint64_t next = 6 * 2000 + 50;
  a.on_chunk(next, 25, kRate, 100.0 + next / kRate / 10.0 + 0.040);
  const SoakReport r = a.report();
  EXPECT_EQ(r.trials_without_decision, 2);
  EXPECT_EQ(r.trials_rejected, 0);
  EXPECT_EQ(r.cue_windows_decided, 4);
  EXPECT_EQ(r.watchdog_hovers, 1);
  EXPECT_EQ(r.decisions, 4);
  EXPECT_EQ(r.chunk_gaps, 1);
  EXPECT_EQ(r.samples_missing, 50);
  EXPECT_NEAR(r.drift_end_ms, 40.0, 1e-6);
  EXPECT_NEAR(r.drift_max_ms, 40.0, 1e-6);
}

TEST(SoakAccount, AnActionArrivingBeforeItsTokensStillDecidesTheTrial) {
  SoakAccount a(10.0);
  a.on_trial_start(0);
  a.on_decision(1500, 1.0, 1.008, 2.0);  // bla/action overtook bla/brain_tokens at the monitor
  a.on_window(1500, true, 1.0, 1.009, 3.0);
  const SoakReport r = a.report();
  EXPECT_EQ(r.trials_without_decision, 0);
  EXPECT_EQ(r.cue_windows_decided, 1);
  EXPECT_NEAR(r.tokens_to_action_ms.p50, -1.0, 1e-6);  // as seen by the monitor
}

TEST(SoakAccount, ADecisionOnASlidingWindowDoesNotDecideATrial) {
  SoakAccount a(1.0);
  a.on_trial_start(0);
  a.on_window(1500, false, 1.0, 1.01, 3.0);  // sliding
  a.on_decision(1500, 1.0, 1.02, 1.0);
  const SoakReport r = a.report();
  EXPECT_EQ(r.sliding_windows, 1);
  EXPECT_EQ(r.trials_without_decision, 1);
}

TEST(SoakAccount, MemoryKeepsFirstLastAndPeak) {
  SoakAccount a(10.0);
  a.on_memory("eeg_encoder", 100000);
  a.on_memory("eeg_encoder", 130000);
  a.on_memory("eeg_encoder", 104000);
  a.on_memory("bla_policy", 0);  // a process that is gone: no reading
  const SoakReport r = a.report();
  ASSERT_EQ(r.memory.size(), 1u);
  const auto& m = r.memory.at("eeg_encoder");
  EXPECT_EQ(m.readings, 3);
  EXPECT_DOUBLE_EQ(m.start_kib, 100000);
  EXPECT_DOUBLE_EQ(m.end_kib, 104000);
  EXPECT_DOUBLE_EQ(m.max_kib, 130000);
  EXPECT_NEAR(m.growth(), 0.04, 1e-12);
}

TEST(SoakAccount, ReportAsJsonAndText) {
  SoakAccount a = replay(3);
  a.on_counters("eeg_encoder", {{"chunks dropped", 0}, {"windows encoded", 3}});
  const std::string json = bla::eval::to_json(a.report());
  EXPECT_NE(json.find("\"trials_without_decision\": 0"), std::string::npos) << json;
  EXPECT_NE(json.find("\"window_to_action\""), std::string::npos);
  EXPECT_NE(json.find("\"windows encoded\": 3.0"), std::string::npos) << json;
  const std::string text = bla::eval::to_text(a.report());
  EXPECT_NE(text.find("trials 3 (0 rejected), cue windows 3 (decided 3), trials without a decision 0"), std::string::npos) << text;
}

TEST(SoakAccount, RejectedTrialsAreNotExpectedToBeDecided) {
  SoakAccount a = replay(4, {1, 3});
  a.on_trial_rejected(2000);  // BCI IV 2a marks a rejected trial at its start
  const SoakReport r = a.report();
  EXPECT_EQ(r.trials_rejected, 1);
  EXPECT_EQ(r.trials_without_decision, 1);  // trial 3; trial 1 was rejected
}

TEST(SoakAccount, ScoresDecisionsAgainstTheMappingTheyName) {
  namespace acts = bla::actions;
  SoakAccount a(10.0);
  const acts::Mapping m = acts::mapping_at(0);
  // Four cue windows of true classes 0..3; the encoder decodes class 0 every time, the policy
  // follows it: exact on the first only, faithful on all four. One decision arrives first.
  for (int c = 0; c < 4; ++c) {
    const std::uint64_t end = 1500 + 2000 * static_cast<std::uint64_t>(c);
    a.on_trial_start(end - 1500);
    if (c == 2) a.on_decision(end, 1.0, 1.001, 1.0, m, m[0]);
    a.on_window(end, true, 1.0, 1.002, 3.0, c, 0);
    if (c != 2) a.on_decision(end, 1.0, 1.003, 1.0, m, m[0]);
  }
  a.on_window(9000, true, 1.0, 1.002, 3.0, 1, 1);
  a.on_decision(9000, 1.0, 1.003, 1.0);  // no mapping: counted, not scored
  const SoakReport r = a.report();
  EXPECT_EQ(r.decisions, 5);
  EXPECT_EQ(r.scored_windows, 4);
  EXPECT_NEAR(r.exact, 0.25, 1e-12);
  EXPECT_NEAR(r.fidelity, 1.0, 1e-12);
  const std::string json = bla::eval::to_json(r);
  EXPECT_NE(json.find("\"scored_windows\": 4"), std::string::npos) << json;
  EXPECT_NE(bla::eval::to_text(r).find("exact 25.0 % of 4 cue windows"), std::string::npos) << bla::eval::to_text(r);
}
