"""Test peer in a process of its own: echoes every mav_explore_msgs message type back and serves ResetEpisode.

Each type T arrives on `roundtrip/T` and goes back unchanged on `roundtrip/T/echo`; the `roundtrip/reset` service
answers with the request folded into the response (message = "seed:world", initial.step_id = seed).
"""
from mav_explore_ros.runtime import spin_node
from mav_explore_msgs import msg as types
from mav_explore_msgs.srv import ResetEpisode
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

MESSAGE_TYPES = ("LocalMap", "ActionCommand", "StepResult")


class EchoPeer(Node):
    def __init__(self):
        super().__init__("echo_peer")
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.keep = []
        for name in MESSAGE_TYPES:
            kind = getattr(types, name)
            publisher = self.create_publisher(kind, f"roundtrip/{name}/echo", qos)
            self.keep.append(self.create_subscription(kind, f"roundtrip/{name}", publisher.publish, qos))
        self.create_service(ResetEpisode, "roundtrip/reset", self.on_reset)

    def on_reset(self, request, response):
        response.success = True
        response.message = f"{request.seed}:{request.world}"
        response.initial.step_id = max(request.seed, 0)
        response.initial.error = request.world
        return response


if __name__ == "__main__":
    spin_node(EchoPeer)
