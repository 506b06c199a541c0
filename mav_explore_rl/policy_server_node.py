"""policy_server_node: greedy actions from the learned policy, as a service and, with drive:=true, as commands.

- Service `get_action` (GetAction): a stacked observation, or a raw LocalMap that joins the frame stack kept for
  the request's actor id (preprocessed as the environment does); answers the action, the Q-values and the
  version of the weights that answered. A request with `explore` is answered under its actor's own noise
  stream of the noisy layers (seeded from `noise_seed` and the actor id), the others greedily. A malformed
  request is answered with `error`, and the server serves on.
- Weights: the `checkpoint` file at start (the shipped model by default; exit code 2 naming it when it is
  missing, corrupt or of other shapes; `none`: no weights until trainer_node's),
  then every PolicyWeights from trainer_node on `policy_weights`. A swap replaces the model whole between two
  requests; weights of another network are refused with a logged error, and the old ones stay.
- drive:=true follows a mapper's `step_result` and publishes its next `action` itself, so that another stack's
  mapper is driven without env_node.

Everything runs in one executor thread, waiting on DDS: idle, the node uses no CPU (a driving one checks
five times a second for a command that waits for the mapper's subscription).
"""
from __future__ import annotations

import array
import sys
from pathlib import Path

import numpy as np
from mav_explore_msgs.msg import ActionCommand, PolicyWeights, StepResult
from mav_explore_msgs.srv import GetAction
from rclpy.node import Node

from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.interface import ACTION_TOPIC, LOCKSTEP_QOS, STEP_RESULT_TOPIC
from mav_explore_planning.shield import bits_mask
from mav_explore_rl.checkpoints import DEFAULT_MODEL, FORMAT, PolicyError, load_policy
from mav_explore_rl.driver import Driver
from mav_explore_rl.env_config import EnvConfig
from mav_explore_rl.interface import GET_ACTION_QOS, GET_ACTION_SERVICE, WEIGHTS_QOS, WEIGHTS_TOPIC
from mav_explore_rl.policy_server import PolicyServer
from mav_explore_ros.names import namespaced
from mav_explore_ros.runtime import StartupError, declare, declare_settings, spin_node

# A command published before the mapper's subscription has matched would be lost: it waits, checked this often.
UNMATCHED_RETRY_S = 0.2


