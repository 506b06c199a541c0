"""Test peer: a latched publisher (reliable, transient local, depth 1, as mapper_node's map is) that publishes one
message, "published once", on `latched` as it starts and nothing after: only a subscription that asks for transient
local durability gets it once it has gone by."""
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from mav_explore_ros.runtime import spin_node

TOPIC = "latched"
MESSAGE = "published once"


class LatchedPeer(Node):
    def __init__(self):
        super().__init__("latched_peer")
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.create_publisher(String, TOPIC, qos).publish(String(data=MESSAGE))


if __name__ == "__main__":
    spin_node(LatchedPeer)
