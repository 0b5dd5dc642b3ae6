// The quadrotor simulation: Bullet world (one rigid body over a static ground plane, one
// thread, fixed dt), first-order motors, rotor forces at the rotor positions, drag, seeded
// gusts, ground effect and the flight status, around the controller of controller.cpp.
//
// Bullet clears applied forces once per stepSimulation call and applies nothing on an
// interpolated step, so every tick applies its forces and then calls stepSimulation(dt, 0)
// (maxSubSteps = 0: exactly one step of dt). The world is rebuilt on reset() so that no
// contact cache or solver state survives from one flight into the next: the same reset and
// commands give the same bits.
#include <btBulletDynamicsCommon.h>

#include <algorithm>
#include <cmath>
#include <string>
#include <utility>

#include "bla_drone/common/random.h"
#include "bla_drone/sim/controller.h"
#include "bla_drone/sim/quadrotor.h"

namespace bla::sim {

namespace {

constexpr double kGravity = 9.81;
constexpr double kPi = 3.14159265358979323846;
constexpr double kCrashTilt = 80.0 * kPi / 180.0;  // beyond this the drone cannot recover
constexpr double kLandedSpeed = 0.5;                // m/s: slower than this on the ground = landed
constexpr double kGroundEffectMax = 1.5;            // clamp of 1 / (1 - (r/4h)^2), as gym-pybullet-drones
constexpr double kGustTimeConstant = 2.0;           // s, Ornstein-Uhlenbeck correlation time

Eigen::Vector3d to_eigen(const btVector3& v) { return {v.x(), v.y(), v.z()}; }
btVector3 to_bt(const Eigen::Vector3d& v) {
  return btVector3(static_cast<btScalar>(v.x()), static_cast<btScalar>(v.y()), static_cast<btScalar>(v.z()));
}

// The physics rate is checked before the controller is built from its tick.
const WorldConfig& checked(const WorldConfig& world) {
  if (!(world.physics_rate >= 50 && world.physics_rate <= 10000))
    throw SimError("physics_rate " + std::to_string(world.physics_rate) + " Hz is outside 50..10000");
  return world;
}

}  // namespace

struct QuadrotorSim::Impl {
  WorldConfig world;
  double dt;
  QuadrotorController controller;
  const QuadrotorModel& model;          // the controller's
  double alpha_up = 0, alpha_down = 0;  // motor lag per tick: 1 - exp(-dt / tau)

  // Bullet (rebuilt on reset).
  std::unique_ptr<btDefaultCollisionConfiguration> collision_config;
  std::unique_ptr<btCollisionDispatcher> dispatcher;
  std::unique_ptr<btBroadphaseInterface> broadphase;
  std::unique_ptr<btSequentialImpulseConstraintSolver> solver;
  std::unique_ptr<btDiscreteDynamicsWorld> dynamics;
  std::unique_ptr<btCollisionShape> ground_shape;
  std::unique_ptr<btBoxShape> box_shape;
  std::unique_ptr<btCompoundShape> body_shape;
  std::unique_ptr<btRigidBody> ground;
  std::unique_ptr<btRigidBody> body;

  State state;
  FlightStatus status = FlightStatus::Landed;
  std::int64_t ticks = 0;
  bool contact = false;

  bla::common::SplitMix64 rng;  // gusts: the same sequence on every platform
  Eigen::Vector3d gust = Eigen::Vector3d::Zero();

  Impl(QuadrotorModel m, const WorldConfig& w, const ControlConfig& control)
      : world(checked(w)),
        dt(1.0 / world.physics_rate),
        controller(std::move(m), control, ControllerParams{}, dt),
        model(controller.model()) {
    alpha_up = 1 - std::exp(-dt / model.motor_time_constant_up);
    alpha_down = 1 - std::exp(-dt / model.motor_time_constant_down);
  }

  void teardown() {
    if (dynamics) {
      if (body) dynamics->removeRigidBody(body.get());
      if (ground) dynamics->removeRigidBody(ground.get());
    }
    body.reset();
    ground.reset();
    dynamics.reset();
    solver.reset();
    broadphase.reset();
    dispatcher.reset();
    collision_config.reset();
    body_shape.reset();
    box_shape.reset();
    ground_shape.reset();
  }