class PolicyServerNode(Node):
    def __init__(self) -> None:
        super().__init__("policy_server_node")
        checkpoint = declare(self, "checkpoint", "shipped", "policy to serve at start: 'shipped' (the model in "
                             "this package), a model.pt of mav-explore train, or 'none' (wait for trainer_node)")
        # what the observations are made of: the environment's and the mapper's settings
        seen = declare_settings(self, EnvConfig, only=("frames", "wall_threshold", "trail_steps"))
        (size,) = declare_settings(self, MapperConfig, only=("submap_size",)).values()
        drive = declare(self, "drive", False, "follow the mapper's step_result and publish its next action")
        mapper_namespace = declare(self, "mapper_namespace", "", "namespace of the mapper to drive")
        threads = declare(self, "torch_threads", 1, "threads torch may use per request", 1, 256)
        noise_seed = declare(self, "noise_seed", 0, "seed of the actors' noise streams (with each actor id) for "
                             "requests that explore", 0, 2**31 - 1)
        import torch  # why: torch loads here, under the node's own signal handling, not at import (see main)
        torch.set_num_threads(threads)
        self.server = PolicyServer(seen["frames"], size, seen["wall_threshold"], seen["trail_steps"], noise_seed)
        if checkpoint == "shipped":
            checkpoint = str(DEFAULT_MODEL)
        if checkpoint not in ("", "none"):
            try:
                policy = load_policy(Path(checkpoint))  # its errors name the file
            except PolicyError as exc:
                raise StartupError(f"parameter 'checkpoint': {exc}") from exc
            try:
                self.server.accept(policy)
            except PolicyError as exc:
                raise StartupError(f"parameter 'checkpoint': '{checkpoint}': {exc}") from exc
            self.get_logger().info(f"serving '{checkpoint}' (trained {self.server.policy.steps} steps)")
        self.create_service(GetAction, GET_ACTION_SERVICE, self._on_get_action, qos_profile=GET_ACTION_QOS)
        self.create_subscription(PolicyWeights, WEIGHTS_TOPIC, self._on_weights, WEIGHTS_QOS)
        self.driver = Driver(self.server) if drive else None
        if drive:
            self.action_pub = self.create_publisher(ActionCommand, namespaced(mapper_namespace, ACTION_TOPIC),
                                                    LOCKSTEP_QOS)
            self.create_subscription(StepResult, namespaced(mapper_namespace, STEP_RESULT_TOPIC), self._on_result,
                                     LOCKSTEP_QOS)
            self._unsent: ActionCommand | None = None
            self.create_timer(UNMATCHED_RETRY_S, self._send_unsent)

    def _on_get_action(self, request: GetAction.Request, response: GetAction.Response) -> GetAction.Response:
        submap = request.submap
        if len(request.observation) and (submap.width or submap.height or len(submap.esdf)):
            answer = self.server.answer_error(PolicyError("give either a submap or an observation, not both"))
        elif len(request.observation):
            answer = self.server.act_on_observation(np.frombuffer(request.observation, dtype=np.uint8),
                                                    request.last_action, request.collision,
                                                    bits_mask(request.allowed_moves), request.actor_id,
                                                    request.explore)
        else:
            answer = self.server.act_on_submap(
                request.actor_id, np.frombuffer(submap.esdf, dtype=np.float32),
                np.frombuffer(submap.occupancy, dtype=np.uint8), submap.width, submap.height, submap.max_distance,
                request.last_action, request.collision, bits_mask(request.allowed_moves),
                (submap.origin.x, submap.origin.y), submap.resolution, request.explore)
        if answer.error:
            self.get_logger().warning(f"get_action of actor {request.actor_id}: {answer.error}",
                                      throttle_duration_sec=5.0)
        response.action = answer.action
        response.q_values = array.array("f", answer.q_values.astype(np.float32).tobytes())
        response.policy_version = answer.version
        response.error = answer.error
        return response

    def _on_weights(self, msg: PolicyWeights) -> None:
        try:
            if msg.format != FORMAT:
                raise PolicyError(f"format '{msg.format}' is not '{FORMAT}'")
            self.server.accept(load_policy(bytes(msg.data), msg.version))
        except PolicyError as exc:
            self.get_logger().error(f"weights version {msg.version} on '{WEIGHTS_TOPIC}' refused: {exc}")
            return
        self.get_logger().info(f"serving weights version {msg.version} (trained {msg.steps} steps)")
        if self.driver is not None:
            self._command(*self.driver.retry())

    def _on_result(self, msg: StepResult) -> None:
        submap = msg.submap
        self._command(*self.driver.on_result(
            msg.episode_id, msg.step_id, np.frombuffer(submap.esdf, dtype=np.float32),
            np.frombuffer(submap.occupancy, dtype=np.uint8), submap.width, submap.height, submap.max_distance,
            msg.collision, msg.error, (submap.origin.x, submap.origin.y), submap.resolution))

    def _command(self, command, answer) -> None:
        if command is None:
            if answer is not None and answer.error:
                self.get_logger().warning(f"not driving: {answer.error}", throttle_duration_sec=5.0)
            return
        step_id, action = command
        self._unsent = ActionCommand(step_id=step_id, action=action)
        self._send_unsent()

    def _send_unsent(self) -> None:
        if self._unsent is not None and self.action_pub.get_subscription_count() > 0:
            self.action_pub.publish(self._unsent)
            self._unsent = None


def main(args: list[str] | None = None) -> int:
    # Its construction imports torch and loads the shipped model (seconds on a loaded machine): with signals of
    # its own, a signal then ends it at once instead of after the loading (see spin_node).
    return spin_node(PolicyServerNode, args, own_signals=True)


if __name__ == "__main__":
    sys.exit(main())
