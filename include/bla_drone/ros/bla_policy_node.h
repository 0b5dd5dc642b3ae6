// bla_policy: the BLA policy live. Brain tokens of each EEG window (bla/brain_tokens, from
// eeg_encoder) and the active mapping (bla/mapping, latched, from mapping_server) in; one
// bla/action (bla_drone/DroneAction) out per window, or hover when the input is stale or
// missing. The decision loop is bla::policy::LivePolicy over bla::policy::BlaPolicy
// (bla/live_policy.h); this class reads parameters, converts messages and publishes.
// src/nodes/bla_policy.cpp runs it.
//
// Each action carries the stamp and window_end_sample of the brain tokens it was decided
// on (so quadrotor_sim and a bag report the end-to-end latency). Hover commands of the
// watchdog carry the time of publication and window_end_sample 0.
//
// Private parameters (defaults in config/bla_policy.yaml): model (BLA folder; default the
// bundled models/bla_tiny/A01), format (f32 | bf16 | q8, the LM's weights), threads (1),
// restrict_to_mapping (false: decode any of the 27 ACT triples; true: only the mapping's
// four), stale_after (1.0 s: brain tokens whose stamp is older are not acted on, the drone
// hovers), hover_after (2.0 s without brain tokens -> hover), hover_rate (5 Hz: how often the
// watchdog checks, and repeats hover while input is missing; quadrotor_sim's command_timeout
// is 0.5 s).
//
// Before the first bla/mapping arrives the node answers every window with hover. Brain
// tokens that fail conversions::check_brain_tokens or the policy's own checks (its shape,
// probabilities summing to 1), a mapping message that does not validate, or a failing
// decision is logged (at most every 2 s), counted on /diagnostics ("inputs dropped",
// "mappings dropped") and dropped; the node keeps its last good state.
#pragma once

#include <diagnostic_updater/diagnostic_updater.h>
#include <ros/node_handle.h>

#include <cstddef>
#include <string>

#include "bla_drone/BrainTokens.h"
#include "bla_drone/DroneAction.h"
#include "bla_drone/Mapping.h"
#include "bla_drone/common/health.h"
#include "bla_drone/policy/live_policy.h"
#include "bla_drone/policy/policy.h"

namespace bla::nodes {

class BlaPolicyNode {
 public:
  // Topics on `nh`, parameters from `pnh`; loads the model. Throws bla::policy::LiveError on
  // a bad parameter, and the policy's error when the model folder does not load.
  BlaPolicyNode(ros::NodeHandle nh, ros::NodeHandle pnh);

 private:
  struct Params {
    std::string model;  // default: the bundled models/bla_tiny/A01
    policy::PolicyOptions options;
    policy::LiveConfig live;
    double hover_rate = 5;
  };
  static Params read_params(const ros::NodeHandle& pnh);

  void on_mapping(const bla_drone::Mapping::ConstPtr& msg);
  void on_tokens(const bla_drone::BrainTokens::ConstPtr& msg);
  void on_timer(const ros::TimerEvent&);
  void publish(const policy::LiveResult& r, const ros::Time& stamp);

  ros::NodeHandle nh_, pnh_;
  Params params_;
  policy::LivePolicy live_;
  ros::Publisher action_pub_;
  ros::Subscriber mapping_sub_, tokens_sub_;
  ros::Timer timer_;
  bla_drone::DroneAction action_;
  double policy_ms_sum_ = 0;
  using Kind = common::HealthCounters::Kind;
  common::HealthCounters health_;
  const std::size_t kDecided = health_.add("decisions", Kind::Expected);
  const std::size_t kStale = health_.add("stale inputs", Kind::Fault);
  const std::size_t kDropped = health_.add("inputs dropped", Kind::Fault);
  const std::size_t kNoMapping = health_.add("hovers without a mapping", Kind::Fault);
  const std::size_t kWatchdog = health_.add("watchdog hovers", Kind::Fault);
  const std::size_t kMappingsDropped = health_.add("mappings dropped", Kind::Fault);
  diagnostic_updater::Updater updater_;
  ros::WallTimer diagnostics_timer_;
};

}  // namespace bla::nodes
