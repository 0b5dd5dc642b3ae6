// `bla bench TARGET`: benchmarks, kept apart from the tests. Targets register themselves
// with BLA_BENCH_TARGET (bench.h); replay and sim are here, the others in their own files.
#include <algorithm>
#include <fstream>
#include <chrono>
#include <cmath>
#include <iomanip>
#include <iostream>
#include <limits>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "bench.h"
#include "bla_drone/actions/actions.h"
#include "bla_drone/common/clock.h"
#include "bla_drone/common/paths.h"
#include "bla_drone/eeg/replay.h"
#include "bla_drone/sim/quadrotor.h"
#include "support/cli.h"

using nlohmann::json;

namespace {

// ---------------------------------------------------------------------------- helpers

struct Throughput {
  std::string name;
  double samples_per_s = 0;   // rows (one sample of every channel) per second
  int channels = 0;
};

using bla::tools::percentile;
using bla::tools::write_bench_json;
#ifdef BLA_HAVE_BENCHMARK
using bla::tools::run_registered_benchmarks;
#endif

// Gaussian noise in BCI IV 2a's shape (25 channels, 250 Hz): the work per sample of the
// chunker and the scanner does not depend on what the values are, and this needs neither
// a data file nor the synthetic generator's seconds of set-up.
bla::eeg::Recording bench_recording(double seconds) {
  bla::eeg::Recording rec;
  rec.source = "bench noise";
  rec.sample_rate = 250.0;
  for (int c = 0; c < 25; ++c) rec.channels.push_back(bla::eeg::Channel{"ch" + std::to_string(c)});
  const auto n = static_cast<Eigen::Index>(seconds * rec.sample_rate);
  rec.samples.resize(n, 25);  // (n, 25)
  std::mt19937 gen(7);
  std::normal_distribution<float> g(0.f, 15.f);
  for (Eigen::Index i = 0; i < rec.samples.size(); ++i) rec.samples.data()[i] = g(gen);
  for (Eigen::Index s = 1000; s < n; s += 2000) rec.events.push_back({768, s, 1500, ""});
  return rec;
}

// One full pass of the recording; returns the rows replayed. `scan` adds the quality scan.
std::int64_t replay_pass(const bla::eeg::Recording& rec, int chunk, const std::vector<int>& columns,
                         bool scan, std::size_t* sink) {
  bla::eeg::ChunkerOptions o;
  o.chunk_size = chunk;
  o.columns = columns;
  bla::eeg::Chunker chunker(rec, o);
  std::vector<std::string> labels(static_cast<std::size_t>(chunker.n_channels()), "x");
  bla::eeg::QualityScanner scanner(labels, rec.sample_rate);
  std::vector<bla::eeg::QualityWarning> warnings;
  bla::eeg::ChunkView v;
  std::int64_t rows = 0;
  while (chunker.next(v)) {
    if (scan) scanner.scan(v, warnings);
    rows += v.n_samples;
    *sink += v.n_events + static_cast<std::size_t>(v.data[0] > 0.f);
  }
  *sink += warnings.size();
  return rows;
}

struct ThroughputCase {
  std::string name;
  bool scan;
  std::vector<int> columns;  // empty = all 25
};

std::vector<ThroughputCase> throughput_cases() {
  std::vector<int> eeg22(22);
  for (int c = 0; c < 22; ++c) eeg22[c] = c;
  return {{"chunker/25ch", false, {}},
          {"chunker+scan/25ch", true, {}},
          {"chunker+scan/22ch-subset", true, eeg22}};
}

#ifdef BLA_HAVE_BENCHMARK
// Prints Google Benchmark's usual table and keeps each case's samples/s for our summary.
class CaptureReporter : public benchmark::ConsoleReporter {
 public:
  // No colour codes: the table goes to logs and CI as often as to a terminal.
  CaptureReporter() : benchmark::ConsoleReporter(OO_Tabular) {}
  std::vector<Throughput> results;
  void ReportRuns(const std::vector<Run>& runs) override {
    for (const Run& run : runs) {
      const auto it = run.counters.find("samples/s");
      if (it == run.counters.end() || run.run_type != Run::RT_Iteration) continue;
      results.push_back({run.benchmark_name(), static_cast<double>(it->second.value), 0});
    }
    ConsoleReporter::ReportRuns(runs);
  }
};
#endif

std::vector<Throughput> measure_throughput(const bla::eeg::Recording& rec, int chunk, double min_time) {
  const auto cases = throughput_cases();
  std::vector<Throughput> out;
#ifdef BLA_HAVE_BENCHMARK
  for (const auto& c : cases) {
    benchmark::RegisterBenchmark(c.name.c_str(), [&rec, chunk, c](benchmark::State& state) {
      std::size_t sink = 0;
      std::int64_t rows = 0;
      for (auto _ : state) {
        rows += replay_pass(rec, chunk, c.columns, c.scan, &sink);
        benchmark::DoNotOptimize(sink);
      }
      state.counters["samples/s"] = benchmark::Counter(static_cast<double>(rows), benchmark::Counter::kIsRate);
    })->Unit(benchmark::kMillisecond);
  }
  CaptureReporter reporter;
  run_registered_benchmarks(min_time, reporter);
  out = reporter.results;
#else
  // Without Google Benchmark: repeat passes for at least min_time and time them.
  for (const auto& c : cases) {
    std::size_t sink = 0;
    std::int64_t rows = 0;
    const auto t0 = std::chrono::steady_clock::now();
    double elapsed = 0;
    do {
      rows += replay_pass(rec, chunk, c.columns, c.scan, &sink);
      elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    } while (elapsed < min_time);
    out.push_back({c.name, rows / elapsed, 0});
    if (sink == 42) std::cout << "";  // keeps the loop observable
  }
#endif
  for (std::size_t i = 0; i < out.size() && i < cases.size(); ++i)
    out[i].channels = cases[i].columns.empty() ? rec.n_channels() : static_cast<int>(cases[i].columns.size());
  return out;
}

struct PacingResult {
  std::size_t chunks = 0;
  double p50_us = 0, p99_us = 0, max_us = 0, mean_us = 0;
};

// The node's loop without ROS: chunk, scan, wait for the chunk's absolute deadline against
// the real steady clock, and record how late each wake-up was.
PacingResult measure_pacing(const bla::eeg::Recording& rec, double seconds, int chunk, double speed) {
  bla::eeg::ReplayConfig config;
  config.chunk_size = chunk;
  config.loop = true;
  config.speed = speed;
  bla::eeg::Replay replay(rec, config);
  bla::common::SteadyClock clock;
  bla::common::Pacer pacer(clock, rec.sample_rate, speed);
  std::vector<double> late_us;
  bla::eeg::ReplayStep step;
  pacer.start();
  const std::int64_t end = pacer.due_ns(static_cast<std::int64_t>(seconds * rec.sample_rate));
  while (replay.next(step)) {
    const std::int64_t due_sample = step.chunk.stream_sample + step.chunk.n_samples;
    if (pacer.due_ns(due_sample) > end) break;
    late_us.push_back(static_cast<double>(pacer.wait_for(due_sample)) / 1000.0);
  }
  PacingResult r;
  r.chunks = late_us.size();
  r.p50_us = percentile(late_us, 50);
  r.p99_us = percentile(late_us, 99);
  r.max_us = late_us.empty() ? 0 : *std::max_element(late_us.begin(), late_us.end());
  double sum = 0;
  for (double v : late_us) sum += v;
  r.mean_us = late_us.empty() ? 0 : sum / static_cast<double>(late_us.size());
  return r;
}

std::string human_rate(double v) {
  std::ostringstream out;
  out << std::fixed << std::setprecision(1);
  if (v >= 1e9)
    out << v / 1e9 << " G";
  else if (v >= 1e6)
    out << v / 1e6 << " M";
  else if (v >= 1e3)
    out << v / 1e3 << " k";
  else
    out << v << " ";
  return out.str();
}

// ---------------------------------------------------------------------------- targets

BLA_BENCH_TARGET(bench_replay, "replay", "EEG replay core: chunker + quality-scan throughput, pacing error") {
  bla::tools::ArgParser args("bench replay",
                             "Throughput of the replay core at full speed (chunker alone, chunker +\n"
                             "NaN/flat-line scan; samples/s, one sample = every channel) with Google\n"
                             "Benchmark, then pacing: the replay loop against the real steady clock,\n"
                             "and how late each chunk's wake-up is after its absolute deadline.");
  args.option("seconds", "S", "length of the pacing run", "5")
      .option("chunk", "N", "samples per chunk", "10")
      .option("speed", "X", "pacing speed factor (> 0)", "1")
      .option("data-seconds", "S", "length of the noise recording the throughput runs replay", "600")
      .option("min-time", "S", "minimum time per throughput case", "0.5")
      .option("json", "FILE", "write the results as JSON");
  if (!args.parse(argc, argv)) return 0;
  const double seconds = args.get_double("seconds");
  const long chunk = args.get_int("chunk");
  const double speed = args.get_double("speed");
  const double data_seconds = args.get_double("data-seconds");
  const double min_time = args.get_double("min-time");
  if (!(seconds > 0)) throw bla::tools::UsageError("--seconds must be > 0");
  if (chunk < 1 || chunk > 100000) throw bla::tools::UsageError("--chunk must be in 1..100000");
  if (!(speed > 0) || !std::isfinite(speed)) throw bla::tools::UsageError("--speed must be > 0");
  if (!(data_seconds >= 1)) throw bla::tools::UsageError("--data-seconds must be >= 1");
  if (!(min_time > 0)) throw bla::tools::UsageError("--min-time must be > 0");

  const bla::eeg::Recording rec = bench_recording(data_seconds);
  std::cout << "bla bench replay: " << rec.n_channels() << " channels x " << rec.n_samples()
            << " samples (" << data_seconds << " s at 250 Hz), chunk " << chunk << "\n\n";
  const auto throughput = measure_throughput(rec, static_cast<int>(chunk), min_time);
  std::cout << "\npacing " << seconds << " s at speed " << speed << " (chunk " << chunk << ") ..."
            << std::endl;
  const PacingResult pacing = measure_pacing(rec, seconds, static_cast<int>(chunk), speed);

  std::cout << "\n  " << std::left << std::setw(28) << "case" << std::right << std::setw(16)
            << "samples/s" << std::setw(18) << "x real time" << std::setw(20) << "channel-samples/s\n";
  for (const auto& t : throughput)
    std::cout << "  " << std::left << std::setw(28) << t.name << std::right << std::setw(16)
              << human_rate(t.samples_per_s) << std::setw(18) << std::fixed << std::setprecision(0)
              << t.samples_per_s / rec.sample_rate << std::setw(19) << human_rate(t.samples_per_s * t.channels)
              << "\n";
  std::cout << std::fixed << std::setprecision(1) << "\n  pacing: " << pacing.chunks
            << " chunks, wake-up after deadline p50 " << pacing.p50_us << " us, p99 " << pacing.p99_us
            << " us, max " << pacing.max_us << " us, mean " << pacing.mean_us << " us\n";

  if (args.has("json")) {
    json j;
    j["target"] = "replay";
    j["recording"] = {{"channels", rec.n_channels()}, {"samples", rec.n_samples()},
                      {"sample_rate", rec.sample_rate}};
    j["chunk"] = chunk;
    j["throughput"] = json::array();
    for (const auto& t : throughput)
      j["throughput"].push_back({{"case", t.name}, {"samples_per_s", t.samples_per_s},
                                 {"channels", t.channels},
                                 {"realtime_factor", t.samples_per_s / rec.sample_rate}});
    j["pacing"] = {{"seconds", seconds}, {"speed", speed}, {"chunks", pacing.chunks},
                   {"late_us", {{"p50", pacing.p50_us}, {"p99", pacing.p99_us},
                                {"max", pacing.max_us}, {"mean", pacing.mean_us}}}};
    write_bench_json(j, args.get("json"));
  }
  return 0;
}

// ---------------------------------------------------------------------------- sim

struct SimCase {
  std::string name;
  double rate;   // Hz
  bool forward;  // fly forward (command re-sent every 0.1 s) instead of holding a hover
};

struct SimResult {
  std::string name;
  double rate = 0;
  double realtime_factor = 0;  // simulated seconds per wall second
  double steps_per_s = 0;
};

// One iteration: reset to a hover at 2 m and fly `seconds` of simulated time.
double sim_pass(bla::sim::QuadrotorSim& s, bool forward, double seconds) {
  s.reset(Eigen::Vector3d(0, 0, 2), 0);
  const auto n = static_cast<long>(std::llround(seconds * s.world().physics_rate));
  const long every = std::max(1L, static_cast<long>(std::llround(0.1 * s.world().physics_rate)));
  const auto tokens = bla::actions::action_tokens(forward ? bla::actions::Action::Forward : bla::actions::Action::Hover);
  for (long i = 0; i < n; ++i) {
    if (i % every == 0) s.set_action(tokens);
    s.step();
  }
  return s.state().position.x();
}

#ifdef BLA_HAVE_BENCHMARK
class SimCaptureReporter : public benchmark::ConsoleReporter {
 public:
  SimCaptureReporter() : benchmark::ConsoleReporter(OO_Tabular) {}
  std::vector<std::pair<std::string, double>> rtf;
  void ReportRuns(const std::vector<Run>& runs) override {
    for (const Run& run : runs) {
      const auto it = run.counters.find("x_realtime");
      if (it == run.counters.end() || run.run_type != Run::RT_Iteration) continue;
      rtf.emplace_back(run.benchmark_name(), static_cast<double>(it->second.value));
    }
    ConsoleReporter::ReportRuns(runs);
  }
};
#endif

BLA_BENCH_TARGET(bench_sim, "sim", "Bullet quadrotor: real-time factor at 240 Hz and 1 kHz, hover and forward") {
  bla::tools::ArgParser args("bench sim",
                             "Real-time factor of the headless Bullet quadrotor (simulated seconds per wall\n"
                             "second, one thread), hovering and flying forward, at 240 Hz and 1 kHz physics,\n"
                             "with Google Benchmark. One iteration = reset + `--flight` s of simulated time.");
  args.option("urdf", "FILE", "quadrotor model", bla::common::default_urdf_path())
      .option("flight", "S", "simulated seconds per iteration", "1")
      .option("min-time", "S", "minimum time per case", "0.5")
      .option("json", "FILE", "write the results as JSON");
  if (!args.parse(argc, argv)) return 0;
  const double flight = args.get_double("flight"), min_time = args.get_double("min-time");
  if (!(flight > 0 && flight <= 600)) throw bla::tools::UsageError("--flight must be in (0, 600]");
  if (!(min_time > 0)) throw bla::tools::UsageError("--min-time must be > 0");
  const bla::sim::QuadrotorModel model = bla::sim::load_quadrotor_urdf(args.get("urdf"));
  const std::vector<SimCase> cases = {{"sim/hover/240Hz", 240, false}, {"sim/forward/240Hz", 240, true},
                                      {"sim/hover/1kHz", 1000, false}, {"sim/forward/1kHz", 1000, true}};
  std::cout << "bla bench sim: " << model.source << ", " << flight << " s of flight per iteration\n\n";
  std::vector<SimResult> results;
#ifdef BLA_HAVE_BENCHMARK
  for (const SimCase& c : cases) {
    benchmark::RegisterBenchmark(c.name.c_str(), [&model, c, flight](benchmark::State& state) {
      bla::sim::WorldConfig w;
      w.physics_rate = c.rate;
      bla::sim::QuadrotorSim s(model, w);
      double sink = 0, simulated = 0;
      for (auto _ : state) {
        sink += sim_pass(s, c.forward, flight);
        simulated += flight;
        benchmark::DoNotOptimize(sink);
      }
      state.counters["x_realtime"] = benchmark::Counter(simulated, benchmark::Counter::kIsRate);
    })->Unit(benchmark::kMillisecond);
  }
  SimCaptureReporter reporter;
  run_registered_benchmarks(min_time, reporter);
  for (std::size_t i = 0; i < reporter.rtf.size() && i < cases.size(); ++i)
    results.push_back({cases[i].name, cases[i].rate, reporter.rtf[i].second, reporter.rtf[i].second * cases[i].rate});
#else
  for (const SimCase& c : cases) {
    bla::sim::WorldConfig w;
    w.physics_rate = c.rate;
    bla::sim::QuadrotorSim s(model, w);
    double sink = 0, simulated = 0, elapsed = 0;
    const auto t0 = std::chrono::steady_clock::now();
    do {
      sink += sim_pass(s, c.forward, flight);
      simulated += flight;
      elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    } while (elapsed < min_time);
    if (sink == 42) std::cout << "";
    results.push_back({c.name, c.rate, simulated / elapsed, simulated / elapsed * c.rate});
  }
#endif
  std::cout << "\n  " << std::left << std::setw(22) << "case" << std::right << std::setw(16) << "x real time"
            << std::setw(18) << "physics steps/s\n";
  for (const auto& r : results)
    std::cout << "  " << std::left << std::setw(22) << r.name << std::right << std::setw(16) << std::fixed
              << std::setprecision(0) << r.realtime_factor << std::setw(17) << human_rate(r.steps_per_s) << "\n";
  if (args.has("json")) {
    json j;
    j["target"] = "sim";
    j["urdf"] = model.source;
    j["flight_s"] = flight;
    j["cases"] = json::array();
    for (const auto& r : results)
      j["cases"].push_back({{"case", r.name}, {"physics_rate_hz", r.rate}, {"realtime_factor", r.realtime_factor},
                            {"steps_per_s", r.steps_per_s}});
    write_bench_json(j, args.get("json"));
  }
  return 0;
}

std::string target_list() {
  std::string out;
  for (const auto& t : bla::tools::bench_registry()) out += (out.empty() ? "" : ", ") + t.name;
  return out;
}

}  // namespace

