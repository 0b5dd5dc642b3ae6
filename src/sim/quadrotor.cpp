// The quadrotor simulation: Bullet world (one rigid body over a static ground plane, one
// thread, fixed dt), first-order motors, rotor forces at the rotor positions, drag, seeded
// gusts, ground effect, and the cascaded controller with its safety rules.
//
// Bullet clears applied forces once per stepSimulation call and applies nothing on an
// interpolated step, so every tick applies its forces and then calls stepSimulation(dt, 0)
// (maxSubSteps = 0: exactly one step of dt). The world is rebuilt on reset() so that no
// contact cache or solver state survives from one flight into the next: the same reset and
// commands give the same bits.
#include <btBulletDynamicsCommon.h>

#include <algorithm>
#include <cmath>

#include "bla_drone/common/random.h"
#include "bla_drone/sim/quadrotor.h"

namespace bla::sim {

namespace {

constexpr double kGravity = 9.81;
constexpr double kPi = 3.14159265358979323846;
constexpr double kCrashTilt = 80.0 * kPi / 180.0;  // beyond this the drone cannot recover
constexpr double kLandedSpeed = 0.5;                // m/s: slower than this on the ground = landed
constexpr double kGroundEffectMax = 1.5;            // clamp of 1 / (1 - (r/4h)^2), as gym-pybullet-drones
constexpr double kGustTimeConstant = 2.0;           // s, Ornstein-Uhlenbeck correlation time
constexpr double kFenceBrake = 1.0;                 // m/s^2: setpoint deceleration towards a fence
constexpr double kLeash = 1.0;                      // m: the setpoint never runs further ahead

// Controller gains (per axis x, y, z of the world for the translational loops; body x, y, z
// for attitude and rate). Chosen as a cascade with each loop ~2-3x faster than the one
// outside it and the rate loop below the motors' 1/0.025 s = 40 rad/s.
const Eigen::Vector3d kPosP(1.2, 1.2, 1.5);      // 1/s: position error -> velocity
const Eigen::Vector3d kVelP(3.0, 3.0, 4.0);      // 1/s: velocity error -> acceleration
const Eigen::Vector3d kVelI(0.5, 0.5, 2.0);      // 1/s^2
const Eigen::Vector3d kAttP(12.0, 12.0, 3.0);     // 1/s: attitude error -> body rate
const Eigen::Vector3d kRateP(30.0, 30.0, 8.0);   // 1/s: rate error -> angular acceleration
constexpr double kIntegralMax = 2.0;              // m/s of accumulated velocity error per axis
const Eigen::Vector3d kRefAccel(2.5, 2.5, 2.0);  // m/s^2, most acceleration of the setpoint
constexpr double kRefTimeConstant = 0.3;          // s, setpoint velocity filter

Eigen::Vector3d to_eigen(const btVector3& v) { return {v.x(), v.y(), v.z()}; }
btVector3 to_bt(const Eigen::Vector3d& v) {
  return btVector3(static_cast<btScalar>(v.x()), static_cast<btScalar>(v.y()), static_cast<btScalar>(v.z()));
}

double wrap_angle(double a) {
  a = std::fmod(a + kPi, 2 * kPi);
  if (a < 0) a += 2 * kPi;
  return a - kPi;
}

Eigen::Vector3d vee(const Eigen::Matrix3d& m) { return {m(2, 1), m(0, 2), m(1, 0)}; }

}  // namespace

struct QuadrotorSim::Impl {
  QuadrotorModel model;
  WorldConfig world;
  ControlConfig control;
  double dt = 1.0 / 240;
  double alpha_up = 0, alpha_down = 0;  // motor lag per tick: 1 - exp(-dt / tau)
  Eigen::Matrix4d mixer_inverse;        // [T, tau_x, tau_y, tau_z] -> rotor speed^2
  Eigen::Matrix4d mixer;
  Eigen::Matrix3d inertia;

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

  VelocityCommand command;
  bool have_command = false;
  double command_stamp = 0;
  VelocityCommand active;
  bool timed_out = true;

  Eigen::Vector3d p_ref = Eigen::Vector3d::Zero();
  Eigen::Vector3d v_ref = Eigen::Vector3d::Zero();
  double yaw_ref = 0;
  Eigen::Vector3d vel_integral = Eigen::Vector3d::Zero();
  bool holding = false;
  std::array<double, 4> rotor_command{};

  bla::common::SplitMix64 rng;  // gusts: the same sequence on every platform
  Eigen::Vector3d gust = Eigen::Vector3d::Zero();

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
    rotor_command.fill(w0);
    status = on_ground ? FlightStatus::Landed : FlightStatus::Flying;
    contact = false;
    command = VelocityCommand{};
    command.hold = true;
    have_command = false;
    command_stamp = 0;
    active = command;
    timed_out = true;
    p_ref = state.position;
    yaw_ref = wrap_angle(yaw);
    vel_integral.setZero();
    v_ref.setZero();
    holding = false;
    rng = bla::common::SplitMix64(world.seed);
    gust.setZero();
  }

