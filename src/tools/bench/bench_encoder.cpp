// `bla bench encoder`: milliseconds per window of the EEG-Inception runtime (paper and
// compact presets, 1 and 2 threads) and, where LibTorch is built in, of the same network
// with the same weights in LibTorch (eval mode, no grad, at::set_num_threads to the same
// count) as the baseline.
#include <chrono>
#include <functional>
#include <iomanip>
#include <iostream>
#include <map>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "bench/bench.h"
#include "bla_drone/encoder/eeg_inception.h"
#include "support/cli.h"

#ifdef BLA_HAVE_TORCH
#include "bla_drone/train/eeg_inception.h"
#endif

using nlohmann::json;

namespace {

struct TimedCase {
  std::string name;
  std::function<void()> fn;  // encodes one window
  double ms = 0;             // per window
};

#ifdef BLA_HAVE_BENCHMARK
class MsReporter : public benchmark::ConsoleReporter {
 public:
  MsReporter() : benchmark::ConsoleReporter(OO_Tabular) {}
  std::map<std::string, double> ms;
  void ReportRuns(const std::vector<Run>& runs) override {
    for (const Run& run : runs)
      if (run.run_type == Run::RT_Iteration) ms[run.benchmark_name()] = run.GetAdjustedRealTime();
    ConsoleReporter::ReportRuns(runs);
  }
};
#endif

void measure(std::vector<TimedCase>& cases, double min_time) {
#ifdef BLA_HAVE_BENCHMARK
  for (auto& c : cases) {
    auto* fn = &c.fn;
    benchmark::RegisterBenchmark(c.name.c_str(), [fn](benchmark::State& state) {
      for (auto _ : state) (*fn)();
    })->Unit(benchmark::kMillisecond)->UseRealTime();
  }
  MsReporter reporter;
  bla::tools::run_registered_benchmarks(min_time, reporter);
  for (auto& c : cases) {
    // Google Benchmark names a UseRealTime case "<name>/real_time".
    for (const auto& [name, ms] : reporter.ms)
      if (name == c.name || name == c.name + "/real_time") c.ms = ms;
  }
#else
  for (auto& c : cases) {
    c.fn();  // warm-up (workspace allocation)
    long n = 0;
    const auto t0 = std::chrono::steady_clock::now();
    double elapsed = 0;
    do {
      c.fn();
      ++n;
      elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    } while (elapsed < min_time);
    c.ms = elapsed * 1e3 / static_cast<double>(n);
    std::cout << "  " << c.name << ": " << c.ms << " ms\n";
  }
#endif
}


}  // namespace

