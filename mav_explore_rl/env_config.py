"""The environment's settings and its two rule sets, torch- and gym-free: the world kinds, EnvConfig, the presets
(`default`, `thesis`; see env.MavExploreEnv for what each rule does), the rules a saved run trained under, and
the FIELD=VALUE changes the command line gives."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mav_explore_mapper.worlds import WorldSpecError, make_world
from mav_explore_planning.shield import SHIELD_CLEARANCE
from mav_explore_rl.preprocessing import DEFAULT_WALL_THRESHOLD, frame_channels
from mav_explore_ros.settings import check_settings, setting

# The generated kinds the presets were tuned and evaluated on, and those of issue 29 that they were not (worlds.md).
TUNED_KINDS = ("primitives", "rooms", "maze", "forest")
UNTUNED_KINDS = ("office", "flat", "warehouse", "mine", "cave")
GENERATED_KINDS = TUNED_KINDS + UNTUNED_KINDS
# What a world spec of several kinds draws from, each new world: "mixed" the thesis-like pair the presets were
# tuned on, "any" every tuned kind (the shipped model's evaluations were made on these, so the new kinds are
# kinds of their own rather than members of a mixture), "all" every generated kind, the buildings, mines and
# caves users explore included (issue 29's training worlds; evaluations of it use seeds no training draws).
MIXTURES = {"mixed": ("primitives", "rooms"), "any": TUNED_KINDS, "all": GENERATED_KINDS}


def check_world(world: str, resolution: float) -> None:
    """WorldSpecError for a world spec the environment would refuse at its first reset (a mixture: each of its
    kinds), naming every kind it takes: the generated ones, `map` and the mixtures."""
    kind = world.partition(":")[0]
    if kind not in GENERATED_KINDS + tuple(MIXTURES) + ("map",):
        raise WorldSpecError(f"unknown world kind '{kind}' in spec '{world}' (known: "
                             f"{', '.join(GENERATED_KINDS + ('map',) + tuple(MIXTURES))})")
    for spec in MIXTURES.get(world, (world,)):
        make_world(spec, resolution)


@dataclass(frozen=True)
class EnvConfig:
    reward_scale: float = setting(100.0, "new voxels per unit of reward (the thesis scaled \"in a magnitude of "
                                         "100\")", 1e-6, 1e9)
    collision_reward: float = setting(-1.0, "reward of a step that collides", -1e6, 1e6)
    idle_penalty: float = setting(0.01, "penalty per step without discoveries (times the steps in a row when "
                                        "idle_penalty_grows)", 0.0, 1e6)
    idle_penalty_grows: bool = setting(False, "the idle penalty grows with the idle steps in a row")
    max_idle_steps: int = setting(30, "steps in a row without discoveries that end the episode", 1, 10**9)
    max_consecutive_collisions: int = setting(5, "collisions in a row beyond which the episode ends", 0, 10**9)
    limits_terminate: bool = setting(False, "the idle and collision limits terminate (thesis) or truncate the "
                                            "episode")
    max_episode_steps: int = setting(500, "steps after which an episode is truncated", 1, 10**9)
    world_change_steps: int = setting(1, "a generated world changes after this many steps (0: never; 1: every "
                                         "episode)", 0, 10**12)
    frames: int = setting(4, "frames per stacked observation", 1, 64)
    wall_threshold: float = setting(float(DEFAULT_WALL_THRESHOLD), "colour below which a known cell is a wall", 1e-6,
                                    255.0)
    shield: bool = setting(True, "mask the moves the known map already shows blocked")
    shield_clearance: float = setting(SHIELD_CLEARANCE, "what a move must keep from known obstacles in metres (the "
                                                        "planners' robot radius)", 0.0, 100.0)
    # The mission's regime: the policy goes on from where the global planner lands it.
    handover_steps: int = setting(0, "steps in a row without discoveries after which the global planner "
                                     "(best-position) flies the robot on (0: never; missions hand over to the frontier planner after 3)",
                                  0, 10**9)
    # mav_explore_rl.shaping; 0.1: a 0.5 m step toward the frontier earns 5 idle penalties. A small gain, with
    # no_reverse only (docs/experiments/training-move-back.md).
    frontier_shaping: float = setting(0.1, "reward per metre a step brings the robot closer to the nearest "
                                           "frontier, and cost per metre away (0: none, as in the thesis)", 0.0, 1e6)
    # A greedy policy whose stacked frames stop changing loops back and forth between two cells.
    no_reverse: bool = setting(True, "mask the move back to where the robot just came from, unless no other move "
                                     "is allowed")
    # preprocessing.PathTrail: the room it has flown through looks explored to it
    # (docs/experiments/training-path-trail.md; 100 poses measured above 500).
    trail_steps: int = setting(100, "a third channel in each frame: the robot's cells in its last trail_steps "
                                    "poses (0: none, the thesis' two channels)", 0, 10**6)
    # shield.RecentPositions: a greedy policy flew squares and longer loops until the idle limit; as many as that
    # limit's steps, so no loop fits in it (docs/experiments/training-loops.md).
    no_revisit_steps: int = setting(30, "mask the moves back to where the robot was in its last no_revisit_steps "
                                        "poses, unless no other move is allowed (0: none)", 0, 10**6)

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
        check_settings(self, "EnvConfig setting")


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
