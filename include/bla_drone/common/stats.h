// Order statistics of measured values (latencies, rates): the benchmarks and the soak run's
// pipeline monitor summarise their samples the same way.
#pragma once

#include <cstddef>
#include <vector>

namespace bla::common {

// Linear-interpolated percentile (p in 0..100) of v; 0 for an empty vector.
double percentile(std::vector<double> v, double p);

struct Summary {
  std::size_t count = 0;
  double mean = 0, p50 = 0, p99 = 0, max = 0;  // 0 when count is 0
};
Summary summarize(const std::vector<double>& v);

}  // namespace bla::common
