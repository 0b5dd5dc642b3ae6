#include "bla_drone/train/bla_model.h"

#include <algorithm>
#include <stdexcept>

namespace bla::train {

ProjectorImpl::ProjectorImpl(int token_dim, int hidden, int classes) {
  norm = register_module("norm", torch::nn::LayerNorm(torch::nn::LayerNormOptions({token_dim})));
  fc1 = register_module("fc1", torch::nn::Linear(token_dim, hidden));
  fc2 = register_module("fc2", torch::nn::Linear(hidden, hidden));
  class_embedding =
      register_module("class_embedding", torch::nn::Linear(torch::nn::LinearOptions(classes, hidden).bias(false)));
}

torch::Tensor ProjectorImpl::forward(const torch::Tensor& tokens) {
  return fc2->forward(torch::gelu(fc1->forward(norm->forward(tokens))));
}

BlaModelImpl::BlaModelImpl(std::shared_ptr<BrainEncoder> enc, Qwen3ForCausalLM language_model)
    : encoder(std::move(enc)), lm(std::move(language_model)) {
  if (!encoder || lm.is_empty()) throw std::invalid_argument("BLA model needs an encoder and an LM");
  register_module("encoder", encoder);
  projector = register_module(
      "projector", Projector(encoder->shape().token_dim, static_cast<int>(lm->config().hidden_size)));
  register_module("lm", lm);
}

torch::Tensor BlaModelImpl::brain_rows(const torch::Tensor& tokens, const torch::Tensor& probabilities,
                                       const torch::Tensor& labels) {
  using bla::policy::BrainInput;
  const auto dtype = lm->dtype();
  if (!bla::policy::reads_tokens(brain_input)) {
    // One class row per window, the same at every brain position: the true class (the
    // diagnostic) or the encoder's decoded class.
    if (brain_input == BrainInput::OracleClass && !labels.defined())
      throw std::invalid_argument("BLA oracle-class input needs the true labels");
    if (brain_input == BrainInput::DecodedClass && !probabilities.defined())
      throw std::invalid_argument("BLA decoded-class input needs the probabilities");
    const auto classes = projector->class_embedding->options.in_features();
    const auto decided = brain_input == BrainInput::OracleClass ? labels : probabilities.argmax(1);  // (B)
    const auto one_hot = torch::one_hot(decided, classes).to(torch::kFloat32);         // (B, classes)
    const auto row = projector->class_embedding->forward(one_hot).unsqueeze(1);          // (B, 1, hidden)
    return row.expand({decided.size(0), tokens.size(1), row.size(2)}).to(dtype);        // (B, patches, hidden)
  }
  auto rows = projector->forward(tokens);  // (B, patches, hidden)
  if (brain_input == BrainInput::TokensAndProbabilities || brain_input == BrainInput::TokensAndDecodedClass) {
    if (!probabilities.defined()) throw std::invalid_argument("BLA tokens+class input needs the probabilities");
    const auto classes = probabilities.size(1);
    const auto class_row = bla::policy::reads_decoded_class(brain_input)
                               ? torch::one_hot(probabilities.argmax(1), classes).to(torch::kFloat32)  // (B, classes)
                               : probabilities;
    rows = rows + projector->class_embedding->forward(class_row).unsqueeze(1);  // + (B, 1, hidden)
  }
  return rows.to(dtype);
}

BlaOutput BlaModelImpl::forward(const torch::Tensor& windows, const std::vector<BlaExample>& examples) {
  const auto batch = windows.size(0);
  if (static_cast<std::int64_t>(examples.size()) != batch)
    throw std::invalid_argument("BLA forward: " + std::to_string(examples.size()) + " examples for " +
                                std::to_string(batch) + " windows");
  const EncoderOutput enc = encoder->forward(windows);               // tokens (B, 5, 128)
  const auto brain = brain_rows(enc.tokens, torch::softmax(enc.logits, 1), {});  // (B, 5, hidden)
  const auto id_tensor = [](const std::vector<std::int64_t>& ids) {
    return torch::tensor(ids, torch::kInt64).unsqueeze(0);             // (1, n)
  };

  std::vector<torch::Tensor> sequences;
  std::vector<std::int64_t> last_prompt;  // position whose logits predict the first action
  std::int64_t longest = 0;
  for (std::int64_t b = 0; b < batch; ++b) {
    const BlaExample& ex = examples[static_cast<std::size_t>(b)];
    std::vector<std::int64_t> tail = ex.after_brain;
    tail.push_back(ex.targets[0]);
    tail.push_back(ex.targets[1]);  // teacher forcing: a0, a1 are inputs, a2 only a target
    std::vector<torch::Tensor> parts;
    if (!ex.before_brain.empty()) parts.push_back(lm->embed(id_tensor(ex.before_brain))[0]);
    parts.push_back(brain[b]);
    parts.push_back(lm->embed(id_tensor(tail))[0]);
    sequences.push_back(torch::cat(parts, 0));  // (T_b, hidden)
    last_prompt.push_back(static_cast<std::int64_t>(ex.before_brain.size() + 5 + ex.after_brain.size()) - 1);
    longest = std::max(longest, sequences.back().size(0));
  }
  // Right padding with zeros: causal attention keeps every real position unaffected.
  for (auto& s : sequences)
    if (s.size(0) < longest)
      s = torch::cat({s, torch::zeros({longest - s.size(0), s.size(1)}, s.options())}, 0);
  const auto inputs = torch::stack(sequences, 0);  // (B, T, hidden)
  const auto hidden = lm->forward_hidden(inputs);  // (B, T, hidden)

  std::vector<std::int64_t> gather_pos;
  std::vector<std::int64_t> targets;
  for (std::int64_t b = 0; b < batch; ++b)
    for (int k = 0; k < 3; ++k) {
      gather_pos.push_back(last_prompt[static_cast<std::size_t>(b)] + k);
      targets.push_back(examples[static_cast<std::size_t>(b)].targets[static_cast<std::size_t>(k)]);
    }
  const auto pos = torch::tensor(gather_pos, torch::kInt64).view({batch, 3});            // (B, 3)
  const auto picked = hidden.gather(1, pos.unsqueeze(-1).expand({batch, 3, hidden.size(2)}));  // (B, 3, hidden)
  BlaOutput out;
  out.action_logits = lm->head(picked);  // (B, 3, vocab)
  out.loss = torch::nn::functional::cross_entropy(
      out.action_logits.reshape({batch * 3, -1}).to(torch::kFloat32), torch::tensor(targets, torch::kInt64));
  out.class_logits = enc.logits;
  return out;
}

}  // namespace bla::train
