// Shared pieces of `bla bench TARGET`: each target lives in its own file and registers
// itself with BLA_BENCH_TARGET, uses Google Benchmark through run_registered_benchmarks
// where it measures throughput, and writes its JSON report with write_bench_json.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "bla_drone/common/stats.h"

#ifdef BLA_HAVE_BENCHMARK
#include <benchmark/benchmark.h>
#endif

namespace bla::tools {

// Linear-interpolated percentile (p in 0..100) of v; 0 for an empty vector.
using bla::common::percentile;

// The 1-minute load average (-1 when unknown): figures are only comparable on an otherwise
// idle machine, so every report records it (llama.cpp's and OpenMP's spinning threads suffer
// most when the cores are shared).
double load_average();

// Writes a bench report ("-" = stdout), adding whether Google Benchmark made the figures.
void write_bench_json(nlohmann::json j, const std::string& path);

#ifdef BLA_HAVE_BENCHMARK
// Runs the benchmarks registered so far for at least `min_time` s each, reports them to
// `reporter` (which also prints the usual table) and unregisters them.
void run_registered_benchmarks(double min_time, benchmark::BenchmarkReporter& reporter);
#endif

using BenchFn = int (*)(int argc, char** argv);  // argv[0] = target name
struct BenchTarget {
  std::string name, summary;
  BenchFn run;
};
std::vector<BenchTarget>& bench_registry();
struct BenchTargetRegistrar {
  BenchTargetRegistrar(const char* name, const char* summary, BenchFn fn);
};

}  // namespace bla::tools

#define BLA_BENCH_TARGET(ident, name, summary)                                            \
  static int ident(int argc, char** argv);                                                \
  static ::bla::tools::BenchTargetRegistrar ident##_registrar(name, summary, &ident);     \
  static int ident(int argc, char** argv)
