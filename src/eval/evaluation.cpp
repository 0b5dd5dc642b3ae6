#include "bla_drone/eval/evaluation.h"

#include "bla_drone/common/random.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <map>
#include <set>
#include <stdexcept>
#include <tuple>

namespace bla::eval {

namespace {

// The split's generator: splitmix64 (common/random.h) from a scrambled seed.
class Rng : public common::SplitMix64 {
 public:
  explicit Rng(std::uint64_t seed) : SplitMix64(seed ^ 0x5851f42d4c957f2dULL) {}
};

std::string describe(const TrialId& t) {
  return "subject " + std::to_string(t.subject) + " session " + std::string(1, t.session) +
         " trial " + std::to_string(t.index);
}

// Takes round(fraction * size) of each (subject, class) group of `pool` out into `taken`.
void take_stratified(std::vector<TrialId>& pool, double fraction, Rng& rng,
                     std::vector<TrialId>& taken) {
  std::map<std::pair<int, int>, std::vector<TrialId>> groups;
  for (const TrialId& t : pool) groups[{t.subject, t.label}].push_back(t);
  pool.clear();
  for (auto& [key, group] : groups) {
    std::sort(group.begin(), group.end());
    rng.shuffle(group);
    const auto k = static_cast<std::size_t>(std::lround(fraction * static_cast<double>(group.size())));
    taken.insert(taken.end(), group.begin(), group.begin() + static_cast<std::ptrdiff_t>(k));
    pool.insert(pool.end(), group.begin() + static_cast<std::ptrdiff_t>(k), group.end());
  }
  std::sort(pool.begin(), pool.end());
  std::sort(taken.begin(), taken.end());
}

Sample make_sample(const TrialId& t, std::uint16_t mapping, Phrasing p, std::uint64_t seed,
                   const MappingSplit& split) {
  Sample s;
  s.trial = t;
  s.mapping = mapping;
  s.phrasing = p;
  s.phrasing_seed = seed;
  s.target = actions::action_tokens(actions::mapping_at(mapping)[static_cast<std::size_t>(t.label)]);
  s.held_out_mapping = split.is_held_out(mapping);
  s.held_out_phrasing = split.is_held_out(p);
  return s;
}

}  // namespace

const char* to_string(Protocol p) { return p == Protocol::Session ? "session" : "pooled"; }

Protocol protocol_from_string(const std::string& name) {
  if (name == "session") return Protocol::Session;
  if (name == "pooled") return Protocol::Pooled;
  throw std::invalid_argument("unknown protocol '" + name + "' (session, pooled)");
}

bool TrialId::operator<(const TrialId& o) const {
  return std::tie(subject, session, index) < std::tie(o.subject, o.session, o.index);
}

TrialSplit split_trials(const std::vector<TrialId>& trials, Protocol protocol,
                        double validation_fraction, double test_fraction, std::uint64_t seed) {
  if (validation_fraction < 0 || validation_fraction > 0.5)
    throw std::invalid_argument("validation fraction " + std::to_string(validation_fraction) +
                                " outside [0, 0.5]");
  if (test_fraction < 0 || test_fraction > 0.5)
    throw std::invalid_argument("test fraction " + std::to_string(test_fraction) + " outside [0, 0.5]");
  std::set<TrialId> seen;
  for (const TrialId& t : trials) {
    if (t.label < 0 || t.label >= actions::kNumClasses)
      throw std::invalid_argument(describe(t) + " has no class label");
    if (t.session != 'T' && t.session != 'E')
      throw std::invalid_argument(describe(t) + ": session must be T or E");
    if (!seen.insert(t).second) throw std::invalid_argument(describe(t) + " is listed twice");
  }
  Rng rng(seed);
  TrialSplit split;
  std::vector<TrialId> pool;
  if (protocol == Protocol::Session) {
    for (const TrialId& t : trials) (t.session == 'E' ? split.test : pool).push_back(t);
    std::sort(split.test.begin(), split.test.end());
  } else {
    pool = trials;
    take_stratified(pool, test_fraction, rng, split.test);
  }
  take_stratified(pool, validation_fraction, rng, split.validation);
  split.train = pool;
  return split;
}

bool MappingSplit::is_held_out(std::uint16_t mapping) const {
  return std::binary_search(held_out_mappings.begin(), held_out_mappings.end(), mapping);
}

bool MappingSplit::is_held_out(Phrasing p) const {
  return std::find(held_out_phrasings.begin(), held_out_phrasings.end(), p) != held_out_phrasings.end();
}

MappingSplit split_mappings(double held_out_fraction, const std::vector<Phrasing>& held_out_phrasings,
                            std::uint64_t seed) {
  if (held_out_fraction < 0.1 || held_out_fraction > 0.5)
    throw std::invalid_argument("held-out mapping fraction " + std::to_string(held_out_fraction) +
                                " outside [0.1, 0.5]");
  if (held_out_phrasings.size() >= actions::all_phrasings().size())
    throw std::invalid_argument("at least one phrasing must stay in training");
  const auto n_held = static_cast<std::size_t>(std::lround(held_out_fraction * actions::kNumMappings));
  Rng rng(seed);
  for (int attempt = 0;; ++attempt) {
    std::vector<std::uint16_t> all(actions::kNumMappings);
    for (int i = 0; i < actions::kNumMappings; ++i) all[static_cast<std::size_t>(i)] = static_cast<std::uint16_t>(i);
    rng.shuffle(all);
    MappingSplit split;
    split.held_out_mappings.assign(all.begin(), all.begin() + static_cast<std::ptrdiff_t>(n_held));
    split.train_mappings.assign(all.begin() + static_cast<std::ptrdiff_t>(n_held), all.end());
    std::sort(split.held_out_mappings.begin(), split.held_out_mappings.end());
    std::sort(split.train_mappings.begin(), split.train_mappings.end());
    // Every (class, action) pair must occur in training, or the model could not learn it.
    std::set<std::pair<int, int>> pairs;
    for (std::uint16_t m : split.train_mappings) {
      const Mapping mapping = actions::mapping_at(m);
      for (int c = 0; c < actions::kNumClasses; ++c)
        pairs.insert({c, static_cast<int>(mapping[static_cast<std::size_t>(c)])});
    }
    if (pairs.size() != static_cast<std::size_t>(actions::kNumClasses * actions::kNumActions)) {
      if (attempt > 100) throw std::logic_error("cannot hold out that many mappings");
      continue;
    }
    for (Phrasing p : actions::all_phrasings()) {
      const bool held = std::find(held_out_phrasings.begin(), held_out_phrasings.end(), p) !=
                        held_out_phrasings.end();
      (held ? split.held_out_phrasings : split.train_phrasings).push_back(p);
    }
    return split;
  }
}

std::vector<Sample> expand_training(const std::vector<TrialId>& trials, const MappingSplit& split,
                                    int per_trial, std::uint64_t seed) {
  if (per_trial < 1) throw std::invalid_argument("samples per trial must be >= 1");
  if (split.train_mappings.empty() || split.train_phrasings.empty())
    throw std::invalid_argument("no training mappings or phrasings");
  Rng rng(seed * 3 + 1);
  std::vector<Sample> out;
  out.reserve(trials.size() * static_cast<std::size_t>(per_trial));
  for (const TrialId& t : trials) {
    for (int k = 0; k < per_trial; ++k) {
      const std::uint16_t m = split.train_mappings[rng.below(split.train_mappings.size())];
      const Phrasing p = split.train_phrasings[rng.below(split.train_phrasings.size())];
      out.push_back(make_sample(t, m, p, rng.next(), split));
    }
  }
  return out;
}

std::vector<std::vector<Sample>> expand_training_groups(const std::vector<TrialId>& trials, const MappingSplit& split,
                                                       int per_trial, int group_size, std::uint64_t seed,
                                                       int clauses, const std::vector<double>& phrasing_weights) {
  if (per_trial < 1 || group_size < 1) throw std::invalid_argument("samples per trial and group size must be >= 1");
  double weight_sum = 0;
  for (double w : phrasing_weights) {
    if (!(w >= 0) || !std::isfinite(w)) throw std::invalid_argument("phrasing weights must be finite and >= 0");
    weight_sum += w;
  }
  if (!phrasing_weights.empty() &&
      (phrasing_weights.size() != split.train_phrasings.size() || !(weight_sum > 0)))
    throw std::invalid_argument("phrasing weights: one per training style (" +
                                std::to_string(split.train_phrasings.size()) + "), at least one positive; got " +
                                std::to_string(phrasing_weights.size()));
  if (clauses < 1 || clauses > actions::kNumClasses) throw std::invalid_argument("clauses must be 1..4");
  if (split.train_mappings.empty() || split.train_phrasings.empty())
    throw std::invalid_argument("no training mappings or phrasings");
  Rng rng(seed * 5 + 3);
  std::vector<std::vector<Sample>> groups;
  for (int round = 0; round < per_trial; ++round) {
    // Each round shows every trial once: per-class queues in a fresh order, drawn from in
    // turn by the classes a group's instruction names.
    std::array<std::vector<TrialId>, actions::kNumClasses> queue;
    std::vector<TrialId> order = trials;
    rng.shuffle(order);
    for (const auto& t : order) queue[static_cast<std::size_t>(t.label)].push_back(t);
    std::array<std::size_t, actions::kNumClasses> next{};
    const auto left = [&](int c) { return next[static_cast<std::size_t>(c)] < queue[static_cast<std::size_t>(c)].size(); };
    while (true) {
      std::vector<int> open;
      for (int c = 0; c < actions::kNumClasses; ++c)
        if (left(c)) open.push_back(c);
      if (open.empty()) break;
      rng.shuffle(open);
      if (static_cast<int>(open.size()) > clauses) open.resize(static_cast<std::size_t>(clauses));
      unsigned mask = 0;
      if (clauses == actions::kNumClasses) {
        mask = actions::kAllClauses;
      } else {
        for (int c : open) mask |= 1u << c;
        // Pad the instruction to `clauses` classes when fewer still have trials.
        for (int c = 0; c < actions::kNumClasses && __builtin_popcount(mask) < clauses; ++c) mask |= 1u << c;
      }
      const std::uint16_t m = split.train_mappings[rng.below(split.train_mappings.size())];
      std::size_t style = 0;
      if (phrasing_weights.empty()) {
        style = rng.below(split.train_phrasings.size());
      } else {
        // The last positive style takes what rounding leaves over.
        for (std::size_t i = 0; i < phrasing_weights.size(); ++i)
          if (phrasing_weights[i] > 0) style = i;
        double u = rng.uniform() * weight_sum;
        for (std::size_t i = 0; i < phrasing_weights.size(); ++i) {
          if (phrasing_weights[i] > 0 && u < phrasing_weights[i]) {
            style = i;
            break;
          }
          u -= phrasing_weights[i];
        }
      }
      const Phrasing p = split.train_phrasings[style];
      const std::uint64_t phrasing_seed = rng.next();
      std::vector<Sample> group;
      for (std::size_t k = 0; static_cast<int>(group.size()) < group_size; ++k) {
        bool any = false;
        for (int c : open) {
          if (static_cast<int>(group.size()) >= group_size) break;
          if (!left(c)) continue;
          any = true;
          Sample s = make_sample(queue[static_cast<std::size_t>(c)][next[static_cast<std::size_t>(c)]++], m, p,
                                 phrasing_seed, split);
          s.clauses = mask;
          group.push_back(s);
        }
        if (!any) break;
      }
      groups.push_back(std::move(group));
    }
  }
  return groups;
}

std::vector<Sample> expand_test(const std::vector<TrialId>& trials, const MappingSplit& split,
                                int per_trial, std::uint64_t seed) {
  if (per_trial < 1) throw std::invalid_argument("samples per trial must be >= 1");
  Rng rng(seed * 7 + 5);
  std::vector<Phrasing> all_phrasings = split.train_phrasings;
  all_phrasings.insert(all_phrasings.end(), split.held_out_phrasings.begin(), split.held_out_phrasings.end());
  std::vector<Sample> out;
  for (const TrialId& t : trials) {
    for (int k = 0; k < per_trial; ++k) {
      // Alternate: seen mapping and phrasing / held-out mapping / held-out phrasing, so each
      // group has support whatever per_trial is.
      std::uint16_t m;
      Phrasing p;
      const int kind = k % 3;
      if (kind == 1 && !split.held_out_mappings.empty()) {
        m = split.held_out_mappings[rng.below(split.held_out_mappings.size())];
        p = split.train_phrasings[rng.below(split.train_phrasings.size())];
      } else if (kind == 2 && !split.held_out_phrasings.empty()) {
        m = split.train_mappings[rng.below(split.train_mappings.size())];
        p = split.held_out_phrasings[rng.below(split.held_out_phrasings.size())];
      } else {
        m = split.train_mappings[rng.below(split.train_mappings.size())];
        p = split.train_phrasings[rng.below(split.train_phrasings.size())];
      }
      out.push_back(make_sample(t, m, p, rng.next(), split));
    }
  }
  return out;
}

void check_no_leak(const TrialSplit& trials, const std::vector<Sample>& training_samples,
                   const MappingSplit& mappings) {
  std::map<TrialId, const char*> part;
  const auto add = [&](const std::vector<TrialId>& v, const char* name) {
    for (const TrialId& t : v) {
      const auto [it, inserted] = part.emplace(t, name);
      if (!inserted)
        throw std::logic_error(describe(t) + " is in both " + it->second + " and " + name);
    }
  };
  add(trials.train, "train");
  add(trials.validation, "validation");
  add(trials.test, "test");
  for (std::uint16_t m : mappings.train_mappings)
    if (mappings.is_held_out(m))
      throw std::logic_error("mapping " + std::to_string(m) + " is both trained and held out");
  for (const Sample& s : training_samples) {
    const auto it = part.find(s.trial);
    if (it == part.end() || std::string(it->second) != "train")
      throw std::logic_error("training sample of " + describe(s.trial) + ", which is " +
                             (it == part.end() ? "in no split" : std::string("a ") + it->second + " trial"));
    if (mappings.is_held_out(s.mapping))
      throw std::logic_error("training sample uses held-out mapping " + std::to_string(s.mapping));
    if (mappings.is_held_out(s.phrasing))
      throw std::logic_error(std::string("training sample uses held-out phrasing ") +
                             actions::to_string(s.phrasing));
  }
}

Metrics compute_metrics(const std::vector<Decision>& decisions) {
  Metrics m;
  m.n = decisions.size();
  if (decisions.empty()) return m;
  std::size_t class_ok = 0, exact = 0, tokens_ok = 0, neutral = 0, fid_decoded = 0, with_decoded = 0;
  for (const Decision& d : decisions) {
    const Mapping mapping = actions::mapping_at(d.mapping);
    const actions::Action target_action = mapping[static_cast<std::size_t>(d.true_class)];
    const Tokens target = actions::action_tokens(target_action);
    for (int k = 0; k < actions::kNumTokens; ++k) {
      tokens_ok += d.predicted[static_cast<std::size_t>(k)] == target[static_cast<std::size_t>(k)];
      neutral += target[static_cast<std::size_t>(k)] == 1;
    }
    exact += d.predicted == target;
    const auto predicted_action = actions::action_from_tokens(d.predicted);
    const int row = static_cast<int>(target_action);
    const int col = predicted_action ? static_cast<int>(*predicted_action) : actions::kNumActions;
    ++m.action_confusion[static_cast<std::size_t>(row)][static_cast<std::size_t>(col)];
    if (d.decoded_class >= 0 && d.decoded_class < actions::kNumClasses) {
      ++with_decoded;
      class_ok += d.decoded_class == d.true_class;
      fid_decoded += d.predicted ==
                     actions::action_tokens(mapping[static_cast<std::size_t>(d.decoded_class)]);
      ++m.class_confusion[static_cast<std::size_t>(d.true_class)][static_cast<std::size_t>(d.decoded_class)];
    }
  }
  const double n = static_cast<double>(decisions.size());
  m.exact_accuracy = static_cast<double>(exact) / n;
  m.fidelity_true = m.exact_accuracy;
  m.token_accuracy = static_cast<double>(tokens_ok) / (n * actions::kNumTokens);
  m.token_floor = static_cast<double>(neutral) / (n * actions::kNumTokens);
  if (with_decoded > 0) {
    m.class_accuracy = static_cast<double>(class_ok) / static_cast<double>(with_decoded);
    m.fidelity_decoded = static_cast<double>(fid_decoded) / static_cast<double>(with_decoded);
  }
  m.expected_token_accuracy = 0.476 + 0.524 * m.class_accuracy;
  return m;
}

MetricsReport compute_report(const std::vector<Decision>& decisions) {
  std::vector<Decision> held_m, held_p, seen;
  for (const Decision& d : decisions) {
    if (d.held_out_mapping) held_m.push_back(d);
    if (d.held_out_phrasing) held_p.push_back(d);
    if (!d.held_out_mapping && !d.held_out_phrasing) seen.push_back(d);
  }
  return {compute_metrics(decisions), compute_metrics(held_m), compute_metrics(held_p),
          compute_metrics(seen)};
}

}  // namespace bla::eval
