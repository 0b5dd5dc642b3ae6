<!-- Replays a bag of record.launch with its clock (use_sim_time) and re-runs the pipeline
     downstream of the EEG on it: eeg_encoder, mapping_server, bla_policy and quadrotor_sim
     get the recorded eeg/raw, eeg/events and bla/instruction, so the brain tokens, mappings
     and actions are computed again (compare them with the recorded ones by
     window_end_sample). Example:
       roslaunch bla_drone replay.launch bag:=/tmp/run.bag -->
<launch>
  <!-- roscpp's XML-RPC servers listen on every interface; while ROS_HOSTNAME / ROS_IP name the
       loopback (setup.bash sets localhost for a local master) this preload keeps them on it. -->
  <env name="LD_PRELOAD" value="libbla_loopback_only.so $(optenv LD_PRELOAD)"/>
  <arg name="bag" doc="bag file written by record.launch"/>
  <arg name="model" default="$(find bla_drone)/models/bla_tiny/A01"/>
  <arg name="rate" default="1.0" doc="playback rate"/>
  <arg name="instruction" default="left hand: fly forward; right hand: ascend; feet: hover; tongue: turn left"
       doc="mapping at start; must be the recorded run's (its later instructions are in the bag)"/>
  <arg name="rviz" default="false"/>
  <arg name="required" default="true" doc="end the launch when the bag has been played"/>

  <param name="use_sim_time" value="true"/>

  <!-- Only the inputs of the pipeline: what is recomputed must not be played as well. The
       names are those in the bag (record.launch records them relative, as listed), resolved
       in this launch's namespace. The player waits for the re-run nodes to subscribe before
       the clock starts. -->
  <node pkg="rosbag" type="play" name="bla_play" output="screen" required="$(arg required)"
        args="--clock --rate=$(arg rate) --wait-for-subscribers $(arg bag) --topics eeg/raw eeg/events bla/instruction"/>

  <node pkg="bla_drone" type="eeg_encoder" name="eeg_encoder" output="screen">
    <rosparam command="load" file="$(find bla_drone)/config/eeg_encoder.yaml"/>
    <param name="model" value="$(arg model)"/>
  </node>

  <node pkg="bla_drone" type="mapping_server" name="mapping_server" output="screen">
    <rosparam command="load" file="$(find bla_drone)/config/mapping_server.yaml"/>
    <param name="default_instruction" value="$(arg instruction)"/>
    <!-- The replay starts from `instruction`, not from a mapping a previous launch on this
         master left in ~last_instruction (what a respawned server restores). -->
    <param name="last_instruction" value=""/>
  </node>

  <node pkg="bla_drone" type="bla_policy" name="bla_policy" output="screen">
    <rosparam command="load" file="$(find bla_drone)/config/bla_policy.yaml"/>
    <param name="model" value="$(arg model)"/>
  </node>

  <include file="$(find bla_drone)/launch/sim.launch">
    <arg name="rviz" value="$(arg rviz)"/>
  </include>
</launch>