  // ------------------------------------------------------------------ controller

  // Clamps a command to the configured limits.
  VelocityCommand limited(VelocityCommand c) const {
    const double h = std::hypot(c.forward, c.lateral);
    if (h > control.max_speed) {
      c.forward *= control.max_speed / h;
      c.lateral *= control.max_speed / h;
    }
    c.vertical = std::clamp(c.vertical, -control.max_speed, control.max_speed);
    c.yaw_rate = std::clamp(c.yaw_rate, -control.max_yaw_rate, control.max_yaw_rate);
    if (!std::isfinite(c.forward) || !std::isfinite(c.lateral) || !std::isfinite(c.vertical) ||
        !std::isfinite(c.yaw_rate))
      c = VelocityCommand{0, 0, 0, 0, true};
    return c;
  }

  void update_command() {
    timed_out = !have_command || state.time - command_stamp > control.command_timeout + 1e-9;
    if (timed_out) {
      active = VelocityCommand{};
      active.hold = true;
    } else {
      active = command;
    }
  }

  // Position/velocity/attitude/rate cascade -> rotor speed commands.
  void control_tick() {
    const Eigen::Vector3d& p = state.position;
    const Eigen::Matrix3d R = state.orientation.toRotationMatrix();
    const double yaw = state.yaw();

    if (active.hold && !holding) {
      // Hover holds where it began.
      p_ref = p;
      yaw_ref = yaw;
    }
    holding = active.hold;

    // Target velocity in the world from the body-level command, along the held heading.
    const double c = std::cos(yaw_ref), s = std::sin(yaw_ref);
    Eigen::Vector3d v_target = Eigen::Vector3d::Zero();
    double yaw_rate = 0;
    if (!active.hold) {
      v_target = Eigen::Vector3d(active.forward * c - active.lateral * s, active.forward * s + active.lateral * c,
                                 active.vertical);
      yaw_rate = active.yaw_rate;
    } else {
      v_ref.setZero();
    }
    // Geofence: the target slows down so the setpoint stops at the fence and never leaves it.
    Eigen::Vector3d fence_lo = control.fence_min.array() + control.fence_margin;
    // A floor at the ground: the ground stops the drone, so the setpoint may sink 0.1 m into
    // it and the drone touches down (at ~sqrt(2 * 1.0 * 0.1) = 0.45 m/s) and lands.
    if (control.fence_min.z() <= resting_height()) fence_lo.z() = resting_height() - 0.1;
    const Eigen::Vector3d fence_hi = control.fence_max.array() - control.fence_margin;
    for (int k = 0; k < 3; ++k) {
      if (v_target[k] > 0) {
        const double room = std::max(0.0, fence_hi[k] - p_ref[k]);
        v_target[k] = std::min(v_target[k], std::sqrt(2 * kFenceBrake * room));
      } else if (v_target[k] < 0) {
        const double room = std::max(0.0, p_ref[k] - fence_lo[k]);
        v_target[k] = std::max(v_target[k], -std::sqrt(2 * kFenceBrake * room));
      }
    }
    // Reference model: the setpoint velocity follows the target through a first-order
    // filter with a bounded acceleration, whose acceleration is fed forward. A step in the
    // command would otherwise leave the drone (its tilt takes ~0.1 s) behind its setpoint
    // and overshoot; the filter's smooth end avoids the overshoot a plain slew has.
    const Eigen::Vector3d v_prev = v_ref;
    const Eigen::Vector3d max_dv = kRefAccel * dt;
    v_ref += ((v_target - v_ref) * (dt / kRefTimeConstant)).cwiseMax(-max_dv).cwiseMin(max_dv);
    // Near a fence the braking profile bounds the setpoint velocity itself (the filter alone
    // would reach the fence still moving and stop dead there).
    for (int k = 0; k < 3; ++k) {
      if (v_ref[k] > 0) v_ref[k] = std::min(v_ref[k], std::sqrt(2 * kFenceBrake * std::max(0.0, fence_hi[k] - p_ref[k])));
      if (v_ref[k] < 0) v_ref[k] = std::max(v_ref[k], -std::sqrt(2 * kFenceBrake * std::max(0.0, p_ref[k] - fence_lo[k])));
    }
    p_ref += v_ref * dt;
    for (int k = 0; k < 3; ++k) {
      if (p_ref[k] >= fence_hi[k]) {
        p_ref[k] = fence_hi[k];
        v_ref[k] = std::min(v_ref[k], 0.0);
      }
      if (p_ref[k] <= fence_lo[k]) {
        p_ref[k] = fence_lo[k];
        v_ref[k] = std::max(v_ref[k], 0.0);
      }
    }
    const Eigen::Vector3d a_ff = (v_ref - v_prev) / dt;
    const Eigen::Vector3d lead = p_ref - p;
    if (lead.norm() > kLeash) p_ref = p + lead * (kLeash / lead.norm());
    yaw_ref = wrap_angle(yaw_ref + yaw_rate * dt);
    const Eigen::Vector3d& v_ff = v_ref;
    // What is being flown, after the fence, in the command's own terms.
    active.forward = v_ff.x() * c + v_ff.y() * s;
    active.lateral = -v_ff.x() * s + v_ff.y() * c;
    active.vertical = v_ff.z();
    active.yaw_rate = yaw_rate;

    // Velocity loop (PI) around the position-corrected velocity setpoint.
    const Eigen::Vector3d v_des = v_ff + kPosP.cwiseProduct(p_ref - p);
    const Eigen::Vector3d v_err = v_des - state.velocity;
    vel_integral = (vel_integral + v_err * dt).cwiseMax(-kIntegralMax).cwiseMin(kIntegralMax);
    Eigen::Vector3d a_des = kVelP.cwiseProduct(v_err) + kVelI.cwiseProduct(vel_integral) + a_ff +
                            (model.linear_drag / model.mass) * v_des;
    a_des.z() = std::clamp(a_des.z(), -0.7 * kGravity, 1.0 * kGravity);
    // Tilt limit: the horizontal acceleration a thrust tilted by max_tilt can give.
    const double a_xy_max = (kGravity + a_des.z()) * std::tan(control.max_tilt);
    const double a_xy = std::hypot(a_des.x(), a_des.y());
    if (a_xy > a_xy_max) {
      a_des.x() *= a_xy_max / a_xy;
      a_des.y() *= a_xy_max / a_xy;
    }
    const Eigen::Vector3d f_des = model.mass * (a_des + Eigen::Vector3d(0, 0, kGravity));

    // Attitude: body z along the force, body x towards the heading.
    const Eigen::Vector3d z_des = f_des.normalized();
    const Eigen::Vector3d x_heading(std::cos(yaw_ref), std::sin(yaw_ref), 0);
    const Eigen::Vector3d y_des = z_des.cross(x_heading).normalized();
    Eigen::Matrix3d R_des;
    R_des.col(0) = y_des.cross(z_des);
    R_des.col(1) = y_des;
    R_des.col(2) = z_des;
    const double thrust = std::max(0.0, f_des.dot(R.col(2)));
    const Eigen::Vector3d e_R = 0.5 * vee(R_des.transpose() * R - R.transpose() * R_des);
    const Eigen::Vector3d omega_des =
        -kAttP.cwiseProduct(e_R) + R.transpose() * Eigen::Vector3d(0, 0, yaw_rate);
    // Body-rate loop (P) with the gyroscopic term.
    const Eigen::Vector3d& w = state.angular_velocity;
    const Eigen::Vector3d torque = inertia * kRateP.cwiseProduct(omega_des - w) + w.cross(inertia * w);
    mix(thrust, torque);
  }

