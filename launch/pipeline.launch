<!-- The whole live pipeline: an EEG session replayed like an amplifier -> eeg_encoder (brain
     tokens of each window) -> bla_policy (BLA model, the active mapping) -> quadrotor_sim,
     with mapping_server for the instruction, the dashboard image and rviz.

       eeg_replay -eeg/raw, eeg/events-> eeg_encoder -bla/brain_tokens-> bla_policy -bla/action-> quadrotor_sim
       a person -bla/instruction or bla/set_mapping-> mapping_server -bla/mapping (latched)-> bla_policy, dashboard

     Change what the imagined movements mean while it runs:
       rostopic pub -1 bla/instruction std_msgs/String "data: 'left hand: fly forward; right hand: go up; feet means hover and tongue turn left'"
       rosservice call bla/set_mapping "instruction: 'tongue: ascend; feet: descend; left hand: turn left; right hand: turn right'"
       rostopic echo bla/instruction_error     # why an instruction was rejected
       rostopic echo bla/action

     Examples:
       roslaunch bla_drone pipeline.launch
       roslaunch bla_drone pipeline.launch subject:=2 speed:=4 rviz:=false
       roslaunch bla_drone pipeline.launch source:=device device:='datafile|path|/data/A01E.gdf' -->
<launch>
  <!-- roscpp's XML-RPC servers listen on every interface; while ROS_HOSTNAME / ROS_IP name the
       loopback (setup.bash sets localhost for a local master) this preload keeps them on it. -->
  <env name="LD_PRELOAD" value="libbla_loopback_only.so $(optenv LD_PRELOAD)"/>
  <arg name="subject" default="1" doc="BCI IV 2a subject 1..9 of the synthetic session"/>
  <arg name="source" default="synthetic:A0$(arg subject)E" doc="file path (.gdf .edf .bdf .mat), synthetic:A0[1-9][TE], or device (live, through eeg_acquisition)"/>
  <arg name="device" default="" doc="with source:=device, the eegdev device string, e.g. datafile|path|FILE or biosemi|numch|64"/>
  <arg name="model" default="$(eval optenv('BLA_MODEL', find('bla_drone') + '/models/bla_tiny/A0' + str(arg('subject'))))"
       doc="BLA model folder (encoder, LM, projector); default $BLA_MODEL or the bundled one of the subject"/>
  <arg name="speed" default="1.0" doc="EEG replay speed: 1 = real time, 4 = four times faster"/>
  <arg name="rviz" default="true" doc="start rviz with config/pipeline.rviz"/>
  <arg name="rviz_config" default="$(find bla_drone)/config/pipeline.rviz"/>
  <arg name="rviz_args" default="" doc="more rviz options, e.g. --fullscreen (3-D view only)"/>
  <arg name="instruction" default="left hand: fly forward; right hand: ascend; feet: hover; tongue: turn left"
       doc="the mapping at start (mapping_server's default_instruction)"/>
  <arg name="start_offset" default="0.0"
       doc="seconds into the session to start at (125 skips the EOG calibration runs of BCI IV 2a sessions)"/>
  <arg name="loop" default="false" doc="replay the session again when it ends"/>
  <arg name="required" default="true" doc="end the launch when the replay ends or fails"/>
  <!-- Restarts: with respawn (the default) roslaunch restarts eeg_encoder, mapping_server,
       bla_policy and quadrotor_sim 1 s after one dies. mapping_server then restores the last
       accepted mapping (its ~last_instruction, reset to "" here at each launch) and
       republishes it latched; eeg_encoder starts its windows afresh (those that ended while it
       was down are lost); bla_policy decides again on the next brain tokens (quadrotor_sim
       hovers after command_timeout without actions meanwhile); quadrotor_sim starts again at
       its start pose, hovering (the flight is not restored). With respawn:=false
       quadrotor_sim is required: the launch ends when it dies. -->
  <arg name="respawn" default="true" doc="restart eeg_encoder, mapping_server, bla_policy and quadrotor_sim when they die"/>
  <arg name="policy_respawn" default="$(arg respawn)" doc="restart bla_policy if it dies (default: respawn)"/>
  <arg name="restrict_to_mapping" default="false" doc="decode only the mapping's four actions"/>
  <arg name="dashboard" default="true" doc="render bla/dashboard"/>
  <arg name="alignment" default="running"
       doc="eeg_encoder input alignment: running (re-centred on the windows seen) or trained"/>

  <include file="$(find bla_drone)/launch/eeg_replay.launch" unless="$(eval arg('source') == 'device')">
    <arg name="source" value="$(arg source)"/>
    <arg name="speed" value="$(arg speed)"/>
    <arg name="loop" value="$(arg loop)"/>
    <arg name="start_offset" value="$(arg start_offset)"/>
    <arg name="required" value="$(arg required)"/>
  </include>
  <!-- source:=device: a live device instead (speed, loop and start_offset do not apply). -->
  <include file="$(find bla_drone)/launch/eeg_acquisition.launch" if="$(eval arg('source') == 'device')">
    <arg name="device" value="$(arg device)"/>
    <arg name="required" value="$(arg required)"/>
  </include>
  <!-- The replay (or the acquisition) starts its clock once the encoder listens, so no window
       is lost while the models load (wait_for_subscribers). -->
  <param name="eeg_replay/wait_for_subscribers" value="30.0"/>
  <param name="eeg_acquisition/wait_for_subscribers" value="30.0"/>

  <node pkg="bla_drone" type="eeg_encoder" name="eeg_encoder" output="screen" respawn="$(arg respawn)"
        respawn_delay="1">
    <rosparam command="load" file="$(find bla_drone)/config/eeg_encoder.yaml"/>
    <param name="model" value="$(arg model)"/>
    <param name="alignment" value="$(arg alignment)"/>
  </node>

  <node pkg="bla_drone" type="mapping_server" name="mapping_server" output="screen" respawn="$(arg respawn)"
        respawn_delay="1">
    <rosparam command="load" file="$(find bla_drone)/config/mapping_server.yaml"/>
    <param name="default_instruction" value="$(arg instruction)"/>
    <!-- Set once per launch (a respawn does not set parameters again): a new launch starts
         with `instruction`, a respawned server with the mapping it last accepted. -->
    <param name="last_instruction" value=""/>
  </node>

  <node pkg="bla_drone" type="bla_policy" name="bla_policy" output="screen" respawn="$(arg policy_respawn)"
        respawn_delay="1">
    <rosparam command="load" file="$(find bla_drone)/config/bla_policy.yaml"/>
    <param name="model" value="$(arg model)"/>
    <param name="restrict_to_mapping" value="$(arg restrict_to_mapping)"/>
  </node>

  <node if="$(arg dashboard)" pkg="bla_drone" type="dashboard" name="dashboard" output="screen">
    <rosparam command="load" file="$(find bla_drone)/config/dashboard.yaml"/>
  </node>

  <!-- quadrotor_sim, robot_state_publisher and rviz; the physics runs in real time whatever
       the EEG speed. -->
  <include file="$(find bla_drone)/launch/sim.launch">
    <arg name="rviz" value="$(arg rviz)"/>
    <arg name="rviz_config" value="$(arg rviz_config)"/>
    <arg name="rviz_args" value="$(arg rviz_args)"/>
    <arg name="respawn" value="$(arg respawn)"/>
  </include>
</launch>
