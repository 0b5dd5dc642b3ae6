// The JSON form of the evaluation metrics (bla/evaluation.h), shared by `bla eval` and
// `bla train-bla` so that both write the same keys.
#pragma once

#include <nlohmann/json.hpp>

#include "bla_drone/eval/evaluation.h"

namespace bla::tools {

nlohmann::json metrics_json(const bla::eval::Metrics& m);
// {"overall", "held_out_mappings", "held_out_phrasings", "seen"} -> metrics_json each.
nlohmann::json report_json(const bla::eval::MetricsReport& r);

}  // namespace bla::tools
