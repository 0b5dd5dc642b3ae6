// Byte-level BPE tokenizer read from a Hugging Face `tokenizer.json` (the Qwen2/Qwen3 kind).
//
// Supported pipeline, matching Hugging Face `tokenizers` for these files:
//   added tokens (split out first, longest match) -> NFC normalizer (or none)
//   -> pre_tokenizer Split(regex, Isolated) ... ByteLevel(use_regex false|true)
//   -> BPE model (merges as ["a","b"] or "a b", ranks by order, ignore_merges)
//   decode: ByteLevel decoder, invalid UTF-8 replaced by U+FFFD as HF does.
// Anything else in the file (another model type, another normalizer, lstrip on an added
// token, ...) is rejected with TokenizerError rather than silently tokenized differently.
// No BOS/EOS is ever added: the post_processor is ignored (Qwen3's adds nothing).
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "bla_drone/common/error.h"

namespace bla::lm {

// Thrown for a malformed or unsupported tokenizer.json (the message names the file and the
// field) and for lookups of ids that do not exist.
class TokenizerError : public bla::Error {
 public:
  using bla::Error::Error;
};

class Tokenizer {
 public:
  static Tokenizer from_file(const std::string& path);
  // `source_name` is only used in error messages (a path, or e.g. "<inline>").
  static Tokenizer from_json_text(std::string_view text, const std::string& source_name);

  // Encodes UTF-8 text. Invalid UTF-8 in the input is replaced by U+FFFD first (so any byte
  // string can be encoded). parse_special = true: every added token in the text becomes its
  // id. parse_special = false: added tokens marked "special" (e.g. <|im_start|>) are treated
  // as plain text, as HF does with encode_special_tokens; non-special added tokens
  // (e.g. <think>) are still recognised, again as HF does.
  std::vector<int32_t> encode(std::string_view utf8, bool parse_special = true) const;

  // Ids that do not exist are skipped (as HF does). skip_special drops added tokens marked
  // "special". Byte sequences that are not valid UTF-8 become U+FFFD.
  std::string decode(const std::vector<int32_t>& ids, bool skip_special = false) const;

  // Added tokens take precedence over model vocab entries with the same content.
  std::optional<int32_t> token_id(std::string_view token) const;
  // The token's string as stored (byte-level form for model tokens). Throws TokenizerError
  // for an id that does not exist.
  std::string token(int32_t id) const;
  // Largest id + 1 over the model vocab and the added tokens.
  std::size_t vocab_size() const;

  struct Impl;

 private:
  explicit Tokenizer(std::shared_ptr<const Impl> impl);
  // Shared and immutable after loading (apart from an internally locked word cache), so
  // copies are cheap and one Tokenizer may be used from several threads.
  std::shared_ptr<const Impl> impl_;
};

}  // namespace bla::lm
