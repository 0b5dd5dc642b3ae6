// The llama.cpp peer of `bla bench lm` and of the GGUF tests: llama.cpp runs through the npm
// package node-llama-cpp and scripts/llama_cpp/llama_bench.mjs, installed by
// scripts/install_llama_cpp into $BLA_LLAMA_CPP_DIR or ~/.cache/bla_drone/llama_cpp.
// Bench and test support only: the inference libraries never start a process.
#pragma once

#include <string>
#include <vector>

#include "bla_drone/common/error.h"

namespace bla::tools {

// The harness could not run, or its script exited non-zero.
class LlamaCppError : public bla::Error {
 public:
  using bla::Error::Error;
};

// That folder when node-llama-cpp is installed there and `node` runs; "" otherwise, with the
// reason in *why_not (when given).
std::string find_llama_cpp_dir(std::string* why_not = nullptr);

// Runs `node SCRIPT ARGS...` (arguments shell-quoted) with BLA_LLAMA_CPP_DIR set to `dir`
// and returns its standard output. Throws LlamaCppError with the script's last error line
// when it exits non-zero.
std::string run_llama_cpp_harness(const std::string& script, const std::vector<std::string>& args,
                                  const std::string& dir);

}  // namespace bla::tools
