"""What the mapper is asked (moves, scans, step ids) and what it answers (StepOutput), with the checks that refuse
a bad request before anything changes. Shared by the simulated and the live mapper."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mav_explore_mapper.config import MapperConfig

UP, DOWN, RIGHT, LEFT = 0, 1, 2, 3
ACTION_NAMES = ("up", "down", "right", "left")
ACTION_DIRECTIONS = np.array([(0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (-1.0, 0.0)])
ACTION_YAWS = (math.pi / 2, -math.pi / 2, 0.0, math.pi)


class CommandError(ValueError):
    """A command the mapper refuses; nothing moved and no map changed."""


@dataclass(frozen=True)
class StepOutput:
    step_id: int
    esdf: np.ndarray  # (submap_size, submap_size) float32, rows = y, in [-max_distance, max_distance]
    occupancy: np.ndarray  # (submap_size, submap_size) uint8 UNKNOWN / FREE / OCCUPIED
    submap_origin: tuple[float, float]  # world position of the corner of submap cell (0, 0)
    resolution: float  # metres per submap cell
    max_distance: float  # the ESDF's truncation in metres
    new_voxels: int
    collision: bool
    pose: tuple[float, float, float]  # x, y, yaw in the world frame
    known_voxels: int
    coverage: float  # observed share of the observable free space; NaN without a true world
    coverage_connected: float = float("nan")  # observed share of every free cell connected to the spawn region


def move_length(config: MapperConfig, action: int, magnitude: float) -> float:
    """The length of a commanded move, or CommandError saying why the command is refused."""
    if isinstance(action, bool) or not isinstance(action, (int, np.integer)) or not 0 <= int(action) < 4:
        raise CommandError(f"unknown action {action!r}: expected 0 (up), 1 (down), 2 (right) or 3 (left)")
    if not math.isfinite(magnitude):
        raise CommandError(f"magnitude {magnitude!r} is not a finite number")
    if magnitude < 0.0 or magnitude > config.max_step_size:
        raise CommandError(f"magnitude {magnitude!r} m is outside [0, {config.max_step_size}] m "
                           f"(0 means the default {config.step_size} m)")
    return config.step_size if magnitude == 0.0 else float(magnitude)


def next_step_id(requested: int | None, last: int) -> int:
    """The step id of a command: `requested` if it comes after `last` (None: the one after), else CommandError."""
    if requested is None:
        return last + 1
    if int(requested) <= last:
        raise CommandError(f"step_id {requested} is not after the last answered step {last}")
    return int(requested)


def check_scan_layout(ranges: int, intensities: int, angle_min: float, angle_max: float,
                      angle_increment: float) -> None:
    """CommandError unless a laser scan's arrays match its angles (sensor_msgs/LaserScan's layout)."""
    if angle_increment == 0.0 or not math.isfinite(angle_increment):
        raise CommandError(f"scan angle_increment {angle_increment!r} is not a usable step")
    expected = int(round((angle_max - angle_min) / angle_increment)) + 1
    if ranges != expected:
        raise CommandError(f"scan has {ranges} ranges, its angles describe {expected}")
    if intensities not in (0, ranges):
        raise CommandError(f"scan has {intensities} intensities for {ranges} ranges")
