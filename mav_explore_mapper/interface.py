"""The mapper's ROS interface: its topic and service names (relative, so a namespace gives each robot its own) and
their QoS, taken by the node and by every client from here."""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

ACTION_TOPIC = "action"
STEP_RESULT_TOPIC = "step_result"
SUBMAP_TOPIC = "esdf_submap"
NEW_VOXELS_TOPIC = "new_voxels"
COLLISION_TOPIC = "collision"
POSE_TOPIC = "pose"
MAP_TOPIC = "map"
GOAL_TOPIC = "goal"
SCAN_TOPIC = "scan"
ODOM_TOPIC = "odom"
RESET_SERVICE = "reset"
FRAME_ID = "map"

# Deep enough that a recorder (a reliable reader) may fall 100 messages behind without losing any.
LOCKSTEP_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
MAP_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
