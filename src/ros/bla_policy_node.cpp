// bla_policy: the BLA policy live. Brain tokens of each EEG window (bla/brain_tokens, from
// eeg_encoder) and the active mapping (bla/mapping, latched, from mapping_server) in; one
// bla/action (bla_drone/DroneAction) out per window, or hover when the input is stale or
// missing. The decision loop is bla::policy::LivePolicy over bla::policy::BlaPolicy
// (bla/live_policy.h); this file reads parameters, converts messages and publishes.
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
// Before the first bla/mapping arrives the node answers every window with hover. A message
// of the wrong size, a mapping message that does not validate, or a failing decision is
// logged and dropped; the node keeps its last good state.
#include <ros/ros.h>

#include <memory>
#include <string>

#include "bla_drone/BrainTokens.h"
#include "bla_drone/DroneAction.h"
#include "bla_drone/Mapping.h"
#include "bla_drone/policy/live_policy.h"
#include "bla_drone/policy/policy.h"
#include "bla_drone/ros/diagnostics.h"
#include "bla_drone/ros/mapping_msgs.h"
#include "bla_drone/ros/params.h"

namespace {

using bla::ros_params::bool_param;
using bla::ros_params::number_param;
namespace conv = bla::conversions;

struct NodeParams {
  std::string model;  // default: the bundled models/bla_tiny/A01
  bla::policy::PolicyOptions options;
  bla::policy::LiveConfig live;
  double hover_rate = 5;
};

NodeParams read_params(const ros::NodeHandle& pnh) {
  NodeParams p;
  // Resolved only when not given, so that a model named by the launch file loads even where
  // the package's own data is not found.
  if (!pnh.getParam("model", p.model)) p.model = bla::policy::bundled_model_dir(1);
  std::string format = "f32";
  pnh.param<std::string>("format", format, format);
  try {
    p.options.format = bla::lm::weight_format_from_string(format);
  } catch (const std::exception& e) {
    throw bla::policy::LiveError("parameter ~format: " + std::string(e.what()));
  }
  const double threads = number_param(pnh, "threads", 1);
  if (!(threads >= 1) || threads != static_cast<int>(threads))
    throw bla::policy::LiveError("parameter ~threads must be an integer >= 1");
  p.options.threads = static_cast<int>(threads);
  p.options.restrict_to_mapping = bool_param(pnh, "restrict_to_mapping", false);
  p.live.stale_after = number_param(pnh, "stale_after", p.live.stale_after);
  p.live.hover_after = number_param(pnh, "hover_after", p.live.hover_after);
  p.hover_rate = number_param(pnh, "hover_rate", p.hover_rate);
  try {
    p.live.validate();
  } catch (const bla::policy::LiveError& e) {
    throw bla::policy::LiveError(std::string("parameter ~") + e.what());
  }
  if (!(p.hover_rate > 0)) throw bla::policy::LiveError("parameter ~hover_rate must be > 0");
  return p;
}

class PolicyNode {
 public:
  PolicyNode(ros::NodeHandle& nh, const NodeParams& params)
      : params_(params),
        live_(std::make_unique<bla::policy::BlaDecider>(bla::policy::BlaPolicy::load(params.model, params.options)),
              params.live) {
    action_pub_ = nh.advertise<bla_drone::DroneAction>("bla/action", 10);
    mapping_sub_ = nh.subscribe("bla/mapping", 1, &PolicyNode::on_mapping, this);
    tokens_sub_ = nh.subscribe("bla/brain_tokens", 10, &PolicyNode::on_tokens, this);
    live_.start(ros::Time::now().toSec());
    timer_ = nh.createTimer(ros::Duration(1.0 / params_.hover_rate), &PolicyNode::on_timer, this);
    // /diagnostics: decisions should keep coming while brain tokens do; stale or dropped
    // inputs, hovers for want of a mapping and the watchdog's hovers are faults.
    conv::add_health_status(updater_, "decisions", health_);
    diagnostics_timer_ =
        nh.createWallTimer(ros::WallDuration(0.5), [this](const ros::WallTimerEvent&) { updater_.update(); });
    ROS_INFO("bla_policy: %s (%s weights, %d thread%s, %s decoding), stale_after %.2f s, hover_after %.2f s",
             params_.model.c_str(), bla::lm::to_string(params_.options.format), params_.options.threads,
             params_.options.threads == 1 ? "" : "s",
             params_.options.restrict_to_mapping ? "mapping-restricted" : "free", params_.live.stale_after,
             params_.live.hover_after);
  }