  void build_world(const Eigen::Vector3d& base_position, double yaw) {
    teardown();
    collision_config = std::make_unique<btDefaultCollisionConfiguration>();
    dispatcher = std::make_unique<btCollisionDispatcher>(collision_config.get());
    broadphase = std::make_unique<btDbvtBroadphase>();
    solver = std::make_unique<btSequentialImpulseConstraintSolver>();
    dynamics = std::make_unique<btDiscreteDynamicsWorld>(dispatcher.get(), broadphase.get(), solver.get(),
                                                         collision_config.get());
    dynamics->setGravity(btVector3(0, 0, static_cast<btScalar>(-kGravity)));

    ground_shape = std::make_unique<btStaticPlaneShape>(btVector3(0, 0, 1), 0);
    btRigidBody::btRigidBodyConstructionInfo ground_info(0, nullptr, ground_shape.get());
    ground_info.m_friction = 0.8f;
    ground_info.m_restitution = 0.0f;
    ground = std::make_unique<btRigidBody>(ground_info);
    dynamics->addRigidBody(ground.get());

    // The body frame of Bullet is the centre of mass; the collision box sits around the
    // base_link origin, so it is a child of a compound shape shifted by -com.
    box_shape = std::make_unique<btBoxShape>(to_bt(model.body_half_extents));
    body_shape = std::make_unique<btCompoundShape>(false, 1);
    btTransform child;
    child.setIdentity();
    child.setOrigin(to_bt(-model.center_of_mass));
    body_shape->addChildShape(child, box_shape.get());
    // Principal inertia: the model is symmetric about its x-z and y-z planes, so the
    // off-diagonal terms are zero (or negligible) in body axes.
    const Eigen::Matrix3d& inertia = model.inertia;
    const btVector3 local_inertia(static_cast<btScalar>(inertia(0, 0)), static_cast<btScalar>(inertia(1, 1)),
                                  static_cast<btScalar>(inertia(2, 2)));
    btRigidBody::btRigidBodyConstructionInfo info(static_cast<btScalar>(model.mass), nullptr, body_shape.get(),
                                                  local_inertia);
    info.m_friction = 0.8f;
    info.m_restitution = 0.0f;
    const Eigen::Quaterniond q(Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()));
    btTransform start;
    start.setIdentity();
    start.setRotation(btQuaternion(static_cast<btScalar>(q.x()), static_cast<btScalar>(q.y()),
                                   static_cast<btScalar>(q.z()), static_cast<btScalar>(q.w())));
    start.setOrigin(to_bt(base_position + q * model.center_of_mass));
    info.m_startWorldTransform = start;
    body = std::make_unique<btRigidBody>(info);
    body->setActivationState(DISABLE_DEACTIVATION);
    body->setSleepingThresholds(0, 0);
    body->setDamping(0, 0);
    dynamics->addRigidBody(body.get());
  }

  void read_state() {
    const btTransform& t = body->getWorldTransform();
    const btQuaternion q = t.getRotation();
    state.orientation = Eigen::Quaterniond(q.w(), q.x(), q.y(), q.z()).normalized();
    const Eigen::Matrix3d R = state.orientation.toRotationMatrix();
    const Eigen::Vector3d com = to_eigen(t.getOrigin());
    const Eigen::Vector3d omega_world = to_eigen(body->getAngularVelocity());
    const Eigen::Vector3d com_to_base = -(R * model.center_of_mass);
    state.position = com + com_to_base;
    state.velocity = to_eigen(body->getLinearVelocity()) + omega_world.cross(com_to_base);
    state.angular_velocity = R.transpose() * omega_world;
  }

  bool ground_contact() const {
    const int n = dispatcher->getNumManifolds();
    for (int i = 0; i < n; ++i) {
      const btPersistentManifold* m = dispatcher->getManifoldByIndexInternal(i);
      for (int c = 0; c < m->getNumContacts(); ++c)
        if (m->getContactPoint(c).getDistance() < 0.002f) return true;
    }
    return false;
  }

  double resting_height() const { return model.body_half_extents.z(); }

  void reset(const Eigen::Vector3d& position, double yaw) {
    Eigen::Vector3d p = position;
    const bool on_ground = p.z() <= resting_height() + 0.02;
    if (on_ground) p.z() = resting_height();
    build_world(p, yaw);
    ticks = 0;
    state = State{};
    read_state();
    state.time = 0;
    const double w0 = on_ground ? 0.0 : model.hover_rotor_speed();
    state.rotor_speeds.fill(w0);
    controller.reset(state.position, yaw, w0);
    status = on_ground ? FlightStatus::Landed : FlightStatus::Flying;
    contact = false;
    rng = bla::common::SplitMix64(world.seed);
    gust.setZero();
  }

