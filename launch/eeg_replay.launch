<!-- Replays an EEG recording (or a synthetic session made on the fly) on eeg/raw and
     eeg/events at 250 Hz. Example:
       roslaunch bla_drone eeg_replay.launch source:=synthetic:A01T speed:=1 -->
<launch>
  <!-- roscpp's XML-RPC servers listen on every interface; while ROS_HOSTNAME / ROS_IP name the
       loopback (setup.bash sets localhost for a local master) this preload keeps them on it. -->
  <env name="LD_PRELOAD" value="libbla_loopback_only.so $(optenv LD_PRELOAD)"/>
  <arg name="source" default="synthetic:A01T" doc="file path (.gdf .edf .bdf .mat) or synthetic:A0[1-9][TE]"/>
  <arg name="speed" default="1.0" doc="1 = real time, 2 = twice as fast, 0 = as fast as possible"/>
  <arg name="chunk_size" default="10" doc="samples per EegChunk (10 = 25 Hz at 250 Hz)"/>
  <arg name="loop" default="false"/>
  <arg name="start_offset" default="0.0" doc="seconds into the recording to start at"/>
  <arg name="channels" default="" doc="comma-separated subset of channel labels; empty = all"/>
  <arg name="seed" default="2025" doc="seed of synthetic sources"/>
  <arg name="required" default="true" doc="end the launch when the replay ends or fails"/>

  <node pkg="bla_drone" type="eeg_replay" name="eeg_replay" output="screen" required="$(arg required)">
    <rosparam command="load" file="$(find bla_drone)/config/eeg_replay.yaml"/>
    <param name="source" value="$(arg source)"/>
    <param name="speed" value="$(arg speed)"/>
    <param name="chunk_size" value="$(arg chunk_size)"/>
    <param name="loop" value="$(arg loop)"/>
    <param name="start_offset" value="$(arg start_offset)"/>
    <param name="channels" value="$(arg channels)"/>
    <param name="seed" value="$(arg seed)"/>
  </node>
</launch>
