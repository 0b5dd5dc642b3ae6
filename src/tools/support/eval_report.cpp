#include "eval_report.h"

namespace bla::tools {

nlohmann::json metrics_json(const bla::eval::Metrics& m) {
  return {{"n", m.n},
          {"class_accuracy", m.class_accuracy},
          {"exact_accuracy", m.exact_accuracy},
          {"token_accuracy", m.token_accuracy},
          {"token_floor", m.token_floor},
          {"expected_token_accuracy", m.expected_token_accuracy},
          {"fidelity_decoded", m.fidelity_decoded},
          {"fidelity_true", m.fidelity_true},
          {"class_confusion", m.class_confusion},
          {"action_confusion", m.action_confusion}};
}

nlohmann::json report_json(const bla::eval::MetricsReport& r) {
  return {{"overall", metrics_json(r.overall)},
          {"held_out_mappings", metrics_json(r.held_out_mappings)},
          {"held_out_phrasings", metrics_json(r.held_out_phrasings)},
          {"seen", metrics_json(r.seen)}};
}

}  // namespace bla::tools
