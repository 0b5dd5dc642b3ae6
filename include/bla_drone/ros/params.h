// Typed reading of private parameters for the nodes: a missing parameter keeps the
// default, a parameter of the wrong type throws ParamError naming it, so a node can log one
// line and exit.
#pragma once

#include <ros/node_handle.h>

#include <Eigen/Core>
#include <stdexcept>
#include <string>

#include "bla_drone/common/error.h"

namespace bla::ros_params {

class ParamError : public bla::Error {
 public:
  using bla::Error::Error;
};

// An int or a double.
double number_param(const ros::NodeHandle& nh, const std::string& name, double fallback);
bool bool_param(const ros::NodeHandle& nh, const std::string& name, bool fallback);
// A list of three numbers [x, y, z].
Eigen::Vector3d vector_param(const ros::NodeHandle& nh, const std::string& name,
                             const Eigen::Vector3d& fallback);

}  // namespace bla::ros_params
