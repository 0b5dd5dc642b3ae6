// `bla bench pipeline`: the latency of the live pipeline's computation from the chunk that
// completes an EEG window to the action, per stage (windowing, encoder, projector + LM) and
// end to end, with the core code the nodes run (no ROS transport). The baseline in the same
// run is the same policy without its instruction-prefix cache.
#include <algorithm>
#include <chrono>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "bench/bench.h"
#include "bla_drone/eeg/synthetic.h"
#include "bla_drone/eeg/window_stream.h"
#include "bla_drone/policy/policy.h"
#include "support/cli.h"

using nlohmann::json;

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

struct StageTimes {
  std::vector<double> windowing, encode, policy, total;
};

json summary(const std::vector<double>& v) {
  return {{"p50_ms", bla::tools::percentile(v, 50)}, {"p99_ms", bla::tools::percentile(v, 99)},
          {"mean_ms", v.empty() ? 0.0 : [&] { double s = 0; for (double x : v) s += x; return s / static_cast<double>(v.size()); }()}};
}

// Streams `rec` in chunks of `chunk` samples through the window stream (cue mode), and for
// every window runs the encoder and the policy. The chunk that completes a window starts
// the clock: the figure is what the eeg_encoder and bla_policy nodes add after the sample
// arrived.
StageTimes run(const bla::eeg::Recording& rec, int chunk, int max_windows, bla::encoder::EegInceptionEncoder& encoder,
               bla::policy::BlaPolicy& policy, int* decisions_following) {
  StageTimes t;
  bla::eeg::WindowStream stream;
  std::vector<std::string> labels;
  for (const auto& c : rec.channels) labels.push_back(c.label);
  std::size_t next_event = 0;
  int following = 0;
  for (std::int64_t first = 0; first < rec.n_samples() && static_cast<int>(t.total.size()) < max_windows; first += chunk) {
    const std::int64_t n = std::min<std::int64_t>(chunk, rec.n_samples() - first);
    while (next_event < rec.events.size() && rec.events[next_event].sample < first + n) {
      stream.add_event(rec.events[next_event].sample, rec.events[next_event].code);
      ++next_event;
    }
    const bla::eeg::SampleMatrix part = rec.samples.middleRows(first, n);
    const auto t0 = Clock::now();
    stream.add_chunk(first, part, labels, rec.sample_rate);
    auto windows = stream.take_windows();
    const double windowing = ms_since(t0);
    for (const auto& w : windows) {
      const auto t1 = Clock::now();
      const auto e = encoder.encode(w.window.data());
      const double encode = ms_since(t1);
      const auto d = policy.decide(e.tokens.data(), e.probabilities.data());  // (5, 128), (4)
      const double total = ms_since(t0);
      t.windowing.push_back(windowing);
      t.encode.push_back(encode);
      t.policy.push_back(d.policy_ms);
      t.total.push_back(total);
      if (w.true_class >= 0 && d.matched_class == w.true_class) ++following;
    }
  }
  if (decisions_following) *decisions_following = following;
  return t;
}

}  // namespace

