// `bla bench lm`: the runtime, LibTorch eager and llama.cpp on the same weights. The
// LibTorch side lives in bench_lm_torch.cpp (built only with LibTorch) so the runtime's
// bench does not depend on it.
#pragma once

#include <map>
#include <string>
#include <vector>

namespace bla::tools {

// The workload every engine runs, on one model folder (config.json + model.safetensors).
struct LmBenchWorkload {
  std::string model_dir;
  std::string format = "f32";                 // "f32", "bf16" or "q8"
  int threads = 2;
  std::vector<int> prefill_lengths = {16, 64, 256};
  int decode_steps = 16;                      // decode ms/token = mean over these steps
  // One BLA decision: instruction tokens, then brain tokens (embeddings), then suffix tokens,
  // then 3 greedy action tokens (2 decode steps after prefill). The instruction_first layout
  // (bla/prompt.h) has no text after the brain tokens: suffix 0 by default.
  int instruction_tokens = 60;
  int brain_tokens = 5;
  int suffix_tokens = 0;
  int action_tokens = 3;
  double min_seconds = 1.0;                   // per figure, repeated until this much time
};

// Figures of one engine; a value < 0 means "not measured" (the engine cannot do it).
struct LmBenchResult {
  std::string engine;                          // "bla", "libtorch", "llama.cpp"
  std::string format;
  std::map<int, double> prefill_tokens_per_s;  // prompt length -> tokens/s
  double decode_ms_per_token = -1;
  double decision_ms_uncached = -1;            // whole prompt computed
  double decision_ms_cached = -1;              // instruction prefix reused from the cache
  std::string note;                            // e.g. why a figure is missing
};

#ifdef BLA_HAVE_TORCH
// LibTorch eager (the bla_train Qwen3 module, at::set_num_threads(threads)). format "q8"
// returns a result with a note and no figures.
LmBenchResult bench_lm_libtorch(const LmBenchWorkload& workload);
#endif

}  // namespace bla::tools
