<!-- The scene rviz_pipeline.test photographs: pipeline.launch past the calibration runs (no
     trials, so no cue windows, in the first two minutes of a session) and at twice real
     time, so that the policy is flying the drone when the screenshots are taken. The model
     comes from $BLA_MODEL or is the bundled one; scripts/rviz_screenshot sets the rviz args. -->
<launch>
  <arg name="rviz" default="true"/>
  <arg name="rviz_config" default="$(find bla_drone)/config/pipeline.rviz"/>
  <arg name="rviz_args" default=""/>
  <include file="$(find bla_drone)/launch/pipeline.launch">
    <arg name="start_offset" value="125"/>
    <arg name="speed" value="2"/>
    <arg name="rviz" value="$(arg rviz)"/>
    <arg name="rviz_config" value="$(arg rviz_config)"/>
    <arg name="rviz_args" value="$(arg rviz_args)"/>
  </include>
</launch>
