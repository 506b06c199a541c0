"""The recorder's ROS interface for its clients: its node name and the graph query that waits until it records
(the demo, the benchmarks and the tests wait on it before the first message they need in the bag)."""
from __future__ import annotations

from rclpy.node import Node

RECORDER_NODE = "recorder_node"


def is_recording(node: Node, topics, recorder: str = RECORDER_NODE) -> bool:
    """Whether a recorder node has subscribed to every one of `topics` (a graph query, for waiting on)."""
    return all(any(info.node_name == recorder for info in node.get_subscriptions_info_by_topic(topic))
               for topic in topics)
