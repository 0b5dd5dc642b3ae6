<!-- Records a run of the pipeline to a bag: the EEG as acquired, its events, the brain
     tokens, instructions, mappings, actions, odometry and tf. Start it next to
     pipeline.launch (same master); replay.launch re-runs the pipeline downstream of the EEG
     on it. Example:
       roslaunch bla_drone pipeline.launch &
       roslaunch bla_drone record.launch bag:=/tmp/run.bag -->
<launch>
  <!-- roscpp's XML-RPC servers listen on every interface; while ROS_HOSTNAME / ROS_IP name the
       loopback (setup.bash sets localhost for a local master) this preload keeps them on it. -->
  <env name="LD_PRELOAD" value="libbla_loopback_only.so $(optenv LD_PRELOAD)"/>
  <arg name="bag" default="$(env HOME)/bla_drone.bag" doc="output bag file"/>
  <arg name="args" default="" doc="more rosbag record options, e.g. --duration=60"/>
  <node pkg="rosbag" type="record" name="bla_record" output="screen"
        args="-O $(arg bag) $(arg args) eeg/raw eeg/events bla/brain_tokens bla/instruction bla/mapping bla/action odom /tf"/>
</launch>
