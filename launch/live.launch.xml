<!-- Exploring with another stack's robot: the live mapper integrates its laser scans at its odometry poses, and
     explore_node flies missions through it, each move sent to the robot's controller as a goal pose (frame map).
     Remap the robot's topics with the scan, odom and goal arguments.
       ros2 launch mav_explore live.launch.xml scan:=/robot/scan odom:=/robot/odom goal:=/robot/goal_pose -->
<launch>
  <arg name="scan" default="scan" description="the robot's sensor_msgs/LaserScan topic"/>
  <arg name="odom" default="odom" description="the robot's nav_msgs/Odometry topic (its pose in frame map)"/>
  <arg name="goal" default="goal" description="where the robot's controller takes geometry_msgs/PoseStamped goals"/>
  <arg name="width" default="100.0" description="extent of the live map along x in metres"/>
  <arg name="height" default="100.0" description="extent of the live map along y in metres"/>
  <arg name="origin_x" default="-50.0" description="x of the live map's corner"/>
  <arg name="origin_y" default="-50.0" description="y of the live map's corner"/>
  <arg name="fov_deg" default="360.0" description="the sensor's field of view (360: a lidar)"/>
  <arg name="agent" default="frontier" description="local agent: frontier, dqn (needs a policy server) or random"/>
  <arg name="planner" default="frontier" description="global planner: none, best-position or frontier"/>
  <arg name="start_on_launch" default="false" description="true: one mission at start, and the launch ends with it"/>
  <arg name="namespace" default="" description="namespace of the mapper and explore_node, e.g. the robot's"/>

  <group>
    <push-ros-namespace namespace="$(var namespace)"/>
    <node pkg="mav_explore" exec="mapper_node" on_exit="shutdown">
      <param name="mode" value="live"/>
      <param name="live_width" value="$(var width)"/>
      <param name="live_height" value="$(var height)"/>
      <param name="live_origin_x" value="$(var origin_x)"/>
      <param name="live_origin_y" value="$(var origin_y)"/>
      <param name="fov_deg" value="$(var fov_deg)"/>
      <remap from="scan" to="$(var scan)"/>
      <remap from="odom" to="$(var odom)"/>
      <remap from="goal" to="$(var goal)"/>
    </node>
    <node pkg="mav_explore" exec="explore_node" on_exit="shutdown">
      <param name="mode" value="live"/>
      <param name="agent" value="$(var agent)"/>
      <param name="global_planner" value="$(var planner)"/>
      <param name="start_on_launch" value="$(var start_on_launch)"/>
    </node>
  </group>
</launch>
