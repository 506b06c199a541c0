"""A lockstep client of a running mapper_node: every command is paired with the StepResult of its step id, and
every wait is on the graph or on messages, with a deadline and an error naming what did not answer."""
from __future__ import annotations

import secrets
import time

import rclpy
from mav_explore_msgs.msg import ActionCommand, StepResult
from mav_explore_msgs.srv import ResetEpisode
from rclpy.executors import Executor
from rclpy.node import Node

from mav_explore_mapper import interface as names
from mav_explore_mapper.interface import LOCKSTEP_QOS
from mav_explore_ros.names import namespaced


class MapperUnavailable(RuntimeError):
    """The mapper did not answer in time (absent, dead or stuck); the message names the topic or service."""


class MapperClient:
    RESEND_S = 2.0

    def __init__(self, node: Node, namespace: str = "", timeout: float = 10.0, executor: Executor | None = None):
        """`executor` spins `node` while waiting (default: rclpy's global executor of the default context)."""
        self.node = node
        self.timeout = timeout
        self.executor = executor
        self.action_topic, self.result_topic, self.reset_service = (
            namespaced(namespace, names.ACTION_TOPIC), namespaced(namespace, names.STEP_RESULT_TOPIC),
            namespaced(namespace, names.RESET_SERVICE))
        self._action_pub = node.create_publisher(ActionCommand, self.action_topic, LOCKSTEP_QOS)
        self._results: dict[int, StepResult] = {}
        self._subscription = node.create_subscription(StepResult, self.result_topic, self._on_result, LOCKSTEP_QOS)
        self._reset_client = node.create_client(ResetEpisode, self.reset_service)
        self.next_step_id = 1
        self.cancelled = lambda: False  # a node shutting down sets this, so that no wait outlives it

    def close(self) -> None:
        self.node.destroy_publisher(self._action_pub)
        self.node.destroy_subscription(self._subscription)
        self.node.destroy_client(self._reset_client)

    def _on_result(self, msg: StepResult) -> None:
        self._results[msg.step_id] = msg

    def spin_until(self, condition, what: str, timeout: float | None) -> None:
        timeout = self.timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        while not condition():
            if self.cancelled():
                raise MapperUnavailable(f"stopped waiting for {what}: shutting down")
            if time.monotonic() > deadline:
                raise MapperUnavailable(f"no answer on {what} within {timeout} s"
                                        " (is mapper_node running in this ROS domain and namespace?)")
            rclpy.spin_once(self.node, executor=self.executor, timeout_sec=0.05)

    def wait_ready(self, timeout: float | None = None) -> None:
        """Until the mapper's reset service, its action subscription and its step_result publisher are matched."""
        self.spin_until(lambda: self._reset_client.service_is_ready()
                         and self._action_pub.get_subscription_count() > 0
                         and self._subscription.get_publisher_count() > 0,
                         f"'{self.reset_service}' / '{self.action_topic}' / '{self.result_topic}'", timeout)

    def reset(self, seed: int = -1, world: str = "", timeout: float | None = None) -> ResetEpisode.Response:
        """Call the reset service. A request that went to a mapper that has since died (DDS may still list it)
        is never answered, so an unanswered request is sent again every RESEND_S until the deadline. Every send
        carries this reset's own request id: a mapper that was only slow (building its world) answers the copies
        as it answered the first, so one call starts one episode (with seed -1, the seed the node picked once).
        The response's `seed`, `world` and `initial` (episode_id, spawn pose) say what is flown."""
        timeout = self.timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        if not self._reset_client.service_is_ready():
            self.wait_ready(timeout)
        request = ResetEpisode.Request(seed=int(seed), world=world, request_id=secrets.randbits(63) + 1)
        while True:
            future = self._reset_client.call_async(request)
            try:
                self.spin_until(future.done, f"service '{self.reset_service}'",
                                min(self.RESEND_S, max(deadline - time.monotonic(), 0.0)))
                break
            except MapperUnavailable:
                self._reset_client.remove_pending_request(future)
                if self.cancelled():
                    raise  # shutting down: sending again would only spin on, unanswered, until the deadline
                if time.monotonic() >= deadline:
                    raise MapperUnavailable(f"no answer on service '{self.reset_service}' within {timeout} s "
                                            "(is mapper_node running in this ROS domain and namespace?)") from None
        response = future.result()
        if response is None:
            raise MapperUnavailable(f"service '{self.reset_service}' failed: {future.exception()}")
        self._results.clear()
        self.next_step_id = 1
        return response

    def send(self, action: int, magnitude: float = 0.0, step_id: int | None = None) -> int:
        """Publish one command; returns its step id."""
        step_id = self.next_step_id if step_id is None else int(step_id)
        self.next_step_id = max(self.next_step_id, step_id + 1)
        self._action_pub.publish(ActionCommand(step_id=step_id, action=int(action), magnitude=float(magnitude)))
        return step_id

    def newest_result(self, timeout: float | None = None) -> StepResult:
        """The answer of the highest step id received, once there is one (a live mapper answers every scan)."""
        self.spin_until(lambda: bool(self._results), f"topic '{self.result_topic}'", timeout)
        return self._results[max(self._results)]

    def wait_result(self, step_id: int, timeout: float | None = None) -> StepResult:
        self.spin_until(lambda: step_id in self._results, f"topic '{self.result_topic}' for step {step_id}",
                         timeout)
        result = self._results.pop(step_id)
        for old in [k for k in self._results if k < step_id]:
            del self._results[old]
        return result

    def step(self, action: int, magnitude: float = 0.0, step_id: int | None = None,
             timeout: float | None = None) -> StepResult:
        return self.wait_result(self.send(action, magnitude, step_id), timeout)
