// The BLA model for training: brain encoder -> projector -> Qwen3 causal LM, trained jointly
// with the loss on the three action tokens only (shared/reference/bla_paper.md).
//
// One example is   before_brain ids | 5 brain tokens | after_brain ids | ACT a0 ACT a1 (ACT a2)
// (the layouts of bla/prompt.h decide what is before and after). The LM reads the projected
// brain tokens as input embeddings; the logits at the last prompt position and at the first
// two action positions predict a0, a1, a2 (teacher forcing). Examples of a batch are padded
// on the right: with causal attention nothing after a position changes it, so no mask is
// needed and positions are the same as at inference.
#pragma once

#include <torch/torch.h>

#include <array>
#include <memory>
#include <vector>

#include "bla_drone/policy/policy.h"
#include "bla_drone/train/encoders.h"
#include "bla_drone/train/qwen3.h"

namespace bla::train {

// LayerNorm(token_dim) -> Linear(token_dim, hidden) -> GELU -> Linear(hidden, hidden), and
// the class embedding Linear(classes, hidden, no bias) that adds the encoder's class
// probabilities (or, for the oracle diagnostic, the one-hot true class) to every brain row.
// Parameter names: norm.{weight,bias}, fc1.{weight,bias}, fc2.{weight,bias},
// class_embedding.weight (bla::policy::projector_tensors lists those a brain input uses).
struct ProjectorImpl : torch::nn::Module {
  ProjectorImpl(int token_dim, int hidden, int classes = 4);
  torch::Tensor forward(const torch::Tensor& tokens);  // (..., token_dim) -> (..., hidden)
  torch::nn::LayerNorm norm{nullptr};
  torch::nn::Linear fc1{nullptr}, fc2{nullptr};
  torch::nn::Linear class_embedding{nullptr};
};
TORCH_MODULE(Projector);

// One example's text around the brain tokens, already tokenized, and its target.
struct BlaExample {
  std::vector<std::int64_t> before_brain;  // token ids
  std::vector<std::int64_t> after_brain;   // token ids (ends with "Drone action:")
  std::array<std::int64_t, 3> targets{};   // the ids of <ACT_k> for the three tokens
};

struct BlaOutput {
  torch::Tensor action_logits;  // (B, 3, vocab): logits that predict the 3 action tokens
  torch::Tensor loss;           // mean cross-entropy over the 3 x B targets (scalar)
  torch::Tensor class_logits;   // (B, 4): the encoder head (not in the loss; for metrics)
};

class BlaModelImpl : public torch::nn::Module {
 public:
  BlaModelImpl(std::shared_ptr<BrainEncoder> encoder, Qwen3ForCausalLM lm);

  // windows (B, 875, 22); examples.size() == B.
  BlaOutput forward(const torch::Tensor& windows, const std::vector<BlaExample>& examples);

  // The rows the LM reads in place of the brain tokens, (B, patches, hidden) in the LM dtype:
  // tokens (B, patches, token_dim) the encoder's, probabilities (B, classes) its head's
  // softmax, labels (B) int64 the true classes (read by OracleClass only; the others ignore
  // an undefined tensor).
  torch::Tensor brain_rows(const torch::Tensor& tokens, const torch::Tensor& probabilities,
                           const torch::Tensor& labels);

  // What the LM sees of the brain (bla/policy.h); Tokens unless set.
  bla::policy::BrainInput brain_input = bla::policy::BrainInput::Tokens;
  std::shared_ptr<BrainEncoder> encoder;
  Projector projector{nullptr};
  Qwen3ForCausalLM lm{nullptr};
};
TORCH_MODULE(BlaModel);

}  // namespace bla::train
