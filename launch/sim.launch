<!-- The Bullet quadrotor alone, with rviz: quadrotor_sim (physics, odom, /tf world ->
     base_link, joint_states, path, markers), robot_state_publisher (base_link -> rotor_i
     from the URDF and joint_states) and rviz.

     Fly it by hand from another terminal (commands time out after command_timeout, 0.5 s,
     and the drone then hovers, so publish at a rate):
       rostopic pub -r 10 bla/action bla_drone/DroneAction '{tokens: [2, 1, 1], action: forward}'
       rostopic pub -r 10 bla/action bla_drone/DroneAction '{tokens: [1, 2, 1], action: turn_left}'
       rostopic pub -r 10 cmd_vel geometry_msgs/Twist '{linear: {x: 0.5, z: 0.2}, angular: {z: 0.3}}'
       rosservice call sim/reset
     Tokens are [horizontal, yaw, vertical], 0 / 1 / 2 = negative / neutral / positive.

     Examples:
       roslaunch bla_drone sim.launch
       roslaunch bla_drone sim.launch rviz:=false speed:=10 drive_clock:=true -->
<launch>
  <!-- roscpp's XML-RPC servers listen on every interface; while ROS_HOSTNAME / ROS_IP name the
       loopback (setup.bash sets localhost for a local master) this preload keeps them on it. -->
  <env name="LD_PRELOAD" value="libbla_loopback_only.so $(optenv LD_PRELOAD)"/>
  <arg name="rviz" default="true" doc="start rviz with config/bla_drone.rviz"/>
  <arg name="rviz_config" default="$(find bla_drone)/config/bla_drone.rviz"/>
  <arg name="rviz_args" default="" doc="more rviz options, e.g. --fullscreen (3-D view only)"/>
  <arg name="speed" default="1.0" doc="1 = real time, 10 = ten times faster, 0 = as fast as possible"/>
  <arg name="drive_clock" default="false" doc="publish /clock from the simulation (sets use_sim_time)"/>
  <arg name="urdf" default="$(find bla_drone)/urdf/quadrotor.urdf"/>
  <arg name="respawn" default="false"
       doc="restart quadrotor_sim 1 s after it dies (at its start pose, hovering); otherwise it is required"/>

  <!-- The simulator is then the time source of everything in this launch. -->
  <param name="use_sim_time" value="true" if="$(arg drive_clock)"/>
  <param name="robot_description" textfile="$(arg urdf)"/>

  <node pkg="bla_drone" type="quadrotor_sim" name="quadrotor_sim" output="screen"
        required="$(eval not respawn)" respawn="$(arg respawn)" respawn_delay="1">
    <rosparam command="load" file="$(find bla_drone)/config/quadrotor_sim.yaml"/>
    <param name="urdf" value="$(arg urdf)"/>
    <param name="speed" value="$(arg speed)"/>
    <param name="drive_clock" value="$(arg drive_clock)"/>
  </node>

  <node pkg="robot_state_publisher" type="robot_state_publisher" name="robot_state_publisher">
    <param name="publish_frequency" value="50.0"/>
  </node>

  <node if="$(arg rviz)" pkg="rviz" type="rviz" name="rviz" args="-d $(arg rviz_config) $(arg rviz_args)"/>
</launch>
