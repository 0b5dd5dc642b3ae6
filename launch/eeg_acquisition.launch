<!-- Live EEG from an acquisition device through eegdev on eeg/raw and eeg/events (the same
     messages as eeg_replay). Examples:
       roslaunch bla_drone eeg_acquisition.launch device:='datafile|path|/data/A01E.gdf'
       roslaunch bla_drone eeg_acquisition.launch device:='biosemi|numch|64' channel_groups:=eeg:0:64
       roslaunch bla_drone eeg_acquisition.launch device:='tobiia|host|10.0.0.2|port|38500' -->
<launch>
  <!-- roscpp's XML-RPC servers listen on every interface; while ROS_HOSTNAME / ROS_IP name the
       loopback (setup.bash sets localhost for a local master) this preload keeps them on it. -->
  <env name="LD_PRELOAD" value="libbla_loopback_only.so $(optenv LD_PRELOAD)"/>
  <arg name="device" default="" doc="required: the eegdev device string, datafile|path|FILE, biosemi|numch|64, tobiia|host|HOST"/>
  <arg name="channel_groups" default="" doc="eeg, sensor or TYPE:FIRST:COUNT, comma-separated; empty = every data channel"/>
  <arg name="chunk_size" default="10" doc="samples per EegChunk"/>
  <arg name="expected_channels" default="0" doc="fail unless the groups give this many channels (0 = any)"/>
  <arg name="required" default="true" doc="end the launch when the acquisition ends or fails"/>

  <node pkg="bla_drone" type="eeg_acquisition" name="eeg_acquisition" output="screen" required="$(arg required)">
    <param name="device" value="$(arg device)"/>
    <param name="channel_groups" value="$(arg channel_groups)"/>
    <param name="chunk_size" value="$(arg chunk_size)"/>
    <param name="expected_channels" value="$(arg expected_channels)"/>
  </node>
</launch>
