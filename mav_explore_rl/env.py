"""MavExplore-v0: the thesis' exploration task as a Gymnasium environment (MavExploreEnv documents it as
Gymnasium documents its own). Its settings and the two rule sets are env_config's; the reward and endings of a
step, episode_rules'; the moves the shield allows, mav_explore_planning.shield's.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np

from mav_explore_mapper.commands import ACTION_NAMES, StepOutput
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.transports import LocalTransport
from mav_explore_planning.lattice import Move
from mav_explore_planning.planners import planning_clearance
from mav_explore_planning.shield import ALL_ALLOWED, RecentPositions, allowed_from_output, without_reverse
from mav_explore_rl.env_config import GENERATED_KINDS, MIXTURES, EnvConfig
from mav_explore_rl.episode_rules import EpisodeRules
from mav_explore_rl.handover import HandOver
from mav_explore_rl.preprocessing import DenoiseFn, ObservationStack


def resolve_denoiser(denoiser: DenoiseFn | str | None) -> DenoiseFn | None:
    if denoiser is None or denoiser == "none":
        return None
    if denoiser == "default":
        from mav_explore_rl.denoiser import default_denoiser  # why: torch, loaded only where a denoiser is used
        return default_denoiser()
    if isinstance(denoiser, str):
        from mav_explore_rl.denoiser import Denoiser  # why: torch, loaded only where a denoiser is used
        return Denoiser(denoiser)
    return denoiser


def _submap(output: StepOutput) -> tuple:
    """What an observation is made of (ObservationStack.push's arguments)."""
    return output.esdf, output.occupancy, output.max_distance, output.submap_origin, output.resolution


class MavExploreEnv(gym.Env):
    """A MAV explores an unknown 2D world with the mapper's local submaps as its eyes (the thesis' task).

    ## Description

    Each step moves the robot 0.5 m in one of four directions; the mapper (in-process, or a mapper_node over ROS,
    one code path) integrates a laser scan and answers with its ESDF submap around the robot, the voxels newly
    discovered and whether the move was refused (a collision warning: the robot stays where it was). An episode
    is a spawn in a world: a generated kind (`primitives`, `rooms`, `maze`, `forest`; a new one every
    `world_change_steps`), a mixture of kinds (`mixed`, `any`), a seeded spec (`rooms:seed=3,width=16`) or a
    map (`map:PATH.yaml`).

    ## Action Space

    `Discrete(4)`: 0 up (+y), 1 down (-y), 2 right (+x), 3 left (-x), 0.5 m each. `info["allowed"]` says which
    of them the policy may choose (below); the environment flies any of the four.

    ## Observation Space

    `observation="thesis"` (the default): `Box(0, 255, (C * frames, 128, 128), uint8)`, the last `frames` (4)
    binary frames of the submap, oldest first, each of C channels: the known mask, the walls and, with
    `trail_steps`, the robot's cells in its last `trail_steps` poses (C = 3: (12, 128, 128) under the `default`
    rules; C = 2, the thesis' frames: (8, 128, 128) under `thesis`). Rows are y, row 0 the smallest.
    `observation="extended"`: `Dict(image=<that Box>, last_action=Discrete(5, start=-1), collision=Discrete(2))`,
    the last action (-1 after reset) and whether the mapper refused it.

    ## Rewards

    The sum of (EnvConfig; episode_rules.step_reward and EpisodeRules):
    - discovery: new voxels / `reward_scale` (100), or `collision_reward` instead on a refused move, whatever
      was discovered;
    - idling: minus `idle_penalty` on a step without discoveries, times the steps in a row without them when
      `idle_penalty_grows`;
    - frontier shaping: `frontier_shaping` per metre the step brought the robot closer to the nearest frontier
      of its submap, and as much off per metre away (a potential's difference: no loop earns from it).

    ## Starting State

    A random spawn in the episode's world (`reset(seed=...)` draws a new world of a generated kind;
    `options={"world": SPEC}` flies that one).

    ## Episode End

    Truncated after `max_episode_steps` (500). After `max_idle_steps` (30) steps in a row without discoveries,
    or more than `max_consecutive_collisions` (5) refused moves in a row, the episode ends as a termination when
    `limits_terminate`, else as a truncation (bootstrapped, like the step budget). With `handover_steps` (the
    mission's regime) a stuck policy hands over to the best-position planner instead; the episode terminates
    when no reachable frontier is left.

    ## Info

    `reset` and `step` both return `new_voxels`, `collision`, `coverage` (the observed share of the free space
    observable from where the robot can go), `coverage_connected` (of every free cell connected to the spawn),
    `allowed` ((4,) bool: the shield's moves, all four without it, less the move the mapper just refused or else,
    under `no_reverse`, the move back, less the moves back to the last `no_revisit_steps` poses; a mask that
    would leave no move is not applied), `pose` (x, y, yaw), `submap_origin` (the corner (x, y) of the newest
    frame's window: its trail is drawn from these, and the replay redraws it from them), `known_voxels`,
    `episode_step`, `idle_steps`, `last_action` (-1 after reset), `world` (the episode's spec) and
    `planned_steps` (steps the planner flew in this step, with `handover_steps`).

    ## Rule Sets

    `env_config.ENV_PRESETS` (`mav-explore train --rules`, by default the name of its `--preset`):
    - `default`: rewards in the loss's scale and nothing that depends on a counter the agent cannot see:
      discovery / 100, a collision -1, a constant -0.01 per step without discoveries, frontier shaping 0.1; the
      idle and collision limits truncate; a new world every episode; the shield on (moves the known submap shows
      blocked are not allowed), the move back and the moves back to the last 30 poses masked, a path trail of
      100 poses in the frames.
    - `thesis` (§3.4, §3.5; `mav-explore train --preset thesis`): discovery / 100, a collision -20, -0.1 times
      the steps in a row without discoveries, no shaping; the idle and collision limits terminate (idling out
      costs 46.5, crashing out at least 120: no ending is a shortcut); a new world every 10,000 steps; no
      shield, no move masks and the thesis' two channels.

    ## Arguments

    `transport` ("local": the mapper core in-process; "ros": a running mapper_node, lockstep by step id, in
    `namespace`, waiting `timeout` s), `world` (above), `config` (an EnvConfig; any of its fields may also be
    given as a keyword), `mapper_config` (the submaps expected), `denoiser`, `render_mode` ("rgb_array": the
    newest frame, unknown grey, free white, walls black, the trail blue) and `observation` (above).

    ## Version History

    - v0: the current version.
    """
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, transport: str = "local", world: str = "primitives", config: EnvConfig | None = None,
                 mapper_config: MapperConfig | None = None, namespace: str = "", timeout: float = 10.0,
                 denoiser: DenoiseFn | str | None = "default", render_mode: str | None = None,
                 observation: str = "thesis", **config_overrides: Any):
        """`denoiser`: "default" (the shipped auto-encoder where it beat threshold-only), None or "none"
        (threshold only), a checkpoint path, or any callable (masked normalised ESDF, mask) -> smoothed ESDF.
        `observation`: "thesis" (the image stack) or "extended" (a Dict: the image stack, the last action, -1 at
        an episode's start, and whether the mapper refused it)."""
        self.config = dataclasses.replace(config or EnvConfig(), **config_overrides)
        if transport == "local":
            self.transport = LocalTransport(mapper_config)
        elif transport == "ros":
            if self.config.handover_steps:
                raise ValueError("handover_steps needs the in-process mapper (transport='local'): the global "
                                 "planner reads the whole known map")
            from mav_explore_mapper.ros_transport import RosTransport  # why: rclpy, only where the env runs on ROS
            self.transport = RosTransport(namespace, timeout, mapper_config=mapper_config)
        else:
            raise ValueError(f"unknown transport '{transport}' (local or ros)")
        self.world_spec = world
        self.denoiser = resolve_denoiser(denoiser)
        self.render_mode = render_mode
        size = self.transport.config.submap_size
        self.action_space = gym.spaces.Discrete(4)
        channels = self.config.frame_channels
        images = gym.spaces.Box(0, 255, (channels * self.config.frames, size, size), dtype=np.uint8)
        if observation == "thesis":
            self.observation_space = images
        elif observation == "extended":
            self.observation_space = gym.spaces.Dict({"image": images, "last_action": gym.spaces.Discrete(5, start=-1),
                                                      "collision": gym.spaces.Discrete(2)})
        else:
            raise ValueError(f"unknown observation '{observation}' (thesis or extended)")
        self.observation = observation
        self._stack = ObservationStack(self.config.frames, size, self.config.trail_steps, self.config.wall_threshold,
                                       self.denoiser)
        self.rules = EpisodeRules(self.config)
        self._handover = HandOver(self.transport, planning_clearance(self.transport.config)) \
            if self.config.handover_steps else None
        self._recent = RecentPositions(self.config.no_revisit_steps)  # 0: it keeps none and masks nothing
        self._world: str | None = None
        self._world_steps = 0
        self._last_output: StepOutput | None = None

    # ------------------------------------------------------------------------------------------------------ worlds
    def _next_world(self, force_new: bool) -> str:
        """The spec for this episode: a given world as it is, or a generated kind with a seed of our own."""
        kind, _, options = self.world_spec.partition(":")
        if kind not in GENERATED_KINDS + tuple(MIXTURES) or "seed=" in options:
            return self.world_spec
        every = self.config.world_change_steps
        if self._world is None or force_new or (every and self._world_steps >= every):
            if kind in MIXTURES:  # each new world of one of the mixture's kinds
                kinds = MIXTURES[kind]
                kind, options = kinds[int(self.np_random.integers(len(kinds)))], ""
            seed = int(self.np_random.integers(2**31 - 1))
            self._world = f"{kind}:seed={seed}" + (f",{options}" if options else "")
            self._world_steps = 0
        return self._world

    # -------------------------------------------------------------------------------------------------- episodes
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        world = (options or {}).get("world") or self._next_world(force_new=seed is not None)
        output = self.transport.reset(int(self.np_random.integers(2**31 - 1)), world)
        self._episode_world = world
        self.rules.reset(output)
        if self._handover is not None:
            self._handover.start(output)
        self._last_action = -1
        images = self._stack.reset(*_submap(output))
        self._recent.reset()
        self._recent.add(output.pose)
        self._last_output = output
        return self._observation(images, output), self._info(output)

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not one of 0..3 ({', '.join(ACTION_NAMES)})")
        if self._last_output is None:
            raise RuntimeError("call reset() before step()")
        output = self.transport.step(int(action))
        self._world_steps += 1
        reward, terminated, truncated = self.rules.step(output.new_voxels, output.collision, output)
        self._last_action = int(action)
        self._last_output = output
        images = self._stack.push(*_submap(output))
        self._recent.add(output.pose)
        planned = 0
        if self._handover is not None:
            self._handover.record(output)
            if self.rules.idle_steps >= self.config.handover_steps and not (terminated or truncated):
                output, images, planned, explored = self._hand_over(output, images)
                terminated, truncated = explored, not explored and self.rules.steps >= self.config.max_episode_steps
        return self._observation(images, output), reward, terminated, truncated, self._info(output, planned)

    def _hand_over(self, output: StepOutput, images: np.ndarray):
        """The global planner's plan flown (handover.HandOver), as a mission does when its policy is stuck
        (mav_explore_missions.mission): its steps count toward the step budget but their discoveries are not the
        policy's reward, and the policy's next transition starts where the plan ended, so it learns from the
        states a mission leaves it in. (answer, images, steps flown, whether no reachable frontier is left: the
        world is explored)."""
        def flown(move: Move, answer: StepOutput) -> None:
            nonlocal images
            self._last_action, self._last_output = move.action, answer
            images = self._stack.push(*_submap(answer))
            self._recent.add(answer.pose)
        output, steps, explored = self._handover.fly(output, self.config.max_episode_steps - self.rules.steps, flown)
        if explored:
            return output, images, 0, True
        self.rules.handed_over(steps, output)
        return output, images, steps, False

    def _observation(self, images: np.ndarray, output: StepOutput):
        if self.observation == "thesis":
            return images
        return {"image": images, "last_action": np.int64(self._last_action),
                "collision": np.int64(output.collision)}

    def allowed(self, output: StepOutput) -> np.ndarray:
        """(4,) bool: the moves the policy may choose after `output` (module docstring)."""
        allowed = (allowed_from_output(output, self.config.shield_clearance) if self.config.shield
                   else ALL_ALLOWED.copy())
        if output.collision and self._last_action >= 0:
            allowed[self._last_action] = False
            if not allowed.any():  # the shield blocks all but the refused move: the true world decides
                allowed = ALL_ALLOWED.copy()
                allowed[self._last_action] = False
        elif self.config.no_reverse and self._last_action >= 0:
            allowed = without_reverse(allowed, self._last_action)
        allowed = self._recent.mask(allowed, output.pose)
        return allowed

    def _info(self, output: StepOutput, planned: int = 0) -> dict:
        return {"new_voxels": output.new_voxels, "collision": output.collision, "coverage": output.coverage,
                "allowed": self.allowed(output),
                "coverage_connected": output.coverage_connected,
                "pose": np.array(output.pose), "submap_origin": np.array(output.submap_origin, dtype=np.float64),
                "known_voxels": output.known_voxels,
                "episode_step": self.rules.steps, "idle_steps": self.rules.idle_steps,
                "last_action": self._last_action, "world": self._episode_world, "planned_steps": planned}

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() without a render mode draws nothing: make the environment with "
                            "render_mode='rgb_array'")
            return None
        if self._last_output is None:
            return None
        frame = self._stack.observation()[-self.config.frame_channels:]
        image = np.full(frame.shape[1:] + (3,), 128, dtype=np.uint8)  # unknown: grey
        image[frame[0] > 0] = 255
        image[frame[1] > 0] = 0
        if len(frame) == 3:
            image[(frame[2] > 0) & (frame[1] == 0)] = (60, 120, 255)  # the path trail: blue
        return image[::-1].copy()  # row 0 is the smallest y: flip so that up is +y

    def close(self):
        self.transport.close()
