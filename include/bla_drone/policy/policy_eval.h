// Evaluation of an exported BLA model with the runtime (no LibTorch): the split the model was
// trained with is rebuilt from its manifest, every test trial is encoded once, and each test
// sample (trial x mapping x phrasing) is decided by the policy. The figures are those of
// bla/evaluation.h.
#pragma once

#include <map>
#include <string>
#include <vector>

#include "bla_drone/encoder/eeg_inception.h"
#include "bla_drone/eval/evaluation.h"
#include "bla_drone/policy/policy.h"

namespace bla::policy {

// What the manifest's "training" object says about the split (the keys `bla train-bla`
// writes). Throws PolicyError naming the manifest and the missing or mistyped key.
struct TrainingSplit {
  std::string data;                 // the data folder the model was trained on
  int subject = 0;
  eval::Protocol protocol = eval::Protocol::Session;
  std::uint64_t seed = 2025;
  double validation_fraction = 0.1, test_fraction = 0.1;
  double held_out_mapping_fraction = 0.1;
  std::vector<std::uint16_t> held_out_mappings;
  std::vector<actions::Phrasing> held_out_phrasings;
  int test_per_trial = 8;
};
TrainingSplit read_training_split(const BlaManifest& manifest, const std::string& where);

// The test trials and the mapping split of `split` for the subject's trials, checked against
// the manifest's lists (std::runtime_error when they differ: the data or the code changed).
struct RebuiltSplit {
  eval::TrialSplit trials;
  eval::MappingSplit mappings;
};
RebuiltSplit rebuild_split(const TrainingSplit& split, const std::vector<eval::TrialId>& trials);

// One encoded trial: brain tokens (5 x 128, row-major), the encoder head's probabilities
// and class.
struct EncodedTrial {
  std::vector<float> tokens;
  std::vector<float> probabilities;  // (4)
  int decoded_class = -1;
};

// Decides every sample (trial found in `encoded`; std::out_of_range naming a missing one).
// Samples are visited grouped by instruction so the policy's prefix cache is used;
// decisions come back in the order of `samples`.
// `instruction`, when not empty, is the text of every sample's instruction (a user's own
// phrasing of one mapping) instead of the sample's rendered (mapping, phrasing, seed).
std::vector<eval::Decision> decide_samples(BlaPolicy& policy, const std::vector<eval::Sample>& samples,
                                           const std::map<eval::TrialId, EncodedTrial>& encoded,
                                           const std::string& instruction = "");

}  // namespace bla::policy
