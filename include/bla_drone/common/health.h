// The health of a stream, as a node reports it on /diagnostics: counters that only grow
// (windows encoded, chunks dropped, decisions, stale inputs), each read as its total, its
// growth since the previous report and that growth per second. Without ROS, so that the
// levels are tested here and every node judges its counters the same way.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace bla::common {

enum class HealthLevel { Ok = 0, Warn = 1, Error = 2 };
const char* to_string(HealthLevel level);  // "ok", "warn", "error"

struct CounterReading {
  std::string name;
  std::int64_t total = 0;
  std::int64_t since_last = 0;  // growth since the previous report
  double per_second = 0;        // since_last over the seconds since the previous report (0 on the first)
};

struct HealthReport {
  HealthLevel level = HealthLevel::Ok;
  std::string summary;  // "ok", or what made the level, e.g. "3 chunks dropped in 1.0 s"
  std::vector<CounterReading> counters;
};

class HealthCounters {
 public:
  // `expected`: a counter that should grow while the stream runs (windows encoded); once it
  // has grown at least once, a report in which it did not grow is Warn ("no windows encoded
  // in 1.0 s"). `fault`: a counter whose growth is a problem (chunks dropped): Warn when it
  // grew since the previous report. Others are only reported. Names are unique.
  enum class Kind { Expected, Fault, Info };
  // Returns the counter's index; throws CommonError for a repeated or empty name.
  std::size_t add(const std::string& name, Kind kind);
  void increment(std::size_t counter, std::int64_t by = 1);
  void set(std::size_t counter, std::int64_t total);  // for totals kept elsewhere (never decreasing)
  std::int64_t total(std::size_t counter) const;

  // The readings and level since the previous call at `now_seconds` (any monotonic clock).
  HealthReport report(double now_seconds);

 private:
  struct Counter {
    std::string name;
    Kind kind;
    std::int64_t total = 0, reported = 0;
    bool ever_grew = false;
  };
  std::vector<Counter> counters_;
  double last_report_ = 0;
  bool reported_once_ = false;
};

}  // namespace bla::common
