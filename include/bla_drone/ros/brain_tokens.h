// Conversions between the encoder's output and bla_drone/BrainTokens (the eeg_encoder ->
// bla_policy boundary), kept apart from conversions.h so that nodes which only read EEG do
// not pull in the encoder.
#pragma once

#include <ros/time.h>

#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "bla_drone/BrainTokens.h"
#include "bla_drone/common/error.h"
#include "bla_drone/encoder/eeg_inception.h"

namespace bla::conversions {

// A BrainTokens message that cannot be used (sizes that disagree, a class out of range).
// what() names the field and the sizes.
class BrainTokensError : public bla::Error {
 public:
  using bla::Error::Error;
};

// Where a window came from: what the message carries besides the encoder's numbers.
struct WindowInfo {
  ros::Time stamp;  // acquisition stamp of the window's last sample
  std::string frame_id;
  std::uint64_t window_end_sample = 0;
  int true_class = -1;              // -1 unknown
  std::string window_kind = "cue";  // "cue" or "sliding"
  double encode_ms = 0;
};

// More class probabilities than any head has (the BCI IV 2a heads have 4).
constexpr std::size_t kMaxClassProbabilities = 64;

// Whether a BrainTokens message is sound, before any stage reads it: n_tokens x dim equal to
// embeddings.size() and not 0, every embedding finite, at most kMaxClassProbabilities class
// probabilities, each a finite number in [0, 1], predicted_class and true_class -1 or one
// of those classes. Throws BrainTokensError naming the field. Whether the shape is the one a
// policy reads, and the probabilities' sum, are the reader's to judge.
void check_brain_tokens(const bla_drone::BrainTokens& msg);

// tokens (n_tokens, dim) row-major -> embeddings; probabilities and the argmax copied.
// Reuses the message's buffers.
void to_msg(const encoder::EncodeResult& result, const WindowInfo& info, bla_drone::BrainTokens& msg);
bla_drone::BrainTokens to_msg(const encoder::EncodeResult& result, const WindowInfo& info);

// The embeddings as the policy reads them: (n_tokens, dim) row-major. Throws
// BrainTokensError when n_tokens * dim != embeddings.size(), or when the message's shape is
// not `expected_tokens` x `expected_dim` (either check skipped when < 0), naming the sizes.
std::vector<float> brain_tokens_from_msg(const bla_drone::BrainTokens& msg, int expected_tokens = -1,
                                         int expected_dim = -1);

// Back to an EncodeResult (tokens, probabilities, predicted class; logits left empty), with
// the shape checks above and class_probabilities of the head's size.
encoder::EncodeResult encode_result_from_msg(const bla_drone::BrainTokens& msg);

}  // namespace bla::conversions
