"""Test peer: a mapper impostor that answers every reset and action with a malformed (10x10) submap."""
from mav_explore_ros.runtime import spin_node
from mav_explore_msgs.msg import ActionCommand, StepResult
from mav_explore_msgs.srv import ResetEpisode
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy


def malformed(step_id: int) -> StepResult:
    result = StepResult(step_id=step_id)
    result.submap.width = result.submap.height = 10
    result.submap.esdf = [0.0] * 100
    result.submap.occupancy = [0] * 99  # one short
    return result


class FakeMapper(Node):
    def __init__(self):
        super().__init__("mapper_node")
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.results = self.create_publisher(StepResult, "step_result", qos)
        self.create_subscription(ActionCommand, "action", lambda m: self.results.publish(malformed(m.step_id)), qos)
        self.create_service(ResetEpisode, "reset", self.on_reset)

    def on_reset(self, request, response):
        response.success, response.initial = True, malformed(0)
        return response


if __name__ == "__main__":
    spin_node(FakeMapper)
