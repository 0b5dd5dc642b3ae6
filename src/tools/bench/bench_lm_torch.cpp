// `bla bench lm`, LibTorch eager engine: the bla_train Qwen3 module (transformers' eager
// forward, written in LibTorch) on the workload's model folder. Built only with LibTorch.
#ifdef BLA_HAVE_TORCH

#include <ATen/Parallel.h>
#include <c10/core/InferenceMode.h>
#include <dlfcn.h>

#include <chrono>
#include <cstdint>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include "bench/bench.h"
#include "bench/bench_lm.h"
#include "bla_drone/io/safetensors.h"
#include "bla_drone/train/qwen3.h"

namespace bla::tools {

namespace {

using Clock = std::chrono::steady_clock;

// Runs `fn` once untimed (warm-up), then until `min_seconds` have passed (at least 3 times);
// returns the median of the per-run values fn reports (seconds, or whatever unit it uses).
double median_of_runs(double min_seconds, const std::function<double()>& fn) {
  fn();
  std::vector<double> values;
  const auto start = Clock::now();
  while (values.size() < 3 ||
         std::chrono::duration<double>(Clock::now() - start).count() < min_seconds) {
    values.push_back(fn());
  }
  return percentile(values, 50.0);
}

// LibTorch's thread count does not reach OpenBLAS (Debian's libtorch does its matrix
// products there, with OpenBLAS's own threads): set it too when OpenBLAS is loaded. Looked up
// at run time so that nothing links OpenBLAS directly. Returns false when it is not there.
bool set_openblas_threads(int threads) {
  using SetThreads = void (*)(int);
  void* sym = dlsym(RTLD_DEFAULT, "openblas_set_num_threads");
  if (sym == nullptr) return false;
  reinterpret_cast<SetThreads>(sym)(threads);
  return true;
}

double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

// [1, n] int64 random token ids below `vocab`.
torch::Tensor random_ids(std::int64_t n, std::int64_t vocab, std::mt19937& rng) {
  std::uniform_int_distribution<std::int64_t> dist(0, vocab - 1);
  std::vector<std::int64_t> ids(n);
  for (auto& id : ids) id = dist(rng);
  return torch::tensor(ids, torch::kInt64).unsqueeze(0);
}

// Greedy choice at the last position of logits [1, T, vocab] -> [1, 1] int64.
torch::Tensor greedy(const torch::Tensor& logits) {
  return logits.select(1, logits.size(1) - 1).argmax(-1, /*keepdim=*/true);
}

}  // namespace

LmBenchResult bench_lm_libtorch(const LmBenchWorkload& w) {
  LmBenchResult result;
  result.engine = "libtorch";
  result.format = w.format;
  if (w.format == "q8") {
    result.note = "LibTorch eager has no 8-bit path here";
    return result;
  }
  torch::Dtype dtype;
  if (w.format == "f32") {
    dtype = torch::kFloat32;
  } else if (w.format == "bf16") {
    dtype = torch::kBFloat16;
  } else {
    throw bla::lm::LmError("bench lm (libtorch): unknown format \"" + w.format + "\" (f32, bf16 or q8)");
  }
  if (w.threads < 1) throw bla::lm::LmError("bench lm (libtorch): threads must be >= 1");
  at::set_num_threads(w.threads);
  const bool openblas = set_openblas_threads(w.threads);
  c10::InferenceMode inference;

  auto model = bla::train::load_qwen3(w.model_dir, dtype);
  const auto& config = model->config();
  std::mt19937 rng(1234);
  using bla::train::Qwen3ForwardOptions;
  using bla::train::Qwen3KvCache;

  // Prefill: a fresh cache, the whole prompt in one pass, logits of the last position only
  // (what generation needs), tokens/s = length / time.
  for (int length : w.prefill_lengths) {
    if (length < 1) continue;
    const auto ids = random_ids(length, config.vocab_size, rng);
    Qwen3KvCache cache(length);
    const double s = median_of_runs(w.min_seconds, [&] {
      cache.clear();
      Qwen3ForwardOptions opt;
      opt.cache = &cache;
      opt.logits_to_keep = 1;
      const auto t0 = Clock::now();
      auto next = greedy(model->forward(model->embed(ids), opt));
      (void)next.item<std::int64_t>();
      return seconds_since(t0);
    });
    result.prefill_tokens_per_s[length] = length / s;
  }

  // Decode: after a prompt of the first prefill length (untimed), decode_steps greedy steps,
  // each one token through the cache and the full-vocabulary head; ms/token = mean per run.
  const std::int64_t decode_prompt = w.prefill_lengths.empty() ? 16 : std::max(1, w.prefill_lengths.front());
  if (w.decode_steps > 0) {
    const auto ids = random_ids(decode_prompt, config.vocab_size, rng);
    Qwen3KvCache cache(decode_prompt + w.decode_steps);
    const double s = median_of_runs(w.min_seconds, [&] {
      cache.clear();
      Qwen3ForwardOptions opt;
      opt.cache = &cache;
      opt.logits_to_keep = 1;
      auto next = greedy(model->forward(model->embed(ids), opt));
      const auto t0 = Clock::now();
      for (int i = 0; i < w.decode_steps; ++i) next = greedy(model->forward(model->embed(next), opt));
      (void)next.item<std::int64_t>();
      return seconds_since(t0) / w.decode_steps;
    });
    result.decode_ms_per_token = 1e3 * s;
  }

  // One BLA decision: instruction tokens, brain tokens (random embeddings), suffix tokens,
  // then action_tokens greedy tokens (the first from the prompt's last logits, the rest by
  // decode steps). Uncached: all of it from an empty cache. Cached: the instruction's
  // keys/values are kept (computed once, untimed) and only brain + suffix + the decode steps run.
  const auto instruction = random_ids(std::max(1, w.instruction_tokens), config.vocab_size, rng);
  const auto suffix = random_ids(std::max(0, w.suffix_tokens), config.vocab_size, rng);
  torch::manual_seed(99);
  // [1, brain_tokens, hidden], the scale of the token embeddings
  const auto brain = (0.02 * torch::randn({1, std::max(0, w.brain_tokens), config.hidden_size})).to(dtype);
  const std::int64_t total = instruction.size(1) + brain.size(1) + suffix.size(1) + w.action_tokens;
  auto decide = [&](Qwen3KvCache& cache, bool with_instruction) {
    std::vector<torch::Tensor> parts;
    if (with_instruction) parts.push_back(model->embed(instruction));
    if (brain.size(1) > 0) parts.push_back(brain);
    if (suffix.size(1) > 0) parts.push_back(model->embed(suffix));
    Qwen3ForwardOptions opt;
    opt.cache = &cache;
    opt.logits_to_keep = 1;
    auto next = greedy(model->forward(torch::cat(parts, 1), opt));
    for (int i = 1; i < w.action_tokens; ++i) next = greedy(model->forward(model->embed(next), opt));
    return next.item<std::int64_t>();
  };
  if (w.action_tokens > 0) {
    Qwen3KvCache cache(total);
    result.decision_ms_uncached = 1e3 * median_of_runs(w.min_seconds, [&] {
      cache.clear();
      const auto t0 = Clock::now();
      decide(cache, true);
      return seconds_since(t0);
    });
    cache.clear();
    Qwen3ForwardOptions opt;
    opt.cache = &cache;
    opt.logits_to_keep = 1;
    model->forward(model->embed(instruction), opt);
    const std::int64_t kept = cache.length();
    result.decision_ms_cached = 1e3 * median_of_runs(w.min_seconds, [&] {
      cache.truncate(kept);
      const auto t0 = Clock::now();
      decide(cache, false);
      return seconds_since(t0);
    });
  }
  result.note = "transformers-style eager forward in LibTorch " + std::string(dtype == torch::kFloat32 ? "fp32" : "bf16") +
                ", " + std::to_string(at::get_num_threads()) + " threads" +
                (openblas ? " (OpenBLAS too)" : "") + "; single-row products by gemv; full-vocabulary head and argmax each step; decode after a " +
                std::to_string(decode_prompt) + "-token prompt";
  return result;
}

}  // namespace bla::tools

#endif  // BLA_HAVE_TORCH
