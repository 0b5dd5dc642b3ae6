// pipeline_monitor: watches a running pipeline from outside and keeps the soak run's account
// (bla::eval::SoakAccount, eval/soak.h): eeg/raw (sample-index gaps, replay drift),
// eeg/events (trial starts), bla/brain_tokens and bla/action (windows, decisions, latency per
// stage from the acquisition stamps), /diagnostics (every node's counters) and each node's
// resident memory (its pid through the node's XML-RPC getPid, then /proc/PID/status). It
// writes the report as JSON every `write_every` seconds and when it shuts down, so the file is
// complete when the launch around it ends. scripts/soak starts it beside pipeline.launch.
//
// Private parameters: report (path of the JSON report, required), speed (1: the replay speed
// the drift is judged against), write_every (5 s), memory_every (2 s), nodes (["eeg_replay",
// "eeg_encoder", "bla_policy", "mapping_server", "quadrotor_sim", "dashboard"]: whose memory
// to read; names relative to the monitor's namespace).
#pragma once

#include <diagnostic_msgs/DiagnosticArray.h>
#include <ros/node_handle.h>

#include <map>
#include <string>
#include <vector>

#include "bla_drone/BrainTokens.h"
#include "bla_drone/DroneAction.h"
#include "bla_drone/EegChunk.h"
#include "bla_drone/EegEvent.h"
#include "bla_drone/eval/soak.h"

namespace bla::nodes {

class PipelineMonitorNode {
 public:
  // Throws bla::ros_params::ParamError naming a bad parameter.
  PipelineMonitorNode(ros::NodeHandle nh, ros::NodeHandle pnh);
  // Writes the report (also called by the destructor).
  void write_report() const;
  ~PipelineMonitorNode();

 private:
  struct Params {
    std::string report;
    double speed = 1.0, write_every = 5.0, memory_every = 2.0;
    std::vector<std::string> nodes{"eeg_replay", "eeg_encoder", "bla_policy", "mapping_server", "quadrotor_sim",
                                   "dashboard"};
  };
  static Params read_params(const ros::NodeHandle& pnh);

  void on_chunk(const bla_drone::EegChunk::ConstPtr& msg);
  void on_event(const bla_drone::EegEvent::ConstPtr& msg);
  void on_tokens(const bla_drone::BrainTokens::ConstPtr& msg);
  void on_action(const bla_drone::DroneAction::ConstPtr& msg);
  void on_diagnostics(const diagnostic_msgs::DiagnosticArray::ConstPtr& msg);
  void on_memory_timer(const ros::WallTimerEvent&);

  ros::NodeHandle nh_, pnh_;
  Params params_;
  eval::SoakAccount account_;
  bool decided_once_ = false;          // memory is read from the first decision on: models loaded
  std::map<std::string, int> pids_;    // node -> pid, looked up once it is registered
  ros::Subscriber raw_sub_, events_sub_, tokens_sub_, action_sub_, diagnostics_sub_;
  ros::WallTimer memory_timer_, write_timer_;
};

// A process's resident set size in KiB from /proc (0 when it is gone).
double resident_kib(int pid);

}  // namespace bla::nodes
