"""env_node: an actor that runs episodes of MavExplore-v0 against a running mapper_node over ROS.

It picks actions with a policy and publishes every observation as sensor_msgs/Image on `observation` (grey
unknown, white known, black walls; up is +y), so a person can watch in RViz or Foxglove. The environment talks to
the mapper through its own rclpy context, exactly as a training script would.

- policy:=random: uniformly random moves.
- policy:=server: every action comes from policy_server_node's `get_action`, asked with the stacked observation;
  the step waits for the answer without blocking the node (the answer resumes it). While no server answers with
  an action (none running yet, no weights yet) it moves at random and says so.
- send_transitions:=true: its episodes go to trainer_node in TransitionBatch messages on `transitions`, each
  carrying the policy version that chose its newest action. It starts once it hears from trainer_node (on
  `trainer_progress`) and waits, saying for how long, while it is more than `max_batches_ahead` batches ahead of
  what the trainer has taken: the trainer's pace sets the actors' (-1: it never waits, and batches the trainer
  cannot take in time are lost).
- exploration: `epsilon` is a fixed chance of a random move instead of the server's; with `actors` > 0 the
  actor takes instead its rate on Ape-X's ladder (mav_explore_rl/exploration.py) from `actor_index`, so many
  actors explore from 0.4 down to nearly greedy. With `noisy_exploration` it asks the server to explore: the
  action under this actor's own noise of the noisy layers (as `mav-explore train` acts); else the greedy one.
"""
from __future__ import annotations

import array
import sys
import time

import numpy as np
from mav_explore_msgs.msg import TrainerProgress, TransitionBatch
from mav_explore_msgs.srv import GetAction
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from mav_explore_mapper.client import MapperUnavailable
from mav_explore_planning.shield import mask_bits
from mav_explore_rl.env import MavExploreEnv
from mav_explore_rl.exploration import ladder_epsilon
from mav_explore_rl.interface import GET_ACTION_SERVICE, PROGRESS_QOS, PROGRESS_TOPIC, TRANSITIONS_QOS, \
    TRANSITIONS_TOPIC
from mav_explore_rl.transitions import Records, SendWindow, Stream, TransitionBatcher
from mav_explore_ros.runtime import StartupError, declare, spin_node, stop_requested

POLICIES = ("random", "server")
RESEND_S = 2.0  # a get_action request unanswered this long is sent again (a server may have restarted)


def image_message(rgb: np.ndarray, header) -> Image:
    return Image(header=header, height=rgb.shape[0], width=rgb.shape[1], encoding="rgb8", is_bigendian=0,
                 step=rgb.shape[1] * 3, data=rgb.tobytes())


def batch_message(actor_id: int, sequence: int, policy_version: int, records: Records) -> TransitionBatch:
    """Records as a TransitionBatch (trainer_node.batch_records reads it back)."""
    msg = TransitionBatch(actor_id=actor_id, incarnation=records.incarnation, sequence=sequence,
                          policy_version=policy_version, frame_channels=records.frame_shape[0],
                          frame_height=records.frame_shape[1], frame_width=records.frame_shape[2])
    # Typed arrays are taken as they are; numpy arrays or lists would be checked element by element.
    msg.frames = array.array("B", records.frames.tobytes())
    msg.actions = array.array("b", records.actions.tobytes())
    msg.rewards = array.array("f", records.rewards.tobytes())
    msg.endings = array.array("B", records.endings.tobytes())
    msg.collisions = records.collisions.tolist()
    msg.allowed = array.array("B", records.allowed.tobytes())
    if records.corners is not None:
        msg.corners = array.array("d", records.corners.tobytes())
    return msg


