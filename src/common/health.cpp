#include "bla_drone/common/health.h"

#include <cstdio>

#include "bla_drone/common/error.h"

namespace bla::common {

const char* to_string(HealthLevel level) {
  switch (level) {
    case HealthLevel::Ok: return "ok";
    case HealthLevel::Warn: return "warn";
    case HealthLevel::Error: return "error";
  }
  return "?";
}

std::size_t HealthCounters::add(const std::string& name, Kind kind) {
  if (name.empty()) throw CommonError("health counter: empty name");
  for (const Counter& c : counters_)
    if (c.name == name) throw CommonError("health counter '" + name + "' added twice");
  counters_.push_back({name, kind});
  return counters_.size() - 1;
}

void HealthCounters::increment(std::size_t counter, std::int64_t by) { counters_.at(counter).total += by; }

void HealthCounters::set(std::size_t counter, std::int64_t total) { counters_.at(counter).total = total; }

std::int64_t HealthCounters::total(std::size_t counter) const { return counters_.at(counter).total; }

HealthReport HealthCounters::report(double now_seconds) {
  const double seconds = reported_once_ ? now_seconds - last_report_ : 0.0;
  char period[32];
  std::snprintf(period, sizeof period, "%.1f s", seconds);
  HealthReport r;
  std::string faults, silent;
  for (Counter& c : counters_) {
    CounterReading reading{c.name, c.total, c.total - c.reported, 0.0};
    if (seconds > 0) reading.per_second = static_cast<double>(reading.since_last) / seconds;
    if (c.kind == Kind::Fault && reading.since_last > 0)
      faults += (faults.empty() ? "" : ", ") + std::to_string(reading.since_last) + " " + c.name;
    // The first report has no period to judge; an expected counter that has never grown is a
    // stream that has not started (waiting for its first input), not a stalled one.
    if (c.kind == Kind::Expected && reported_once_ && c.ever_grew && reading.since_last == 0)
      silent += (silent.empty() ? "no " : ", no ") + c.name;
    if (reading.since_last > 0) c.ever_grew = true;
    c.reported = c.total;
    r.counters.push_back(reading);
  }
  if (!faults.empty() || !silent.empty()) {
    r.level = HealthLevel::Warn;
    r.summary = faults;
    if (!silent.empty()) r.summary += (r.summary.empty() ? "" : "; ") + silent;
    r.summary += std::string(" in ") + period;
  } else {
    r.summary = "ok";
  }
  last_report_ = now_seconds;
  reported_once_ = true;
  return r;
}

}  // namespace bla::common
