<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>mav_explore</name>
  <version>0.1.0</version>
  <description>2D MAV exploration with deep reinforcement learning: mapper (occupancy + ESDF) and RL nodes.</description>
  <maintainer email="maintainers@mav-explore.dev">mav_explore maintainers</maintainer>
  <license>MIT</license>

  <depend>mav_explore_msgs</depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- ros2 launch mav_explore <file>.launch.xml on a full ROS 2 install (the venv runs them with mav-explore launch) -->
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>launch_xml</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