class EnvNode(Node):
    def __init__(self) -> None:
        super().__init__("env_node")
        world = declare(self, "world", "primitives", "world spec; a kind without seed draws new worlds")
        seed = declare(self, "seed", 0, "seed of the first episode", 0, 2**31 - 1)
        self.episodes = declare(self, "episodes", 0, "episodes to run, then exit (0: until stopped)", 0, 10**9)
        self.policy = declare(self, "policy", "random", f"how actions are chosen: {', '.join(POLICIES)}")
        mapper_namespace = declare(self, "mapper_namespace", "", "namespace of the mapper_node to drive")
        timeout = declare(self, "timeout", 10.0, "seconds to wait for the mapper's answers", 0.1, 600.0)
        self.wait_for_mapper = declare(self, "wait_for_mapper", False,
                                       "keep trying when the mapper does not answer (else exit with code 1)")
        self.actor_id = declare(self, "actor_id", 0, "this actor's id towards policy server and trainer", 0,
                                2**32 - 1)
        fixed_epsilon = declare(self, "epsilon", 0.0, "chance of a random move instead of the server's (used when "
                                "actors is 0)", 0.0, 1.0)
        actors = declare(self, "actors", 0, "actors in the ladder of exploration rates this actor is on (0: no "
                         "ladder, epsilon applies; else the ladder's rate replaces epsilon)", 0, 10_000)
        actor_index = declare(self, "actor_index", 0, "this actor's place on that ladder, 0 (explores most) to "
                              "actors - 1", 0, 9_999)
        self.noisy_exploration = declare(self, "noisy_exploration", False, "ask the policy server for the action "
                                         "under this actor's own noisy-layer noise instead of the greedy one")
        send_transitions = declare(self, "send_transitions", False,
                                   f"publish the episodes' transitions on '{TRANSITIONS_TOPIC}' for trainer_node")
        batch_size = declare(self, "transition_batch", 32, "transitions per batch (an episode's end sends at once)",
                             1, 10_000)
        max_ahead = declare(self, "max_batches_ahead", 4, "batches sent that trainer_node has not taken, beyond "
                            "which this actor waits for it (-1: never waits)", -1, 10_000)
        if self.policy not in POLICIES:
            raise StartupError(f"parameter 'policy' must be one of {POLICIES}, got '{self.policy}'")
        if actors and actor_index >= actors:
            raise StartupError(f"parameter 'actor_index' must be below 'actors' ({actors}), got {actor_index}")
        self.epsilon = ladder_epsilon(actor_index, actors) if actors else fixed_epsilon
        if actors:
            ignored = f" (epsilon {fixed_epsilon} is not used)" if fixed_epsilon else ""
            self.get_logger().info(f"actor {actor_index} of {actors} on the exploration ladder: epsilon "
                                   f"{self.epsilon:.5f}{ignored}")
        self.env = MavExploreEnv(transport="ros", world=world, namespace=mapper_namespace or self.get_namespace(),
                                 timeout=timeout, render_mode="rgb_array")
        self.env.transport.cancelled = stop_requested
        self.rng = np.random.default_rng(seed)
        self.observation_pub = self.create_publisher(
            Image, "observation", QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE))
        self._seed = seed
        self._episode = 0
        self._episode_return = 0.0
        self._needs_reset = True
        self.exit_code = 0
        self._observation, self._info = None, None
        self._policy_version = 0  # of the weights that chose the last action (0: a random move)
        self.policy_client = self.create_client(GetAction, GET_ACTION_SERVICE) if self.policy == "server" else None
        self._pending, self._asked_at = None, 0.0
        size = self.env.transport.config.submap_size
        # this run of the actor: its batches count from 0 again, and the trainer tells its runs apart by this
        incarnation = time.time_ns()
        self.batcher = TransitionBatcher((self.env.config.frame_channels, size, size), batch_size, incarnation,
                                         trail=self.env.config.trail_steps > 0) if send_transitions else None
        self._batches_sent = 0
        self.window = SendWindow(self.actor_id, incarnation, max_ahead) \
            if send_transitions and max_ahead >= 0 else None
        self._waiting_since: float | None = None  # for the trainer
        self._waits, self._waited_s = 0, 0.0
        if send_transitions:
            self.transitions_pub = self.create_publisher(TransitionBatch, TRANSITIONS_TOPIC, TRANSITIONS_QOS)
        if self.window is not None:
            self.create_subscription(TrainerProgress, PROGRESS_TOPIC, self._on_progress, PROGRESS_QOS)
        self._timer = self.create_timer(0.0, self._step)
        if self.policy_client is not None:
            self.create_timer(RESEND_S, self._check_request)

    def _newest_frame(self) -> np.ndarray:
        return self._observation[-self.env.config.frame_channels:]

    def _publish_observation(self) -> None:
        header = Header(stamp=self.get_clock().now().to_msg(), frame_id="map")
        self.observation_pub.publish(image_message(self.env.render(), header))

    def _step(self) -> None:
        if self.window is not None and self.window.must_wait():
            return self._wait_for_trainer()
        resetting = self._needs_reset
        try:
            self._advance()
        except MapperUnavailable as exc:
            if stop_requested():
                return
            self.get_logger().error(str(exc), throttle_duration_sec=5.0)
            self._needs_reset = True
            if not self.wait_for_mapper:
                self.get_logger().error("giving up (set wait_for_mapper:=true to keep trying)")
                self.exit_code = 1
                self.context.try_shutdown()
        except ValueError as exc:
            if resetting:
                # A refused reset (a world the mapper does not take, an answer this environment cannot use) is
                # refused again if asked again: it ends the actor.
                self.get_logger().error(f"{exc}: giving up")
                self.exit_code = 2
                self.context.try_shutdown()
                return
            # The mapper misbehaved mid-episode: say so and start a new episode once it answers properly again.
            self.get_logger().error(str(exc), throttle_duration_sec=5.0)
            self._needs_reset = True

    def _advance(self) -> None:
        if self._needs_reset:
            self._observation, self._info = self.env.reset(seed=self._seed if self._episode == 0 else None)
            self._needs_reset, self._episode_return = False, 0.0
            if self.batcher is not None:
                self.batcher.start_episode(self._newest_frame(), mask_bits(self._info["allowed"]),
                                           self._info["submap_origin"])
            self._publish_observation()
            return
        action = self._action()
        if action is None:
            return  # asked the policy server: its answer resumes the steps
        self._observation, reward, terminated, truncated, info = self.env.step(action)
        self._info = info
        self._episode_return += reward
        self._publish_observation()
        if self.batcher is not None:
            self.batcher.add(action, reward, self._newest_frame(), terminated, truncated, info["collision"],
                             mask_bits(info["allowed"]), info["submap_origin"])
            if self.batcher.ready():
                self._send_transitions()
        if terminated or truncated:
            self._episode += 1
            version = f", policy version {self._policy_version}" if self.policy == "server" else ""
            self.get_logger().info(
                f"episode {self._episode}: {info['episode_step']} steps, return {self._episode_return:.1f}, "
                f"coverage {info['coverage']:.3f}, {'terminated' if terminated else 'truncated'}{version}")
            self._needs_reset = True
            if self.episodes and self._episode >= self.episodes:
                self.get_logger().info(f"{self._episode} episodes done")
                self.context.try_shutdown()  # ends spin(); main() then cleans up

    def _random_action(self) -> int:
        self._policy_version = 0
        return int(self.rng.integers(4))

    def _action(self) -> int | None:
        """The next move, or None after sending the policy server a request."""
        if self.policy == "random":
            return self._random_action()
        if self._pending is None:
            if not self.policy_client.service_is_ready():
                self.get_logger().warning(f"no policy server on '{self.policy_client.srv_name}': moving at random",
                                          throttle_duration_sec=5.0)
                return self._random_action()
            request = GetAction.Request(actor_id=self.actor_id, last_action=int(self._info["last_action"]),
                                        collision=bool(self._info["collision"]), explore=self.noisy_exploration)
            request.observation = array.array("B", self._observation.tobytes())
            self._pending, self._asked_at = self.policy_client.call_async(request), time.monotonic()
            self._timer.cancel()
            self._pending.add_done_callback(lambda _: self._timer.reset())
            return None
        if not self._pending.done():
            return None
        response, self._pending = self._pending.result(), None
        if response.error:
            self.get_logger().warning(f"policy server: {response.error}; moving at random", throttle_duration_sec=5.0)
            return self._random_action()
        self._policy_version = int(response.policy_version)
        if self.epsilon and self.rng.random() < self.epsilon:
            return int(self.rng.integers(4))
        return int(response.action)

    def _check_request(self) -> None:
        """Ask again when an answer is overdue: a request to a server that has gone is never answered."""
        if self._pending is not None and not self._pending.done() and time.monotonic() - self._asked_at > RESEND_S:
            self.policy_client.remove_pending_request(self._pending)
            self._pending = None
            self.get_logger().warning(f"no answer on '{self.policy_client.srv_name}' within {RESEND_S} s: asking "
                                      "again", throttle_duration_sec=5.0)
            self._timer.reset()

    def _wait_for_trainer(self) -> None:
        """No step until trainer_progress says the trainer has caught up (_on_progress resumes)."""
        self._timer.cancel()
        if self._waiting_since is not None:
            return
        self._waiting_since = time.monotonic()
        if self.window.trainer_id is None:
            self.get_logger().info(f"waiting for trainer_node on '{PROGRESS_TOPIC}' before sending transitions",
                                   throttle_duration_sec=5.0)
        else:
            self.get_logger().info(f"{self.window.ahead()} batches ahead of trainer_node (limit "
                                   f"{self.window.max_ahead}): waiting for it", throttle_duration_sec=5.0)

    def _on_progress(self, msg: TrainerProgress) -> None:
        self.window.on_progress(int(msg.trainer_id), {
            int(actor): Stream(int(incarnation), int(taken))
            for actor, incarnation, taken in zip(msg.actor_ids, msg.incarnations, msg.next_sequences)})
        if self._waiting_since is None or self.window.must_wait():
            return
        waited = time.monotonic() - self._waiting_since
        self._waiting_since = None
        self._waits, self._waited_s = self._waits + 1, self._waited_s + waited
        self.get_logger().info(f"waited {waited:.3f} s for trainer_node ({self._waits} waits, "
                               f"{self._waited_s:.1f} s in all)", throttle_duration_sec=5.0)
        self._timer.reset()

    def _send_transitions(self) -> None:
        msg = batch_message(self.actor_id, self._batches_sent, self._policy_version, self.batcher.take())
        msg.header = Header(stamp=self.get_clock().now().to_msg(), frame_id="map")
        self.transitions_pub.publish(msg)
        self._batches_sent += 1
        if self.window is not None:
            self.window.on_sent()

    def destroy_node(self) -> None:
        self.env.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    # Its steps wait on the environment's own rclpy context: signals must only ask it to stop (see spin_node).
    return spin_node(EnvNode, args, own_signals=True)


if __name__ == "__main__":
    sys.exit(main())
