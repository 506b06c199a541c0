"""MavExplore-v0: the thesis' exploration task as a Gymnasium environment.

Four moves (up +y, down -y, right +x, left -x; 0.5 m). The observation is the last `frames` binary frames of the
local submap (known mask, walls and, with `trail_steps`, the robot's recent path as a third channel), stacked
oldest first: (12, 128, 128) uint8 by default, (8, 128, 128) under the thesis' rules.

Two sets of rules (EnvConfig, ENV_PRESETS):
- `thesis` (§3.4, §3.5): newly discovered voxels / reward_scale; a collision warning gives -20 instead, whatever
  was discovered; every step without discoveries costs 0.1 times the number of such steps in a row; episodes
  terminate after 30 steps in a row without discoveries or more than 5 collisions in a row, truncated at 500.
  Idling out costs 46.5, crashing out at least 120, so no ending is a shortcut.
- `default`: rewards in the loss's scale and nothing that depends on a counter the agent cannot see. Discovery
  as in the thesis (a discovering step earns a median +0.29), a collision -1, a step without discoveries a
  constant -0.01; the idle and collision limits end the episode as a truncation (bootstrapped, like the step
  budget), so no value depends on how long the robot has idled; the shield masks every move the known map
  already shows blocked (mav_explore_rl.shield); and a step earns 0.1 per metre it brings the robot closer to
  the nearest frontier of its submap, and costs as much per metre away (mav_explore_rl.shaping), so that the
  steps toward a door out of an explored room are told from the steps into its corner; the move straight back
  to the cell just left is masked (unless it is the only move allowed), since a greedy policy whose stacked
  frames stop changing otherwise flies back and forth between two cells until the idle limit, and so are the
  moves back to the last 30 poses (`no_revisit_steps`): it flew squares, and longer loops past a shorter mask,
  too. Under the thesis'
  rules a collision was 70 median discoveries and the idle penalty reached -3 a step: the mean reward per step
  was negative and Huber losses nearly L1.

`info["allowed"]` holds the four moves the policy may choose: the shield's (all four without it), less the move
the mapper just refused, or else (no_reverse) less the move back, and less the moves back to the last poses
(no_revisit_steps); a mask that would leave no move is not applied.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.commands import ACTION_NAMES, StepOutput
from mav_explore_rl.preprocessing import DEFAULT_WALL_THRESHOLD, DenoiseFn, ObservationStack, frame_channels
from mav_explore_rl.shield import ALL_ALLOWED, RecentPositions, allowed_from_output, without_reverse

GENERATED_KINDS = ("primitives", "rooms", "maze", "forest")
# What a world spec of several kinds draws from, each new world: "mixed" the thesis-like pair the presets were
# tuned on, "any" every generated kind.
MIXTURES = {"mixed": ("primitives", "rooms"), "any": GENERATED_KINDS}


@dataclass(frozen=True)
class EnvConfig:
    reward_scale: float = 100.0  # new voxels per unit of reward (the thesis scaled "in a magnitude of 100")
    collision_reward: float = -1.0
    idle_penalty: float = 0.01  # per step without discoveries (times the steps in a row when idle_penalty_grows)
    idle_penalty_grows: bool = False
    max_idle_steps: int = 30
    max_consecutive_collisions: int = 5  # the episode ends when exceeded
    limits_terminate: bool = False  # the idle and collision limits terminate (thesis) or truncate the episode
    max_episode_steps: int = 500
    world_change_steps: int = 1  # generated worlds change after this many steps (0: never; 1: every episode)
    frames: int = 4
    wall_threshold: float = DEFAULT_WALL_THRESHOLD
    shield: bool = True  # mask the moves the known map already shows blocked
    shield_clearance: float = 0.3  # what a move must keep from known obstacles (the planners' robot radius)
    # The mission's regime: after this many steps in a row without discoveries the global planner (best-position)
    # flies the robot on and the policy goes on from where it lands (0: never; missions hand over after 10).
    handover_steps: int = 0
    # Reward per metre that a step brings the robot closer to the nearest frontier, and cost per metre away
    # (mav_explore_rl.shaping; 0: none, as in the thesis). 0.1: a 0.5 m step toward it earns 5 idle penalties.
    # A small gain, with no_reverse only (README, 2026-12-20).
    frontier_shaping: float = 0.1
    # Mask the move back to where the robot just came from, unless no other move is allowed: a greedy policy
    # whose stacked frames stop changing loops back and forth between two cells.
    no_reverse: bool = True
    # A third channel in each frame: the robot's cells in its last `trail_steps` poses (preprocessing.PathTrail;
    # 0: none, the thesis' two channels): the room it has flown through looks explored to it (README, 2026-12-20;
    # 100 poses measured above 500).
    trail_steps: int = 100
    # Mask the moves back to where the robot was in its last `no_revisit_steps` poses, unless no other move is
    # allowed (shield.RecentPositions: a greedy policy flew squares and longer loops until the idle limit; as
    # many as that limit's steps, so no loop fits in it; 0: none; README, 2026-12-20, third session).
    no_revisit_steps: int = 30

    @property
    def frame_channels(self) -> int:
        return frame_channels(self.trail_steps)

    def __post_init__(self) -> None:
        """Refuse values no episode can be run with, naming the field."""
        whole = {"max_idle_steps": 1, "max_consecutive_collisions": 0, "max_episode_steps": 1,
                 "world_change_steps": 0, "frames": 1, "handover_steps": 0, "trail_steps": 0,
                 "no_revisit_steps": 0}
        for name, low in whole.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"EnvConfig.{name} must be a whole number >= {low}, got {value!r}")
        for name in ("reward_scale", "collision_reward", "idle_penalty", "wall_threshold", "shield_clearance",
                     "frontier_shaping"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"EnvConfig.{name} must be a finite number, got {value!r}")
        if self.reward_scale <= 0:
            raise ValueError(f"EnvConfig.reward_scale must be > 0, got {self.reward_scale}")
        for name in ("idle_penalty", "shield_clearance", "frontier_shaping"):
            if getattr(self, name) < 0:
                raise ValueError(f"EnvConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.wall_threshold <= 255:
            raise ValueError(f"EnvConfig.wall_threshold must be in (0, 255], got {self.wall_threshold}")


ENV_PRESETS = {
    "default": EnvConfig(),
    "thesis": EnvConfig(collision_reward=-20.0, idle_penalty=0.1, idle_penalty_grows=True, limits_terminate=True,
                        world_change_steps=10_000, shield=False, frontier_shaping=0.0,
                        no_reverse=False, trail_steps=0, no_revisit_steps=0),
}


def env_rules(rules: str, changes: dict[str, Any] | None = None) -> EnvConfig:
    """The EnvConfig of preset `rules` with `changes` (field: value) applied, for ablations of one rule at a time;
    ValueError naming an unknown preset or field, or a value EnvConfig refuses."""
    if rules not in ENV_PRESETS:
        raise ValueError(f"unknown rules '{rules}' (one of {', '.join(ENV_PRESETS)})")
    known = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = sorted(set(changes or {}) - known)
    if unknown:
        raise ValueError(f"unknown environment settings {unknown} (known: {', '.join(sorted(known))})")
    return dataclasses.replace(ENV_PRESETS[rules], **(changes or {}))


# Rules added to EnvConfig after runs were saved, with the value that reproduces what those runs trained under.
# The frontier shaping came with saving `env_config`, so a run without `env_config` trained without it too.
RULES_ADDED = {"frontier_shaping": 0.0, "no_reverse": False, "trail_steps": 0, "no_revisit_steps": 0}


def saved_env_changes(rules: str, saved: dict) -> dict[str, Any]:
    """The changes from preset `rules` that reproduce the rules a run was trained under, from what its folder
    saved: every EnvConfig field (`env_config`), authoritative even where the preset changed since; a rule added
    since (RULES_ADDED) takes its value from before it was added; runs saved before `env_config` kept only their
    `env_changes`."""
    preset = env_rules(rules)
    fields = {f.name for f in dataclasses.fields(EnvConfig)}
    saved_config = saved.get("env_config") or {}
    before = {k: v for k, v in RULES_ADDED.items() if k not in saved_config}
    trained = {**before, **{k: v for k, v in saved_config.items() if k in fields}}
    if "env_config" not in saved:
        trained.update(saved.get("env_changes") or {})
    return {k: v for k, v in trained.items() if v != getattr(preset, k)}


def parse_env_change(text: str) -> tuple[str, Any]:
    """"FIELD=VALUE" (an EnvConfig field, e.g. shield=false, world_change_steps=10000) as (field, typed value);
    ValueError saying what was expected."""
    name, sep, raw = text.partition("=")
    fields = {f.name: f for f in dataclasses.fields(EnvConfig)}
    if not sep or name not in fields:
        raise ValueError(f"'{text}' is not FIELD=VALUE with an environment setting as FIELD "
                         f"(one of {', '.join(sorted(fields))})")
    default = fields[name].default
    if isinstance(default, bool):
        if raw.lower() not in ("true", "false"):
            raise ValueError(f"{name} takes true or false, got '{raw}'")
        return name, raw.lower() == "true"
    try:
        return name, type(default)(raw)
    except ValueError:
        raise ValueError(f"{name} takes a{'n integer' if isinstance(default, int) else ' number'}, "
                         f"got '{raw}'") from None


def step_reward(config: EnvConfig, new_voxels: int, collision: bool, idle_steps: int) -> float:
    """The reward of one step; `idle_steps` counts this step if it discovered nothing."""
    reward = config.collision_reward if collision else new_voxels / config.reward_scale
    if idle_steps == 0:
        return reward
    return reward - config.idle_penalty * (idle_steps if config.idle_penalty_grows else 1)


class EpisodeRules:
    """The thesis' reward and endings, step by step: what the environment applies, and what the offline reader
    applies again to recorded missions."""

    def __init__(self, config: EnvConfig):
        self.config = config
        self.reset()

    def reset(self, output: StepOutput | None = None) -> None:
        """A new episode; `output`, its first answer, is needed for the frontier shaping only."""
        self.steps = self.idle_steps = self.collisions_in_a_row = 0
        self.frontier_distance = self._frontier_distance(output)

    def _frontier_distance(self, output: StepOutput | None) -> float:
        if not self.config.frontier_shaping or output is None:
            return 0.0
        from mav_explore_rl.shaping import frontier_distance  # numba: compiled only where shaping is on
        return frontier_distance(output, self.config.shield_clearance)

    def handed_over(self, steps: int, output: StepOutput | None = None) -> None:
        """`steps` flown by the global planner, ending at answer `output`: they count toward the budget; the
        robot is no longer stuck; the shaping goes on from where they ended (the planner's way is not the
        policy's)."""
        self.steps += steps
        self.idle_steps = self.collisions_in_a_row = 0
        self.frontier_distance = self._frontier_distance(output)

    def step(self, new_voxels: int, collision: bool, output: StepOutput | None = None) -> tuple[float, bool, bool]:
        """(reward, terminated, truncated) of one step; `output`, its (last) answer, for the frontier shaping."""
        self.steps += 1
        self.idle_steps = 0 if new_voxels > 0 else self.idle_steps + 1
        self.collisions_in_a_row = self.collisions_in_a_row + 1 if collision else 0
        reward = step_reward(self.config, new_voxels, collision, self.idle_steps)
        if self.config.frontier_shaping:
            distance, self.frontier_distance = self.frontier_distance, self._frontier_distance(output)
            reward += self.config.frontier_shaping * (distance - self.frontier_distance)
        limit = (self.idle_steps >= self.config.max_idle_steps
                 or self.collisions_in_a_row > self.config.max_consecutive_collisions)
        terminated = limit and self.config.limits_terminate
        return reward, terminated, not terminated and (limit or self.steps >= self.config.max_episode_steps)


def resolve_denoiser(denoiser: DenoiseFn | str | None) -> DenoiseFn | None:
    if denoiser is None or denoiser == "none":
        return None
    if denoiser == "default":
        from mav_explore_rl.denoiser import default_denoiser
        return default_denoiser()
    if isinstance(denoiser, str):
        from mav_explore_rl.denoiser import Denoiser
        return Denoiser(denoiser)
    return denoiser


def _submap(output: StepOutput) -> tuple:
    """What an observation is made of (ObservationStack.push's arguments)."""
    return output.esdf, output.occupancy, output.max_distance, output.submap_origin, output.resolution


class MavExploreEnv(gym.Env):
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
            from mav_explore_rl.transports import LocalTransport
            self.transport = LocalTransport(mapper_config)
        elif transport == "ros":
            if self.config.handover_steps:
                raise ValueError("handover_steps needs the in-process mapper (transport='local'): the global "
                                 "planner reads the whole known map")
            from mav_explore_rl.transports import RosTransport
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
        self._history = [(output.pose[0], output.pose[1], output.new_voxels)]
        if self.config.handover_steps:  # imported here: the planners cost 0.7 s (numba) that few need
            from mav_explore_planning.planners import BestPositionPlanner, planning_clearance
            self._planner = BestPositionPlanner(planning_clearance(self.transport.config))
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
        if self.config.handover_steps:  # the best-position planner's memory of where the robot discovered what
            self._history.append((output.pose[0], output.pose[1], output.new_voxels))
        if self.config.handover_steps and self.rules.idle_steps >= self.config.handover_steps and \
                not (terminated or truncated):
            output, images, planned, explored = self._hand_over(output, images)
            terminated, truncated = explored, not explored and self.rules.steps >= self.config.max_episode_steps
        return self._observation(images, output), reward, terminated, truncated, self._info(output, planned)

    def _hand_over(self, output: StepOutput, images: np.ndarray):
        """The global planner's plan flown, as a mission does when its policy is stuck (mav_explore_planning.
        mission): its steps count toward the step budget but their discoveries are not the policy's reward, and
        the policy's next transition starts where the plan ended, so it learns from the states a mission leaves
        it in. (answer, images, steps flown, whether no reachable frontier is left: the world is explored)."""
        known = self.transport.known_map()
        plan, _ = self._planner.plan(known, np.array(output.pose[:2]), self._history)
        if plan is None:
            return output, images, 0, True
        flown = 0
        for move in plan.moves[:self.config.max_episode_steps - self.rules.steps]:
            start = np.array(output.pose[:2])
            output = self.transport.step(move.action, move.length)
            flown += 1
            self._last_action, self._last_output = move.action, output
            images = self._stack.push(*_submap(output))
            self._recent.add(output.pose)
            self._history.append((output.pose[0], output.pose[1], output.new_voxels))
            if output.collision:
                self._planner.collided(start, move.action)
                break
        else:
            self._planner.arrived(self.transport.known_map(), plan, np.array(output.pose[:2]))
        self.rules.handed_over(flown, output)
        return output, images, flown, False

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
                "pose": np.array(output.pose), "known_voxels": output.known_voxels,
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
