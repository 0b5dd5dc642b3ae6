// dashboard: renders the live state of the pipeline into `bla/dashboard` (sensor_msgs/Image,
// bgr8): scrolling EEG and band powers from `eeg/raw`, the class probabilities of
// `bla/brain_tokens`, the active mapping (`bla/mapping`, latched) and the last decision on
// `bla/action` with its latencies. The drawing is bla::dashboard::Dashboard
// (dashboard/dashboard.h), the messages become its views in dashboard_msgs.h; this class
// publishes frames. src/nodes/dashboard.cpp runs it.
//
// Private parameters: rate (5 Hz), width (960), height (540), channels (["C3", "Cz", "C4"]
// or "C3,Cz,C4"), seconds (5: span of the traces), frame_id ("").
//
// Inputs are checked before they are shown (conversions::check_chunk, check_brain_tokens,
// action_tokens_from_msg): a bad one is dropped, logged at most every 2 s and counted on
// /diagnostics ("dashboard: inputs": frames rendered; chunks, brain tokens and actions
// dropped, frames failed).
//
// End-to-end latency: the action's header stamp is the acquisition time of the EEG window's
// last sample, so now - stamp when the action arrives is what the whole chain took.
#pragma once

#include <diagnostic_updater/diagnostic_updater.h>
#include <ros/node_handle.h>

#include <cstddef>
#include <cstdint>
#include <opencv2/core.hpp>
#include <string>

#include "bla_drone/BrainTokens.h"
#include "bla_drone/DroneAction.h"
#include "bla_drone/EegChunk.h"
#include "bla_drone/Mapping.h"
#include "bla_drone/common/health.h"
#include "bla_drone/dashboard/dashboard.h"

namespace bla::nodes {

class DashboardNode {
 public:
  // Topics on `nh`, parameters from `pnh`. Throws bla::ros_params::ParamError naming a bad
  // parameter.
  DashboardNode(ros::NodeHandle nh, ros::NodeHandle pnh);

 private:
  struct Params {
    double rate = 5.0;
    std::string frame_id;
    dashboard::DashboardOptions view;
  };
  static Params read_params(const ros::NodeHandle& pnh);

  void on_chunk(const bla_drone::EegChunk::ConstPtr& msg);
  void on_tokens(const bla_drone::BrainTokens::ConstPtr& msg);
  void on_mapping(const bla_drone::Mapping::ConstPtr& msg);
  void on_action(const bla_drone::DroneAction::ConstPtr& msg);
  void on_timer(const ros::TimerEvent&);

  ros::NodeHandle nh_, pnh_;
  Params params_;
  dashboard::Dashboard view_;
  cv::Mat frame_;
  ros::Publisher image_pub_;
  ros::Subscriber raw_sub_, tokens_sub_, mapping_sub_, action_sub_;
  ros::Timer timer_;
  std::int64_t chunks_ = 0, windows_ = 0;
  using Kind = common::HealthCounters::Kind;
  common::HealthCounters health_;
  const std::size_t kFrames = health_.add("frames rendered", Kind::Expected);
  const std::size_t kChunksDropped = health_.add("chunks dropped", Kind::Fault);
  const std::size_t kTokensDropped = health_.add("brain tokens dropped", Kind::Fault);
  const std::size_t kActionsDropped = health_.add("actions dropped", Kind::Fault);
  const std::size_t kFramesFailed = health_.add("frames failed", Kind::Fault);
  diagnostic_updater::Updater updater_;
  ros::WallTimer diagnostics_timer_;
};

}  // namespace bla::nodes
