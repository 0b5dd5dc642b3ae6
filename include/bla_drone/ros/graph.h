// Facts about the running ROS graph that the pipeline monitor and the rostests ask of it.
#pragma once

#include <string>

namespace bla::ros_graph {

// The process id of the node `node_name` (a resolved name, "/eeg_encoder"), asked over its
// XML-RPC API (the master's lookupNode, then the node's getPid); -1 when it is not
// registered or does not answer.
int node_pid(const std::string& node_name);

}  // namespace bla::ros_graph