BLA_BENCH_TARGET(bench_encoder, "encoder", "EEG-Inception runtime: ms per window (paper/compact, 1/2 threads) vs LibTorch") {
  bla::tools::ArgParser args("bench encoder",
                             "Milliseconds per 875 x 22 window of the EEG-Inception runtime (random weights,\n"
                             "seed 2025) for each preset and thread count, with Google Benchmark; where\n"
                             "LibTorch is built in, the same network and weights in LibTorch (eval mode, no\n"
                             "grad, at::set_num_threads = the same count) and the ratio torch / runtime.");
  args.option("presets", "LIST", "presets, e.g. paper,compact", "paper,compact")
      .option("threads", "LIST", "thread counts, e.g. 1,2", "1,2")
      .option("min-time", "S", "minimum time per case", "0.5")
      .flag("no-torch", "skip the LibTorch baseline")
      .option("json", "FILE", "write the results as JSON");
  if (!args.parse(argc, argv)) return 0;
  const double min_time = args.get_double("min-time");
  if (!(min_time > 0)) throw bla::tools::UsageError("--min-time must be > 0");
  const auto presets = bla::tools::split_list(args.get("presets"));
  std::vector<int> thread_counts;
  for (const auto& t : bla::tools::split_list(args.get("threads"))) {
    int v = 0;
    try {
      v = std::stoi(t);
    } catch (const std::exception&) {
      throw bla::tools::UsageError("--threads: not a number '" + t + "'");
    }
    if (v < 1 || v > 256) throw bla::tools::UsageError("--threads: " + t + " is outside 1..256");
    thread_counts.push_back(v);
  }
  if (presets.empty() || thread_counts.empty()) throw bla::tools::UsageError("--presets and --threads must not be empty");
  for (const auto& p : presets)
    if (p != "paper" && p != "compact") throw bla::tools::UsageError("--presets: unknown preset '" + p + "' (paper, compact)");
  bool torch_on = false;
#ifdef BLA_HAVE_TORCH
  torch_on = !args.has("no-torch");
#endif

  struct Row {
    std::string preset;
    int threads;
    double runtime_ms = 0, torch_ms = 0, max_diff = -1;
  };
  std::vector<Row> rows;
  std::vector<TimedCase> cases;
  // Owners of the encoders / modules the cases call (kept alive until measured).
  std::vector<std::unique_ptr<bla::encoder::EegInceptionEncoder>> encoders;
  std::vector<float> window;
  std::mt19937 gen(7);
  std::normal_distribution<float> g(0.f, 20.f);
#ifdef BLA_HAVE_TORCH
  std::vector<bla::train::EegInception> models;
  torch::Tensor twindow;
#endif
  std::map<std::string, std::vector<float>> runtime_tokens;

  for (const auto& preset : presets) {
    const auto cfg = bla::encoder::EegInceptionConfig::preset_config(preset);
    const auto weights = bla::encoder::random_eeg_inception_weights(cfg, 2025);
    if (window.empty()) {
      window.resize(static_cast<std::size_t>(cfg.window_samples()) * cfg.in_channels);
      for (auto& v : window) v = g(gen);
    }
#ifdef BLA_HAVE_TORCH
    if (torch_on) {
      models.emplace_back(cfg);
      bla::train::set_eeg_inception_state(models.back(), weights);
      models.back()->eval();
      twindow = torch::from_blob(window.data(), {1, cfg.window_samples(), cfg.in_channels}, torch::kFloat32).clone();
    }
#endif
    for (int t : thread_counts) {
      encoders.push_back(std::make_unique<bla::encoder::EegInceptionEncoder>(
          bla::encoder::EegInceptionEncoder::from_tensors(cfg, weights, t)));
      auto* enc = encoders.back().get();
      const float* win = window.data();
      rows.push_back({preset, t});
      cases.push_back({"encoder/" + preset + "/threads:" + std::to_string(t), [enc, win] {
                         auto r = enc->encode(win);
                         (void)r;
                       }});
      const auto r = enc->encode(win);
      runtime_tokens[preset] = std::vector<float>(r.tokens.data(), r.tokens.data() + r.tokens.size());
#ifdef BLA_HAVE_TORCH
      if (torch_on) {
        // The module holder shares ownership: safe against the vector growing.
        bla::train::EegInception model = models.back();
        const torch::Tensor x = twindow;
        cases.push_back({"torch/" + preset + "/threads:" + std::to_string(t), [model, x, t]() mutable {
                           at::set_num_threads(t);
                           torch::NoGradGuard no_grad;
                           auto out = model->forward(x);
                           (void)out;
                         }});
        torch::NoGradGuard no_grad;
        const auto out = models.back()->forward(twindow);
        const torch::Tensor ref = out.tokens.reshape({-1}).contiguous();
        double diff = 0;
        for (std::int64_t k = 0; k < ref.numel(); ++k)
          diff = std::max(diff, static_cast<double>(std::abs(ref.data_ptr<float>()[k] - r.tokens.data()[k])));
        rows.back().max_diff = diff;
      }
#endif
    }
  }
  std::cout << "bla bench encoder: EEG-Inception, one 875 x 22 window per call\n\n";
  measure(cases, min_time);
  for (auto& row : rows)
    for (const auto& c : cases) {
      const std::string suffix = "/" + row.preset + "/threads:" + std::to_string(row.threads);
      if (c.name == "encoder" + suffix) row.runtime_ms = c.ms;
      if (c.name == "torch" + suffix) row.torch_ms = c.ms;
    }
  std::cout << "\n  " << std::left << std::setw(10) << "preset" << std::right << std::setw(8) << "threads"
            << std::setw(14) << "runtime ms" << std::setw(12) << "torch ms" << std::setw(14) << "torch/runtime"
            << std::setw(16) << "max |tok diff|\n";
  for (const auto& r : rows) {
    std::cout << "  " << std::left << std::setw(10) << r.preset << std::right << std::setw(8) << r.threads
              << std::fixed << std::setprecision(3) << std::setw(14) << r.runtime_ms;
    if (r.torch_ms > 0)
      std::cout << std::setw(12) << r.torch_ms << std::setw(14) << std::setprecision(2) << r.torch_ms / r.runtime_ms
                << std::setw(15) << std::scientific << std::setprecision(2) << r.max_diff << std::fixed;
    else
      std::cout << std::setw(12) << "-" << std::setw(14) << "-" << std::setw(15) << "-";
    std::cout << "\n";
  }
  if (args.has("json")) {
    json j;
    j["target"] = "encoder";
    j["torch_baseline"] = torch_on;
    j["cases"] = json::array();
    for (const auto& r : rows) {
      json c{{"preset", r.preset}, {"threads", r.threads}, {"runtime_ms_per_window", r.runtime_ms}};
      if (r.torch_ms > 0) {
        c["torch_ms_per_window"] = r.torch_ms;
        c["torch_over_runtime"] = r.torch_ms / r.runtime_ms;
        c["max_abs_token_diff"] = r.max_diff;
      }
      j["cases"].push_back(c);
    }
    bla::tools::write_bench_json(j, args.get("json"));
  }
  return 0;
}