  // Thrust and torques -> rotor speeds; when a rotor would saturate, yaw gives way first.
  void mix(double thrust, const Eigen::Vector3d& torque) {
    const double u_max = model.max_rotor_speed * model.max_rotor_speed;
    const Eigen::Vector4d full = mixer_inverse * Eigen::Vector4d(thrust, torque.x(), torque.y(), torque.z());
    const Eigen::Vector4d no_yaw = mixer_inverse * Eigen::Vector4d(thrust, torque.x(), torque.y(), 0);
    double scale = 1;
    for (int i = 0; i < 4; ++i) {
      const double d = full[i] - no_yaw[i];
      if (full[i] > u_max && d > 0) scale = std::min(scale, std::max(0.0, (u_max - no_yaw[i]) / d));
      if (full[i] < 0 && d < 0) scale = std::min(scale, std::max(0.0, -no_yaw[i] / d));
    }
    const Eigen::Vector4d u = no_yaw + scale * (full - no_yaw);
    for (int i = 0; i < 4; ++i) rotor_command[static_cast<std::size_t>(i)] = std::sqrt(std::clamp(u[i], 0.0, u_max));
  }

  // ------------------------------------------------------------------ physics

  void step() {
    update_command();
    if (status == FlightStatus::Landed && !active.hold && active.vertical > 0) {
      status = FlightStatus::Flying;  // take off
      p_ref = state.position;
      yaw_ref = state.yaw();
      vel_integral.setZero();
      v_ref.setZero();
      holding = false;
    }
    if (status == FlightStatus::Flying) {
      control_tick();
    } else {
      rotor_command.fill(0.0);
      if (status == FlightStatus::Landed) {
        p_ref = state.position;
        yaw_ref = state.yaw();
      }
      vel_integral.setZero();
      v_ref.setZero();
      holding = false;
    }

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
                   p_ref.z() < state.position.z() + 0.02) {
          status = FlightStatus::Landed;  // the controller was taking it down
        }
      }
    }
  }

  Eigen::Vector3d wind_velocity() const { return Eigen::Vector3d(world.wind_mean, 0, 0) + gust; }
};

