"""Test peer: a mapper that takes every reset request and never answers it (as a stuck or dying mapper_node does),
printing "reset request received" for each, with the topics a client waits for (`action`, `step_result`)."""
from mav_explore_msgs.msg import ActionCommand, StepResult
from mav_explore_msgs.srv import ResetEpisode
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.task import Future

from mav_explore_ros.runtime import spin_node


class SilentMapper(Node):
    def __init__(self):
        super().__init__("silent_mapper")
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.results = self.create_publisher(StepResult, "step_result", qos)
        self.create_subscription(ActionCommand, "action", lambda _: None, qos)
        self.create_service(ResetEpisode, "reset", self.on_reset)
        self.never = Future()

    async def on_reset(self, request, response):
        print("reset request received", flush=True)
        await self.never  # the executor goes on; this request stays unanswered
        return response


if __name__ == "__main__":
    spin_node(SilentMapper)
