<!-- A calibration session: the Graz motor-imagery paradigm of BCI IV 2a on screen
     (cue_presenter: cue/image, and its own window with show_window:=true), the EEG recorded to
     GDF with the cues' events (eeg_recorder), the dashboard. The file is then the training set
     of `bla train-encoder` / `bla train-bla` (README: "Calibrate, train, fly").

       source -eeg/raw, eeg/events-> eeg_recorder -> $(arg out)
       source -eeg/raw-> cue_presenter -cue/image-> rviz Image panel / rqt_image_view
                                       -eeg/events (768, 769..772, 32766)-> eeg_recorder
       source -eeg/raw-> dashboard -bla/dashboard->

     The source:
       a recording or synthetic:A0xT (eeg_replay, as in pipeline.launch): the cues are taken from
         that recording's events (cue_presenter ~cues_from), so the screen matches the signal;
         eeg_replay already publishes those events, so cue_presenter publishes none;
       device: an EEG amplifier through eegdev (eeg_acquisition, arg device = the eegdev device
         string): cue_presenter draws a seeded schedule (runs, trials, seed) and publishes its
         events; with cues_from:=FILE it shows that recording's cue sequence instead (a
         datafile device playing FILE: the recorded labels then match the signal) and
         publishes those events, which the datafile plugin does not deliver.

     Examples:
       roslaunch bla_drone calibrate.launch subject:=S01
       roslaunch bla_drone calibrate.launch subject:=S01 source:=synthetic:A03T speed:=4 out:=/tmp/S01T.gdf
       roslaunch bla_drone calibrate.launch subject:=S01 source:=device device:='biosemi|numch|64'
       roslaunch bla_drone calibrate.launch subject:=A05 source:=device device:='datafile|path|/tmp/A05T_24.gdf' cues_from:=/tmp/A05T_24.gdf
       rosrun rqt_image_view rqt_image_view cue/image -->
<launch>
  <!-- roscpp's XML-RPC servers listen on every interface; while ROS_HOSTNAME / ROS_IP name the
       loopback (setup.bash sets localhost for a local master) this preload keeps them on it. -->
  <env name="LD_PRELOAD" value="libbla_loopback_only.so $(optenv LD_PRELOAD)"/>
  <arg name="subject" default="S01" doc="subject code written into the GDF header (patient field)"/>
  <arg name="session" default="T" doc="session name written into the GDF header (recording field) and the file name"/>
  <arg name="out" default="$(optenv HOME /tmp)/bla_recordings/$(arg subject)$(arg session).gdf"
       doc="the GDF file to write; an existing file is never overwritten (the launch ends with an error)"/>
  <arg name="source" default="synthetic:A01T" doc="file path (.gdf .edf .bdf .mat), synthetic:A0[1-9][TE], or device"/>
  <arg name="speed" default="1.0" doc="replay speed of a file or synthetic source: 1 = real time"/>
  <arg name="start_offset" default="0.0" doc="seconds into a replayed source to start at"/>
  <arg name="runs" default="6" doc="runs of the seeded schedule (source:=device)"/>
  <arg name="trials" default="48" doc="trials per run, a multiple of 4 (source:=device)"/>
  <arg name="seed" default="1" doc="seed of the schedule (source:=device)"/>
  <arg name="show_window" default="false" doc="also show the cues in an OpenCV window (needs a display)"/>
  <arg name="dashboard" default="true" doc="render bla/dashboard"/>
  <arg name="device" default="" doc="with source:=device, the eegdev device string, e.g. biosemi|numch|64 or datafile|path|FILE"/>
  <arg name="cues_from" default="" doc="with source:=device, a recording whose cue sequence to show and publish (e.g. the file of a datafile device); empty: the seeded schedule"/>
  <arg name="presenter_events" default="true" doc="with source:=device, cue_presenter publishes the cue events; false when the amplifier's trigger input already carries them (a trigger cable from the cue display), so the recording has each event once"/>
  <arg name="live" value="$(eval arg('source') == 'device')"/>
  <arg name="live_cues_from" value="$(eval arg('source') == 'device' and arg('cues_from') != '')"/>

  <!-- ======== the source ======== -->
  <group unless="$(arg live)">
    <include file="$(find bla_drone)/launch/eeg_replay.launch">
      <arg name="source" value="$(arg source)"/>
      <arg name="speed" value="$(arg speed)"/>
      <arg name="start_offset" value="$(arg start_offset)"/>
    </include>
    <!-- The clock starts once the recorder listens, so the file holds the first sample. -->
    <param name="eeg_replay/wait_for_subscribers" value="30.0"/>
  </group>
  <group if="$(arg live)">
    <!-- The amplifier (eeg_acquisition, eegdev): eeg/raw and its trigger events like
         eeg_replay; it starts once the recorder listens. -->
    <include file="$(find bla_drone)/launch/eeg_acquisition.launch">
      <arg name="device" value="$(arg device)"/>
    </include>
    <param name="eeg_acquisition/wait_for_subscribers" value="30.0"/>
  </group>

  <!-- ======== the paradigm ======== -->
  <node pkg="bla_drone" type="cue_presenter" name="cue_presenter" output="screen">
    <param name="runs" value="$(arg runs)"/>
    <param name="trials" value="$(arg trials)"/>
    <param name="seed" value="$(arg seed)"/>
    <param name="show_window" value="$(arg show_window)"/>
    <param unless="$(arg live)" name="cues_from" value="$(arg source)"/>
    <param if="$(arg live_cues_from)" name="cues_from" value="$(arg cues_from)"/>
    <param unless="$(arg live)" name="publish_events" value="false"/>
    <param if="$(arg live)" name="publish_events" value="$(arg presenter_events)"/>
  </node>

  <!-- ======== the recording ======== -->
  <node pkg="bla_drone" type="eeg_recorder" name="eeg_recorder" output="screen" required="true">
    <param name="path" value="$(arg out)"/>
    <param name="subject" value="$(arg subject)"/>
    <param name="session" value="$(arg session)"/>
  </node>

  <node if="$(arg dashboard)" pkg="bla_drone" type="dashboard" name="dashboard" output="screen">
    <rosparam command="load" file="$(find bla_drone)/config/dashboard.yaml"/>
  </node>
</launch>
