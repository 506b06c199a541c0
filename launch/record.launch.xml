<!-- The recorder alone, to start FIRST (it records a topic from the moment the topic appears, so a recorder
     started after the mission misses its beginning), then the mission in another terminal:
       ros2 launch mav_explore record.launch.xml output:=bags/run1
       ros2 launch mav_explore mission.launch.xml
     Stopping it (Ctrl-C) finishes the bag: MCAP files and metadata.yaml, readable by ros2 bag and Foxglove. -->
<launch>
  <arg name="output" default="" description="bag folder (empty: bags/mav_explore_DATE-TIME)"/>
  <arg name="topics" default="[/step_result, /action, /map, /pose, /exploration_path, /exploration_markers]"
       description="the topics to record, a list as ROS writes it"/>
  <arg name="namespace" default="" description="namespace of the recorder node"/>

  <group>
    <push-ros-namespace namespace="$(var namespace)"/>
    <node pkg="mav_explore" exec="recorder_node">
      <param name="output" value="$(var output)"/>
      <param name="topics" value="$(var topics)"/>
    </node>
  </group>
</launch>
