// The account of a soak run, without ROS: a whole session through the live pipeline, as the
// pipeline_monitor node sees it on the topics. scripts/soak prints it; the unit tests feed it
// by hand. Times are seconds on one clock (the monitor's ROS clock, which the replay's
// acquisition stamps share), latencies milliseconds.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "bla_drone/actions/actions.h"
#include "bla_drone/common/stats.h"
#include "bla_drone/eval/live_score.h"

namespace bla::eval {

struct MemoryUse {
  double start_kib = 0, end_kib = 0, max_kib = 0;  // resident set size
  int readings = 0;
  double growth() const { return start_kib > 0 ? (end_kib - start_kib) / start_kib : 0.0; }  // 0.03 = 3 %
};

struct SoakReport {
  double speed = 1;              // the replay speed the drift is judged against
  std::int64_t trials = 0;       // trial starts (event 768) the replay published
  std::int64_t trials_rejected = 0;  // of those, marked rejected (event 1023): not decoded
  std::int64_t cue_windows = 0;  // brain tokens of cue windows, and of sliding ones
  std::int64_t sliding_windows = 0;
  std::int64_t decisions = 0;          // actions that descend from a window
  std::int64_t watchdog_hovers = 0;    // actions the policy sent without input
  std::int64_t cue_windows_decided = 0;
  std::int64_t trials_without_decision = 0;  // trials not rejected with no decided cue window
  std::int64_t chunks = 0, chunk_gaps = 0, samples_missing = 0;  // gaps in eeg/raw's sample index
  double session_seconds = 0;         // EEG time the replay covered (sample clock)
  double wall_seconds = 0;            // wall time it took
  double drift_end_ms = 0;            // wall - sample clock / speed at the last chunk, from the first
  double drift_max_ms = 0;            // largest |drift| over the run
  // window_to_*: from the acquisition stamp of the window's last sample to the arrival at the
  // monitor; tokens_to_action: between the two arrivals (below 0 where the action overtook
  // its tokens on the other topic); encode, policy: the nodes' own times.
  common::Summary window_to_tokens_ms, encode_ms, tokens_to_action_ms, policy_ms, window_to_action_ms;
  std::map<std::string, MemoryUse> memory;  // per node
  // The decisions on cue windows of known class (bla::eval::LiveScore): how many, and the share
  // whose action is the mapping's for the true class (exact) and for the decoded one (fidelity).
  std::int64_t scored_windows = 0;
  double exact = 0, fidelity = 0;
  // /diagnostics: each node's counters, the last totals it reported ("chunks dropped": 0).
  std::map<std::string, std::map<std::string, double>> counters;
};

class SoakAccount {
 public:
  // `speed`: the replay speed (10 = ten seconds of EEG per wall second).
  explicit SoakAccount(double speed);

  // eeg/raw: samples [first_sample, first_sample + n_samples) at `sample_rate`, received at
  // `now_s`. A chunk whose first sample is not the previous chunk's end is a gap.
  void on_chunk(std::uint64_t first_sample, std::uint32_t n_samples, double sample_rate, double now_s);
  void on_trial_start(std::uint64_t sample);     // eeg/events, code 768
  void on_trial_rejected(std::uint64_t sample);  // code 1023: the trial started last at or before it
  // bla/brain_tokens of the window ending at `end_sample`: acquisition stamp of its last
  // sample, arrival time, the encoder's own time.
  // `true_class` / `decoded_class` (-1: unknown) feed the live score.
  void on_window(std::uint64_t end_sample, bool cue, double stamp_s, double now_s, double encode_ms,
                 int true_class = -1, int decoded_class = -1);
  // bla/action; `end_sample` 0 is the policy's watchdog hover (no window behind it).
  // `mapping` (the one the decision used) and `action` (nullopt: none or unknown) feed the live
  // score; without a mapping the decision is counted but not scored.
  void on_decision(std::uint64_t end_sample, double stamp_s, double now_s, double policy_ms,
                   const std::optional<actions::Mapping>& mapping = std::nullopt,
                   const std::optional<actions::Action>& action = std::nullopt);
  void on_memory(const std::string& node, double rss_kib);  // first reading = start, last = end
  void on_counters(const std::string& node, const std::map<std::string, double>& totals);

  SoakReport report() const;

 private:
  double speed_;
  SoakReport counts_;
  bool have_chunk_ = false;
  std::uint64_t next_sample_ = 0, first_sample_ = 0;
  double sample_rate_ = 0, first_wall_ = 0;
  std::vector<std::uint64_t> trial_starts_, rejected_marks_;
  std::set<std::uint64_t> cue_ends_;
  std::map<std::uint64_t, double> token_arrival_, action_arrival_;  // window end -> arrival time
  std::vector<double> window_to_tokens_, encode_, policy_, window_to_action_;
  LiveScore score_;
};

// The report as JSON (2-space indented), and as the lines scripts/soak prints.
std::string to_json(const SoakReport& r);
std::string to_text(const SoakReport& r);

}  // namespace bla::eval
