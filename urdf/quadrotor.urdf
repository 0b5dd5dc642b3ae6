<?xml version="1.0"?>
<!--
  bla_drone quadrotor: a mid-size camera drone in the class of the DJI Mavic 2 Pro that the
  BLA paper validated its action space on (Webots template, about 0.9 kg; Mavic 2 Pro take-off
  weight 0.907 kg, diagonal 0.354 m, 8.7 in propellers). One file for two readers: the Bullet
  physics (bla_sim: urdfdom for links/joints/mass/inertia, tinyxml2 for <bla_rotors>/<bla_rotor>)
  and rviz (robot_state_publisher).

  Frames: base_link x forward, y left, z up (ENU body, REP 103). X configuration, rotors at
  (+-0.125, +-0.125, 0.04) m: 0.125 * sqrt(2) = 0.177 m from the centre = 0.354 m diagonal
  wheelbase.

  Mass budget, 0.90 kg in all:
    core (battery, electronics, shell, gimbal) 0.70 kg as a box 0.18 x 0.09 x 0.07 m
    4 x (motor + arm) 0.04 kg as point masses at the rotor axes, r = 0.177 m
    4 x propeller 0.01 kg (links rotor_0..3) as thin discs of radius 0.11 m
  base_link inertia (about its origin) = box + point masses:
    box: Ixx = m/12 (b^2 + c^2) = 0.70/12 (0.09^2 + 0.07^2) = 7.583e-4
         Iyy = 0.70/12 (0.18^2 + 0.07^2) = 2.176e-3,  Izz = 0.70/12 (0.18^2 + 0.09^2) = 2.3625e-3
    motors: Ixx = Iyy = 4 * 0.04 * 0.125^2 = 2.5e-3,  Izz = 4 * 0.04 * (2 * 0.125^2) = 5.0e-3
    sum: Ixx = 3.258e-3, Iyy = 4.676e-3, Izz = 7.3625e-3 kg m^2
  propeller disc: Izz = m r^2 / 2 = 6.05e-5, Ixx = Iyy = m r^2 / 4 = 3.025e-5 kg m^2.
  The loader adds the links up (parallel-axis theorem) about the composite centre of mass.
