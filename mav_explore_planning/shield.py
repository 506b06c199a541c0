"""The safety shield: which of the four 0.5 m moves the known map does not already show blocked.

A move is blocked when its path comes closer to a known obstacle than the robot's planning clearance: the
mapper's own clearance test (raycast.path_clearance, bilinear, every 5 cm) on the known ESDF of the submap,
whose distances are measured between cell centres. Known walls are about a voxel thicker than true ones, so the
centre distance is close to the true distance to a wall's edge (the planners' allowance, lattice.py); unknown
space does not block (the ESDF is positive there). The policy learns where to go, not what it can already
see: a blocked move is masked at acting time, in training and in missions, and in the bootstrap target. Only
the submap and the robot's pose are needed, so the shield works the same in-process and over ROS, and its cost
does not depend on the map's size. A robot already closer than the clearance to a known obstacle (known walls
are thicker than true ones: the mapper accepts it there) may leave by a move that ends with more clearance and
never comes closer on the way, as the planners' escape rule lets it (lattice.py); without that, every move was
blocked there, none was masked, and such spots gave two thirds of the DQN's collisions in missions. When every
move is still blocked none is masked: the mapper, which checks the true world, decides.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from mav_explore_mapper.commands import ACTION_DIRECTIONS
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.raycast import path_clearance

ALL_ALLOWED = np.ones(4, dtype=bool)
SAMPLE_EVERY_M = 0.05
MOVE_M = MapperConfig().step_size  # the policy's moves: an action's default magnitude
# What a move keeps from known obstacles in training (EnvConfig.shield_clearance): the robot's radius alone, the
# planners' clearance. Measured to cell centres, a known wall's edge is about that far already (module docstring).
SHIELD_CLEARANCE = MapperConfig().robot_radius


def allowed_moves(esdf: np.ndarray, origin: tuple[float, float], resolution: float,
                  position: tuple[float, float], needed_clearance: float, step: float = MOVE_M) -> np.ndarray:
    """(4,) bool: the moves of `step` metres from `position` whose path keeps `needed_clearance` in the ESDF
    `esdf` (rows = y, the corner of cell (0, 0) at `origin`)."""
    x, y = position[0] - origin[0], position[1] - origin[1]
    samples = int(math.ceil(step / SAMPLE_EVERY_M)) + 1
    here = path_clearance(esdf, resolution, x, y, x, y, 1)
    allowed = np.zeros(4, dtype=bool)
    for a, (dx, dy) in enumerate(ACTION_DIRECTIONS):
        ex, ey = x + dx * step, y + dy * step
        on_the_way = path_clearance(esdf, resolution, x, y, ex, ey, samples)
        allowed[a] = on_the_way >= needed_clearance or (  # or an escape from a tight spot (module docstring)
            here < needed_clearance and on_the_way >= here and path_clearance(esdf, resolution, ex, ey, ex, ey, 1) > here)
    return allowed if allowed.any() else ALL_ALLOWED.copy()


def allowed_from_output(output, needed_clearance: float, step: float = MOVE_M) -> np.ndarray:
    """allowed_moves on a mapper answer (StepOutput): its submap and the robot's pose."""
    return allowed_moves(output.esdf, output.submap_origin, output.resolution, output.pose[:2], needed_clearance,
                         step)


def without_reverse(allowed: np.ndarray, last_action: int) -> np.ndarray:
    """`allowed` less the move opposite to `last_action` (up/down, right/left: actions 2k and 2k + 1), unless
    that leaves none."""
    kept = np.array(allowed, dtype=bool)
    kept[last_action ^ 1] = False
    return kept if kept.any() else np.array(allowed, dtype=bool)


class RecentPositions:
    """The robot's last `steps` positions, to mask the moves back to them (EnvConfig.no_revisit_steps). The move
    straight back is not the only loop of a greedy policy whose stacked frames stop changing: in explored rooms
    the default policy of 2026-12-20 flew squares of four 0.5 m moves until the idle limit ended 9 of 20 rooms
    episodes. Bounded, so its cost does not grow with the mission."""

    def __init__(self, steps: int):
        self._positions: deque[tuple[float, float]] = deque(maxlen=steps)

    def reset(self) -> None:
        self._positions.clear()

    def add(self, pose) -> None:
        self._positions.append((float(pose[0]), float(pose[1])))

    def mask(self, allowed: np.ndarray, position, step: float = MOVE_M) -> np.ndarray:
        """`allowed` less the moves of `step` metres from `position` that end within 5 cm of a recent position;
        `allowed` itself when that leaves none (a dead end is left the way the robot came)."""
        if not self._positions:
            return np.array(allowed, dtype=bool)
        recent = np.asarray(self._positions)
        ends = np.asarray(position[:2], dtype=np.float64) + ACTION_DIRECTIONS * step
        revisits = (np.abs(ends[:, None, :] - recent[None]).max(axis=2) < 0.05).any(axis=1)
        kept = np.asarray(allowed, dtype=bool) & ~revisits
        return kept if kept.any() else np.array(allowed, dtype=bool)


def mask_bits(allowed: np.ndarray) -> int:
    """(4,) bool -> an int of 4 bits (move a allowed: bit a set), as the replay memory stores it."""
    return int(np.dot(np.asarray(allowed, dtype=np.int64), 1 << np.arange(4)))


def bits_mask(bits: int) -> np.ndarray | None:
    """The (4,) bool mask of `bits` (mask_bits' inverse); None for 0, which means every move (a caller without
    a shield)."""
    return None if bits == 0 else (int(bits) >> np.arange(4)) & 1 == 1
