# Defaults of the quadrotor_sim node (private parameters; sim.launch loads this inside the
# <node> and its args override a few). Units SI, frame ENU `world`.

# urdf: path of the quadrotor description; unset = the package's urdf/quadrotor.urdf.
# sim.launch sets it to the same file it loads as robot_description, so physics and rviz agree.

physics_rate: 240.0        # Hz, one fixed Bullet tick at a time (single thread, deterministic)
publish_rate: 50.0         # Hz of odom, /tf, joint_states (path and markers at about 10 Hz)
speed: 1.0                 # 1 = real time, 10 = ten times faster, 0 or "max" = as fast as possible
drive_clock: false         # true: publish /clock (for use_sim_time runs) and stamp with it

# Start pose: hovering at 1.5 m rather than resting on the ground, so that the first
# command moves the drone at once (no take-off phase) and sim/reset returns it there.
start_position: [0.0, 0.0, 1.5]
start_yaw: 0.0             # rad, 0 = facing +x
world_frame: world

# Controller (bla::sim::ControlConfig)
action_speed: 1.0          # m/s of forward/backward
action_climb_rate: 0.5     # m/s of ascend/descend
action_yaw_rate: 0.6       # rad/s of turn_left/turn_right
command_timeout: 0.5       # s without a bla/action or cmd_vel -> hover where it is
max_tilt: 0.5              # rad
max_speed: 3.0             # m/s, clamp of any velocity command
fence_min: [-20.0, -20.0, 0.3]   # geofence; z = altitude floor
fence_max: [20.0, 20.0, 10.0]    # z = ceiling

# World (bla::sim::WorldConfig)
seed: 1                    # wind gusts
wind_mean: 0.0             # m/s along +x world
wind_gust: 0.0             # m/s standard deviation of gusts (0 = calm)
ground_effect: true
crash_speed: 2.0           # m/s: touching the ground faster than this is a crash

# The trail on `path`
path_min_step: 0.05        # m between recorded points (a hovering drone adds none)
path_max_length: 2000      # points kept (the oldest are dropped)
