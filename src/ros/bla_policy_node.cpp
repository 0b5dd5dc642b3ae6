#include "bla_drone/ros/bla_policy_node.h"

#include <ros/ros.h>

#include <memory>
#include <string>
#include <utility>

#include "bla_drone/common/strings.h"
#include "bla_drone/ros/brain_tokens.h"
#include "bla_drone/ros/diagnostics.h"
#include "bla_drone/ros/mapping_msgs.h"
#include "bla_drone/ros/params.h"

namespace bla::nodes {

using ros_params::bool_param;
using ros_params::number_param;

BlaPolicyNode::Params BlaPolicyNode::read_params(const ros::NodeHandle& pnh) {
  Params p;
  // Resolved only when not given, so that a model named by the launch file loads even where
  // the package's own data is not found.
  if (!pnh.getParam("model", p.model)) p.model = policy::bundled_model_dir(1);
  std::string format = "f32";
  pnh.param<std::string>("format", format, format);
  try {
    p.options.format = lm::weight_format_from_string(format);
  } catch (const std::exception& e) {
    throw policy::LiveError("parameter ~format: " + std::string(e.what()));
  }
  const double threads = number_param(pnh, "threads", 1);
  if (!(threads >= 1) || threads != static_cast<int>(threads))
    throw policy::LiveError("parameter ~threads must be an integer >= 1");
  p.options.threads = static_cast<int>(threads);
  p.options.restrict_to_mapping = bool_param(pnh, "restrict_to_mapping", false);
  p.live.stale_after = number_param(pnh, "stale_after", p.live.stale_after);
  p.live.hover_after = number_param(pnh, "hover_after", p.live.hover_after);
  p.hover_rate = number_param(pnh, "hover_rate", p.hover_rate);
  try {
    p.live.validate();
  } catch (const policy::LiveError& e) {
    throw policy::LiveError(std::string("parameter ~") + e.what());
  }
  if (!(p.hover_rate > 0)) throw policy::LiveError("parameter ~hover_rate must be > 0");
  return p;
}

BlaPolicyNode::BlaPolicyNode(ros::NodeHandle nh, ros::NodeHandle pnh)
    : nh_(std::move(nh)),
      pnh_(std::move(pnh)),
      params_(read_params(pnh_)),
      live_(std::make_unique<policy::BlaDecider>(policy::BlaPolicy::load(params_.model, params_.options)),
            params_.live) {
  action_pub_ = nh_.advertise<bla_drone::DroneAction>("bla/action", 10);
  mapping_sub_ = nh_.subscribe("bla/mapping", 1, &BlaPolicyNode::on_mapping, this);
  tokens_sub_ = nh_.subscribe("bla/brain_tokens", 10, &BlaPolicyNode::on_tokens, this);
  live_.start(ros::Time::now().toSec());
  timer_ = nh_.createTimer(ros::Duration(1.0 / params_.hover_rate), &BlaPolicyNode::on_timer, this);
  // /diagnostics: decisions should keep coming while brain tokens do; stale or dropped
  // inputs, hovers for want of a mapping and the watchdog's hovers are faults.
  conversions::add_health_status(updater_, "decisions", health_);
  diagnostics_timer_ =
      nh_.createWallTimer(ros::WallDuration(0.5), [this](const ros::WallTimerEvent&) { updater_.update(); });
  ROS_INFO("bla_policy: %s (%s weights, %d thread%s, %s decoding), stale_after %.2f s, hover_after %.2f s",
           params_.model.c_str(), lm::to_string(params_.options.format), params_.options.threads,
           params_.options.threads == 1 ? "" : "s",
           params_.options.restrict_to_mapping ? "mapping-restricted" : "free", params_.live.stale_after,
           params_.live.hover_after);
}

void BlaPolicyNode::on_mapping(const bla_drone::Mapping::ConstPtr& msg) {
  try {
    live_.set_mapping(conversions::mapping_from_msg(*msg));
    ROS_INFO("bla_policy: mapping %u: %s", msg->index, msg->instruction.c_str());
  } catch (const std::exception& e) {
    health_.increment(kMappingsDropped);
    ROS_WARN_THROTTLE(2.0, "bla_policy: ignoring bla/mapping \"%s\": %s", common::excerpt(msg->instruction).c_str(),
                      e.what());
  }
}

void BlaPolicyNode::on_tokens(const bla_drone::BrainTokens::ConstPtr& msg) {
  try {
    conversions::check_brain_tokens(*msg);
  } catch (const std::exception& e) {
    health_.increment(kDropped);
    ROS_WARN_THROTTLE(2.0, "bla_policy: dropping brain tokens (%lld so far): %s",
                      static_cast<long long>(health_.total(kDropped)), e.what());
    return;
  }
  const policy::LiveResult r = live_.on_input(conversions::brain_window_from_msg(*msg), ros::Time::now().toSec());
  switch (r.outcome) {
    case policy::Outcome::Decided: health_.increment(kDecided); break;
    case policy::Outcome::Dropped: health_.increment(kDropped); break;
    case policy::Outcome::HoverStale: health_.increment(kStale); break;
    case policy::Outcome::HoverNoMapping: health_.increment(kNoMapping); break;
    default: break;
  }
  switch (r.outcome) {
    case policy::Outcome::Dropped:
      ROS_WARN_THROTTLE(2.0, "bla_policy: dropping brain tokens of window %llu: %s",
                        static_cast<unsigned long long>(msg->window_end_sample), r.reason.c_str());
      return;
    case policy::Outcome::HoverStale:
      ROS_WARN_THROTTLE(2.0, "bla_policy: hover for window %llu: %s",
                        static_cast<unsigned long long>(msg->window_end_sample), r.reason.c_str());
      break;
    case policy::Outcome::HoverNoMapping:
      ROS_WARN_THROTTLE(5.0, "bla_policy: hover for window %llu: %s (is mapping_server running?)",
                        static_cast<unsigned long long>(msg->window_end_sample), r.reason.c_str());
      break;
    default:
      break;
  }
  publish(r, msg->header.stamp);
  if (r.outcome == policy::Outcome::Decided) {
    policy_ms_sum_ += r.decision.policy_ms;
    ROS_INFO_THROTTLE(10.0, "bla_policy: %llu decisions, mean %.1f ms; last window %llu -> %s",
                      static_cast<unsigned long long>(live_.decisions()), policy_ms_sum_ / live_.decisions(),
                      static_cast<unsigned long long>(msg->window_end_sample), action_.action.c_str());
  }
}

void BlaPolicyNode::on_timer(const ros::TimerEvent&) {
  const ros::Time now = ros::Time::now();
  if (const auto r = live_.on_timer(now.toSec())) {
    ROS_WARN_THROTTLE(10.0, "bla_policy: hover: %s", r->reason.c_str());
    health_.increment(kWatchdog);
    publish(*r, now);
  }
}

void BlaPolicyNode::publish(const policy::LiveResult& r, const ros::Time& stamp) {
  conversions::to_msg(r.decision, stamp, r.window_end_sample, action_);
  action_pub_.publish(action_);
}

}  // namespace bla::nodes
