"""The learner's ROS interface: the topics between env_node, trainer_node and policy_server_node, the policy
server's service (relative names, so a namespace gives each graph its own) and their QoS, taken by the nodes and
by every client from here."""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

TRANSITIONS_TOPIC = "transitions"
WEIGHTS_TOPIC = "policy_weights"
PROGRESS_TOPIC = "trainer_progress"
GET_ACTION_SERVICE = "get_action"

# A trainer busy with updates may fall behind by 100 batches before a sender's batches are lost.
TRANSITIONS_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
WEIGHTS_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
# The latest only: an actor waiting for the trainer needs to know where it stands now (and gets it when it joins).
PROGRESS_QOS = WEIGHTS_QOS
# Requests of many actors may arrive at once; rclpy's default of 10 would drop the oldest beyond ten waiting.
GET_ACTION_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
