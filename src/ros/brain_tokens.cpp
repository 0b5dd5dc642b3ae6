#include <algorithm>
#include <cmath>

#include "bla_drone/ros/brain_tokens.h"

namespace bla::conversions {

namespace {

std::string where(const bla_drone::BrainTokens& msg) {
  return "BrainTokens at sample " + std::to_string(msg.window_end_sample);
}

}  // namespace

void check_brain_tokens(const bla_drone::BrainTokens& msg) {
  const std::size_t want = static_cast<std::size_t>(msg.n_tokens) * msg.dim;
  if (want == 0 || want != msg.embeddings.size())
    throw BrainTokensError(where(msg) + ": n_tokens " + std::to_string(msg.n_tokens) + " x dim " +
                           std::to_string(msg.dim) + " = " + std::to_string(want) + " but embeddings has " +
                           std::to_string(msg.embeddings.size()) + " values");
  for (std::size_t i = 0; i < msg.embeddings.size(); ++i)
    if (!std::isfinite(msg.embeddings[i]))
      throw BrainTokensError(where(msg) + ": embeddings[" + std::to_string(i) + "] is " +
                             std::to_string(msg.embeddings[i]));
  const std::size_t n = msg.class_probabilities.size();
  if (n > kMaxClassProbabilities)
    throw BrainTokensError(where(msg) + ": " + std::to_string(n) + " class probabilities (at most " +
                           std::to_string(kMaxClassProbabilities) + ")");
  for (std::size_t c = 0; c < n; ++c) {
    const float p = msg.class_probabilities[c];
    if (!std::isfinite(p) || p < 0.0f || p > 1.0f)
      throw BrainTokensError(where(msg) + ": class_probabilities[" + std::to_string(c) + "] is " + std::to_string(p) +
                             " (not in [0, 1])");
  }
  const auto check_class = [&](const char* field, int value) {
    if (value < -1 || value >= static_cast<int>(n))
      throw BrainTokensError(where(msg) + ": " + field + " " + std::to_string(value) + " (expected -1.." +
                             std::to_string(static_cast<int>(n) - 1) + ")");
  };
  check_class("predicted_class", msg.predicted_class);
  check_class("true_class", msg.true_class);
}

void to_msg(const encoder::EncodeResult& result, const WindowInfo& info, bla_drone::BrainTokens& msg) {
  msg.header.stamp = info.stamp;
  msg.header.frame_id = info.frame_id;
  msg.window_end_sample = info.window_end_sample;
  msg.n_tokens = static_cast<std::uint16_t>(result.tokens.rows());
  msg.dim = static_cast<std::uint16_t>(result.tokens.cols());
  // RowMatrix is row-major: its storage is the (n_tokens, dim) layout of the message.
  msg.embeddings.assign(result.tokens.data(), result.tokens.data() + result.tokens.size());
  msg.class_probabilities.assign(result.probabilities.data(),
                                 result.probabilities.data() + result.probabilities.size());
  msg.predicted_class = static_cast<std::int8_t>(result.predicted_class);
  msg.true_class = static_cast<std::int8_t>(info.true_class);
  msg.window_kind = info.window_kind;
  msg.encode_ms = static_cast<float>(info.encode_ms);
}

bla_drone::BrainTokens to_msg(const encoder::EncodeResult& result, const WindowInfo& info) {
  bla_drone::BrainTokens msg;
  to_msg(result, info, msg);
  return msg;
}

std::vector<float> brain_tokens_from_msg(const bla_drone::BrainTokens& msg, int expected_tokens,
                                         int expected_dim) {
  const std::size_t want = static_cast<std::size_t>(msg.n_tokens) * msg.dim;
  if (want != msg.embeddings.size())
    throw BrainTokensError(where(msg) + ": n_tokens " + std::to_string(msg.n_tokens) + " x dim " +
                           std::to_string(msg.dim) + " = " + std::to_string(want) + " but embeddings has " +
                           std::to_string(msg.embeddings.size()) + " values");
  if ((expected_tokens >= 0 && msg.n_tokens != expected_tokens) ||
      (expected_dim >= 0 && msg.dim != expected_dim))
    throw BrainTokensError(where(msg) + ": brain tokens are " + std::to_string(msg.n_tokens) + " x " +
                           std::to_string(msg.dim) + ", the policy expects " +
                           (expected_tokens >= 0 ? std::to_string(expected_tokens) : std::string("any")) +
                           " x " + (expected_dim >= 0 ? std::to_string(expected_dim) : std::string("any")));
  return std::vector<float>(msg.embeddings.begin(), msg.embeddings.end());
}

encoder::EncodeResult encode_result_from_msg(const bla_drone::BrainTokens& msg) {
  const std::vector<float> tokens = brain_tokens_from_msg(msg);
  encoder::EncodeResult r;
  r.tokens = Eigen::Map<const encoder::RowMatrix>(tokens.data(), msg.n_tokens, msg.dim);  // (n_tokens, dim)
  const int n = static_cast<int>(msg.class_probabilities.size());
  if (n == 0) throw BrainTokensError(where(msg) + ": class_probabilities is empty");
  r.probabilities = Eigen::Map<const Eigen::VectorXf>(msg.class_probabilities.data(), n);
  if (msg.predicted_class < -1 || msg.predicted_class >= n)
    throw BrainTokensError(where(msg) + ": predicted_class " + std::to_string(msg.predicted_class) +
                           " outside the " + std::to_string(n) + " classes");
  r.predicted_class = msg.predicted_class;
  return r;
}

}  // namespace bla::conversions