namespace bla::tools {

double load_average() {
  std::ifstream in("/proc/loadavg");
  double v = -1;
  in >> v;
  return v;
}

void write_bench_json(json j, const std::string& path) {
#ifdef BLA_HAVE_BENCHMARK
  j["google_benchmark"] = true;
#else
  j["google_benchmark"] = false;
#endif
  write_json_file(j, path);
}

#ifdef BLA_HAVE_BENCHMARK
void run_registered_benchmarks(double min_time, benchmark::BenchmarkReporter& reporter) {
  std::string min_time_flag = "--benchmark_min_time=" + std::to_string(min_time);
  char arg0[] = "bla-bench";
  char* bench_argv[] = {arg0, min_time_flag.data(), nullptr};
  int bench_argc = 2;
  benchmark::Initialize(&bench_argc, bench_argv);
  benchmark::RunSpecifiedBenchmarks(&reporter);
  benchmark::ClearRegisteredBenchmarks();
}
#endif

std::vector<BenchTarget>& bench_registry() {
  static std::vector<BenchTarget> registry;
  return registry;
}

BenchTargetRegistrar::BenchTargetRegistrar(const char* name, const char* summary, BenchFn fn) {
  bench_registry().push_back({name, summary, fn});
}

}  // namespace bla::tools

BLA_COMMAND(run_bench, "bench", "benchmarks: bla bench TARGET (replay, sim, lm, encoder, ...)") {
  // argv[0] = "bench", argv[1] = TARGET, then the target's options.
  if (argc < 2 || std::string(argv[1]) == "--help" || std::string(argv[1]) == "-h") {
    std::ostream& out = argc < 2 ? std::cerr : std::cout;
    out << "usage: bla bench TARGET [options]   (bla bench TARGET --help for details)\n\n"
           "Benchmarks, apart from the tests (Google Benchmark where it measures throughput).\n\n"
           "targets:\n";
    auto targets = bla::tools::bench_registry();
    std::sort(targets.begin(), targets.end(), [](const auto& a, const auto& b) { return a.name < b.name; });
    for (const auto& t : targets) out << "  " << std::left << std::setw(12) << t.name << t.summary << "\n";
    return argc < 2 ? 2 : 0;
  }
  const std::string name = argv[1];
  for (const auto& t : bla::tools::bench_registry())
    if (name == t.name) return t.run(argc - 1, argv + 1);
  throw bla::tools::UsageError("unknown target '" + name + "' (targets: " + target_list() + ")");
}
