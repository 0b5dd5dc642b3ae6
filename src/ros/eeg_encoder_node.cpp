// eeg_encoder: cuts decoding windows out of `eeg/raw` (with the trials of `eeg/events`) and
// publishes the EEG-Inception encoder's brain tokens and class probabilities on
// `bla/brain_tokens`. The windowing is bla::eeg::WindowStream (eeg/window_stream.h), the
// encoder bla::encoder::EegInceptionEncoder; this file reads the parameters, converts and
// publishes.
//
// Private parameters: model (a BLA model folder, whose encoder/ is used, or an EEG-Inception
// folder whose config.json says model_type eeg_inception; default the bundled
// models/bla_tiny/A01), mode ("cue": 2.5-6.0 s after each trial start | "sliding"), hop
// (0.5 s, sliding), threads (1), include_rejected (false), flat_seconds (1.0),
// flat_tolerance (0.001 uV), buffer_seconds (12), frame_id (""), alignment ("running": an
// encoder trained with input alignment is re-centred on the running mean covariance of the
// windows seen so far, after alignment_min_windows (8) of them | "trained": keep the
// training session's reference).
//
// Stamps: a BrainTokens message carries the acquisition stamp of its window's last sample,
// the stamp of the chunk holding it plus its offset in that chunk / rate.
#include <ros/ros.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>
#include <string>

#include "bla_drone/BrainTokens.h"
#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/window_stream.h"
#include "bla_drone/EegChunk.h"
#include "bla_drone/EegEvent.h"
#include "bla_drone/encoder/eeg_inception.h"
#include "bla_drone/policy/policy.h"
#include "bla_drone/ros/brain_tokens.h"
#include "bla_drone/ros/conversions.h"
#include "bla_drone/ros/diagnostics.h"
#include "bla_drone/ros/params.h"