BLA_BENCH_TARGET(bench_pipeline, "pipeline", "live pipeline core: window's last sample -> action, per stage (p50/p99)") {
  bla::tools::ArgParser args(
      "bench pipeline",
      "Latency from the chunk that completes a decoding window to the action, with the code the\n"
      "eeg_encoder and bla_policy nodes run: window stream (cue mode), EEG-Inception encoder,\n"
      "projector + Qwen3 runtime with the cached instruction prefix, for the trials of a\n"
      "synthetic evaluation session. Baseline in the same run: the policy without its prefix\n"
      "cache. Reports p50/p99 per stage and end to end, and the ratio baseline / cached.");
  args.option("model", "DIR", "BLA model folder", bla::policy::bundled_model_dir(1))
      .option("subject", "N", "synthetic subject whose E session is streamed", "1")
      .option("windows", "N", "decisions per configuration", "96")
      .option("chunk", "N", "samples per chunk (eeg_replay's default 10)", "10")
      .option("formats", "LIST", "LM weight formats, e.g. f32,q8", "f32,q8")
      .option("threads", "N", "threads of the encoder and the LM", "1")
      .option("json", "FILE", "write the results as JSON");
  if (!args.parse(argc, argv)) return 0;
  const int threads = static_cast<int>(args.get_int("threads"));
  const int windows = static_cast<int>(args.get_int("windows"));
  const int chunk = static_cast<int>(args.get_int("chunk"));
  const long subject = args.get_int("subject");
  if (threads < 1 || threads > 256) throw bla::tools::UsageError("--threads must be in 1..256");
  if (windows < 1 || chunk < 1) throw bla::tools::UsageError("--windows and --chunk must be positive");
  if (subject < 1 || subject > 9) throw bla::tools::UsageError("--subject must be in 1..9");
  std::vector<bla::lm::WeightFormat> formats;
  for (const auto& item : bla::tools::split_list(args.get("formats"))) {
    try {
      formats.push_back(bla::lm::weight_format_from_string(item));
    } catch (const std::exception& e) {
      throw bla::tools::UsageError(e.what());
    }
  }
  if (formats.empty()) throw bla::tools::UsageError("--formats must not be empty");
  const std::string dir = args.get("model");
  auto encoder = bla::policy::load_encoder(dir, threads);
  const auto rec = bla::eeg::synthesize_session(static_cast<int>(subject), 'E');

  json report = {{"model", dir}, {"subject", subject}, {"threads", threads}, {"chunk", chunk},
                 {"load_average_start", bla::tools::load_average()}, {"results", json::array()}};
  std::cout << "bench pipeline: " << dir << ", synthetic A0" << subject << "E, " << windows
            << " windows per case, " << threads << " thread(s), load average " << bla::tools::load_average()
            << "\n\n  " << std::left << std::setw(8) << "format" << std::setw(10) << "cache" << std::right
            << std::setw(12) << "window p50" << std::setw(12) << "encode p50" << std::setw(12) << "policy p50"
            << std::setw(11) << "total p50" << std::setw(11) << "total p99" << std::setw(9) << "ratio" << "\n";
  for (auto format : formats) {
    double cached_p50 = 0;
    for (bool cache : {true, false}) {
      bla::policy::PolicyOptions po;
      po.format = format;
      po.threads = threads;
      po.prefix_cache = cache;
      auto policy = bla::policy::BlaPolicy::load(dir, po);
      policy.set_mapping({bla::actions::Action::Forward, bla::actions::Action::Ascend, bla::actions::Action::Hover,
                          bla::actions::Action::TurnLeft});
      int following = 0;
      const auto t = run(rec, chunk, windows, encoder, policy, &following);
      const double p50 = bla::tools::percentile(t.total, 50);
      if (cache) cached_p50 = p50;
      std::cout << "  " << std::left << std::setw(8) << bla::lm::to_string(format) << std::setw(10)
                << (cache ? "prefix" : "none") << std::right << std::fixed << std::setprecision(3) << std::setw(12)
                << bla::tools::percentile(t.windowing, 50) << std::setw(12) << bla::tools::percentile(t.encode, 50)
                << std::setw(12) << bla::tools::percentile(t.policy, 50) << std::setw(11) << p50 << std::setw(11)
                << bla::tools::percentile(t.total, 99) << std::setw(8) << std::setprecision(2)
                << (cache ? 1.0 : p50 / cached_p50) << "x\n";
      report["results"].push_back({{"format", bla::lm::to_string(format)},
                                   {"prefix_cache", cache},
                                   {"decisions", t.total.size()},
                                   {"decisions_following_true_class", following},
                                   {"windowing", summary(t.windowing)},
                                   {"encode", summary(t.encode)},
                                   {"policy", summary(t.policy)},
                                   {"end_to_end", summary(t.total)},
                                   {"ratio_to_cached_p50", cache ? 1.0 : p50 / cached_p50}});
    }
  }
  std::cout << "\n(ms; ratio = this row's end-to-end p50 / the cached row's; aim: under 20 ms end to end)\n";
  report["load_average_end"] = bla::tools::load_average();
  if (args.has("json")) bla::tools::write_bench_json(report, args.get("json"));
  return 0;
}
