"""The environment's settings and its two rule sets, torch- and gym-free: the world kinds, EnvConfig, the presets
(`default`, `thesis`; see env.MavExploreEnv for what each rule does), the rules a saved run trained under, and
the FIELD=VALUE changes the command line gives."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mav_explore_rl.preprocessing import DEFAULT_WALL_THRESHOLD, frame_channels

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
    # A small gain, with no_reverse only (docs/experiments/training-move-back.md).
    frontier_shaping: float = 0.1
    # Mask the move back to where the robot just came from, unless no other move is allowed: a greedy policy
    # whose stacked frames stop changing loops back and forth between two cells.
    no_reverse: bool = True
    # A third channel in each frame: the robot's cells in its last `trail_steps` poses (preprocessing.PathTrail;
    # 0: none, the thesis' two channels): the room it has flown through looks explored to it (docs/experiments/training-path-trail.md;
    # 100 poses measured above 500).
    trail_steps: int = 100
    # Mask the moves back to where the robot was in its last `no_revisit_steps` poses, unless no other move is
    # allowed (shield.RecentPositions: a greedy policy flew squares and longer loops until the idle limit; as
    # many as that limit's steps, so no loop fits in it; 0: none; docs/experiments/training-loops.md).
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
