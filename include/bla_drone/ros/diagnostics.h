// A node's health (bla::common::HealthCounters) on /diagnostics: one status per node, its
// level, summary and every counter's total and rate as key-value pairs.
#pragma once

#include <diagnostic_updater/diagnostic_updater.h>

#include <functional>
#include <string>

#include "bla_drone/common/health.h"

namespace bla::conversions {

void to_status(const bla::common::HealthReport& report, diagnostic_updater::DiagnosticStatusWrapper& status);

// The one status of a node: sets the updater's hardware id to the node's name and adds
// `task`, which reports `health` (rates per wall-clock second) and then `extra`'s keys.
// `health` must outlive the updater.
void add_health_status(diagnostic_updater::Updater& updater, const std::string& task,
                       bla::common::HealthCounters& health,
                       std::function<void(diagnostic_updater::DiagnosticStatusWrapper&)> extra = {});

}  // namespace bla::conversions
