// The quadrotor model from the URDF: urdfdom for links, joints, mass and inertia; tinyxml2
// for the <bla_rotors> (constants) and <bla_rotor> (one per rotor joint) extension elements,
// which urdfdom skips. Also the small free functions of model.h.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <map>
#include <sstream>
#include <tinyxml2.h>
#include <urdf_parser/urdf_parser.h>

#include "bla_drone/sim/model.h"

namespace bla::sim {

namespace {

constexpr double kGravity = 9.81;

[[noreturn]] void fail(const std::string& path, const std::string& what) {
  throw SimError(path + ": " + what);
}

// A positive finite attribute of a bla element; names the element and attribute when absent.
double positive_attribute(const std::string& path, const tinyxml2::XMLElement* e, const char* element,
                          const char* name) {
  double v = 0;
  if (e->QueryDoubleAttribute(name, &v) != tinyxml2::XML_SUCCESS)
    fail(path, std::string("<") + element + "> lacks a numeric attribute '" + name + "'");
  if (!(v > 0) || !std::isfinite(v))
    fail(path, std::string("<") + element + "> attribute '" + name + "' is " + std::to_string(v) +
                   ", expected > 0");
  return v;
}

struct LinkPose {
  Eigen::Vector3d p = Eigen::Vector3d::Zero();
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
};

Eigen::Vector3d to_eigen(const urdf::Vector3& v) { return {v.x, v.y, v.z}; }
Eigen::Matrix3d to_eigen(const urdf::Rotation& r) {
  return Eigen::Quaterniond(r.w, r.x, r.y, r.z).normalized().toRotationMatrix();
}

// The pose of `link` in the root link's frame, at zero joint angles (rotors are axisymmetric,
// so their angle changes neither the centre of mass nor, to first order, the inertia).
LinkPose pose_in_root(const std::string& path, const urdf::ModelInterface& model, const std::string& link,
                      int depth = 0) {
  if (depth > 64) fail(path, "the chain of links above '" + link + "' is more than 64 deep");
  const auto l = model.getLink(link);
  if (!l || !l->parent_joint) return {};
  const LinkPose parent = pose_in_root(path, model, l->parent_joint->parent_link_name, depth + 1);
  const auto& t = l->parent_joint->parent_to_joint_origin_transform;
  LinkPose out;
  out.R = parent.R * to_eigen(t.rotation);
  out.p = parent.p + parent.R * to_eigen(t.position);
  return out;
}

// URDFs nest a few levels (robot, link, inertial, origin). urdfdom's XML parser (TinyXML 1)
// takes time quadratic in the nesting depth (30,000 levels: 6 s) before tinyxml2, which stops
// at 100 (Debian's 9.0), is asked, so deeper documents are refused before either sees them.
constexpr int kMaxXmlNesting = 64;

// Throws naming the line where elements nest deeper than kMaxXmlNesting. A linear scan of the
// tags (comments, declarations, CDATA and quoted attribute values skipped); malformed XML is
// the parsers' to report.
void check_xml_nesting(const std::string& path, const std::string& xml) {
  int depth = 0, line = 1;
  std::size_t i = 0;
  auto skip_to = [&](const char* end) {
    const std::size_t e = xml.find(end, i);
    const std::size_t stop = e == std::string::npos ? xml.size() : e + std::strlen(end);
    line += static_cast<int>(std::count(xml.begin() + static_cast<std::ptrdiff_t>(i),
                                        xml.begin() + static_cast<std::ptrdiff_t>(stop), '\n'));
    i = stop;
  };
  while (i < xml.size()) {
    const char c = xml[i];
    if (c != '<') {
      if (c == '\n') ++line;
      ++i;
      continue;
    }
    if (xml.compare(i, 4, "<!--") == 0) {
      skip_to("-->");
    } else if (xml.compare(i, 9, "<![CDATA[") == 0) {
      skip_to("]]>");
    } else if (xml.compare(i, 2, "<?") == 0 || xml.compare(i, 2, "<!") == 0) {
      skip_to(">");
    } else if (xml.compare(i, 2, "</") == 0) {
      --depth;
      skip_to(">");
    } else {
      const int at_line = line;
      char quote = 0;
      std::size_t j = i + 1;
      for (; j < xml.size() && (quote || xml[j] != '>'); ++j) {
        if (xml[j] == '\n') ++line;
        if (quote && xml[j] == quote) quote = 0;
        else if (!quote && (xml[j] == '"' || xml[j] == '\'')) quote = xml[j];
      }
      if (j < xml.size() && xml[j - 1] != '/' && ++depth > kMaxXmlNesting)
        fail(path, "XML elements nested more than " + std::to_string(kMaxXmlNesting) + " deep at line " +
                       std::to_string(at_line));
      i = j + 1;
    }
  }
}

}  // namespace

double QuadrotorModel::hover_rotor_speed() const {
  if (!(thrust_coefficient > 0)) return 0;
  return std::sqrt(mass * kGravity / (4.0 * thrust_coefficient));
}

double State::yaw() const {
  // ZYX yaw of the body x axis projected on the ground (robust at any roll/pitch short of 90 deg).
  const Eigen::Vector3d x = orientation * Eigen::Vector3d::UnitX();
  return std::atan2(x.y(), x.x());
}

const char* to_string(FlightStatus s) {
  switch (s) {
    case FlightStatus::Flying: return "flying";
    case FlightStatus::Landed: return "landed";
    case FlightStatus::Crashed: return "crashed";
  }
  return "unknown";
}

QuadrotorModel load_quadrotor_urdf(const std::string& path) {
  std::string xml;
  {
    std::ifstream in(path, std::ios::binary);
    if (!in) fail(path, "cannot open the URDF file");
    std::stringstream buf;
    buf << in.rdbuf();
    xml = buf.str();
  }
  check_xml_nesting(path, xml);
  const urdf::ModelInterfaceSharedPtr urdf_model = urdf::parseURDF(xml);
  if (!urdf_model) fail(path, "urdfdom could not parse the <robot> (malformed URDF)");

  QuadrotorModel m;
  m.source = path;
  const auto root = urdf_model->getRoot();
  if (!root) fail(path, "the URDF has no root link");
  m.base_link = root->name;

  // Mass, centre of mass and inertia of all links together.
  double mass = 0;
  Eigen::Vector3d moment = Eigen::Vector3d::Zero();
  struct Part {
    double m;
    Eigen::Vector3d c;
    Eigen::Matrix3d I;  // about its own centre of mass, in base_link axes
  };
  std::vector<Part> parts;
  for (const auto& [name, link] : urdf_model->links_) {
    if (!link->inertial) continue;
    const auto& in = *link->inertial;
    if (!(in.mass >= 0)) fail(path, "link '" + name + "' <inertial><mass> is negative");
    const LinkPose pose = pose_in_root(path, *urdf_model, name);
    Eigen::Matrix3d I_local;
    I_local << in.ixx, in.ixy, in.ixz, in.ixy, in.iyy, in.iyz, in.ixz, in.iyz, in.izz;
    const Eigen::Matrix3d R = pose.R * to_eigen(in.origin.rotation);
    Part part{in.mass, pose.p + pose.R * to_eigen(in.origin.position), R * I_local * R.transpose()};
    mass += part.m;
    moment += part.m * part.c;
    parts.push_back(part);
  }
  if (!(mass > 0)) fail(path, "no link has an <inertial> with a positive <mass>");
  m.mass = mass;
  m.center_of_mass = moment / mass;
  m.inertia.setZero();
  for (const Part& p : parts) {
    const Eigen::Vector3d d = p.c - m.center_of_mass;  // parallel-axis theorem
    m.inertia += p.I + p.m * (d.squaredNorm() * Eigen::Matrix3d::Identity() - d * d.transpose());
  }
  if (!(m.inertia(0, 0) > 0 && m.inertia(1, 1) > 0 && m.inertia(2, 2) > 0))
    fail(path, "the links' <inertia> add up to a non-positive diagonal");

  // Collision box of the root link.
  if (root->collision && root->collision->geometry &&
      root->collision->geometry->type == urdf::Geometry::BOX) {
    const auto box = std::dynamic_pointer_cast<urdf::Box>(root->collision->geometry);
    m.body_half_extents = 0.5 * to_eigen(box->dim);
  } else {
    fail(path, "link '" + root->name + "' needs a <collision> with a <box> (the body's collision shape)");
  }

  // The extension elements.
  tinyxml2::XMLDocument doc;
  if (doc.Parse(xml.c_str(), xml.size()) != tinyxml2::XML_SUCCESS)
    fail(path, std::string("XML error: ") + doc.ErrorStr());
  const tinyxml2::XMLElement* robot = doc.FirstChildElement("robot");
  if (!robot) fail(path, "missing element <robot>");
  const tinyxml2::XMLElement* constants = robot->FirstChildElement("bla_rotors");
  if (!constants) fail(path, "missing element <bla_rotors> (rotor constants)");
  m.thrust_coefficient = positive_attribute(path, constants, "bla_rotors", "thrust_coefficient");
  m.torque_coefficient = positive_attribute(path, constants, "bla_rotors", "torque_coefficient");
  m.motor_time_constant_up = positive_attribute(path, constants, "bla_rotors", "time_constant_up");
  m.motor_time_constant_down = positive_attribute(path, constants, "bla_rotors", "time_constant_down");
  m.max_rotor_speed = positive_attribute(path, constants, "bla_rotors", "max_speed");
  m.rotor_radius = positive_attribute(path, constants, "bla_rotors", "radius");
  m.linear_drag = 0;
  if (constants->Attribute("linear_drag")) {
    if (constants->QueryDoubleAttribute("linear_drag", &m.linear_drag) != tinyxml2::XML_SUCCESS ||
        !(m.linear_drag >= 0))
      fail(path, "<bla_rotors> attribute 'linear_drag' must be a number >= 0");
  }

  std::map<std::string, int> spin_of_joint;
  int n_elements = 0;
  for (const tinyxml2::XMLElement* e = robot->FirstChildElement("bla_rotor"); e;
       e = e->NextSiblingElement("bla_rotor")) {
    ++n_elements;
    const char* joint = e->Attribute("joint");
    if (!joint || !*joint) fail(path, "<bla_rotor> #" + std::to_string(n_elements) + " lacks the attribute 'joint'");
    int spin = 0;
    if (e->QueryIntAttribute("spin", &spin) != tinyxml2::XML_SUCCESS || (spin != 1 && spin != -1))
      fail(path, std::string("<bla_rotor joint=\"") + joint + "\"> needs spin=\"1\" or spin=\"-1\"");
    const auto j = urdf_model->getJoint(joint);
    if (!j) fail(path, std::string("<bla_rotor joint=\"") + joint + "\"> names no <joint> of the URDF");
    if (j->type != urdf::Joint::CONTINUOUS)
      fail(path, std::string("<bla_rotor joint=\"") + joint + "\">: the joint is not continuous");
    if (!spin_of_joint.emplace(joint, spin).second)
      fail(path, std::string("two <bla_rotor> elements name joint ") + joint);
  }
  // Every continuous joint is a propeller and needs its element.
  std::vector<urdf::JointSharedPtr> rotor_joints;
  for (const auto& [name, joint] : urdf_model->joints_) {
    if (joint->type != urdf::Joint::CONTINUOUS) continue;
    if (!spin_of_joint.count(name)) fail(path, "continuous joint '" + name + "' has no <bla_rotor joint=\"" + name + "\"> element");
    rotor_joints.push_back(joint);
  }
  if (rotor_joints.size() != 4)
    fail(path, "found " + std::to_string(rotor_joints.size()) +
                   " rotors (continuous joints with a <bla_rotor> element), expected 4");
  // Keep the order of the <bla_rotor> elements (rotor_0..3 by convention), not the map's.
  int index = 0;
  for (const tinyxml2::XMLElement* e = robot->FirstChildElement("bla_rotor"); e;
       e = e->NextSiblingElement("bla_rotor"), ++index) {
    const auto j = urdf_model->getJoint(e->Attribute("joint"));
    Rotor& r = m.rotors[static_cast<std::size_t>(index)];
    r.joint = j->name;
    r.link = j->child_link_name;
    r.spin = spin_of_joint.at(j->name);
    if (j->parent_link_name != m.base_link)
      fail(path, "rotor joint '" + j->name + "' must hang from " + m.base_link);
    r.position = to_eigen(j->parent_to_joint_origin_transform.position);
    const Eigen::Vector3d axis = pose_in_root(path, *urdf_model, r.link).R * to_eigen(j->axis);
    if (axis.normalized().dot(Eigen::Vector3d::UnitZ()) < 0.99)
      fail(path, "rotor joint '" + j->name + "' <axis> must point along base_link z");
  }
  int spin_sum = 0;
  for (const Rotor& r : m.rotors) spin_sum += r.spin;
  if (spin_sum != 0) fail(path, "<bla_rotor> spins must be two +1 and two -1 (yaw authority)");
  return m;
}

void validate_action_tokens(const std::vector<int>& tokens) {
  if (tokens.size() != 3)
    throw SimError("action has " + std::to_string(tokens.size()) + " token" + (tokens.size() == 1 ? "" : "s") +
                   ", expected 3");
  for (std::size_t i = 0; i < tokens.size(); ++i)
    if (tokens[i] < 0 || tokens[i] > 2)
      throw SimError("token " + std::to_string(i) + " is " + std::to_string(tokens[i]) + ", expected 0..2");
}

VelocityCommand command_from_action(const std::array<std::uint8_t, 3>& tokens, const ControlConfig& config) {
  validate_action_tokens({tokens[0], tokens[1], tokens[2]});
  // Token 0 = negative, 1 = neutral, 2 = positive on each axis.
  const auto sign = [](std::uint8_t t) { return static_cast<double>(static_cast<int>(t) - 1); };
  VelocityCommand c;
  c.forward = sign(tokens[0]) * config.action_speed;
  c.yaw_rate = sign(tokens[1]) * config.action_yaw_rate;
  c.vertical = sign(tokens[2]) * config.action_climb_rate;
  c.hold = tokens[0] == 1 && tokens[1] == 1 && tokens[2] == 1;
  return c;
}

}  // namespace bla::sim
