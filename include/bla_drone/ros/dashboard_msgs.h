// Conversions between the messages the dashboard shows and the plain views that
// bla::dashboard::Dashboard (dashboard/dashboard.h) draws, and its frame as the
// sensor_msgs/Image it publishes (through cv_bridge).
#pragma once

#include <ros/time.h>
#include <sensor_msgs/Image.h>

#include <opencv2/core.hpp>
#include <string>

#include "bla_drone/BrainTokens.h"
#include "bla_drone/DroneAction.h"
#include "bla_drone/Mapping.h"
#include "bla_drone/dashboard/dashboard.h"

namespace bla::conversions {

// The class probabilities, predicted and true class, window kind, end sample, encode time;
// after check_brain_tokens (brain_tokens.h), whose BrainTokensError it throws.
dashboard::TokensView tokens_view_from_msg(const bla_drone::BrainTokens& msg);

dashboard::MappingView mapping_view_from_msg(const bla_drone::Mapping& msg);

// The action with its latency: end_to_end_ms = now - header.stamp (the acquisition time of
// the EEG window's last sample), left unknown (< 0) for an action without a stamp (one made
// by hand has no EEG window). The message is checked as quadrotor_sim checks it
// (action_tokens_from_msg in conversions.h, whose sim::SimError it throws).
dashboard::ActionView action_view_from_msg(const bla_drone::DroneAction& msg, const ros::Time& now);

// A BGR frame (CV_8UC3, rows may be padded) as a packed bgr8 image.
sensor_msgs::ImagePtr to_image_msg(const cv::Mat& bgr, const ros::Time& stamp, const std::string& frame_id);

}  // namespace bla::conversions
