#include "bla_drone/ros/diagnostics.h"

#include <diagnostic_msgs/DiagnosticStatus.h>

#include <string>

namespace bla::conversions {

void to_status(const bla::common::HealthReport& report, diagnostic_updater::DiagnosticStatusWrapper& status) {
  using diagnostic_msgs::DiagnosticStatus;
  const unsigned char level = report.level == bla::common::HealthLevel::Ok     ? DiagnosticStatus::OK
                              : report.level == bla::common::HealthLevel::Warn ? DiagnosticStatus::WARN
                                                                               : DiagnosticStatus::ERROR;
  status.summary(level, report.summary);
  for (const bla::common::CounterReading& c : report.counters) {
    status.add(c.name, c.total);
    status.add(c.name + " per second", c.per_second);
  }
}

}  // namespace bla::conversions
