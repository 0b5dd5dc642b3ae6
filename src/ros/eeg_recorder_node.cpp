#include "bla_drone/ros/eeg_recorder_node.h"

#include <diagnostic_updater/diagnostic_updater.h>

#include <cmath>
#include <filesystem>
#include <limits>
#include <utility>

#include "bla_drone/ros/conversions.h"
#include "bla_drone/ros/diagnostics.h"
#include "bla_drone/ros/params.h"

namespace bla::nodes {

using eeg::EegError;
using ros_params::number_param;

EegRecorderNode::Params EegRecorderNode::read_params(const ros::NodeHandle& pnh) {
  Params p;
  if (!pnh.getParam("path", p.path) || p.path.empty())
    throw EegError("parameter ~path (the GDF file to write) is required");
  pnh.param<std::string>("subject", p.subject, "");
  pnh.param<std::string>("session", p.session, "");
  p.flush_period = number_param(pnh, "flush_period", p.flush_period);
  if (!(p.flush_period > 0) || p.flush_period > 1.0)
    throw EegError("parameter ~flush_period must be in (0, 1] s, got " + std::to_string(p.flush_period));
  p.samples_per_record = pnh.param("samples_per_record", 0);
  if (p.samples_per_record < 0) throw EegError("parameter ~samples_per_record must be >= 0");
  const std::string type = pnh.param<std::string>("sample_type", "int16");
  if (type == "float32")
    p.sample_type = eeg::GdfWriteOptions::SampleType::Float32;
  else if (type != "int16")
    throw EegError("parameter ~sample_type must be int16 or float32, got '" + type + "'");
  p.physical_range = number_param(pnh, "physical_range", p.physical_range);
  if (!(p.physical_range > 0)) throw EegError("parameter ~physical_range must be positive (uV)");
  p.max_gap = number_param(pnh, "max_gap", p.max_gap);
  return p;
}

EegRecorderNode::EegRecorderNode(ros::NodeHandle nh, ros::NodeHandle pnh)
    : nh_(std::move(nh)), pnh_(std::move(pnh)), params_(read_params(pnh_)) {
  // Checked now so that a launch fails at once, not when the first chunk comes; the writer
  // creates the file with O_EXCL, so a file that appears in between is not overwritten either.
  std::error_code ec;
  if (std::filesystem::exists(params_.path, ec))
    throw EegError(params_.path + ": file exists; the recorder never overwrites a recording (choose another ~path)");
  const std::filesystem::path parent = std::filesystem::path(params_.path).parent_path();
  if (!parent.empty() && !std::filesystem::create_directories(parent, ec) && ec)
    throw EegError(params_.path + ": cannot create its folder: " + ec.message());
  using Kind = common::HealthCounters::Kind;
  samples_counter_ = health_.add("samples written", Kind::Expected);
  events_counter_ = health_.add("events written", Kind::Info);
  gaps_counter_ = health_.add("gaps filled", Kind::Fault);
  dropped_counter_ = health_.add("chunks or events dropped", Kind::Fault);
  updater_ = std::make_unique<diagnostic_updater::Updater>();
  conversions::add_health_status(*updater_, "recording", health_, [this](diagnostic_updater::DiagnosticStatusWrapper& s) {
    s.add("file", params_.path);
    s.add("seconds on disk", writer_ && sample_rate_ > 0 ? writer_->samples_on_disk() / sample_rate_ : 0.0);
    s.add("stopped", stopped_);
  });
  raw_sub_ = nh_.subscribe("eeg/raw", 200, &EegRecorderNode::on_chunk, this);
  // eeg/events only once eeg/raw is connected: a source that waits for subscribers on both
  // topics (eeg_replay's ~wait_for_subscribers) then starts when the recorder gets its first
  // chunk, so the file begins at the first sample.
  connect_timer_ = nh_.createWallTimer(ros::WallDuration(0.02), [this](const ros::WallTimerEvent&) {
    if (raw_sub_.getNumPublishers() == 0 || event_sub_) return;
    event_sub_ = nh_.subscribe("eeg/events", 200, &EegRecorderNode::on_event, this);
    connect_timer_.stop();
  });
  flush_timer_ = nh_.createWallTimer(ros::WallDuration(params_.flush_period), [this](const ros::WallTimerEvent&) {
    flush();
    updater_->update();
  });
  ROS_INFO("eeg_recorder: will write %s (subject '%s', session '%s')", params_.path.c_str(), params_.subject.c_str(),
           params_.session.c_str());
}

EegRecorderNode::~EegRecorderNode() {
  if (!writer_) return;
  try {
    writer_->close();
    ROS_INFO("eeg_recorder: closed %s, %.1f s, %lld events", params_.path.c_str(),
             writer_->samples_on_disk() / sample_rate_, static_cast<long long>(writer_->events_on_disk()));
    if (writer_->events_pending() > 0)
      ROS_WARN("eeg_recorder: %lld events past the last sample were left out",
               static_cast<long long>(writer_->events_pending()));
  } catch (const std::exception& e) {
    ROS_ERROR("eeg_recorder: %s", e.what());
  }
}

void EegRecorderNode::stop(const std::string& why) {
  ROS_ERROR("eeg_recorder: %s; the recording ends here", why.c_str());
  stopped_ = true;
  try {
    if (writer_) writer_->close();
  } catch (const std::exception& e) {
    ROS_ERROR("eeg_recorder: %s", e.what());
  }
}

void EegRecorderNode::on_chunk(const bla_drone::EegChunk::ConstPtr& msg) {
  if (stopped_) return;
  try {
    conversions::check_chunk(*msg);
  } catch (const EegError& e) {
    ROS_WARN_THROTTLE(2.0, "eeg_recorder: chunk dropped: %s", e.what());
    health_.increment(dropped_counter_);
    return;
  }
  if (!writer_) {
    eeg::Recording header;
    header.patient_id = params_.subject;
    header.recording_id = params_.session;
    header.start_unix_seconds = static_cast<std::int64_t>(msg->header.stamp.sec);
    header.sample_rate = msg->sample_rate;
    for (const std::string& label : msg->channels) {
      eeg::Channel c;
      c.label = label;
      c.kind = eeg::kind_from_label(label);
      c.physical_min = -params_.physical_range;
      c.physical_max = params_.physical_range;
      header.channels.push_back(c);
    }
    eeg::GdfWriteOptions o;
    o.sample_type = params_.sample_type;
    o.samples_per_record = params_.samples_per_record;
    try {
      writer_ = std::make_unique<eeg::GdfStreamWriter>(params_.path, header, o);
    } catch (const EegError& e) {
      stop(e.what());
      return;
    }
    sample_rate_ = msg->sample_rate;
    channels_ = msg->channels;
    origin_ = next_sample_ = msg->first_sample;
    ROS_INFO("eeg_recorder: recording %zu channels at %.1f Hz from sample %llu into %s", channels_.size(),
             sample_rate_, static_cast<unsigned long long>(origin_), params_.path.c_str());
    for (const bla_drone::EegEvent& e : early_events_) add_event(e);
    early_events_.clear();
  }
  if (msg->sample_rate != sample_rate_ || msg->channels != channels_) {
    ROS_WARN_THROTTLE(2.0, "eeg_recorder: chunk dropped: its rate or channels differ from the recording's");
    health_.increment(dropped_counter_);
    return;
  }
  if (msg->first_sample < next_sample_) {
    ROS_WARN_THROTTLE(2.0, "eeg_recorder: chunk at sample %llu dropped: the recording is at %llu",
                      static_cast<unsigned long long>(msg->first_sample), static_cast<unsigned long long>(next_sample_));
    health_.increment(dropped_counter_);
    return;
  }
  try {
    if (msg->first_sample > next_sample_) {
      const std::uint64_t gap = msg->first_sample - next_sample_;
      if (static_cast<double>(gap) / sample_rate_ > params_.max_gap) {
        stop("a gap of " + std::to_string(gap) + " samples exceeds ~max_gap");
        return;
      }
      ROS_WARN("eeg_recorder: %llu samples missing before sample %llu, filled with NaN",
               static_cast<unsigned long long>(gap), static_cast<unsigned long long>(msg->first_sample));
      const std::vector<float> nan(gap * channels_.size(), std::numeric_limits<float>::quiet_NaN());
      writer_->append(nan.data(), static_cast<std::int64_t>(gap));
      health_.increment(gaps_counter_);
    }
    writer_->append(msg->data.data(), msg->n_samples);
    next_sample_ = msg->first_sample + msg->n_samples;
    health_.increment(samples_counter_, msg->n_samples);
    if (writer_->samples_appended() - flushed_at_samples_ >= params_.flush_period * sample_rate_) flush();
  } catch (const EegError& e) {
    stop(e.what());
  }
}

void EegRecorderNode::on_event(const bla_drone::EegEvent::ConstPtr& msg) {
  if (stopped_ || msg->code >= 0xF000) return;  // quality warnings live on the topic only
  if (!writer_) {
    constexpr std::size_t kMaxEarlyEvents = 10000;  // events of a source whose chunks never come
    if (early_events_.size() < kMaxEarlyEvents)
      early_events_.push_back(*msg);
    else
      health_.increment(dropped_counter_);
    return;
  }
  add_event(*msg);
}

void EegRecorderNode::add_event(const bla_drone::EegEvent& msg) {
  if (msg.sample < origin_) {
    ROS_WARN("eeg_recorder: event %u at sample %llu precedes the recording (sample %llu), dropped", msg.code,
             static_cast<unsigned long long>(msg.sample), static_cast<unsigned long long>(origin_));
    health_.increment(dropped_counter_);
    return;
  }
  eeg::Event e = conversions::from_msg(msg, sample_rate_);
  e.sample = static_cast<std::int64_t>(msg.sample - origin_);
  try {
    writer_->add_event(e);
    health_.increment(events_counter_);
  } catch (const EegError& err) {
    ROS_WARN("eeg_recorder: %s", err.what());
    health_.increment(dropped_counter_);
  }
}

void EegRecorderNode::flush() {
  if (!writer_ || stopped_) return;
  try {
    writer_->flush();
    flushed_at_samples_ = writer_->samples_appended();
  } catch (const EegError& e) {
    stop(e.what());
  }
}

}  // namespace bla::nodes
