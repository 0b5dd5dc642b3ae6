#include "bla_drone/ros/diagnostics.h"

#include <diagnostic_msgs/DiagnosticStatus.h>
#include <ros/this_node.h>
#include <ros/time.h>

#include <string>
#include <utility>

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

void add_health_status(diagnostic_updater::Updater& updater, const std::string& task,
                       bla::common::HealthCounters& health,
                       std::function<void(diagnostic_updater::DiagnosticStatusWrapper&)> extra) {
  const std::string node = ros::this_node::getName();
  updater.setHardwareID(node.empty() || node[0] != '/' ? node : node.substr(1));
  updater.add(task, [&health, extra = std::move(extra)](diagnostic_updater::DiagnosticStatusWrapper& status) {
    to_status(health.report(ros::WallTime::now().toSec()), status);
    if (extra) extra(status);
  });
}

}  // namespace bla::conversions
