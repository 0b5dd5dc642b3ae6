#include "bla_drone/eval/live_score.h"

#include <cstdio>

namespace bla::eval {

namespace acts = bla::actions;

namespace {

constexpr std::size_t kKeep = 512;  // a decision arrives within a few windows of its own

template <typename Map>
void keep_latest(Map& m) {
  while (m.size() > kKeep) m.erase(m.begin());
}

}  // namespace

void LiveScore::on_window(std::uint64_t window_end_sample, bool cue, int true_class, int decoded_class) {
  if (!cue || true_class < 0 || true_class >= acts::kNumClasses) {
    early_.erase(window_end_sample);  // its decision, if it came first, is not scored
    return;
  }
  const Window window{true_class, decoded_class};
  if (const auto it = early_.find(window_end_sample); it != early_.end()) {
    score(window, it->second);
    early_.erase(it);
    return;
  }
  windows_[window_end_sample] = window;
  keep_latest(windows_);
}

void LiveScore::on_decision(std::uint64_t window_end_sample, const acts::Mapping& mapping,
                            const std::optional<acts::Action>& action) {
  const auto it = windows_.find(window_end_sample);
  if (it == windows_.end()) {
    early_[window_end_sample] = {mapping, action};
    keep_latest(early_);
    return;
  }
  score(it->second, {mapping, action});
  windows_.erase(it);  // one decision per window
}

void LiveScore::score(const Window& window, const Decision& decision) {
  ++scored_;
  const auto& [mapping, action] = decision;
  if (action && *action == mapping[static_cast<std::size_t>(window.true_class)]) ++exact_;
  const int decoded = window.decoded_class;
  if (action && decoded >= 0 && decoded < acts::kNumClasses && *action == mapping[static_cast<std::size_t>(decoded)])
    ++faithful_;
}

std::string LiveScore::summary() const {
  if (scored_ == 0) return "live: no decision on a cue window of known class yet";
  char buf[160];
  std::snprintf(buf, sizeof(buf), "live: exact %.0f %% of %d cue windows (chance %.0f %%), fidelity %.0f %%",
                100.0 * exact(), scored_, 100.0 * kChance, 100.0 * fidelity());
  return buf;
}

}  // namespace bla::eval
