"""Test peer: a node whose first timer callback never returns (as one stuck in a call that DDS never answers),
printing "stuck in a callback" when it starts to hang."""
import threading

from rclpy.node import Node

from mav_explore_ros.runtime import spin_node


class StuckPeer(Node):
    def __init__(self):
        super().__init__("stuck_peer")
        self.create_timer(0.0, self.hang)

    def hang(self):
        print("stuck in a callback", flush=True)
        threading.Event().wait()


if __name__ == "__main__":
    spin_node(StuckPeer)
