#include "bla_drone/ros/pipeline_monitor_node.h"

#include <ros/names.h>
#include <ros/ros.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <optional>
#include <sstream>
#include <utility>

#include "bla_drone/actions/actions.h"
#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/ros/graph.h"
#include "bla_drone/ros/params.h"

namespace bla::nodes {

using ros_params::number_param;
using ros_params::ParamError;

namespace {

double seconds(const ros::Time& t) { return t.toSec(); }

}  // namespace

double resident_kib(int pid) {
  if (pid <= 0) return 0;
  std::ifstream status("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(status, line)) {
    if (line.rfind("VmRSS:", 0) == 0) {
      std::istringstream value(line.substr(6));
      double kib = 0;
      value >> kib;
      return kib;
    }
  }
  return 0;
}

PipelineMonitorNode::Params PipelineMonitorNode::read_params(const ros::NodeHandle& pnh) {
  Params p;
  if (!pnh.getParam("report", p.report) || p.report.empty())
    throw ParamError("parameter ~report (the JSON report's path) is required");
  p.speed = number_param(pnh, "speed", p.speed);
  if (!(p.speed > 0)) throw ParamError("parameter ~speed must be > 0");
  p.write_every = number_param(pnh, "write_every", p.write_every);
  p.memory_every = number_param(pnh, "memory_every", p.memory_every);
  if (!(p.write_every > 0) || !(p.memory_every > 0))
    throw ParamError("parameters ~write_every and ~memory_every must be > 0 s");
  XmlRpc::XmlRpcValue v;
  if (pnh.getParam("nodes", v)) {
    if (v.getType() != XmlRpc::XmlRpcValue::TypeArray) throw ParamError("parameter ~nodes must be a list of node names");
    p.nodes.clear();
    for (int i = 0; i < v.size(); ++i) {
      if (v[i].getType() != XmlRpc::XmlRpcValue::TypeString)
        throw ParamError("parameter ~nodes must be a list of node names");
      p.nodes.push_back(static_cast<std::string>(v[i]));
    }
  }
  return p;
}

PipelineMonitorNode::PipelineMonitorNode(ros::NodeHandle nh, ros::NodeHandle pnh)
    : nh_(std::move(nh)), pnh_(std::move(pnh)), params_(read_params(pnh_)), account_(params_.speed) {
  // Queues long enough that a slow moment of the monitor itself does not look like a gap.
  raw_sub_ = nh_.subscribe("eeg/raw", 5000, &PipelineMonitorNode::on_chunk, this, ros::TransportHints().tcpNoDelay());
  events_sub_ = nh_.subscribe("eeg/events", 1000, &PipelineMonitorNode::on_event, this);
  tokens_sub_ = nh_.subscribe("bla/brain_tokens", 1000, &PipelineMonitorNode::on_tokens, this,
                              ros::TransportHints().tcpNoDelay());
  action_sub_ =
      nh_.subscribe("bla/action", 1000, &PipelineMonitorNode::on_action, this, ros::TransportHints().tcpNoDelay());
  diagnostics_sub_ = nh_.subscribe("/diagnostics", 100, &PipelineMonitorNode::on_diagnostics, this);
  memory_timer_ = nh_.createWallTimer(ros::WallDuration(params_.memory_every), &PipelineMonitorNode::on_memory_timer, this);
  write_timer_ =
      nh_.createWallTimer(ros::WallDuration(params_.write_every), [this](const ros::WallTimerEvent&) { write_report(); });
  ROS_INFO("pipeline_monitor: report %s every %.0f s, replay speed %.1f", params_.report.c_str(), params_.write_every,
           params_.speed);
}

PipelineMonitorNode::~PipelineMonitorNode() {
  try {
    write_report();
  } catch (...) {
  }
}

void PipelineMonitorNode::write_report() const {
  // Written beside and renamed, so a reader never sees half a report.
  const std::string partial = params_.report + ".partial";
  {
    std::ofstream out(partial);
    out << eval::to_json(account_.report()) << "\n";
    if (!out) {
      ROS_ERROR_THROTTLE(10.0, "pipeline_monitor: cannot write %s", partial.c_str());
      return;
    }
  }
  if (std::rename(partial.c_str(), params_.report.c_str()) != 0)
    ROS_ERROR_THROTTLE(10.0, "pipeline_monitor: cannot rename %s to %s", partial.c_str(), params_.report.c_str());
}

void PipelineMonitorNode::on_chunk(const bla_drone::EegChunk::ConstPtr& msg) {
  if (!(msg->sample_rate > 0) || !std::isfinite(msg->sample_rate)) return;
  account_.on_chunk(msg->first_sample, msg->n_samples, msg->sample_rate, seconds(ros::Time::now()));
}

void PipelineMonitorNode::on_event(const bla_drone::EegEvent::ConstPtr& msg) {
  if (msg->code == eeg::bci2a::code::kTrialStart) account_.on_trial_start(msg->sample);
  if (msg->code == eeg::bci2a::code::kRejectedTrial) account_.on_trial_rejected(msg->sample);
}

void PipelineMonitorNode::on_tokens(const bla_drone::BrainTokens::ConstPtr& msg) {
  account_.on_window(msg->window_end_sample, msg->window_kind == "cue", seconds(msg->header.stamp),
                     seconds(ros::Time::now()), msg->encode_ms, msg->true_class, msg->predicted_class);
}

void PipelineMonitorNode::on_action(const bla_drone::DroneAction::ConstPtr& msg) {
  // Scored against the mapping the decision names (its index in the 840), when it is one.
  std::optional<actions::Mapping> mapping;
  if (msg->mapping_index < actions::kNumMappings) mapping = actions::mapping_at(msg->mapping_index);
  account_.on_decision(msg->window_end_sample, seconds(msg->header.stamp), seconds(ros::Time::now()), msg->policy_ms,
                       mapping, actions::action_from_name(msg->action));
  decided_once_ = decided_once_ || msg->window_end_sample != 0;
}

void PipelineMonitorNode::on_diagnostics(const diagnostic_msgs::DiagnosticArray::ConstPtr& msg) {
  for (const diagnostic_msgs::DiagnosticStatus& status : msg->status) {
    std::map<std::string, double> totals;
    for (const diagnostic_msgs::KeyValue& kv : status.values) {
      const std::string suffix = " per second";
      if (kv.key.size() >= suffix.size() && kv.key.compare(kv.key.size() - suffix.size(), suffix.size(), suffix) == 0)
        continue;
      char* end = nullptr;
      const double value = std::strtod(kv.value.c_str(), &end);
      if (end != kv.value.c_str() && *end == '\0') totals[kv.key] = value;
    }
    if (!totals.empty()) account_.on_counters(status.hardware_id.empty() ? status.name : status.hardware_id, totals);
  }
}

void PipelineMonitorNode::on_memory_timer(const ros::WallTimerEvent&) {
  if (!decided_once_) return;  // start counts once the models are loaded and the first decision made
  for (const std::string& node : params_.nodes) {
    const std::string name = ros::names::resolve(node);
    int& pid = pids_[node];
    if (pid <= 0) pid = ros_graph::node_pid(name);
    const double kib = resident_kib(pid);
    if (kib > 0) account_.on_memory(node, kib);
    else pid = -1;  // gone (restarted?): look it up again
  }
}

}  // namespace bla::nodes
