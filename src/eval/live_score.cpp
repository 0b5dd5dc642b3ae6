#include "bla_drone/eval/live_score.h"

#include <cstdio>

namespace bla::eval {

namespace acts = bla::actions;

void LiveScore::on_window(std::uint64_t window_end_sample, bool cue, int true_class, int decoded_class) {
  if (!cue || true_class < 0 || true_class >= acts::kNumClasses) return;
  windows_[window_end_sample] = {true_class, decoded_class};
  constexpr std::size_t kKeep = 512;  // a decision arrives within a few windows of its own
  while (windows_.size() > kKeep) windows_.erase(windows_.begin());
}

void LiveScore::on_decision(std::uint64_t window_end_sample, const acts::Mapping& mapping,
                            const std::optional<acts::Action>& action) {
  const auto it = windows_.find(window_end_sample);
  if (it == windows_.end()) return;
  ++scored_;
  if (action && *action == mapping[static_cast<std::size_t>(it->second.true_class)]) ++exact_;
  const int decoded = it->second.decoded_class;
  if (action && decoded >= 0 && decoded < acts::kNumClasses && *action == mapping[static_cast<std::size_t>(decoded)])
    ++faithful_;
  windows_.erase(it);  // one decision per window
}

std::string LiveScore::summary() const {
  if (scored_ == 0) return "live: no decision on a cue window of known class yet";
  char buf[160];
  std::snprintf(buf, sizeof(buf), "live: exact %.0f %% of %d cue windows (chance %.0f %%), fidelity %.0f %%",
                100.0 * exact(), scored_, 100.0 * kChance, 100.0 * fidelity());
  return buf;
}

}  // namespace bla::eval
