#include "bla_drone/policy/live_policy.h"

#include <cmath>
#include <cstdio>
#include <utility>

#include "bla_drone/actions/instruction.h"

namespace bla::policy {

namespace acts = bla::actions;

namespace {

// "0.35 s": ages and timeouts in messages.
std::string seconds(double s) {
  char buf[48];
  std::snprintf(buf, sizeof buf, "%.3g s", s);
  return buf;
}

}  // namespace

// ---------------------------------------------------------------------------- mapping register

MappingState make_mapping_state(const acts::Mapping& mapping) {
  MappingState s;
  s.mapping = mapping;
  s.index = acts::mapping_index(mapping);
  s.instruction = acts::canonical_instruction(mapping);
  return s;
}

MappingRegister::MappingRegister(const std::string& default_instruction) {
  const acts::ParsedInstruction parsed = acts::parse_instruction(default_instruction);
  if (!parsed.ok()) throw LiveError("default instruction \"" + default_instruction + "\": " + parsed.error);
  state_ = make_mapping_state(*parsed.mapping);
}

MappingUpdate MappingRegister::apply(const std::string& text) {
  MappingUpdate u;
  const acts::ParsedInstruction parsed = acts::parse_instruction(text);
  if (parsed.ok()) {
    u.changed = *parsed.mapping != state_.mapping;
    state_ = make_mapping_state(*parsed.mapping);
    u.ok = true;
  } else {
    u.error = parsed.error;
  }
  u.state = state_;
  return u;
}

// ---------------------------------------------------------------------------- deciders

BlaDecider::BlaDecider(policy::BlaPolicy policy) : policy_(std::move(policy)) {}
int BlaDecider::brain_tokens() const { return policy_.manifest().brain_tokens; }
int BlaDecider::token_dim() const { return policy_.manifest().token_dim; }
void BlaDecider::set_mapping(const acts::Mapping& mapping) { policy_.set_mapping(mapping); }
int BlaDecider::class_probabilities() const {
  return policy_.uses_probabilities() ? policy_.manifest().num_classes : 0;
}
policy::PolicyDecision BlaDecider::decide(const float* tokens, const float* probabilities) {
  return policy_.decide(tokens, probabilities);
}

// ---------------------------------------------------------------------------- policy loop

void LiveConfig::validate() const {
  if (!std::isfinite(stale_after) || !(stale_after > 0))
    throw LiveError("stale_after must be a number of seconds > 0, got " + seconds(stale_after));
  if (!std::isfinite(hover_after) || !(hover_after > 0))
    throw LiveError("hover_after must be a number of seconds > 0, got " + seconds(hover_after));
}

const char* to_string(Outcome o) {
  switch (o) {
    case Outcome::Decided: return "decided";
    case Outcome::HoverStale: return "stale";
    case Outcome::HoverMissing: return "missing";
    case Outcome::HoverNoMapping: return "no_mapping";
    case Outcome::Dropped: return "dropped";
  }
  return "dropped";
}

LivePolicy::LivePolicy(std::unique_ptr<Decider> decider, const LiveConfig& config)
    : decider_(std::move(decider)), config_(config) {
  if (!decider_) throw LiveError("LivePolicy needs a decider");
  config_.validate();
}

void LivePolicy::set_mapping(const acts::Mapping& mapping) {
  // mapping_index validates (four distinct actions) before the decider sees it.
  acts::mapping_index(mapping);
  decider_->set_mapping(mapping);
  mapping_ = mapping;
}

policy::PolicyDecision LivePolicy::hover_decision() const {
  policy::PolicyDecision d;
  d.tokens = acts::action_tokens(acts::Action::Hover);
  d.action = acts::Action::Hover;
  if (mapping_) {
    d.mapping_index = acts::mapping_index(*mapping_);
    for (int c = 0; c < acts::kNumClasses; ++c)
      if ((*mapping_)[c] == acts::Action::Hover) d.matched_class = c;
  }
  return d;
}

LiveResult LivePolicy::on_input(const BrainWindow& input, double now) {
  LiveResult r;
  r.window_end_sample = input.window_end_sample;
  r.stamp = input.stamp;
  r.age = now - input.stamp;

  const int rows = decider_->brain_tokens(), cols = decider_->token_dim();
  if (input.n_tokens != rows || input.dim != cols) {
    r.reason = "brain tokens are " + std::to_string(input.n_tokens) + " x " + std::to_string(input.dim) +
               ", the policy expects " + std::to_string(rows) + " x " + std::to_string(cols);
    return r;
  }
  const std::size_t expected = static_cast<std::size_t>(rows) * static_cast<std::size_t>(cols);
  if (input.tokens == nullptr || input.n_values != expected) {
    r.reason = "brain tokens hold " + std::to_string(input.n_values) + " values, expected " +
               std::to_string(rows) + " x " + std::to_string(cols) + " = " + std::to_string(expected);
    return r;
  }
  for (std::size_t i = 0; i < expected; ++i) {
    if (!std::isfinite(input.tokens[i])) {
      r.reason = "brain tokens hold a non-finite value at row " + std::to_string(i / cols) + ", column " +
                 std::to_string(i % cols);
      return r;
    }
  }

  const int classes = decider_->class_probabilities();
  if (classes > 0) {
    if (input.probabilities == nullptr || input.n_probabilities != static_cast<std::size_t>(classes)) {
      r.reason = "the policy reads " + std::to_string(classes) + " class probabilities with the tokens, the input has " +
                 std::to_string(input.probabilities ? input.n_probabilities : 0);
      return r;
    }
    double sum = 0;
    for (int c = 0; c < classes; ++c) {
      const float p = input.probabilities[c];
      if (!std::isfinite(p) || p < 0.0f || p > 1.0f) {
        r.reason = "class probability " + std::to_string(c) + " is " + std::to_string(p) + " (not in [0, 1])";
        return r;
      }
      sum += p;
    }
    if (std::abs(sum - 1.0) > 1e-3) {
      r.reason = "class probabilities sum to " + std::to_string(sum) + ", not 1";
      return r;
    }
  }
  // A well-formed input counts for the watchdog even if it is too old to act on.
  last_input_ = now;
  if (!mapping_) {
    r.outcome = Outcome::HoverNoMapping;
    r.decision = hover_decision();
    r.reason = "no mapping has been set";
    return r;
  }
  if (r.age > config_.stale_after) {
    r.outcome = Outcome::HoverStale;
    r.decision = hover_decision();
    r.reason = "input is " + seconds(r.age) + " old (stale_after " + seconds(config_.stale_after) + ")";
    return r;
  }
  try {
    r.decision = decider_->decide(input.tokens, classes > 0 ? input.probabilities : nullptr);
  } catch (const std::exception& e) {
    r.reason = std::string("policy failed: ") + e.what();
    return r;
  }
  r.outcome = Outcome::Decided;
  ++decisions_;
  return r;
}

std::optional<LiveResult> LivePolicy::on_timer(double now) {
  if (!last_input_) {
    last_input_ = now;
    return std::nullopt;
  }
  const double silent = now - *last_input_;
  if (silent < config_.hover_after) return std::nullopt;
  LiveResult r;
  r.outcome = Outcome::HoverMissing;
  r.decision = hover_decision();
  r.age = silent;
  r.reason = "no brain tokens for " + seconds(silent) + " (hover_after " + seconds(config_.hover_after) + ")";
  return r;
}

}  // namespace bla::policy
