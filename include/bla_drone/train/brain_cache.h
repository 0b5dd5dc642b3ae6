// Stage 2a of the BLA training: the stage-1 encoder frozen, its output for every trial
// computed once (brain tokens and head logits), and the projector, the class embedding and
// the LM trained on those cached rows, so that a step costs the LM alone. Prompts of a batch
// are packed as one id tensor with the brain rows scattered in, and the loss is the
// cross-entropy over the three ACT logits of each action position (the runtime decodes
// among those three only).
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <map>
#include <vector>

#include "bla_drone/eval/evaluation.h"
#include "bla_drone/train/bla_trainer.h"

namespace bla::train {

// The frozen encoder's output per trial, for one subject or several (TrialId names the
// subject).
struct BrainCache {
  torch::Tensor tokens;  // (N, patches, token_dim) float32
  torch::Tensor logits;  // (N, classes) float32, the encoder head's
  torch::Tensor labels;  // (N) int64, the true classes
  std::map<eval::TrialId, std::int64_t> row;

  std::int64_t size() const { return tokens.defined() ? tokens.size(0) : 0; }
  // Row indices (n) int64 of `trials`; throws std::out_of_range naming a trial not cached.
  torch::Tensor rows(const std::vector<eval::TrialId>& trials) const;
  // Adds `other`'s trials; throws std::invalid_argument for a trial cached twice or rows of
  // another shape.
  void append(const BrainCache& other);
  // The encoder head's 4-class accuracy on `trials`.
  double class_accuracy(const std::vector<eval::TrialId>& trials) const;
};

// Encodes `trials` of `data` (windows as the encoder reads them) in eval mode without
// gradients, in batches of 64.
BrainCache cache_brain_tokens(BrainEncoder& encoder, const SubjectData& data,
                              const std::vector<eval::TrialId>& trials);

// Prompts packed for one LM pass: example b reads before_brain | brain rows | after_brain |
// appended[b], right-padded with id 0 (causal attention keeps real positions unaffected).
struct PackedPrompts {
  torch::Tensor ids;         // (B, T) int64; the brain positions hold 0 until the rows are scattered in
  torch::Tensor brain_at;    // (B, patches) int64 positions of the brain rows
  torch::Tensor predict_at;  // (B, count) int64 positions whose outputs predict action tokens
};
// predict_at[b] = last prompt position + first .. + first + count - 1.
PackedPrompts pack_prompts(const std::vector<BlaExample>& examples, int patches,
                           const std::vector<std::vector<std::int64_t>>& appended, int first, int count);

// The LM's ACT logits (B, count, 3) at the packed prediction positions for brain rows
// (B, patches, hidden) (BlaModelImpl::brain_rows).
torch::Tensor act_logits(BlaModel& model, const PackedPrompts& packed, const torch::Tensor& brain_rows,
                         const ActIds& act_ids);

// Teacher-forced loss of examples on cache rows `rows` (B): mean cross-entropy over the
// 3 x B action tokens, each among the three ACT ids. `temperature` (B) or undefined divides
// the cached logits before the softmax (augmentation).
torch::Tensor cached_loss(BlaModel& model, const BrainCache& cache, const torch::Tensor& rows,
                          const std::vector<BlaExample>& examples, const ActIds& act_ids,
                          const torch::Tensor& temperature = {});

// The same loss for examples in groups that share their prompt prefix (before_brain, one
// length for the whole batch): the prefixes are computed once per group (G rows) and the
// suffixes (brain rows | after_brain | a0 a1) of the group's examples continue them through
// a differentiable KV cache. group_of[i] in [0, G) numbers the groups in order of appearance.
torch::Tensor shared_prefix_loss(BlaModel& model, const BrainCache& cache, const std::vector<std::int64_t>& group_of,
                                 const torch::Tensor& rows, const std::vector<BlaExample>& examples,
                                 const ActIds& act_ids, const torch::Tensor& temperature = {});

// Greedy decoding on cached rows (eval mode, no grad), as decide_bla: each token the best of
// the three ACT ids given the prompt and the earlier choices; decoded_class from the cache.
std::vector<eval::Decision> decide_bla_cached(BlaModel& model, const BrainCache& cache,
                                              const std::vector<eval::Sample>& samples, ExampleBuilder& builder,
                                              const ActIds& act_ids);

// The routing error of each style of `styles`: the share of its samples (decisions[i] made on
// samples[i]) whose action is not the mapping's action for the decoded class (1 - fidelity
// against the decoded class); 0 for a style without samples or decoded classes.
std::vector<double> routing_error_by_style(const std::vector<eval::Sample>& samples,
                                           const std::vector<eval::Decision>& decisions,
                                           const std::vector<actions::Phrasing>& styles);

// Stage 2a: trains model->projector (with its class embedding) and model->lm with AdamW
// (linear warm-up over the first 5 % of the steps, cosine decay to 0) on split.train expanded
// with expand_training(.., per_trial, seed + epoch) each epoch; the encoder is not touched.
// The epoch is selected by exact accuracy on split.validation; the selected weights stay in
// `model` (eval mode). split may list trials of several subjects (all cached).
BlaTrainResult train_bla_cached(BlaModel& model, const BrainCache& cache, const eval::TrialSplit& split,
                                const eval::MappingSplit& mappings, const bla::lm::Tokenizer& tokenizer,
                                const ActIds& act_ids, actions::PromptLayout layout, const BlaTrainOptions& options);

}  // namespace bla::train
