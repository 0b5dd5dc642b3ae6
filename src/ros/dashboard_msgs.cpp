#include "bla_drone/ros/dashboard_msgs.h"

#include <cv_bridge/cv_bridge.h>
#include <sensor_msgs/image_encodings.h>
#include <std_msgs/Header.h>

#include "bla_drone/ros/brain_tokens.h"
#include "bla_drone/ros/conversions.h"

namespace bla::conversions {

dashboard::TokensView tokens_view_from_msg(const bla_drone::BrainTokens& msg) {
  check_brain_tokens(msg);
  dashboard::TokensView t;
  t.probabilities.assign(msg.class_probabilities.begin(), msg.class_probabilities.end());
  t.predicted_class = msg.predicted_class;
  t.true_class = msg.true_class;
  t.window_kind = msg.window_kind;
  t.window_end_sample = msg.window_end_sample;
  t.encode_ms = msg.encode_ms;
  return t;
}

dashboard::MappingView mapping_view_from_msg(const bla_drone::Mapping& msg) {
  dashboard::MappingView m;
  m.classes = msg.classes;
  m.actions = msg.actions;
  m.instruction = msg.instruction;
  m.index = msg.index;
  return m;
}

dashboard::ActionView action_view_from_msg(const bla_drone::DroneAction& msg, const ros::Time& now) {
  action_tokens_from_msg(msg);
  dashboard::ActionView a;
  a.action = msg.action;
  a.tokens.assign(msg.tokens.begin(), msg.tokens.end());
  a.mi_class = msg.mi_class;
  a.mapping_index = msg.mapping_index;
  a.policy_ms = msg.policy_ms;
  a.window_end_sample = msg.window_end_sample;
  if (!msg.header.stamp.isZero()) a.end_to_end_ms = (now - msg.header.stamp).toSec() * 1e3;
  return a;
}

sensor_msgs::ImagePtr to_image_msg(const cv::Mat& bgr, const ros::Time& stamp, const std::string& frame_id) {
  std_msgs::Header header;
  header.stamp = stamp;
  header.frame_id = frame_id;
  // toImageMsg packs the rows (step = cols * 3) whether or not the Mat's rows are padded.
  return cv_bridge::CvImage(header, sensor_msgs::image_encodings::BGR8, bgr).toImageMsg();
}

}  // namespace bla::conversions
