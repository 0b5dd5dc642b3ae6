// Leak-free evaluation of the BLA model: trials are split before any mapping expansion, the
// same held-out trials serve the encoder and the BLA stage, a share of the 840 mappings and
// whole phrasing styles never appear in training, and the metrics include the floors that
// make per-token accuracy honest (see shared/reference/bla_paper.md).
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "bla_drone/actions/actions.h"
#include "bla_drone/actions/prompt.h"

namespace bla::eval {

using actions::Mapping;
using actions::Phrasing;
using actions::Tokens;

// session: train and validate on session T, test on session E (the competition's split).
// pooled:  the paper's 90/10 over the trials of both sessions — by trial, never by sample.
enum class Protocol { Session, Pooled };
const char* to_string(Protocol p);        // "session", "pooled"
Protocol protocol_from_string(const std::string& name);  // throws std::invalid_argument

// One trial of one subject; `index` is Trial::index_in_session.
struct TrialId {
  int subject = 0;
  char session = 'T';  // 'T' or 'E'
  int index = 0;
  int label = -1;      // class 0..3

  bool operator==(const TrialId& o) const {
    return subject == o.subject && session == o.session && index == o.index;
  }
  bool operator<(const TrialId& o) const;
};

struct TrialSplit {
  std::vector<TrialId> train, validation, test;
};

// Splits trials (each exactly once), stratified by subject and class, seeded.
// Session: test = every E trial; validation = `validation_fraction` of the T trials.
// Pooled: test = `test_fraction` of all trials; validation from the rest.
// Throws std::invalid_argument for unlabelled trials or fractions outside [0, 0.5].
TrialSplit split_trials(const std::vector<TrialId>& trials, Protocol protocol,
                        double validation_fraction, double test_fraction, std::uint64_t seed);

struct MappingSplit {
  std::vector<std::uint16_t> train_mappings, held_out_mappings;  // sorted, disjoint, 840 in all
  std::vector<Phrasing> train_phrasings, held_out_phrasings;     // disjoint, all styles in all
  bool is_held_out(std::uint16_t mapping) const;
  bool is_held_out(Phrasing p) const;
};

// Holds out round(fraction * 840) mappings (fraction >= 0.1 enforced) chosen at random so
// that every class still meets every action in training, plus the given phrasing styles.
MappingSplit split_mappings(double held_out_fraction, const std::vector<Phrasing>& held_out_phrasings,
                            std::uint64_t seed);

// One training or test example: a trial shown with one mapping phrased one way.
struct Sample {
  TrialId trial;
  std::uint16_t mapping = 0;
  Phrasing phrasing = Phrasing::Paper;
  std::uint64_t phrasing_seed = 0;  // render_instruction's seed
  unsigned clauses = actions::kAllClauses;  // the classes whose clauses the instruction shows
  Tokens target{};                  // action_tokens(mapping[trial.label])
  bool held_out_mapping = false;
  bool held_out_phrasing = false;
};

// Training examples: each trial with `per_trial` (mapping, phrasing) pairs drawn from the
// training mappings and phrasings only. Test examples: each trial with `per_trial` pairs
// drawn from all mappings and phrasings, at least half of them held out (mapping or
// phrasing), so held-out figures have support. Deterministic for a seed.
std::vector<Sample> expand_training(const std::vector<TrialId>& trials, const MappingSplit& split,
                                    int per_trial, std::uint64_t seed);
std::vector<Sample> expand_test(const std::vector<TrialId>& trials, const MappingSplit& split,
                                int per_trial, std::uint64_t seed);
// Training examples in groups that share one instruction (mapping, phrasing, phrasing seed,
// clauses), so that a trainer can compute the instruction once for the whole group: per_trial
// rounds, each showing every trial once, cut into groups of up to group_size, each group with
// its own draw from the training mappings and phrasings. With clauses < 4 (a curriculum) a
// group's instruction names only `clauses` classes, and its trials are of those classes.
// phrasing_weights (one per split.train_phrasings entry, >= 0, not all 0; empty: uniform)
// draws a group's style in proportion, so that styles hard to read get more groups.
// Deterministic for a seed. Throws std::invalid_argument for weights of another count or
// without a positive one.
std::vector<std::vector<Sample>> expand_training_groups(const std::vector<TrialId>& trials, const MappingSplit& split,
                                                       int per_trial, int group_size, std::uint64_t seed,
                                                       int clauses = actions::kNumClasses,
                                                       const std::vector<double>& phrasing_weights = {});

// Throws std::logic_error naming the first offence: a trial in two parts of the split, a
// training sample whose trial is not a training trial, or a training sample with a
// held-out mapping or phrasing.
void check_no_leak(const TrialSplit& trials, const std::vector<Sample>& training_samples,
                   const MappingSplit& mappings);

// What the model did on one test example.
struct Decision {
  int true_class = -1;
  int decoded_class = -1;   // the encoder head's argmax (-1: not available)
  Tokens predicted{};
  std::uint16_t mapping = 0;
  bool held_out_mapping = false;
  bool held_out_phrasing = false;
};

struct Metrics {
  std::size_t n = 0;
  double class_accuracy = 0;      // decoded_class == true_class
  double exact_accuracy = 0;      // all 3 tokens right
  double token_accuracy = 0;      // per token
  double token_floor = 0;         // per-token accuracy of always answering ACT_1 here
  double fidelity_decoded = 0;    // predicted == mapping[decoded_class]
  double fidelity_true = 0;       // predicted == mapping[true_class] (= exact accuracy)
  double expected_token_accuracy = 0;  // 0.476 + 0.524 p with p = class_accuracy
  std::array<std::array<int, 4>, 4> class_confusion{};  // [true][decoded]
  // [target action][predicted action], 8th row/column = unlisted token triple.
  std::array<std::array<int, actions::kNumActions + 1>, actions::kNumActions + 1> action_confusion{};
};

Metrics compute_metrics(const std::vector<Decision>& decisions);

struct MetricsReport {
  Metrics overall, held_out_mappings, held_out_phrasings, seen;  // seen: neither held out
};
MetricsReport compute_report(const std::vector<Decision>& decisions);

}  // namespace bla::eval
