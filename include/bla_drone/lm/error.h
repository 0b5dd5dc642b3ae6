// The error of the LM runtime: every lm reader (config.json, tokenizer.json, GGUF), loader
// and kernel check throws it. `what()` always names the file, and where it applies the
// tensor, field or byte offset at fault. Weight files themselves are read by bla::io, whose
// IoError names the file just the same.
#pragma once

#include "bla_drone/common/error.h"

namespace bla::lm {

class LmError : public bla::Error {
 public:
  using bla::Error::Error;
};

}  // namespace bla::lm
