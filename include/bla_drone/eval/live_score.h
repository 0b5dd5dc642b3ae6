// The live accuracy of the policy's decisions, without ROS: the dashboard shows it, the demo
// prints it.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>

#include "bla_drone/actions/actions.h"

namespace bla::eval {

// Live accuracy of the decisions on cue windows whose true class is known (an evaluation
// session with its true labels attached, or a training session): exact = the action is the
// one the active mapping gives the true class; fidelity = the one it gives the encoder's
// decoded class. Windows and decisions are joined on window_end_sample, in either order (on
// two topics a decision can arrive before its window's tokens); decisions on other windows
// (sliding ones, unknown class, the watchdog's) are not counted.
class LiveScore {
 public:
  // A policy answering one of the mapping's four actions at random is exact this often.
  static constexpr double kChance = 0.25;

  void on_window(std::uint64_t window_end_sample, bool cue, int true_class, int decoded_class);
  void on_decision(std::uint64_t window_end_sample, const actions::Mapping& mapping,
                   const std::optional<actions::Action>& action);

  int scored() const { return scored_; }
  double exact() const { return scored_ ? static_cast<double>(exact_) / scored_ : 0.0; }
  double fidelity() const { return scored_ ? static_cast<double>(faithful_) / scored_ : 0.0; }
  // "exact 62 % of 40 cue windows (chance 25 %), fidelity 97 %", or why there is none yet.
  std::string summary() const;

 private:
  struct Window {
    int true_class = -1, decoded_class = -1;
  };
  struct Decision {
    actions::Mapping mapping{};
    std::optional<actions::Action> action;
  };
  void score(const Window& window, const Decision& decision);

  std::map<std::uint64_t, Window> windows_;  // the last few hundred cue windows of known class
  std::map<std::uint64_t, Decision> early_;  // decisions whose window has not arrived (yet)
  int scored_ = 0, exact_ = 0, faithful_ = 0;
};

}  // namespace bla::eval
