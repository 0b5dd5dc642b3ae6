#include "bla_drone/ros/params.h"

namespace bla::ros_params {

namespace {

bool as_number(const XmlRpc::XmlRpcValue& v, double& out) {
  if (v.getType() == XmlRpc::XmlRpcValue::TypeDouble) {
    out = static_cast<double>(const_cast<XmlRpc::XmlRpcValue&>(v));
    return true;
  }
  if (v.getType() == XmlRpc::XmlRpcValue::TypeInt) {
    out = static_cast<int>(const_cast<XmlRpc::XmlRpcValue&>(v));
    return true;
  }
  return false;
}

}  // namespace

double number_param(const ros::NodeHandle& nh, const std::string& name, double fallback) {
  XmlRpc::XmlRpcValue v;
  if (!nh.getParam(name, v)) return fallback;
  double out = 0;
  if (!as_number(v, out)) throw ParamError("parameter ~" + name + " must be a number");
  return out;
}

bool bool_param(const ros::NodeHandle& nh, const std::string& name, bool fallback) {
  XmlRpc::XmlRpcValue v;
  if (!nh.getParam(name, v)) return fallback;
  if (v.getType() != XmlRpc::XmlRpcValue::TypeBoolean)
    throw ParamError("parameter ~" + name + " must be true or false");
  return static_cast<bool>(v);
}

Eigen::Vector3d vector_param(const ros::NodeHandle& nh, const std::string& name,
                             const Eigen::Vector3d& fallback) {
  XmlRpc::XmlRpcValue v;
  if (!nh.getParam(name, v)) return fallback;
  const std::string what = "parameter ~" + name + " must be a list of three numbers [x, y, z]";
  if (v.getType() != XmlRpc::XmlRpcValue::TypeArray || v.size() != 3) throw ParamError(what);
  Eigen::Vector3d out;
  for (int i = 0; i < 3; ++i)
    if (!as_number(v[i], out[i])) throw ParamError(what);
  return out;
}

}  // namespace bla::ros_params
