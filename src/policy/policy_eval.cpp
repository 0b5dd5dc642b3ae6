#include "bla_drone/policy/policy_eval.h"

#include <algorithm>
#include <nlohmann/json.hpp>
#include <numeric>
#include <stdexcept>

namespace bla::policy {

using json = nlohmann::json;

TrainingSplit read_training_split(const BlaManifest& manifest, const std::string& where) {
  json t;
  try {
    t = json::parse(manifest.training_json);
  } catch (const json::parse_error&) {
    throw PolicyError(where + ": training is not valid JSON");
  }
  auto need = [&](const char* key) -> const json& {
    if (!t.contains(key)) throw PolicyError(where + ": training." + key + " is missing (needed to rebuild the split)");
    return t.at(key);
  };
  TrainingSplit s;
  try {
    s.data = t.value("data", std::string());
    s.subject = need("subject").get<int>();
    s.protocol = eval::protocol_from_string(need("protocol").get<std::string>());
    s.seed = need("seed").get<std::uint64_t>();
    s.validation_fraction = t.value("validation_fraction", 0.1);
    s.test_fraction = t.value("test_fraction", 0.1);
    s.held_out_mapping_fraction = need("held_out_mapping_fraction").get<double>();
    s.held_out_mappings = need("held_out_mappings").get<std::vector<std::uint16_t>>();
    for (const auto& name : need("held_out_phrasings").get<std::vector<std::string>>())
      s.held_out_phrasings.push_back(actions::phrasing_from_string(name));
    s.test_per_trial = t.value("test_per_trial", 8);
  } catch (const json::exception& e) {
    throw PolicyError(where + ": training: " + e.what());
  } catch (const std::invalid_argument& e) {
    throw PolicyError(where + ": training: " + e.what());
  }
  return s;
}

RebuiltSplit rebuild_split(const TrainingSplit& split, const std::vector<eval::TrialId>& trials) {
  RebuiltSplit r;
  r.trials = eval::split_trials(trials, split.protocol, split.validation_fraction, split.test_fraction, split.seed);
  r.mappings = eval::split_mappings(split.held_out_mapping_fraction, split.held_out_phrasings, split.seed);
  auto stored = split.held_out_mappings;
  std::sort(stored.begin(), stored.end());
  if (stored != r.mappings.held_out_mappings)
    throw std::runtime_error("the held-out mappings rebuilt from the seed differ from the model's list "
                             "(a different version of the split code?); refusing to evaluate on a split "
                             "that may overlap the training mappings");
  return r;
}

std::vector<eval::Decision> decide_samples(BlaPolicy& policy, const std::vector<eval::Sample>& samples,
                                           const std::map<eval::TrialId, EncodedTrial>& encoded,
                                           const std::string& instruction) {
  // Order by instruction text so that consecutive decisions share the cached prefix.
  std::vector<std::size_t> order(samples.size());
  std::iota(order.begin(), order.end(), 0);
  std::vector<std::string> texts(samples.size());
  for (std::size_t i = 0; i < samples.size(); ++i)
    texts[i] = !instruction.empty() ? instruction : actions::render_instruction(actions::mapping_at(samples[i].mapping), samples[i].phrasing,
                                           samples[i].phrasing_seed);
  std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) { return texts[a] < texts[b]; });
  std::vector<eval::Decision> out(samples.size());
  const std::string* current = nullptr;
  for (std::size_t i : order) {
    const auto& s = samples[i];
    const auto it = encoded.find(s.trial);
    if (it == encoded.end())
      throw std::out_of_range("trial " + std::string(1, s.trial.session) + std::to_string(s.trial.index) +
                              " of subject " + std::to_string(s.trial.subject) + " was not encoded");
    if (!current || *current != texts[i]) {
      policy.set_mapping(actions::mapping_at(s.mapping), texts[i]);
      current = &texts[i];
    }
    const auto& probabilities = it->second.probabilities;
    const auto d = policy.decide(it->second.tokens.data(), probabilities.empty() ? nullptr : probabilities.data());
    auto& o = out[i];
    o.true_class = s.trial.label;
    o.decoded_class = it->second.decoded_class;
    o.predicted = d.tokens;
    o.mapping = s.mapping;
    o.held_out_mapping = s.held_out_mapping;
    o.held_out_phrasing = s.held_out_phrasing;
  }
  return out;
}

}  // namespace bla::policy
