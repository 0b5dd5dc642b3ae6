#include "bla_drone/ros/graph.h"

#include <ros/master.h>
#include <ros/network.h>
#include <ros/this_node.h>
#include <xmlrpcpp/XmlRpcClient.h>

#include <cstdint>

namespace bla::ros_graph {

int node_pid(const std::string& node_name) {
  XmlRpc::XmlRpcValue args, result, payload;
  args[0] = ros::this_node::getName();
  args[1] = node_name;
  if (!ros::master::execute("lookupNode", args, result, payload, false) ||
      payload.getType() != XmlRpc::XmlRpcValue::TypeString)
    return -1;
  std::string host;
  std::uint32_t port = 0;
  if (!ros::network::splitURI(static_cast<std::string>(payload), host, port)) return -1;
  XmlRpc::XmlRpcClient client(host.c_str(), static_cast<int>(port), "/");
  XmlRpc::XmlRpcValue call_args, answer;
  call_args[0] = ros::this_node::getName();
  if (!client.execute("getPid", call_args, answer) || answer.getType() != XmlRpc::XmlRpcValue::TypeArray ||
      answer.size() < 3 || answer[2].getType() != XmlRpc::XmlRpcValue::TypeInt)
    return -1;
  return static_cast<int>(answer[2]);
}

}  // namespace bla::ros_graph