 private:
  void on_mapping(const bla_drone::Mapping::ConstPtr& msg) {
    try {
      live_.set_mapping(conv::mapping_from_msg(*msg));
      ROS_INFO("bla_policy: mapping %u: %s", msg->index, msg->instruction.c_str());
    } catch (const std::exception& e) {
      ROS_WARN("bla_policy: ignoring bla/mapping \"%s\": %s", msg->instruction.c_str(), e.what());
    }
  }

  void on_tokens(const bla_drone::BrainTokens::ConstPtr& msg) {
    const bla::policy::LiveResult r = live_.on_input(conv::brain_window_from_msg(*msg), ros::Time::now().toSec());
    switch (r.outcome) {
      case bla::policy::Outcome::Decided: health_.increment(kDecided); break;
      case bla::policy::Outcome::Dropped: health_.increment(kDropped); break;
      case bla::policy::Outcome::HoverStale: health_.increment(kStale); break;
      case bla::policy::Outcome::HoverNoMapping: health_.increment(kNoMapping); break;
      default: break;
    }
    switch (r.outcome) {
      case bla::policy::Outcome::Dropped:
        ROS_WARN_THROTTLE(2.0, "bla_policy: dropping brain tokens of window %llu: %s",
                          static_cast<unsigned long long>(msg->window_end_sample), r.reason.c_str());
        return;
      case bla::policy::Outcome::HoverStale:
        ROS_WARN_THROTTLE(2.0, "bla_policy: hover for window %llu: %s",
                          static_cast<unsigned long long>(msg->window_end_sample), r.reason.c_str());
        break;
      case bla::policy::Outcome::HoverNoMapping:
        ROS_WARN_THROTTLE(5.0, "bla_policy: hover for window %llu: %s (is mapping_server running?)",
                          static_cast<unsigned long long>(msg->window_end_sample), r.reason.c_str());
        break;
      default:
        break;
    }
    publish(r, msg->header.stamp);
    if (r.outcome == bla::policy::Outcome::Decided) {
      policy_ms_sum_ += r.decision.policy_ms;
      ROS_INFO_THROTTLE(10.0, "bla_policy: %llu decisions, mean %.1f ms; last window %llu -> %s",
                        static_cast<unsigned long long>(live_.decisions()), policy_ms_sum_ / live_.decisions(),
                        static_cast<unsigned long long>(msg->window_end_sample), action_.action.c_str());
    }
  }

  void on_timer(const ros::TimerEvent&) {
    const ros::Time now = ros::Time::now();
    if (const auto r = live_.on_timer(now.toSec())) {
      ROS_WARN_THROTTLE(10.0, "bla_policy: hover: %s", r->reason.c_str());
      health_.increment(kWatchdog);
      publish(*r, now);
    }
  }

  void publish(const bla::policy::LiveResult& r, const ros::Time& stamp) {
    conv::to_msg(r.decision, stamp, r.window_end_sample, action_);
    action_pub_.publish(action_);
  }

  NodeParams params_;
  bla::policy::LivePolicy live_;
  ros::Publisher action_pub_;
  ros::Subscriber mapping_sub_, tokens_sub_;
  ros::Timer timer_;
  bla_drone::DroneAction action_;
  double policy_ms_sum_ = 0;
  using Kind = bla::common::HealthCounters::Kind;
  bla::common::HealthCounters health_;
  const std::size_t kDecided = health_.add("decisions", Kind::Expected);
  const std::size_t kStale = health_.add("stale inputs", Kind::Fault);
  const std::size_t kDropped = health_.add("inputs dropped", Kind::Fault);
  const std::size_t kNoMapping = health_.add("hovers without a mapping", Kind::Fault);
  const std::size_t kWatchdog = health_.add("watchdog hovers", Kind::Fault);
  diagnostic_updater::Updater updater_;
  ros::WallTimer diagnostics_timer_;
};

}  // namespace

int main(int argc, char** argv) {
  ros::init(argc, argv, "bla_policy");
  ros::NodeHandle nh;
  ros::NodeHandle pnh("~");
  try {
    PolicyNode node(nh, read_params(pnh));
    ros::spin();
    return 0;
  } catch (const std::exception& e) {
    // A bad parameter or a model folder that does not load: nothing to decide with.
    ROS_FATAL("bla_policy: %s", e.what());
    return 1;
  }
}
