"""env_node: an actor that runs episodes of MavExplore-v0 against a running mapper_node over ROS.

It picks actions with a policy (today: uniformly random) and publishes every observation as sensor_msgs/Image on
`observation` (grey unknown, white known, black walls; up is +y), so a person can watch in RViz or Foxglove.
The environment talks to the mapper through its own rclpy context, exactly as a training script would.
"""
from __future__ import annotations

import sys

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from mav_explore_mapper.client import MapperUnavailable
from mav_explore_ros.runtime import StartupError, declare, spin_node, stop_requested

POLICIES = ("random",)


def image_message(rgb: np.ndarray, header) -> Image:
    return Image(header=header, height=rgb.shape[0], width=rgb.shape[1], encoding="rgb8", is_bigendian=0,
                 step=rgb.shape[1] * 3, data=rgb.tobytes())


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
        if self.policy not in POLICIES:
            raise StartupError(f"parameter 'policy' must be one of {POLICIES}, got '{self.policy}'")
        from mav_explore_rl.env import MavExploreEnv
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
        self.create_timer(0.0, self._step)

    def _publish_observation(self) -> None:
        header = Header(stamp=self.get_clock().now().to_msg(), frame_id="map")
        self.observation_pub.publish(image_message(self.env.render(), header))

    def _step(self) -> None:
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
            # The mapper misbehaved: say so and start a new episode once it answers properly again.
            self.get_logger().error(str(exc), throttle_duration_sec=5.0)
            self._needs_reset = True

    def _advance(self) -> None:
        if self._needs_reset:
            self.env.reset(seed=self._seed if self._episode == 0 else None)
            self._needs_reset, self._episode_return = False, 0.0
            self._publish_observation()
            return
        _, reward, terminated, truncated, info = self.env.step(int(self.rng.integers(4)))
        self._episode_return += reward
        self._publish_observation()
        if terminated or truncated:
            self._episode += 1
            self.get_logger().info(
                f"episode {self._episode}: {info['episode_step']} steps, return {self._episode_return:.1f}, "
                f"coverage {info['coverage']:.3f}, {'terminated' if terminated else 'truncated'}")
            self._needs_reset = True
            if self.episodes and self._episode >= self.episodes:
                self.get_logger().info(f"{self._episode} episodes done")
                self.context.try_shutdown()  # ends spin(); main() then cleans up

    def destroy_node(self) -> None:
        self.env.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    # Its steps wait on the environment's own rclpy context: signals must only ask it to stop (see spin_node).
    return spin_node(EnvNode, args, own_signals=True)


if __name__ == "__main__":
    sys.exit(main())