-->
<robot name="bla_quadrotor">

  <material name="body_grey"><color rgba="0.35 0.36 0.38 1.0"/></material>
  <material name="arm_black"><color rgba="0.08 0.08 0.08 1.0"/></material>
  <material name="motor_silver"><color rgba="0.75 0.75 0.78 1.0"/></material>
  <material name="prop_front"><color rgba="1.0 0.45 0.05 0.55"/></material>
  <material name="prop_rear"><color rgba="0.85 0.85 0.85 0.55"/></material>
  <material name="lens_blue"><color rgba="0.1 0.2 0.6 1.0"/></material>

  <!--
    Rotor constants (parsed by bla_sim with tinyxml2; robot_state_publisher ignores them).
    thrust_coefficient kf [N/(rad/s)^2]: chosen for a thrust-to-weight ratio of 2.25 at
      max_speed, as the Crazyflie of gym-pybullet-drones (2.25). Hover: 4 kf w^2 = m g ->
      w_hover = sqrt(0.9 * 9.81 / (4 * 4.5e-6)) = 700 rad/s; (1050 / 700)^2 = 2.25.
    torque_coefficient km [N m/(rad/s)^2] = 0.016 m * kf, RotorS' moment constant 0.016 m.
    time_constant_up / _down [s]: RotorS first-order motor model, 0.0125 s up, 0.025 s down.
    max_speed [rad/s]: 1050 rad/s (10,000 rpm), typical of a 2-2.5 kg-thrust 8-9 in setup.
    radius [m]: propeller radius for the ground effect (8.7 in / 2 = 0.11 m).
    linear_drag [N/(m/s)]: body + rotor drag of the air-relative velocity; RotorS' rotor drag
      coefficient 8.06e-5 N s/m per rad/s times w_hover 700 rad/s times 4 rotors = 0.23,
      rounded to 0.2.
    Spin per rotor: +1 counter-clockwise seen from above (reaction torque on the body -z),
      -1 clockwise; diagonal pairs spin alike.
  -->
  <bla_rotors thrust_coefficient="4.5e-6" torque_coefficient="7.2e-8"
              time_constant_up="0.0125" time_constant_down="0.025"
              max_speed="1050" radius="0.11" linear_drag="0.2"/>
  <bla_rotor joint="rotor_0_joint" spin="1"/>   <!-- front left,  CCW -->
  <bla_rotor joint="rotor_1_joint" spin="-1"/>  <!-- rear left,   CW  -->
  <bla_rotor joint="rotor_2_joint" spin="1"/>   <!-- rear right,  CCW -->
  <bla_rotor joint="rotor_3_joint" spin="-1"/>  <!-- front right, CW  -->

  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.86"/>
      <inertia ixx="3.258e-3" ixy="0" ixz="0" iyy="4.676e-3" iyz="0" izz="7.3625e-3"/>
    </inertial>
    <!-- Body shell -->
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.18 0.09 0.07"/></geometry>
      <material name="body_grey"/>
    </visual>
    <!-- Camera gimbal at the nose, so the heading shows in rviz -->
    <visual>
      <origin xyz="0.10 0 -0.02" rpy="0 0 0"/>
      <geometry><sphere radius="0.025"/></geometry>
      <material name="arm_black"/>
    </visual>
    <visual>
      <origin xyz="0.122 0 -0.02" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.012" length="0.006"/></geometry>
      <material name="lens_blue"/>
    </visual>
    <!-- Arms: cylinders from the centre to each motor (length 0.177 m) -->
    <visual>
      <origin xyz="0.0625 0.0625 0.01" rpy="0 1.5708 0.7854"/>
      <geometry><cylinder radius="0.008" length="0.177"/></geometry>
      <material name="arm_black"/>
    </visual>
    <visual>
      <origin xyz="-0.0625 0.0625 0.01" rpy="0 1.5708 2.3562"/>
      <geometry><cylinder radius="0.008" length="0.177"/></geometry>
      <material name="arm_black"/>
    </visual>
    <visual>
      <origin xyz="-0.0625 -0.0625 0.01" rpy="0 1.5708 -2.3562"/>
      <geometry><cylinder radius="0.008" length="0.177"/></geometry>
      <material name="arm_black"/>
    </visual>
    <visual>
      <origin xyz="0.0625 -0.0625 0.01" rpy="0 1.5708 -0.7854"/>
      <geometry><cylinder radius="0.008" length="0.177"/></geometry>
      <material name="arm_black"/>
    </visual>
    <!-- Motors -->
    <visual>
      <origin xyz="0.125 0.125 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.014" length="0.03"/></geometry>
      <material name="motor_silver"/>
    </visual>
    <visual>
      <origin xyz="-0.125 0.125 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.014" length="0.03"/></geometry>
      <material name="motor_silver"/>
    </visual>
    <visual>
      <origin xyz="-0.125 -0.125 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.014" length="0.03"/></geometry>
      <material name="motor_silver"/>
    </visual>
    <visual>
      <origin xyz="0.125 -0.125 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.014" length="0.03"/></geometry>
      <material name="motor_silver"/>
    </visual>
    <!-- Landing legs under the body -->
    <visual>
      <origin xyz="0.06 0.04 -0.0475" rpy="0 0 0"/>
      <geometry><cylinder radius="0.005" length="0.025"/></geometry>
      <material name="arm_black"/>
    </visual>
    <visual>
      <origin xyz="-0.06 0.04 -0.0475" rpy="0 0 0"/>
      <geometry><cylinder radius="0.005" length="0.025"/></geometry>
      <material name="arm_black"/>
    </visual>
    <visual>
      <origin xyz="-0.06 -0.04 -0.0475" rpy="0 0 0"/>
      <geometry><cylinder radius="0.005" length="0.025"/></geometry>
      <material name="arm_black"/>
    </visual>
    <visual>
      <origin xyz="0.06 -0.04 -0.0475" rpy="0 0 0"/>
      <geometry><cylinder radius="0.005" length="0.025"/></geometry>
      <material name="arm_black"/>
    </visual>
    <!-- Collision: one box around body, arms and legs (bottom at z = -0.06, the feet) -->
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.26 0.26 0.12"/></geometry>
    </collision>
  </link>

  <!-- Propellers: links on continuous joints about z, 4 mm above the motor tops -->
  <link name="rotor_0">
    <inertial>
      <mass value="0.01"/>
      <inertia ixx="3.025e-5" ixy="0" ixz="0" iyy="3.025e-5" iyz="0" izz="6.05e-5"/>
    </inertial>
    <visual>
      <geometry><cylinder radius="0.11" length="0.004"/></geometry>
      <material name="prop_front"/>
    </visual>
    <visual>
      <geometry><box size="0.22 0.018 0.006"/></geometry>
      <material name="arm_black"/>
    </visual>
  </link>
  <link name="rotor_1">
    <inertial>
      <mass value="0.01"/>
      <inertia ixx="3.025e-5" ixy="0" ixz="0" iyy="3.025e-5" iyz="0" izz="6.05e-5"/>
    </inertial>
    <visual>
      <geometry><cylinder radius="0.11" length="0.004"/></geometry>
      <material name="prop_rear"/>
    </visual>
    <visual>
      <geometry><box size="0.22 0.018 0.006"/></geometry>
      <material name="arm_black"/>
    </visual>
  </link>
  <link name="rotor_2">
    <inertial>
      <mass value="0.01"/>
      <inertia ixx="3.025e-5" ixy="0" ixz="0" iyy="3.025e-5" iyz="0" izz="6.05e-5"/>
    </inertial>
    <visual>
      <geometry><cylinder radius="0.11" length="0.004"/></geometry>
      <material name="prop_rear"/>
    </visual>
    <visual>
      <geometry><box size="0.22 0.018 0.006"/></geometry>
      <material name="arm_black"/>
    </visual>
  </link>
  <link name="rotor_3">
    <inertial>
      <mass value="0.01"/>
      <inertia ixx="3.025e-5" ixy="0" ixz="0" iyy="3.025e-5" iyz="0" izz="6.05e-5"/>
    </inertial>
    <visual>
      <geometry><cylinder radius="0.11" length="0.004"/></geometry>
      <material name="prop_front"/>
    </visual>
    <visual>
      <geometry><box size="0.22 0.018 0.006"/></geometry>
      <material name="arm_black"/>
    </visual>
  </link>

  <joint name="rotor_0_joint" type="continuous">
    <parent link="base_link"/>
    <child link="rotor_0"/>
    <origin xyz="0.125 0.125 0.039" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>
  <joint name="rotor_1_joint" type="continuous">
    <parent link="base_link"/>
    <child link="rotor_1"/>
    <origin xyz="-0.125 0.125 0.039" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>
  <joint name="rotor_2_joint" type="continuous">
    <parent link="base_link"/>
    <child link="rotor_2"/>
    <origin xyz="-0.125 -0.125 0.039" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>
  <joint name="rotor_3_joint" type="continuous">
    <parent link="base_link"/>
    <child link="rotor_3"/>
    <origin xyz="0.125 -0.125 0.039" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>
</robot>
