"""Offline data: recorded missions turned back into episodes as MavExplore-v0 defines them, so that a learner
can be fed from bags.

A mission is the `step_result` topic of one simulated mapper. Each reset answer (step id 0) starts an episode;
refused commands are skipped. The action of a step is read off its pose: in simulation the robot faces the
direction of the move it was commanded, collision or not (this needs no pairing with the `action` topic, whose
messages a recorder may receive in another order than the answers). The environment's preprocessing, frame
stacking, reward and endings are applied again; an episode ends where the environment would have ended it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mav_explore_bag.definitions import import_message_type
from mav_explore_bag.reader import BagReader
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.mapper import ACTION_YAWS
from mav_explore_mapper.ros_messages import step_output_from_message
from mav_explore_rl.env import EnvConfig, EpisodeRules
from mav_explore_rl.preprocessing import DenoiseFn, FrameStack, observation_frame


def action_of_yaw(yaw: float) -> int:
    return int(np.argmin([abs(math.remainder(yaw - a, 2 * math.pi)) for a in ACTION_YAWS]))


@dataclass
class Episode:
    episode_id: int
    observations: np.ndarray  # (steps + 1, 2 * frames, H, W) uint8
    actions: np.ndarray  # (steps,) int64
    rewards: np.ndarray  # (steps,) float32
    coverage: np.ndarray  # (steps + 1,)
    terminated: bool
    truncated: bool


def episodes_from_bag(path: str | Path, namespace: str = "", config: EnvConfig | None = None,
                      mapper_config: MapperConfig | None = None,
                      denoiser: DenoiseFn | None = None) -> tuple[list[Episode], list[str]]:
    """The episodes of a bag, and the reader's problems (a damaged bag gives the episodes before the damage)."""
    from rclpy.serialization import deserialize_message
    config, mapper_config = config or EnvConfig(), mapper_config or MapperConfig()
    prefix = namespace.rstrip("/") + "/" if namespace else "/"
    result_topic = f"{prefix}step_result"
    result_type = import_message_type("mav_explore_msgs/msg/StepResult")
    reader = BagReader(path)
    episodes: list[Episode] = []
    rules = EpisodeRules(config)
    stack = None
    current: dict | None = None

    def frame(output):
        return observation_frame(output.esdf, output.occupancy, mapper_config.esdf_max_distance,
                                 config.wall_threshold, denoiser)

    def close(terminated: bool = False, truncated: bool = False) -> None:
        nonlocal current
        if current is not None and current["actions"]:
            episodes.append(Episode(current["id"], np.stack(current["observations"]),
                                    np.array(current["actions"], dtype=np.int64),
                                    np.array(current["rewards"], dtype=np.float32),
                                    np.array(current["coverage"]), terminated, truncated))
        current = None

    for message in reader.messages({result_topic}):
        result = deserialize_message(message.data, result_type)
        if result.error:
            continue
        if result.step_id == 0:
            close()
            output = step_output_from_message(result)
            stack = FrameStack(config.frames, (2,) + output.esdf.shape)
            rules.reset()
            current = {"id": result.episode_id, "observations": [stack.reset(frame(output))], "actions": [],
                       "rewards": [], "coverage": [output.coverage]}
            continue
        if current is None or result.episode_id != current["id"]:
            continue  # before the first reset, or after the episode ended
        output = step_output_from_message(result)
        reward, terminated, truncated = rules.step(output.new_voxels, output.collision)
        current["observations"].append(stack.push(frame(output)))
        current["actions"].append(action_of_yaw(output.pose[2]))
        current["rewards"].append(reward)
        current["coverage"].append(output.coverage)
        if terminated or truncated:
            close(terminated, truncated)
    close()
    return episodes, reader.problems
