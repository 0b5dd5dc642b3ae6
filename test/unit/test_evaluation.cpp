// Honest evaluation: trial splits before any expansion, held-out mappings and phrasings that
// never reach training, and metrics with their floors.
#include <gtest/gtest.h>

#include <algorithm>

#include <map>
#include <set>

#include "bla_drone/eval/evaluation.h"

namespace {

using namespace bla::eval;

// Two subjects, 288 trials per session, 72 per class, as in BCI IV 2a.
std::vector<TrialId> make_trials() {
  std::vector<TrialId> out;
  for (int subject : {1, 3})
    for (char session : {'T', 'E'})
      for (int i = 0; i < 288; ++i) out.push_back({subject, session, i, i % 4});
  return out;
}

TEST(TrialSplit, SessionProtocolTestsOnEAndValidatesOnPartOfT) {
  const auto trials = make_trials();
  const TrialSplit s = split_trials(trials, Protocol::Session, 0.1, 0.1, 2025);
  EXPECT_EQ(s.test.size(), 2u * 288u);
  for (const auto& t : s.test) EXPECT_EQ(t.session, 'E');
  for (const auto& t : s.train) EXPECT_EQ(t.session, 'T');
  for (const auto& t : s.validation) EXPECT_EQ(t.session, 'T');
  // 10 % of every (subject, class) group of 72 -> 7 each.
  EXPECT_EQ(s.validation.size(), 2u * 4u * 7u);
  EXPECT_EQ(s.train.size() + s.validation.size() + s.test.size(), trials.size());
  std::set<TrialId> all(s.train.begin(), s.train.end());
  all.insert(s.validation.begin(), s.validation.end());
  all.insert(s.test.begin(), s.test.end());
  EXPECT_EQ(all.size(), trials.size());  // each trial exactly once
}

TEST(TrialSplit, PooledIsByTrialStratifiedAndSeeded) {
  const auto trials = make_trials();
  const TrialSplit a = split_trials(trials, Protocol::Pooled, 0.1, 0.1, 2025);
  const TrialSplit b = split_trials(trials, Protocol::Pooled, 0.1, 0.1, 2025);
  const TrialSplit c = split_trials(trials, Protocol::Pooled, 0.1, 0.1, 7);
  EXPECT_EQ(a.test, b.test);
  EXPECT_NE(a.test, c.test);
  std::map<std::pair<int, int>, int> per_group;
  bool both_sessions[2] = {false, false};
  for (const auto& t : a.test) {
    ++per_group[{t.subject, t.label}];
    both_sessions[t.session == 'E'] = true;
  }
  for (const auto& [group, count] : per_group) EXPECT_EQ(count, 14) << group.first << "/" << group.second;
  EXPECT_TRUE(both_sessions[0] && both_sessions[1]);
  EXPECT_THROW(split_trials({{1, 'T', 0, -1}}, Protocol::Session, 0.1, 0.1, 1), std::invalid_argument);
  EXPECT_THROW(split_trials(trials, Protocol::Session, 0.9, 0.1, 1), std::invalid_argument);
}

TEST(MappingSplit, HoldsOutATenthAndWholePhrasings) {
  const MappingSplit m = split_mappings(0.1, {bla::actions::Phrasing::Verbose}, 2025);
  EXPECT_EQ(m.held_out_mappings.size(), 84u);
  EXPECT_EQ(m.train_mappings.size(), 756u);
  std::set<std::uint16_t> all(m.train_mappings.begin(), m.train_mappings.end());
  for (auto x : m.held_out_mappings) EXPECT_TRUE(all.insert(x).second) << x;
  EXPECT_EQ(all.size(), 840u);
  EXPECT_EQ(m.held_out_phrasings, std::vector<bla::actions::Phrasing>{bla::actions::Phrasing::Verbose});
  EXPECT_EQ(m.train_phrasings.size(), 7u);  // the other seven styles, composed and free among them
  EXPECT_NE(std::find(m.train_phrasings.begin(), m.train_phrasings.end(), bla::actions::Phrasing::Composed),
            m.train_phrasings.end());
  EXPECT_THROW(split_mappings(0.05, {}, 1), std::invalid_argument);
}

TEST(Leakage, NoTrialAndNoHeldOutMappingCrossesTheSplit) {
  const auto trials = make_trials();
  const TrialSplit s = split_trials(trials, Protocol::Session, 0.1, 0.1, 2025);
  const MappingSplit m = split_mappings(0.1, {bla::actions::Phrasing::Means}, 2025);
  const auto train = expand_training(s.train, m, 20, 2025);
  EXPECT_EQ(train.size(), s.train.size() * 20);
  EXPECT_NO_THROW(check_no_leak(s, train, m));
  std::set<std::uint16_t> used;
  for (const auto& x : train) {
    EXPECT_FALSE(x.held_out_mapping);
    EXPECT_FALSE(x.held_out_phrasing);
    used.insert(x.mapping);
    EXPECT_EQ(x.target, bla::actions::action_tokens(bla::actions::mapping_at(x.mapping)[x.trial.label]));
  }
  EXPECT_GT(used.size(), 700u);  // training really covers the training mappings

  const auto test = expand_test(s.test, m, 6, 2025);
  int held_m = 0, held_p = 0;
  for (const auto& x : test) {
    held_m += x.held_out_mapping;
    held_p += x.held_out_phrasing;
  }
  EXPECT_GE(held_m, static_cast<int>(test.size()) / 3 - 10);
  EXPECT_GE(held_p, static_cast<int>(test.size()) / 3 - 10);

  // Each kind of leak is caught and named.
  auto leaky = train;
  leaky.push_back(test.front());
  leaky.back().held_out_mapping = false;
  try {
    check_no_leak(s, leaky, m);
    ADD_FAILURE() << "a test trial in training was not caught";
  } catch (const std::logic_error& e) {
    EXPECT_NE(std::string(e.what()).find("a test trial"), std::string::npos) << e.what();
  }
  auto held = train;
  held.front().mapping = m.held_out_mappings.front();
  EXPECT_THROW(check_no_leak(s, held, m), std::logic_error);
  TrialSplit overlap = s;
  overlap.validation.push_back(s.train.front());
  EXPECT_THROW(check_no_leak(overlap, train, m), std::logic_error);
}

TEST(TrainingGroups, PhrasingWeightsDrawStylesInProportion) {
  const auto trials = make_trials();
  const TrialSplit s = split_trials(trials, Protocol::Session, 0.1, 0.1, 2025);
  const MappingSplit m = split_mappings(0.1, {bla::actions::Phrasing::Verbose}, 2025);
  const auto style_counts = [&](const std::vector<std::vector<Sample>>& groups) {
    std::map<bla::actions::Phrasing, double> share;
    for (const auto& g : groups) share[g.front().phrasing] += 1.0 / static_cast<double>(groups.size());
    return share;
  };
  // The six other training styles weigh 1 and free 6: free takes half of the groups.
  std::vector<double> weights(m.train_phrasings.size(), 1.0);
  const auto free_at = std::find(m.train_phrasings.begin(), m.train_phrasings.end(), bla::actions::Phrasing::Free) -
                       m.train_phrasings.begin();
  weights[static_cast<std::size_t>(free_at)] = 6.0;
  const auto weighted = expand_training_groups(s.train, m, 64, 8, 11, bla::actions::kNumClasses, weights);
  const auto share = style_counts(weighted);
  EXPECT_NEAR(share.at(bla::actions::Phrasing::Free), 0.5, 0.05);
  EXPECT_NEAR(share.at(bla::actions::Phrasing::Paper), 1.0 / 12.0, 0.03);
  EXPECT_EQ(share.count(bla::actions::Phrasing::Verbose), 0u);  // held out stays out
  // A zero weight leaves its style out; uniform weights are the default draw itself.
  weights.assign(m.train_phrasings.size(), 0.0);
  weights[0] = 2.0;
  const auto one = style_counts(expand_training_groups(s.train, m, 2, 8, 11, bla::actions::kNumClasses, weights));
  ASSERT_EQ(one.size(), 1u);
  EXPECT_EQ(one.begin()->first, m.train_phrasings[0]);
  const auto plain = expand_training_groups(s.train, m, 2, 8, 11);
  const auto same = expand_training_groups(s.train, m, 2, 8, 11, bla::actions::kNumClasses, {});
  ASSERT_EQ(plain.size(), same.size());
  EXPECT_EQ(plain.front().front().phrasing_seed, same.front().front().phrasing_seed);
  // Weights of another count, negative ones, or none positive are refused.
  EXPECT_THROW(expand_training_groups(s.train, m, 2, 8, 11, bla::actions::kNumClasses, {1.0}), std::invalid_argument);
  weights.assign(m.train_phrasings.size(), 0.0);
  EXPECT_THROW(expand_training_groups(s.train, m, 2, 8, 11, bla::actions::kNumClasses, weights),
               std::invalid_argument);
  weights[1] = -1.0;
  EXPECT_THROW(expand_training_groups(s.train, m, 2, 8, 11, bla::actions::kNumClasses, weights),
               std::invalid_argument);
}

TEST(Metrics, FloorsFidelityAndConfusion) {
  // Every mapping x every class once; the policy always answers ACT_1 ACT_1 ACT_1 (hover).
  std::vector<Decision> hover_always, perfect, wrong_class;
  for (int i = 0; i < 840; ++i) {
    const auto mapping = bla::actions::mapping_at(static_cast<std::uint16_t>(i));
    for (int c = 0; c < 4; ++c) {
      Decision d;
      d.true_class = c;
      d.decoded_class = c;
      d.mapping = static_cast<std::uint16_t>(i);
      d.predicted = {1, 1, 1};
      hover_always.push_back(d);
      d.predicted = bla::actions::action_tokens(mapping[c]);
      perfect.push_back(d);
      d.decoded_class = (c + 1) % 4;  // the encoder is wrong, the policy follows it
      d.predicted = bla::actions::action_tokens(mapping[(c + 1) % 4]);
      wrong_class.push_back(d);
    }
  }
  const Metrics h = compute_metrics(hover_always);
  EXPECT_NEAR(h.token_floor, 15.0 / 21.0, 1e-12);  // the 0.714 floor
  EXPECT_NEAR(h.token_accuracy, h.token_floor, 1e-12);
  EXPECT_NEAR(h.exact_accuracy, 1.0 / 7.0, 1e-12);
  const Metrics p = compute_metrics(perfect);
  EXPECT_DOUBLE_EQ(p.exact_accuracy, 1.0);
  EXPECT_DOUBLE_EQ(p.fidelity_decoded, 1.0);
  EXPECT_DOUBLE_EQ(p.class_accuracy, 1.0);
  EXPECT_EQ(p.class_confusion[2][2], 840);
  const Metrics w = compute_metrics(wrong_class);
  EXPECT_DOUBLE_EQ(w.class_accuracy, 0.0);
  EXPECT_DOUBLE_EQ(w.exact_accuracy, 0.0);
  EXPECT_DOUBLE_EQ(w.fidelity_decoded, 1.0);  // faithful to what it decoded
  EXPECT_EQ(w.class_confusion[0][1], 840);
  EXPECT_NEAR(w.expected_token_accuracy, 0.476, 1e-12);
  Decision unlisted = perfect.front();
  unlisted.predicted = {2, 2, 2};
  const Metrics u = compute_metrics({unlisted});
  EXPECT_EQ(u.action_confusion[static_cast<int>(bla::actions::mapping_at(0)[0])][7], 1);
  const MetricsReport r = compute_report(perfect);
  EXPECT_EQ(r.overall.n, perfect.size());
  EXPECT_EQ(r.held_out_mappings.n, 0u);
}

}  // namespace
