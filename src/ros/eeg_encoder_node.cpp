#include "bla_drone/ros/eeg_encoder_node.h"

#include <ros/ros.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/policy/policy.h"
#include "bla_drone/ros/brain_tokens.h"
#include "bla_drone/ros/conversions.h"
#include "bla_drone/ros/diagnostics.h"
#include "bla_drone/ros/params.h"

namespace bla::nodes {

namespace {

namespace fs = std::filesystem;
using ros_params::bool_param;
using ros_params::number_param;
using ros_params::ParamError;

// A BLA model folder (bla.json: its fine-tuned encoder) or an EEG-Inception folder.
encoder::EegInceptionEncoder load_model(const std::string& dir, int threads) {
  const fs::path root(dir);
  std::error_code ec;
  if (!fs::is_directory(root, ec)) throw ParamError("model folder not found: " + dir);
  if (fs::exists(root / "bla.json", ec)) return policy::load_encoder(dir, threads);
  const fs::path config = root / "config.json";
  if (!fs::exists(config, ec))
    throw ParamError(dir + ": neither bla.json (a BLA model) nor config.json (an EEG-Inception encoder)");
  std::ifstream in(config);
  std::string type;
  try {
    const nlohmann::json j = nlohmann::json::parse(in);
    type = j.value("model_type", std::string());
  } catch (const std::exception& e) {
    throw ParamError(config.string() + ": not valid JSON (" + e.what() + ")");
  }
  if (type != "eeg_inception")
    throw ParamError(config.string() + ": model_type is '" + type +
                     "', expected eeg_inception (or a BLA folder)");
  return encoder::EegInceptionEncoder::load(dir, threads);
}

}  // namespace

EegEncoderNode::Params EegEncoderNode::read_params(const ros::NodeHandle& pnh) {
  Params p;
  // Resolved only when not given, so that a model named by the launch file loads even where
  // the package's own data is not found.
  if (!pnh.getParam("model", p.model)) p.model = policy::bundled_model_dir(1);
  std::string mode = "cue";
  pnh.param<std::string>("mode", mode, mode);
  p.stream.mode = eeg::parse_window_kind(mode);
  p.stream.hop_seconds = number_param(pnh, "hop", p.stream.hop_seconds);
  const double threads = number_param(pnh, "threads", 1);
  if (threads < 1 || threads != static_cast<int>(threads))
    throw ParamError("parameter ~threads must be an integer >= 1, got " + std::to_string(threads));
  p.threads = static_cast<int>(threads);
  p.stream.include_rejected = bool_param(pnh, "include_rejected", false);
  p.stream.flat_seconds = number_param(pnh, "flat_seconds", p.stream.flat_seconds);
  p.stream.flat_tolerance = number_param(pnh, "flat_tolerance", p.stream.flat_tolerance);
  p.stream.buffer_seconds = number_param(pnh, "buffer_seconds", p.stream.buffer_seconds);
  pnh.param<std::string>("frame_id", p.frame_id, "");
  std::string alignment = "running";
  pnh.param<std::string>("alignment", alignment, alignment);
  if (alignment != "running" && alignment != "trained")
    throw ParamError("parameter ~alignment must be running or trained, got '" + alignment + "'");
  p.running_alignment = alignment == "running";
  const double min_windows = number_param(pnh, "alignment_min_windows", p.alignment_min_windows);
  if (min_windows < 1 || min_windows != static_cast<int>(min_windows))
    throw ParamError("parameter ~alignment_min_windows must be an integer >= 1");
  p.alignment_min_windows = static_cast<int>(min_windows);
  return p;
}

EegEncoderNode::EegEncoderNode(ros::NodeHandle nh, ros::NodeHandle pnh)
    : nh_(std::move(nh)),
      pnh_(std::move(pnh)),
      params_(read_params(pnh_)),
      stream_(params_.stream),
      encoder_(load_model(params_.model, params_.threads)) {
  const encoder::EegInceptionConfig& c = encoder_.config();
  if (c.in_channels != eeg::bci2a::kNumEegChannels || c.window_samples() != stream_.window_samples())
    throw ParamError(params_.model + ": the encoder reads " + std::to_string(c.window_samples()) + " x " +
                     std::to_string(c.in_channels) + " windows, the stream gives " +
                     std::to_string(stream_.window_samples()) + " x 22");
  if (params_.running_alignment && c.has_input_alignment())
    aligner_.emplace(c, params_.alignment_min_windows);
  pub_ = nh_.advertise<bla_drone::BrainTokens>("bla/brain_tokens", 50);
  // Large queues: a window's encoding blocks the callback and no chunk may be lost meanwhile.
  raw_sub_ = nh_.subscribe("eeg/raw", 5000, &EegEncoderNode::on_chunk, this, ros::TransportHints().tcpNoDelay());
  event_sub_ =
      nh_.subscribe("eeg/events", 1000, &EegEncoderNode::on_event, this, ros::TransportHints().tcpNoDelay());
  // /diagnostics: windows encoded should keep coming while EEG does; drops, skips, missing
  // samples and failed encodings are faults.
  conversions::add_health_status(updater_, "windows", health_, [this](diagnostic_updater::DiagnosticStatusWrapper&) {
    health_.set(kSkipped, stream_.stats().skipped);
    health_.set(kMissing, stream_.stats().missing_samples);
  });
  diagnostics_timer_ =
      nh_.createWallTimer(ros::WallDuration(0.5), [this](const ros::WallTimerEvent&) { updater_.update(); });
  std::string detail;
  if (params_.stream.mode == eeg::WindowKind::Sliding) {
    std::ostringstream hop;
    hop << params_.stream.hop_seconds;
    detail = " every " + hop.str() + " s";
  } else if (params_.stream.include_rejected) {
    detail = " (rejected trials included)";
  }
  ROS_INFO("eeg_encoder: %s (EEG-Inception %s, F=%d, %d thread%s), %s windows%s", params_.model.c_str(),
           c.preset.c_str(), c.filters, params_.threads, params_.threads == 1 ? "" : "s",
           eeg::to_string(params_.stream.mode), detail.c_str());
}

void EegEncoderNode::on_chunk(const bla_drone::EegChunk::ConstPtr& msg) {
  try {
    const eeg::SampleMatrix samples = conversions::samples_from_msg(*msg);
    stream_.add_chunk(static_cast<std::int64_t>(msg->first_sample), samples, msg->channels, msg->sample_rate,
                      conversions::to_ns(msg->header.stamp));
  } catch (const std::exception& e) {
    health_.increment(kDropped);
    ROS_ERROR_THROTTLE(2.0, "eeg_encoder: dropped an EEG chunk (%lld so far): %s",
                       static_cast<long long>(health_.total(kDropped)), e.what());
    return;
  }
  process();
}

void EegEncoderNode::on_event(const bla_drone::EegEvent::ConstPtr& msg) {
  try {
    // uint64 beyond int64 becomes negative, which the stream refuses.
    if (!stream_.add_event(static_cast<std::int64_t>(msg->sample), msg->code)) health_.increment(kEventsIgnored);
  } catch (const std::exception& e) {
    health_.increment(kEventsDropped);
    ROS_WARN_THROTTLE(2.0, "eeg_encoder: dropped an EEG event (%lld so far): %s",
                      static_cast<long long>(health_.total(kEventsDropped)), e.what());
    return;
  }
  process();
}

void EegEncoderNode::process() {
  std::vector<eeg::SkippedWindow> skipped;
  std::vector<eeg::StreamWindow> windows = stream_.take_windows(&skipped);
  for (const eeg::SkippedWindow& s : skipped)
    ROS_WARN_THROTTLE(0.2, "eeg_encoder: skipped the %s window ending at sample %lld: %s (%lld skipped so far)",
                      eeg::to_string(s.kind), static_cast<long long>(s.window_end_sample), s.reason.c_str(),
                      static_cast<long long>(stream_.stats().skipped));
  for (const eeg::StreamWindow& w : windows) encode_and_publish(w);
  ROS_INFO_THROTTLE(30.0,
                    "eeg_encoder: %lld windows encoded, %lld skipped, %lld rejected trials left out, "
                    "%lld chunks dropped, %lld samples missing",
                    static_cast<long long>(health_.total(kEncoded)), static_cast<long long>(stream_.stats().skipped),
                    static_cast<long long>(stream_.stats().rejected), static_cast<long long>(health_.total(kDropped)),
                    static_cast<long long>(stream_.stats().missing_samples));
}

void EegEncoderNode::encode_and_publish(const eeg::StreamWindow& w) {
  encoder::EncodeResult result;
  const auto t0 = std::chrono::steady_clock::now();
  try {
    if (aligner_ && aligner_->observe(w.window)) encoder_.set_session_reference(aligner_->reference());
    result = encoder_.encode(w.window);
  } catch (const std::exception& e) {
    health_.increment(kFailed);
    ROS_ERROR_THROTTLE(2.0, "eeg_encoder: encoding the window ending at sample %lld failed: %s",
                       static_cast<long long>(w.window_end_sample), e.what());
    return;
  }
  const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  conversions::WindowInfo info;
  info.stamp = conversions::to_ros_time(w.end_stamp_ns);
  info.frame_id = params_.frame_id;
  info.window_end_sample = static_cast<std::uint64_t>(w.window_end_sample);
  info.true_class = w.true_class;
  info.window_kind = eeg::to_string(w.kind);
  info.encode_ms = ms;
  conversions::to_msg(result, info, msg_);
  pub_.publish(msg_);
  health_.increment(kEncoded);
  ROS_DEBUG("eeg_encoder: %s window ending at %lld: class %d (true %d) in %.2f ms", info.window_kind.c_str(),
            static_cast<long long>(w.window_end_sample), result.predicted_class, w.true_class, ms);
}

}  // namespace bla::nodes