QuadrotorSim::QuadrotorSim(QuadrotorModel model, WorldConfig world, ControlConfig control)
    : impl_(std::make_unique<Impl>()) {
  Impl& s = *impl_;
  if (!(world.physics_rate >= 50 && world.physics_rate <= 10000))
    throw SimError("physics_rate " + std::to_string(world.physics_rate) + " Hz is outside 50..10000");
  if (!(model.mass > 0) || !(model.thrust_coefficient > 0) || !(model.torque_coefficient > 0) ||
      !(model.max_rotor_speed > 0))
    throw SimError("quadrotor model " + model.source + " lacks mass or rotor constants");
  for (int k = 0; k < 3; ++k)
    if (!(control.fence_min[k] + 2 * control.fence_margin < control.fence_max[k])) throw SimError("geofence min must be below max on every axis");
  if (!(control.max_tilt > 0 && control.max_tilt < 1.4)) throw SimError("max_tilt must be in (0, 1.4) rad");
  s.model = std::move(model);
  s.world = world;
  s.control = control;
  s.dt = 1.0 / world.physics_rate;
  s.alpha_up = 1 - std::exp(-s.dt / s.model.motor_time_constant_up);
  s.alpha_down = 1 - std::exp(-s.dt / s.model.motor_time_constant_down);
  s.inertia = s.model.inertia;
  const double kf = s.model.thrust_coefficient, km = s.model.torque_coefficient;
  for (int i = 0; i < 4; ++i) {
    const Eigen::Vector3d r = s.model.rotors[static_cast<std::size_t>(i)].position - s.model.center_of_mass;
    s.mixer(0, i) = kf;
    s.mixer(1, i) = kf * r.y();    // r x (0, 0, f) = (y f, -x f, 0): thrust on the left (+y) gives +x torque
    s.mixer(2, i) = -kf * r.x();   // thrust in front (+x) pitches the nose up, -y torque
    s.mixer(3, i) = -s.model.rotors[static_cast<std::size_t>(i)].spin * km;
  }
  if (std::abs(s.mixer.determinant()) < 1e-30) throw SimError("rotor layout gives a singular mixer");
  s.mixer_inverse = s.mixer.inverse();
  s.reset(Eigen::Vector3d(0, 0, 0), 0);
}

QuadrotorSim::~QuadrotorSim() {
  if (impl_) impl_->teardown();
}

void QuadrotorSim::reset(const Eigen::Vector3d& position, double yaw) { impl_->reset(position, yaw); }

void QuadrotorSim::set_action(const std::array<std::uint8_t, 3>& tokens) {
  set_velocity_command(command_from_action(tokens, impl_->control));
}

void QuadrotorSim::set_velocity_command(const VelocityCommand& command) {
  Impl& s = *impl_;
  s.command = s.limited(command);
  s.have_command = true;
  s.command_stamp = s.state.time;
}

void QuadrotorSim::step() { impl_->step(); }

void QuadrotorSim::advance(double seconds) {
  const auto n = static_cast<std::int64_t>(std::llround(seconds * impl_->world.physics_rate));
  for (std::int64_t i = 0; i < n; ++i) impl_->step();
}

const State& QuadrotorSim::state() const { return impl_->state; }
FlightStatus QuadrotorSim::status() const { return impl_->status; }
const VelocityCommand& QuadrotorSim::active_command() const { return impl_->active; }
bool QuadrotorSim::command_timed_out() const { return impl_->timed_out; }
const QuadrotorModel& QuadrotorSim::model() const { return impl_->model; }
const ControlConfig& QuadrotorSim::control() const { return impl_->control; }
const WorldConfig& QuadrotorSim::world() const { return impl_->world; }
double QuadrotorSim::dt() const { return impl_->dt; }
const Eigen::Vector3d& QuadrotorSim::position_setpoint() const { return impl_->p_ref; }
double QuadrotorSim::yaw_setpoint() const { return impl_->yaw_ref; }
Eigen::Vector3d QuadrotorSim::wind_velocity() const { return impl_->wind_velocity(); }
bool QuadrotorSim::in_ground_contact() const { return impl_->contact; }

}  // namespace bla::sim
