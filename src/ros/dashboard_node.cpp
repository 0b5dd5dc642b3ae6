// dashboard: renders the live state of the pipeline into `bla/dashboard` (sensor_msgs/Image,
// bgr8): scrolling EEG and band powers from `eeg/raw`, the class probabilities of
// `bla/brain_tokens`, the active mapping (`bla/mapping`, latched) and the last decision on
// `bla/action` with its latencies. The drawing is bla::dashboard::Dashboard
// (dashboard/dashboard.h), the messages become its views in bla_drone/ros/dashboard_msgs.h;
// this file publishes frames.
//
// Private parameters: rate (5 Hz), width (960), height (540), channels (["C3", "Cz", "C4"]
// or "C3,Cz,C4"), seconds (5: span of the traces), frame_id ("").
//
// End-to-end latency: the action's header stamp is the acquisition time of the EEG window's
// last sample, so now - stamp when the action arrives is what the whole chain took.
#include "bla_drone/dashboard/dashboard.h"

#include <ros/ros.h>
#include <sensor_msgs/Image.h>

#include <string>
#include <vector>

#include "bla_drone/BrainTokens.h"
#include "bla_drone/DroneAction.h"
#include "bla_drone/EegChunk.h"
#include "bla_drone/Mapping.h"
#include "bla_drone/common/strings.h"
#include "bla_drone/ros/dashboard_msgs.h"
#include "bla_drone/ros/params.h"

namespace {

using bla::ros_params::number_param;
using bla::ros_params::ParamError;
namespace conv = bla::conversions;

struct NodeParams {
  double rate = 5.0;
  std::string frame_id;
  bla::dashboard::DashboardOptions view;
};

NodeParams read_params(const ros::NodeHandle& pnh) {
  NodeParams p;
  p.rate = number_param(pnh, "rate", p.rate);
  if (!(p.rate > 0) || p.rate > 100) throw ParamError("parameter ~rate must be in (0, 100] Hz");
  p.view.width = static_cast<int>(number_param(pnh, "width", p.view.width));
  p.view.height = static_cast<int>(number_param(pnh, "height", p.view.height));
  p.view.seconds = number_param(pnh, "seconds", p.view.seconds);
  XmlRpc::XmlRpcValue v;
  if (pnh.getParam("channels", v)) {
    p.view.channels.clear();
    if (v.getType() == XmlRpc::XmlRpcValue::TypeString) {
      p.view.channels = bla::common::split(static_cast<std::string>(v), ',');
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

class DashboardNode {
 public:
  DashboardNode(ros::NodeHandle& nh, const NodeParams& params) : params_(params), view_(params.view) {
    image_pub_ = nh.advertise<sensor_msgs::Image>("bla/dashboard", 2);
    raw_sub_ = nh.subscribe("eeg/raw", 2000, &DashboardNode::on_chunk, this);
    tokens_sub_ = nh.subscribe("bla/brain_tokens", 20, &DashboardNode::on_tokens, this);
    mapping_sub_ = nh.subscribe("bla/mapping", 2, &DashboardNode::on_mapping, this);
    action_sub_ = nh.subscribe("bla/action", 20, &DashboardNode::on_action, this);
    timer_ = nh.createTimer(ros::Duration(1.0 / params.rate), &DashboardNode::on_timer, this);
    view_.set_status("waiting for eeg/raw");
  }

 private:
  void on_chunk(const bla_drone::EegChunk::ConstPtr& msg) {
    try {
      view_.add_samples(msg->data, msg->n_samples, msg->channels, msg->sample_rate);
      ++chunks_;
    } catch (const std::exception& e) {
      ROS_ERROR_THROTTLE(2.0, "dashboard: dropped an EEG chunk: %s", e.what());
    }
  }

  void on_tokens(const bla_drone::BrainTokens::ConstPtr& msg) {
    view_.set_tokens(conv::tokens_view_from_msg(*msg));
    ++windows_;
  }

  void on_mapping(const bla_drone::Mapping::ConstPtr& msg) { view_.set_mapping(conv::mapping_view_from_msg(*msg)); }

  void on_action(const bla_drone::DroneAction::ConstPtr& msg) {
    view_.set_action(conv::action_view_from_msg(*msg, ros::Time::now()));
  }

  void on_timer(const ros::TimerEvent&) {
    if (chunks_ > 0)
      view_.set_status(std::to_string(chunks_) + " chunks, " + std::to_string(windows_) + " windows");
    try {
      view_.render(frame_);
    } catch (const std::exception& e) {
      ROS_ERROR_THROTTLE(5.0, "dashboard: rendering failed: %s", e.what());
      return;
    }
    if (image_pub_.getNumSubscribers() == 0) return;
    image_pub_.publish(conv::to_image_msg(frame_, ros::Time::now(), params_.frame_id));
  }

  NodeParams params_;
  bla::dashboard::Dashboard view_;
  cv::Mat frame_;
  ros::Publisher image_pub_;
  ros::Subscriber raw_sub_, tokens_sub_, mapping_sub_, action_sub_;
  ros::Timer timer_;
  std::int64_t chunks_ = 0, windows_ = 0;
};

}  // namespace

int main(int argc, char** argv) {
  ros::init(argc, argv, "dashboard");
  ros::NodeHandle nh;
  ros::NodeHandle pnh("~");
  try {
    const NodeParams params = read_params(pnh);
    DashboardNode node(nh, params);
    ROS_INFO("dashboard: %d x %d at %.1f Hz on bla/dashboard", params.view.width, params.view.height,
             params.rate);
    ros::spin();
  } catch (const std::exception& e) {
    ROS_FATAL("dashboard: %s", e.what());
    return 1;
  }
  return 0;
}
