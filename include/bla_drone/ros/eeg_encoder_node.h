// eeg_encoder: cuts decoding windows out of `eeg/raw` (with the trials of `eeg/events`) and
// publishes the EEG-Inception encoder's brain tokens and class probabilities on
// `bla/brain_tokens`. The windowing is bla::eeg::WindowStream (eeg/window_stream.h), the
// encoder bla::encoder::EegInceptionEncoder; this class reads the parameters, converts and
// publishes. src/nodes/eeg_encoder.cpp runs it.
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
// Input: a chunk that fails conversions::check_chunk or eeg::WindowStream's checks (another
// rate, a BCI IV 2a channel missing) is dropped; an event at a sample out of reach (negative,
// beyond eeg::kMaxSampleIndex, more than buffer_seconds ahead of the samples) is dropped;
// both logged at most every 2 s and counted on /diagnostics ("chunks dropped", "events
// dropped"). Events the windows do not use (other codes, a cue without its trial start) are
// counted as "events ignored". Samples that go back or jump start the windows afresh (a
// replay looping), reported as a skipped window.
//
// Stamps: a BrainTokens message carries the acquisition stamp of its window's last sample,
// the stamp of the chunk holding it plus its offset in that chunk / rate.
#pragma once

#include <diagnostic_updater/diagnostic_updater.h>
#include <ros/node_handle.h>

#include <cstddef>
#include <optional>
#include <string>

#include "bla_drone/BrainTokens.h"
#include "bla_drone/EegChunk.h"
#include "bla_drone/EegEvent.h"
#include "bla_drone/common/health.h"
#include "bla_drone/eeg/window_stream.h"
#include "bla_drone/encoder/eeg_inception.h"

namespace bla::nodes {

class EegEncoderNode {
 public:
  // Topics on `nh`, parameters from `pnh`; loads the encoder and checks that it reads the
  // stream's windows. Throws bla::ros_params::ParamError (or the stream's or encoder's
  // error) naming the parameter or file at fault.
  EegEncoderNode(ros::NodeHandle nh, ros::NodeHandle pnh);

 private:
  struct Params {
    std::string model;  // default: the bundled models/bla_tiny/A01
    int threads = 1;
    std::string frame_id;
    eeg::WindowStreamOptions stream;
    bool running_alignment = true;
    int alignment_min_windows = 8;
  };
  static Params read_params(const ros::NodeHandle& pnh);

  void on_chunk(const bla_drone::EegChunk::ConstPtr& msg);
  void on_event(const bla_drone::EegEvent::ConstPtr& msg);
  void process();
  void encode_and_publish(const eeg::StreamWindow& w);

  ros::NodeHandle nh_, pnh_;
  Params params_;
  eeg::WindowStream stream_;  // before the encoder: option errors before the model loads
  encoder::EegInceptionEncoder encoder_;
  std::optional<encoder::OnlineAlignment> aligner_;
  ros::Publisher pub_;
  ros::Subscriber raw_sub_, event_sub_;
  bla_drone::BrainTokens msg_;
  using Kind = common::HealthCounters::Kind;
  common::HealthCounters health_;
  const std::size_t kEncoded = health_.add("windows encoded", Kind::Expected);
  const std::size_t kSkipped = health_.add("windows skipped", Kind::Fault);
  const std::size_t kDropped = health_.add("chunks dropped", Kind::Fault);
  const std::size_t kMissing = health_.add("samples missing", Kind::Fault);
  const std::size_t kFailed = health_.add("encodings failed", Kind::Fault);
  const std::size_t kEventsDropped = health_.add("events dropped", Kind::Fault);
  const std::size_t kEventsIgnored = health_.add("events ignored", Kind::Info);
  diagnostic_updater::Updater updater_;
  ros::WallTimer diagnostics_timer_;
};

}  // namespace bla::nodes
