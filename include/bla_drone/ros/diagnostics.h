// A node's health (bla::common::HealthCounters) on /diagnostics: one status per node, its
// level, summary and every counter's total and rate as key-value pairs.
#pragma once

#include <diagnostic_updater/diagnostic_updater.h>

#include "bla_drone/common/health.h"

namespace bla::conversions {

void to_status(const bla::common::HealthReport& report, diagnostic_updater::DiagnosticStatusWrapper& status);

}  // namespace bla::conversions
