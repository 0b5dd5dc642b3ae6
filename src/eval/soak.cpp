#include "bla_drone/eval/soak.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <sstream>

namespace bla::eval {

SoakAccount::SoakAccount(double speed) : speed_(speed > 0 ? speed : 1.0) { counts_.speed = speed_; }

void SoakAccount::on_chunk(std::uint64_t first_sample, std::uint32_t n_samples, double sample_rate, double now_s) {
  ++counts_.chunks;
  if (!have_chunk_) {
    have_chunk_ = true;
    first_sample_ = first_sample;
    first_wall_ = now_s;
    sample_rate_ = sample_rate;
  } else if (first_sample != next_sample_) {
    ++counts_.chunk_gaps;
    if (first_sample > next_sample_) counts_.samples_missing += static_cast<std::int64_t>(first_sample - next_sample_);
  }
  next_sample_ = first_sample + n_samples;
  if (sample_rate_ > 0) {
    // Replay drift: where the wall clock is against where the sample clock says it should be.
    const double eeg_seconds = static_cast<double>(first_sample - std::min(first_sample, first_sample_)) / sample_rate_;
    const double drift_ms = ((now_s - first_wall_) - eeg_seconds / speed_) * 1e3;
    counts_.drift_end_ms = drift_ms;
    counts_.drift_max_ms = std::max(counts_.drift_max_ms, std::fabs(drift_ms));
    counts_.session_seconds = static_cast<double>(next_sample_ - first_sample_) / sample_rate_;
    counts_.wall_seconds = now_s - first_wall_;
  }
}

void SoakAccount::on_trial_start(std::uint64_t sample) {
  ++counts_.trials;
  trial_starts_.push_back(sample);
}

void SoakAccount::on_trial_rejected(std::uint64_t sample) { rejected_marks_.push_back(sample); }

void SoakAccount::on_window(std::uint64_t end_sample, bool cue, double stamp_s, double now_s, double encode_ms,
                            int true_class, int decoded_class) {
  ++(cue ? counts_.cue_windows : counts_.sliding_windows);
  score_.on_window(end_sample, cue, true_class, decoded_class);
  if (cue) cue_ends_.insert(end_sample);
  window_to_tokens_.push_back((now_s - stamp_s) * 1e3);
  encode_.push_back(encode_ms);
  token_arrival_[end_sample] = now_s;
}

void SoakAccount::on_decision(std::uint64_t end_sample, double stamp_s, double now_s, double policy_ms,
                              const std::optional<actions::Mapping>& mapping,
                              const std::optional<actions::Action>& action) {
  if (end_sample == 0) {
    ++counts_.watchdog_hovers;
    return;
  }
  if (mapping) score_.on_decision(end_sample, *mapping, action);
  ++counts_.decisions;
  window_to_action_.push_back((now_s - stamp_s) * 1e3);
  policy_.push_back(policy_ms);
  // Joined with the window's tokens in report(): on two topics, the action can reach the
  // monitor before the tokens it descends from.
  action_arrival_[end_sample] = now_s;
}

void SoakAccount::on_memory(const std::string& node, double rss_kib) {
  if (rss_kib <= 0) return;
  MemoryUse& m = counts_.memory[node];
  if (m.readings++ == 0) m.start_kib = rss_kib;
  m.end_kib = rss_kib;
  m.max_kib = std::max(m.max_kib, rss_kib);
}

void SoakAccount::on_counters(const std::string& node, const std::map<std::string, double>& totals) {
  for (const auto& [name, value] : totals) counts_.counters[node][name] = value;
}

SoakReport SoakAccount::report() const {
  SoakReport r = counts_;
  std::set<std::uint64_t> decided_ends;  // cue windows with a decision
  std::vector<double> tokens_to_action;
  for (const auto& [end, action_time] : action_arrival_) {
    if (cue_ends_.count(end)) decided_ends.insert(end);
    const auto tokens = token_arrival_.find(end);
    if (tokens != token_arrival_.end()) tokens_to_action.push_back((action_time - tokens->second) * 1e3);
  }
  r.cue_windows_decided = static_cast<std::int64_t>(decided_ends.size());
  // A trial is decided when a decided cue window ends after its start and before the next's.
  std::vector<std::uint64_t> starts = trial_starts_;
  std::sort(starts.begin(), starts.end());
  std::set<std::size_t> rejected;
  for (std::uint64_t mark : rejected_marks_) {
    const auto after = std::upper_bound(starts.begin(), starts.end(), mark);
    if (after != starts.begin()) rejected.insert(static_cast<std::size_t>(after - starts.begin()) - 1);
  }
  r.trials_rejected = static_cast<std::int64_t>(rejected.size());
  r.trials_without_decision = 0;
  for (std::size_t i = 0; i < starts.size(); ++i) {
    if (rejected.count(i)) continue;
    const auto first = decided_ends.upper_bound(starts[i]);
    const bool decided = first != decided_ends.end() && (i + 1 == starts.size() || *first <= starts[i + 1]);
    r.trials_without_decision += !decided;
  }
  r.scored_windows = score_.scored();
  r.exact = score_.exact();
  r.fidelity = score_.fidelity();
  r.window_to_tokens_ms = common::summarize(window_to_tokens_);
  r.encode_ms = common::summarize(encode_);
  r.tokens_to_action_ms = common::summarize(tokens_to_action);
  r.policy_ms = common::summarize(policy_);
  r.window_to_action_ms = common::summarize(window_to_action_);
  return r;
}

namespace {

nlohmann::json summary_json(const common::Summary& s) {
  return {{"count", s.count}, {"mean", s.mean}, {"p50", s.p50}, {"p99", s.p99}, {"max", s.max}};
}

std::string summary_text(const char* name, const common::Summary& s) {
  char line[160];
  std::snprintf(line, sizeof line, "  %-18s p50 %7.2f  p99 %7.2f  max %7.2f ms  (%zu)\n", name, s.p50, s.p99, s.max,
                s.count);
  return line;
}

}  // namespace

std::string to_json(const SoakReport& r) {
  nlohmann::json j;
  j["speed"] = r.speed;
  j["trials"] = r.trials;
  j["trials_rejected"] = r.trials_rejected;
  j["cue_windows"] = r.cue_windows;
  j["sliding_windows"] = r.sliding_windows;
  j["decisions"] = r.decisions;
  j["watchdog_hovers"] = r.watchdog_hovers;
  j["cue_windows_decided"] = r.cue_windows_decided;
  j["trials_without_decision"] = r.trials_without_decision;
  j["score"] = {{"scored_windows", r.scored_windows}, {"exact", r.exact}, {"fidelity", r.fidelity},
                {"chance", LiveScore::kChance}};
  j["chunks"] = r.chunks;
  j["chunk_gaps"] = r.chunk_gaps;
  j["samples_missing"] = r.samples_missing;
  j["session_seconds"] = r.session_seconds;
  j["wall_seconds"] = r.wall_seconds;
  j["drift_ms"] = {{"end", r.drift_end_ms}, {"max_abs", r.drift_max_ms}};
  j["latency_ms"] = {{"window_to_tokens", summary_json(r.window_to_tokens_ms)},
                     {"encode", summary_json(r.encode_ms)},
                     {"tokens_to_action", summary_json(r.tokens_to_action_ms)},
                     {"policy", summary_json(r.policy_ms)},
                     {"window_to_action", summary_json(r.window_to_action_ms)}};
  nlohmann::json memory = nlohmann::json::object();
  for (const auto& [node, m] : r.memory)
    memory[node] = {{"start_kib", m.start_kib}, {"end_kib", m.end_kib}, {"max_kib", m.max_kib},
                    {"growth", m.growth()}, {"readings", m.readings}};
  j["rss"] = memory;
  j["counters"] = r.counters;
  return j.dump(2);
}

std::string to_text(const SoakReport& r) {
  std::ostringstream out;
  char line[256];
  std::snprintf(line, sizeof line, "  EEG %.0f s in %.0f s of wall time (speed %.1f), %lld chunks, %lld gaps (%lld samples)\n",
                r.session_seconds, r.wall_seconds, r.speed, static_cast<long long>(r.chunks),
                static_cast<long long>(r.chunk_gaps), static_cast<long long>(r.samples_missing));
  out << line;
  std::snprintf(line, sizeof line,
                "  trials %lld (%lld rejected), cue windows %lld (decided %lld), trials without a decision %lld, sliding "
                "windows %lld\n",
                static_cast<long long>(r.trials), static_cast<long long>(r.trials_rejected),
                static_cast<long long>(r.cue_windows),
                static_cast<long long>(r.cue_windows_decided), static_cast<long long>(r.trials_without_decision),
                static_cast<long long>(r.sliding_windows));
  out << line;
  std::snprintf(line, sizeof line, "  decisions %lld, watchdog hovers %lld\n", static_cast<long long>(r.decisions),
                static_cast<long long>(r.watchdog_hovers));
  out << line;
  if (r.scored_windows > 0) {
    std::snprintf(line, sizeof line, "  exact %.1f %% of %lld cue windows of known class (chance %.0f %%), fidelity %.1f %%\n",
                  100 * r.exact, static_cast<long long>(r.scored_windows), 100 * LiveScore::kChance, 100 * r.fidelity);
    out << line;
  }
  out << summary_text("window->tokens", r.window_to_tokens_ms) << summary_text("encode", r.encode_ms)
      << summary_text("tokens->action", r.tokens_to_action_ms) << summary_text("policy", r.policy_ms)
      << summary_text("window->action", r.window_to_action_ms);
  std::snprintf(line, sizeof line, "  replay drift (wall - sample clock): %.1f ms at the end, %.1f ms at most\n",
                r.drift_end_ms, r.drift_max_ms);
  out << line;
  for (const auto& [node, m] : r.memory) {
    std::snprintf(line, sizeof line, "  rss %-16s %8.1f -> %8.1f MiB (%+.1f %%, max %.1f)\n", node.c_str(),
                  m.start_kib / 1024, m.end_kib / 1024, 100 * m.growth(), m.max_kib / 1024);
    out << line;
  }
  for (const auto& [node, totals] : r.counters)
    for (const auto& [name, value] : totals) {
      std::snprintf(line, sizeof line, "  %-16s %-28s %.0f\n", node.c_str(), name.c_str(), value);
      out << line;
    }
  return out.str();
}

}  // namespace bla::eval
