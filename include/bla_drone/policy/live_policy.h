// The live side of the BLA policy, without ROS: the register of the active class -> action
// mapping (what mapping_server holds) and the decision loop of the policy node (decide on
// fresh brain tokens, hover on stale or missing input). The nodes only convert messages to
// these plain types and back.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>

#include "bla_drone/actions/actions.h"
#include "bla_drone/common/error.h"
#include "bla_drone/policy/policy.h"

namespace bla::policy {

// Raised for a configuration that cannot work (a default instruction that does not parse,
// stale_after <= 0, ...); the message names the parameter or text at fault.
class LiveError : public bla::Error {
 public:
  using bla::Error::Error;
};

// ---------------------------------------------------------------------------- mapping register

// The active mapping and its canonical text; what an instruction changes.
struct MappingState {
  actions::Mapping mapping{};
  std::uint16_t index = 0;  // actions::mapping_index(mapping)
  std::string instruction;  // actions::canonical_instruction(mapping)
};

struct MappingUpdate {
  bool ok = false;
  std::string error;     // the parser's reason when rejected ("tongue is mapped twice"); "" when ok
  MappingState state;    // the active mapping afterwards (the previous one when rejected)
  bool changed = false;  // ok and different from the mapping before
};

class MappingRegister {
 public:
  // Throws LiveError("default instruction \"...\": <reason>") when `default_instruction`
  // is not a valid mapping: a server without a mapping has nothing to fall back to.
  explicit MappingRegister(const std::string& default_instruction);

  // Parses `text` with actions::parse_instruction. A valid text becomes the active mapping;
  // a rejected one leaves it unchanged and the update carries the parser's reason.
  MappingUpdate apply(const std::string& text);

  const MappingState& state() const { return state_; }

 private:
  MappingState state_;
};

MappingState make_mapping_state(const actions::Mapping& mapping);

// ---------------------------------------------------------------------------- policy loop

// What decides on brain tokens: the BLA policy in the node, a scripted one in tests.
class Decider {
 public:
  virtual ~Decider() = default;
  virtual int brain_tokens() const = 0;  // rows expected per input (5)
  virtual int token_dim() const = 0;     // columns (128)
  virtual void set_mapping(const actions::Mapping& mapping) = 0;
  // Length of the class-probability vector decide() reads with the tokens (0: none).
  virtual int class_probabilities() const { return 0; }
  // tokens: (brain_tokens, token_dim) row-major; probabilities: (class_probabilities()) or
  // null when that is 0.
  virtual policy::PolicyDecision decide(const float* tokens, const float* probabilities) = 0;
};

// A Decider over a loaded bla::policy::BlaPolicy.
class BlaDecider : public Decider {
 public:
  explicit BlaDecider(policy::BlaPolicy policy);
  int brain_tokens() const override;
  int token_dim() const override;
  void set_mapping(const actions::Mapping& mapping) override;
  int class_probabilities() const override;
  policy::PolicyDecision decide(const float* tokens, const float* probabilities) override;
  policy::BlaPolicy& policy() { return policy_; }

 private:
  policy::BlaPolicy policy_;
};

struct LiveConfig {
  // An input whose acquisition stamp is older than this (seconds, against `now`) is not
  // decided on: the drone hovers instead of acting on an old brain state.
  double stale_after = 1.0;
  // No input for this long (seconds) -> the watchdog (on_timer) commands hover.
  double hover_after = 2.0;
  // Throws LiveError naming the field when a value is not > 0 or not finite.
  void validate() const;
};

// One input: the encoder's brain tokens of one EEG window.
struct BrainWindow {
  const float* tokens = nullptr;  // (n_tokens, dim) row-major
  std::size_t n_values = 0;       // size of the buffer behind `tokens`
  int n_tokens = 0;
  int dim = 0;
  double stamp = 0;               // acquisition time of the window's last sample (s)
  std::uint64_t window_end_sample = 0;
  const float* probabilities = nullptr;  // the encoder head's class probabilities
  std::size_t n_probabilities = 0;
};

enum class Outcome {
  Decided,       // the policy decided on the input
  HoverStale,    // the input was older than stale_after
  HoverMissing,  // no input for hover_after (the watchdog)
  HoverNoMapping,  // no mapping has been set yet
  Dropped,       // the input was malformed (wrong sizes): nothing is commanded
};
const char* to_string(Outcome o);  // "decided", "stale", "missing", "no_mapping", "dropped"

struct LiveResult {
  Outcome outcome = Outcome::Dropped;
  // The command: the policy's decision, or hover (tokens [1,1,1], the class mapped to hover
  // if any, policy_ms 0) for the hover outcomes. Meaningless for Dropped.
  policy::PolicyDecision decision;
  std::uint64_t window_end_sample = 0;  // of the input (0 for HoverMissing)
  double stamp = 0;                     // of the input (0 for HoverMissing)
  double age = 0;                       // now - stamp of the input (s)
  std::string reason;                   // why it hovered or dropped; "" when decided
  bool commands() const { return outcome != Outcome::Dropped; }
};

class LivePolicy {
 public:
  // Throws LiveError for a null decider or a config that fails validate().
  LivePolicy(std::unique_ptr<Decider> decider, const LiveConfig& config);

  // The mapping the decisions follow from now on.
  void set_mapping(const actions::Mapping& mapping);
  const std::optional<actions::Mapping>& mapping() const { return mapping_; }

  // Decides on one input at time `now` (same clock as input.stamp). Never throws on a bad
  // input: wrong sizes, non-finite values, or missing / malformed class probabilities when
  // the decider reads them (not finite, outside [0, 1], not summing to 1) give Dropped with
  // the reason; a failure of the decider gives
  // Dropped with its message, so the caller keeps running.
  LiveResult on_input(const BrainWindow& input, double now);

  // The watchdog, called periodically: hover when no input arrived for hover_after seconds
  // (counted from `start` until the first input). Nothing while the input is fresh.
  std::optional<LiveResult> on_timer(double now);

  // The time the watchdog counts from before any input (the node's start).
  void start(double now) { last_input_ = now; }

  const LiveConfig& config() const { return config_; }
  Decider& decider() { return *decider_; }
  std::uint64_t decisions() const { return decisions_; }

 private:
  policy::PolicyDecision hover_decision() const;

  std::unique_ptr<Decider> decider_;
  LiveConfig config_;
  std::optional<actions::Mapping> mapping_;
  std::optional<double> last_input_;
  std::uint64_t decisions_ = 0;
};

}  // namespace bla::policy
