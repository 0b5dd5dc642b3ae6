#include "bla_drone/ros/dashboard_node.h"

#include <ros/ros.h>

#include <string>
#include <utility>

#include "bla_drone/common/strings.h"
#include "bla_drone/ros/conversions.h"
#include "bla_drone/ros/dashboard_msgs.h"
#include "bla_drone/ros/diagnostics.h"
#include "bla_drone/ros/params.h"

namespace bla::nodes {

using ros_params::number_param;
using ros_params::ParamError;

DashboardNode::Params DashboardNode::read_params(const ros::NodeHandle& pnh) {
  Params p;
  p.rate = number_param(pnh, "rate", p.rate);
  if (!(p.rate > 0) || p.rate > 100) throw ParamError("parameter ~rate must be in (0, 100] Hz");
  p.view.width = static_cast<int>(number_param(pnh, "width", p.view.width));
  p.view.height = static_cast<int>(number_param(pnh, "height", p.view.height));
  p.view.seconds = number_param(pnh, "seconds", p.view.seconds);
  XmlRpc::XmlRpcValue v;
  if (pnh.getParam("channels", v)) {
    p.view.channels.clear();
    if (v.getType() == XmlRpc::XmlRpcValue::TypeString) {
      p.view.channels = common::split(static_cast<std::string>(v), ',');
    } else if (v.getType() == XmlRpc::XmlRpcValue::TypeArray) {
      for (int i = 0; i < v.size(); ++i) {
        if (v[i].getType() != XmlRpc::XmlRpcValue::TypeString)
          throw ParamError("parameter ~channels must be a list of channel labels");
        p.view.channels.push_back(static_cast<std::string>(v[i]));
      }
    } else {
      throw ParamError("parameter ~channels must be a list or a comma-separated string");
    }
  }
  pnh.param<std::string>("frame_id", p.frame_id, "");
  return p;
}

DashboardNode::DashboardNode(ros::NodeHandle nh, ros::NodeHandle pnh)
    : nh_(std::move(nh)), pnh_(std::move(pnh)), params_(read_params(pnh_)), view_(params_.view) {
  image_pub_ = nh_.advertise<sensor_msgs::Image>("bla/dashboard", 2);
  raw_sub_ = nh_.subscribe("eeg/raw", 2000, &DashboardNode::on_chunk, this);
  tokens_sub_ = nh_.subscribe("bla/brain_tokens", 20, &DashboardNode::on_tokens, this);
  mapping_sub_ = nh_.subscribe("bla/mapping", 2, &DashboardNode::on_mapping, this);
  action_sub_ = nh_.subscribe("bla/action", 20, &DashboardNode::on_action, this);
  timer_ = nh_.createTimer(ros::Duration(1.0 / params_.rate), &DashboardNode::on_timer, this);
  view_.set_status("waiting for eeg/raw");
  conversions::add_health_status(updater_, "inputs", health_);
  diagnostics_timer_ =
      nh_.createWallTimer(ros::WallDuration(0.5), [this](const ros::WallTimerEvent&) { updater_.update(); });
  ROS_INFO("dashboard: %d x %d at %.1f Hz on bla/dashboard", params_.view.width, params_.view.height, params_.rate);
}

void DashboardNode::on_chunk(const bla_drone::EegChunk::ConstPtr& msg) {
  try {
    conversions::check_chunk(*msg);
    view_.add_samples(msg->data, msg->n_samples, msg->channels, msg->sample_rate);
    ++chunks_;
  } catch (const std::exception& e) {
    health_.increment(kChunksDropped);
    ROS_ERROR_THROTTLE(2.0, "dashboard: dropped an EEG chunk (%lld so far): %s",
                       static_cast<long long>(health_.total(kChunksDropped)), e.what());
  }
}

void DashboardNode::on_tokens(const bla_drone::BrainTokens::ConstPtr& msg) {
  try {
    view_.set_tokens(conversions::tokens_view_from_msg(*msg));
    ++windows_;
  } catch (const std::exception& e) {
    health_.increment(kTokensDropped);
    ROS_WARN_THROTTLE(2.0, "dashboard: dropped brain tokens (%lld so far): %s",
                      static_cast<long long>(health_.total(kTokensDropped)), e.what());
  }
}

void DashboardNode::on_mapping(const bla_drone::Mapping::ConstPtr& msg) {
  view_.set_mapping(conversions::mapping_view_from_msg(*msg));
}

void DashboardNode::on_action(const bla_drone::DroneAction::ConstPtr& msg) {
  try {
    view_.set_action(conversions::action_view_from_msg(*msg, ros::Time::now()));
  } catch (const std::exception& e) {
    health_.increment(kActionsDropped);
    ROS_WARN_THROTTLE(2.0, "dashboard: dropped a bla/action (%lld so far): %s",
                      static_cast<long long>(health_.total(kActionsDropped)), e.what());
  }
}

void DashboardNode::on_timer(const ros::TimerEvent&) {
  if (chunks_ > 0) view_.set_status(std::to_string(chunks_) + " chunks, " + std::to_string(windows_) + " windows");
  try {
    view_.render(frame_);
  } catch (const std::exception& e) {
    health_.increment(kFramesFailed);
    ROS_ERROR_THROTTLE(5.0, "dashboard: rendering failed: %s", e.what());
    return;
  }
  health_.increment(kFrames);
  if (image_pub_.getNumSubscribers() == 0) return;
  image_pub_.publish(conversions::to_image_msg(frame_, ros::Time::now(), params_.frame_id));
}

}  // namespace bla::nodes