  void step() {
    controller.update_command(state.time);
    if (status == FlightStatus::Landed && controller.climb_commanded()) {
      status = FlightStatus::Flying;  // take off
      controller.take_off(state);
    }
    const std::array<double, 4>& rotor_command = status == FlightStatus::Flying
                                                     ? controller.fly(state)
                                                     : controller.idle(state, status == FlightStatus::Landed);

    // Motors: first-order lag, faster spinning up than down.
    for (std::size_t i = 0; i < 4; ++i) {
      double& w = state.rotor_speeds[i];
      const double a = rotor_command[i] > w ? alpha_up : alpha_down;
      w = std::clamp(w + (rotor_command[i] - w) * a, 0.0, model.max_rotor_speed);
      double& angle = state.rotor_angles[i];
      angle = std::fmod(angle + model.rotors[i].spin * w * dt, 2 * kPi);
      if (angle < 0) angle += 2 * kPi;
    }

    // Wind: mean along +x plus an Ornstein-Uhlenbeck gust (vertical gusts a third).
    if (world.wind_gust > 0) {
      const double decay = std::exp(-dt / kGustTimeConstant);
      const double kick = world.wind_gust * std::sqrt(1 - decay * decay);
      for (int k = 0; k < 3; ++k) gust[k] = decay * gust[k] + kick * rng.normal() * (k == 2 ? 1.0 / 3 : 1.0);
    }

    // Forces, in Bullet's convention: world-frame force at a world-frame offset from the COM.
    const Eigen::Matrix3d R = state.orientation.toRotationMatrix();
    const Eigen::Vector3d com_world = state.position + R * model.center_of_mass;
    double yaw_torque = 0;
    for (std::size_t i = 0; i < 4; ++i) {
      const double w2 = state.rotor_speeds[i] * state.rotor_speeds[i];
      const Eigen::Vector3d arm = R * (model.rotors[i].position - model.center_of_mass);
      double factor = 1;
      if (world.ground_effect) {
        const double h = com_world.z() + arm.z();  // rotor height above the ground plane
        const double x = h > 1e-3 ? model.rotor_radius / (4 * h) : 1.0;
        factor = x * x < 1 - 1 / kGroundEffectMax ? 1 / (1 - x * x) : kGroundEffectMax;
      }
      const Eigen::Vector3d f = R.col(2) * (model.thrust_coefficient * w2 * factor);
      body->applyForce(to_bt(f), to_bt(arm));
      // A counter-clockwise rotor (spin +1) drags the body clockwise (-z).
      yaw_torque -= model.rotors[i].spin * model.torque_coefficient * w2;
    }
    body->applyTorque(to_bt(R.col(2) * yaw_torque));
    const Eigen::Vector3d air = wind_velocity();
    body->applyCentralForce(to_bt(-model.linear_drag * (state.velocity - air)));

    const Eigen::Vector3d v_before = state.velocity;
    dynamics->stepSimulation(static_cast<btScalar>(dt), 0);
    ++ticks;
    state.time = static_cast<double>(ticks) * dt;
    read_state();
    contact = ground_contact();

    // Status.
    if (status != FlightStatus::Crashed) {
      const double tilt = std::acos(std::clamp(state.orientation.toRotationMatrix()(2, 2), -1.0, 1.0));
      if (tilt > kCrashTilt) {
        status = FlightStatus::Crashed;
      } else if (contact) {
        if (status == FlightStatus::Flying && v_before.norm() > world.crash_speed) {
          status = FlightStatus::Crashed;
        } else if (status == FlightStatus::Flying && state.velocity.norm() < kLandedSpeed &&
                   controller.position_setpoint().z() < state.position.z() + 0.02) {
          status = FlightStatus::Landed;  // the controller was taking it down
        }
      }
    }
  }

  Eigen::Vector3d wind_velocity() const { return Eigen::Vector3d(world.wind_mean, 0, 0) + gust; }
};

QuadrotorSim::QuadrotorSim(QuadrotorModel model, WorldConfig world, ControlConfig control)
    : impl_(std::make_unique<Impl>(std::move(model), world, control)) {
  impl_->reset(Eigen::Vector3d(0, 0, 0), 0);
}

QuadrotorSim::~QuadrotorSim() {
  if (impl_) impl_->teardown();
}

void QuadrotorSim::reset(const Eigen::Vector3d& position, double yaw) { impl_->reset(position, yaw); }

void QuadrotorSim::set_action(const std::array<std::uint8_t, 3>& tokens) {
  set_velocity_command(command_from_action(tokens, impl_->controller.control()));
}

void QuadrotorSim::set_velocity_command(const VelocityCommand& command) {
  impl_->controller.set_command(command, impl_->state.time);
}

void QuadrotorSim::step() { impl_->step(); }

void QuadrotorSim::advance(double seconds) {
  const auto n = static_cast<std::int64_t>(std::llround(seconds * impl_->world.physics_rate));
  for (std::int64_t i = 0; i < n; ++i) impl_->step();
}

const State& QuadrotorSim::state() const { return impl_->state; }
FlightStatus QuadrotorSim::status() const { return impl_->status; }
const VelocityCommand& QuadrotorSim::active_command() const { return impl_->controller.active_command(); }
bool QuadrotorSim::command_timed_out() const { return impl_->controller.command_timed_out(); }
const QuadrotorModel& QuadrotorSim::model() const { return impl_->model; }
const ControlConfig& QuadrotorSim::control() const { return impl_->controller.control(); }
const WorldConfig& QuadrotorSim::world() const { return impl_->world; }
double QuadrotorSim::dt() const { return impl_->dt; }
const Eigen::Vector3d& QuadrotorSim::position_setpoint() const { return impl_->controller.position_setpoint(); }
double QuadrotorSim::yaw_setpoint() const { return impl_->controller.yaw_setpoint(); }
Eigen::Vector3d QuadrotorSim::wind_velocity() const { return impl_->wind_velocity(); }
bool QuadrotorSim::in_ground_contact() const { return impl_->contact; }
bool QuadrotorSim::rotor_saturated() const { return impl_->controller.rotor_saturated(); }

}  // namespace bla::sim