namespace {

namespace fs = std::filesystem;
using bla::ros_params::bool_param;
using bla::ros_params::number_param;
using bla::ros_params::ParamError;


struct NodeParams {
  std::string model;  // default: the bundled models/bla_tiny/A01
  int threads = 1;
  std::string frame_id;
  bla::eeg::WindowStreamOptions stream;
  bool running_alignment = true;
  int alignment_min_windows = 8;
};

NodeParams read_params(const ros::NodeHandle& pnh) {
  NodeParams p;
  // Resolved only when not given, so that a model named by the launch file loads even where
  // the package's own data is not found.
  if (!pnh.getParam("model", p.model)) p.model = bla::policy::bundled_model_dir(1);
  std::string mode = "cue";
  pnh.param<std::string>("mode", mode, mode);
  p.stream.mode = bla::eeg::parse_window_kind(mode);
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

// A BLA model folder (bla.json: its fine-tuned encoder) or an EEG-Inception folder.
bla::encoder::EegInceptionEncoder load_model(const std::string& dir, int threads) {
  const fs::path root(dir);
  std::error_code ec;
  if (!fs::is_directory(root, ec)) throw ParamError("model folder not found: " + dir);
  if (fs::exists(root / "bla.json", ec)) return bla::policy::load_encoder(dir, threads);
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
  return bla::encoder::EegInceptionEncoder::load(dir, threads);
}

class EegEncoderNode {
 public:
  EegEncoderNode(ros::NodeHandle& nh, const NodeParams& params, bla::encoder::EegInceptionEncoder encoder)
      : params_(params), encoder_(std::move(encoder)), stream_(params.stream) {
    if (params.running_alignment && encoder_.config().has_input_alignment())
      aligner_.emplace(encoder_.config(), params.alignment_min_windows);
    pub_ = nh.advertise<bla_drone::BrainTokens>("bla/brain_tokens", 50);
    // Large queues: a window's encoding blocks the callback and no chunk may be lost meanwhile.
    raw_sub_ =
        nh.subscribe("eeg/raw", 5000, &EegEncoderNode::on_chunk, this, ros::TransportHints().tcpNoDelay());
    event_sub_ =
        nh.subscribe("eeg/events", 1000, &EegEncoderNode::on_event, this, ros::TransportHints().tcpNoDelay());
    // /diagnostics: windows encoded should keep coming while EEG does; drops, skips, missing
    // samples and failed encodings are faults.
    bla::conversions::add_health_status(updater_, "windows", health_,
                                        [this](diagnostic_updater::DiagnosticStatusWrapper&) {
      health_.set(kSkipped, stream_.stats().skipped);
      health_.set(kMissing, stream_.stats().missing_samples);
    });
    diagnostics_timer_ =
        nh.createWallTimer(ros::WallDuration(0.5), [this](const ros::WallTimerEvent&) { updater_.update(); });
  }

 private:
  void on_chunk(const bla_drone::EegChunk::ConstPtr& msg) {
    try {
      const bla::eeg::SampleMatrix samples = bla::conversions::samples_from_msg(*msg);
      stream_.add_chunk(static_cast<std::int64_t>(msg->first_sample), samples, msg->channels,
                        msg->sample_rate, bla::conversions::to_ns(msg->header.stamp));
    } catch (const std::exception& e) {
      health_.increment(kDropped);
      ROS_ERROR_THROTTLE(2.0, "eeg_encoder: dropped an EEG chunk (%lld so far): %s",
                         static_cast<long long>(health_.total(kDropped)), e.what());
      return;
    }
    process();
  }

  void on_event(const bla_drone::EegEvent::ConstPtr& msg) {
    stream_.add_event(static_cast<std::int64_t>(msg->sample), msg->code);
    process();
  }

  void process() {
    std::vector<bla::eeg::SkippedWindow> skipped;
    std::vector<bla::eeg::StreamWindow> windows = stream_.take_windows(&skipped);
    for (const bla::eeg::SkippedWindow& s : skipped)
      ROS_WARN_THROTTLE(0.2,
                        "eeg_encoder: skipped the %s window ending at sample %lld: %s (%lld skipped so far)",
                        bla::eeg::to_string(s.kind), static_cast<long long>(s.window_end_sample),
                        s.reason.c_str(), static_cast<long long>(stream_.stats().skipped));
    for (const bla::eeg::StreamWindow& w : windows) encode_and_publish(w);
    ROS_INFO_THROTTLE(30.0,
                      "eeg_encoder: %lld windows encoded, %lld skipped, %lld rejected trials left out, "
                      "%lld chunks dropped, %lld samples missing",
                      static_cast<long long>(health_.total(kEncoded)), static_cast<long long>(stream_.stats().skipped),
                      static_cast<long long>(stream_.stats().rejected), static_cast<long long>(health_.total(kDropped)),
                      static_cast<long long>(stream_.stats().missing_samples));
  }

  void encode_and_publish(const bla::eeg::StreamWindow& w) {
    bla::encoder::EncodeResult result;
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
    const double ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    bla::conversions::WindowInfo info;
    info.stamp = bla::conversions::to_ros_time(w.end_stamp_ns);
    info.frame_id = params_.frame_id;
    info.window_end_sample = static_cast<std::uint64_t>(w.window_end_sample);
    info.true_class = w.true_class;
    info.window_kind = bla::eeg::to_string(w.kind);
    info.encode_ms = ms;
    bla::conversions::to_msg(result, info, msg_);
    pub_.publish(msg_);
    health_.increment(kEncoded);
    ROS_DEBUG("eeg_encoder: %s window ending at %lld: class %d (true %d) in %.2f ms",
              info.window_kind.c_str(), static_cast<long long>(w.window_end_sample), result.predicted_class,
              w.true_class, ms);
  }

  NodeParams params_;
  bla::encoder::EegInceptionEncoder encoder_;
  std::optional<bla::encoder::OnlineAlignment> aligner_;
  bla::eeg::WindowStream stream_;
  ros::Publisher pub_;
  ros::Subscriber raw_sub_, event_sub_;
  bla_drone::BrainTokens msg_;
  using Kind = bla::common::HealthCounters::Kind;
  bla::common::HealthCounters health_;
  const std::size_t kEncoded = health_.add("windows encoded", Kind::Expected);
  const std::size_t kSkipped = health_.add("windows skipped", Kind::Fault);
  const std::size_t kDropped = health_.add("chunks dropped", Kind::Fault);
  const std::size_t kMissing = health_.add("samples missing", Kind::Fault);
  const std::size_t kFailed = health_.add("encodings failed", Kind::Fault);
  diagnostic_updater::Updater updater_;
  ros::WallTimer diagnostics_timer_;
};

int run(ros::NodeHandle& nh, ros::NodeHandle& pnh) {
  const NodeParams params = read_params(pnh);
  const bla::eeg::WindowStream check(params.stream);  // option errors before the model loads
  bla::encoder::EegInceptionEncoder encoder = load_model(params.model, params.threads);
  const bla::encoder::EegInceptionConfig& c = encoder.config();
  if (c.in_channels != bla::eeg::bci2a::kNumEegChannels || c.window_samples() != check.window_samples())
    throw ParamError(params.model + ": the encoder reads " + std::to_string(c.window_samples()) + " x " +
                     std::to_string(c.in_channels) + " windows, the stream gives " +
                     std::to_string(check.window_samples()) + " x 22");
  EegEncoderNode node(nh, params, std::move(encoder));
  std::string detail;
  if (params.stream.mode == bla::eeg::WindowKind::Sliding) {
    std::ostringstream hop;
    hop << params.stream.hop_seconds;
    detail = " every " + hop.str() + " s";
  } else if (params.stream.include_rejected) {
    detail = " (rejected trials included)";
  }
  ROS_INFO("eeg_encoder: %s (EEG-Inception %s, F=%d, %d thread%s), %s windows%s", params.model.c_str(),
           c.preset.c_str(), c.filters, params.threads, params.threads == 1 ? "" : "s",
           bla::eeg::to_string(params.stream.mode), detail.c_str());
  ros::spin();
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  ros::init(argc, argv, "eeg_encoder");
  ros::NodeHandle nh;
  ros::NodeHandle pnh("~");
  try {
    return run(nh, pnh);
  } catch (const std::exception& e) {
    // Bad parameters or an unreadable model: nothing to fall back to.
    ROS_FATAL("eeg_encoder: %s", e.what());
    return 1;
  }
}
