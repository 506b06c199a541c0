"""The mapper core: a robot in a true world, its depth sensor, the occupancy map and ESDF it builds, and what it
answers to every move. Plain numpy/OpenCV/numba, no ROS.

The cost of a step depends on the sensor and the submap, not on the size of the world: rays are traversed cell by
cell, counters are kept as cells change, and the ESDF is recomputed only around cells whose occupancy flipped.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from mav_explore_mapper import esdf as esdf_field
from mav_explore_mapper import raycast
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.raycast import FREE, OCCUPIED, UNKNOWN  # noqa: F401  (re-exported cell states)
from mav_explore_mapper.worlds import World, make_world

UP, DOWN, RIGHT, LEFT = 0, 1, 2, 3
ACTION_NAMES = ("up", "down", "right", "left")
ACTION_DIRECTIONS = np.array([(0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (-1.0, 0.0)])
ACTION_YAWS = (math.pi / 2, -math.pi / 2, 0.0, math.pi)
# Samples per metre when checking a move against the true world's clearance.
PATH_SAMPLES_PER_M = 20


class CommandError(ValueError):
    """A command the mapper refuses; nothing moved and no map changed."""


@dataclass(frozen=True)
class StepOutput:
    step_id: int
    esdf: np.ndarray  # (submap_size, submap_size) float32, rows = y
    occupancy: np.ndarray  # (submap_size, submap_size) uint8 UNKNOWN / FREE / OCCUPIED
    submap_origin: tuple[float, float]  # world position of the corner of submap cell (0, 0)
    new_voxels: int
    collision: bool
    pose: tuple[float, float, float]  # x, y, yaw in the world frame
    known_voxels: int
    coverage: float  # NaN without a true world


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


class PreparedWorld:
    """What the mapper derives once per world: clearance, spawn places and the reachable free cells."""

    def __init__(self, world: World, config: MapperConfig):
        self.world = world
        free = np.ascontiguousarray(~world.occupied, dtype=np.uint8)
        distance = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * world.resolution
        # Distance from a cell centre to the nearest blocked cell's edge (its centre less half a voxel).
        self.clearance = np.maximum(distance - 0.5 * world.resolution, 0.0).astype(np.float64)
        needed = config.robot_radius + config.collision_margin
        traversable = (self.clearance >= needed).astype(np.uint8)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(traversable, connectivity=4)
        if count < 2:
            raise ValueError(f"world '{world.spec}' has no place where a robot of radius "
                             f"{config.robot_radius} m fits")
        largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        self.spawn_cells = np.argwhere(labels == largest)
        _, free_labels = cv2.connectedComponents(free, connectivity=4)
        r, c = self.spawn_cells[0]
        self.reachable = free_labels == free_labels[r, c]
        self.reachable_count = int(self.reachable.sum())


class Mapper:
    """One robot mapping one world at a time. `reset` starts an episode; `step` answers one move."""

    def __init__(self, config: MapperConfig | None = None):
        self.config = config or MapperConfig()
        self.pad = self.config.submap_size // 2 + 2
        self.prepared: PreparedWorld | None = None
        self._live_origin = (0.0, 0.0)
        self._position: np.ndarray | None = None  # metres from the grid's corner; None before any episode
        self.episode_id = 0
        self.step_id = 0
        self._rng = np.random.default_rng(0)
        offsets = np.linspace(-0.5, 0.5, self.config.rays) if self.config.rays > 1 else np.zeros(1)
        if self.config.fov_deg >= 360.0:
            offsets = np.arange(self.config.rays) / self.config.rays * 2.0 * math.pi - math.pi
        else:
            offsets = offsets * self.config.fov
        self._ray_offsets = offsets

    # ----------------------------------------------------------------------------------------------------- episodes
    def set_world(self, world: World) -> None:
        if world.resolution != self.config.resolution:
            raise ValueError(f"world '{world.spec}' is at {world.resolution} m, the mapper at "
                             f"{self.config.resolution} m")
        self.prepared = PreparedWorld(world, self.config)

    def reconfigure(self, config: MapperConfig) -> None:
        """Take new settings between episodes, keeping the episode count and the world (rebuilt only when the
        resolution changed; what is derived from it, such as spawn places, follows the new robot radius)."""
        if config == self.config:
            return
        world, episodes = (self.prepared.world if self.prepared else None), self.episode_id
        self.__init__(config)
        self.episode_id = episodes
        if world is not None:
            self.set_world(world if world.resolution == config.resolution
                           else make_world(world.spec, config.resolution))

    def reset(self, seed: int, world: World | None = None,
              spawn: tuple[float, float] | None = None) -> StepOutput:
        """New episode: forget the map, spawn at a random free reachable place (or at `spawn`, world frame),
        take a first scan."""
        if world is not None:
            self.set_world(world)
        if self.prepared is None:
            raise ValueError("the mapper has no world yet")
        self._rng = np.random.default_rng(seed)
        res = self.config.resolution
        if spawn is None:
            r, c = self.prepared.spawn_cells[self._rng.integers(len(self.prepared.spawn_cells))]
            position = np.array([(c + 0.5) * res, (r + 0.5) * res])
        else:
            position = np.array(spawn, dtype=np.float64) - self.prepared.world.origin
            clearance = raycast.path_clearance(self.prepared.clearance, res, *position, *position, 1)
            if clearance < self.config.robot_radius + self.config.collision_margin:
                raise ValueError(f"spawn {tuple(spawn)} has {clearance:.2f} m clearance, the robot needs "
                                 f"{self.config.robot_radius + self.config.collision_margin:.2f} m")
        self._start_map(self.prepared.world.shape, self.prepared.reachable)
        self._position = position
        self._yaw = ACTION_YAWS[int(self._rng.integers(4))]
        self.episode_id += 1
        self.step_id = 0
        counters = raycast.new_counters()
        self._sweep(self._position, self._position, counters)
        self._scan(counters)
        return self._finish(0, counters, collision=False)

    def _start_map(self, world_shape: tuple[int, int], reachable: np.ndarray | None) -> None:
        shape = (world_shape[0] + 2 * self.pad, world_shape[1] + 2 * self.pad)
        self.logodds = np.zeros(shape, dtype=np.float32)
        self.state = np.zeros(shape, dtype=np.uint8)
        self.esdf = np.full(shape, self.config.esdf_max_distance, dtype=np.float32)
        self._stamp = np.full(shape, -1, dtype=np.int32)  # scans * 3 + pass; int32 keeps big maps in cache
        self._reachable = np.zeros(shape, dtype=bool)
        if reachable is not None:
            self._reachable[self.pad:-self.pad, self.pad:-self.pad] = reachable
        self._scans = 0
        self.known_voxels = 0
        self.covered_voxels = 0

    # ----------------------------------------------------------------------------------------------------- stepping
    def validate_command(self, action: int, magnitude: float) -> float:
        """The move length for a command, or CommandError saying why it is refused."""
        if self._position is None:
            raise CommandError("no episode: call reset first")
        if not isinstance(action, (int, np.integer)) or not 0 <= int(action) < 4:
            raise CommandError(f"unknown action {action!r}: expected 0 (up), 1 (down), 2 (right) or 3 (left)")
        if not math.isfinite(magnitude):
            raise CommandError(f"magnitude {magnitude!r} is not a finite number")
        if magnitude < 0.0 or magnitude > self.config.max_step_size:
            raise CommandError(f"magnitude {magnitude!r} m is outside [0, {self.config.max_step_size}] m "
                               f"(0 means the default {self.config.step_size} m)")
        return self.config.step_size if magnitude == 0.0 else float(magnitude)

    def step(self, action: int, magnitude: float = 0.0, step_id: int | None = None) -> StepOutput:
        """Move (unless the move collides), sweep the footprint, scan in the direction of the move, integrate."""
        length = self.validate_command(action, magnitude)
        if self.prepared is None:
            raise CommandError("step needs a simulated world; in live mode the robot's own controller moves")
        action = int(action)
        target = self._position + ACTION_DIRECTIONS[action] * length
        samples = max(2, int(math.ceil(length * PATH_SAMPLES_PER_M)) + 1)
        clearance = raycast.path_clearance(self.prepared.clearance, self.config.resolution,
                                           self._position[0], self._position[1], target[0], target[1], samples)
        collision = clearance < self.config.robot_radius + self.config.collision_margin
        self._yaw = ACTION_YAWS[action]
        counters = raycast.new_counters()
        if not collision:
            self._sweep(self._position, target, counters)
            self._position = target
        self._scan(counters)
        self.step_id = self.step_id + 1 if step_id is None else int(step_id)
        return self._finish(self.step_id, counters, collision=bool(collision))

    # ---------------------------------------------------------------------------------------------------- live data
    def start_live(self, width_m: float, height_m: float, origin: tuple[float, float]) -> None:
        """Map another stack's scans on an empty grid of the given extent instead of a simulated world."""
        res = self.config.resolution
        self.prepared = None
        self._live_origin = (float(origin[0]), float(origin[1]))
        self._live_shape = (int(round(height_m / res)), int(round(width_m / res)))
        self._start_map(self._live_shape, None)
        self._position = np.array([0.5 * width_m, 0.5 * height_m])
        self._yaw = 0.0
        self.episode_id += 1
        self.step_id = 0

    def integrate_scan(self, x: float, y: float, yaw: float, ranges: np.ndarray, angle_min: float,
                       angle_increment: float, range_min: float, range_max: float) -> StepOutput:
        """Integrate a laser scan taken at a pose (world frame); refuses bad input before changing anything.

        +inf is REP 117's 'no return within range' and clears up to the range; NaN ranges are refused.
        """
        ranges = np.asarray(ranges, dtype=np.float64)
        if self.prepared is not None:
            raise CommandError("integrate_scan needs live mode (start_live)")
        if not all(math.isfinite(v) for v in (x, y, yaw, angle_min, angle_increment, range_min, range_max)):
            raise CommandError("scan pose or angles are not finite")
        if ranges.ndim != 1 or ranges.size == 0:
            raise CommandError("scan has no ranges")
        if np.isnan(ranges).any():
            raise CommandError(f"scan has {int(np.isnan(ranges).sum())} NaN ranges of {ranges.size}")
        res, (ox, oy) = self.config.resolution, self._live_origin
        position = np.array([x - ox, y - oy])
        rows, cols = self._live_shape
        if not (0.0 <= position[0] < cols * res and 0.0 <= position[1] < rows * res):
            raise CommandError(f"pose ({x:.2f}, {y:.2f}) is outside the live map")
        reach = min(range_max, self.config.max_range)
        hits = (ranges >= range_min) & (ranges < reach)
        ranges = np.where(hits, ranges, np.where(ranges < range_min, np.nan, reach))
        angles = yaw + angle_min + np.arange(ranges.size) * angle_increment
        counters = raycast.new_counters()
        self._sweep(self._position, position, counters)
        self._position, self._yaw = position, float(yaw)
        self._integrate(angles, ranges, hits, counters)
        r = int(position[1] / res) + self.pad
        c = int(position[0] / res) + self.pad
        collision = bool(self.esdf[r, c] < self.config.robot_radius + self.config.collision_margin)
        return self._finish(self.step_id, counters, collision=collision)

    def _sweep(self, start: np.ndarray, end: np.ndarray, counters: np.ndarray) -> None:
        cfg = self.config
        raycast.mark_footprint(self.logodds, self.state, self._reachable, self._stamp, self._scans, self.pad,
                               cfg.resolution, start[0], start[1], end[0], end[1], cfg.robot_radius,
                               -cfg.log_odds_clamp, cfg.log_odds_clamp, counters)

    def _scan(self, counters: np.ndarray) -> None:
        """Simulate the depth slice against the true world, add its noise, integrate it."""
        cfg = self.config
        angles = self._yaw + self._ray_offsets
        ranges, hits = np.empty(angles.size), np.empty(angles.size, dtype=bool)
        raycast.simulate_scan(self.prepared.world.occupied, cfg.resolution, self._position[0], self._position[1],
                              angles, cfg.max_range, self._rng.standard_normal(angles.size),
                              self._rng.random((3, angles.size)), cfg.range_noise_std, cfg.spurious_prob,
                              cfg.dropout_prob, ranges, hits)
        self._integrate(angles, ranges, hits, counters)

    def _integrate(self, angles: np.ndarray, ranges: np.ndarray, hits: np.ndarray, counters: np.ndarray) -> None:
        cfg = self.config
        raycast.integrate_rays(self.logodds, self.state, self._reachable, self._stamp, self._scans, self.pad,
                               cfg.resolution, self._position[0], self._position[1], angles, ranges, hits,
                               cfg.log_odds_miss, cfg.log_odds_hit, -cfg.log_odds_clamp, cfg.log_odds_clamp,
                               counters)

    def _finish(self, step_id: int, counters: np.ndarray, collision: bool) -> StepOutput:
        self._scans += 1
        if counters[raycast.FLIP_R1] >= 0:
            self._update_esdf(counters)
        self.known_voxels += int(counters[raycast.NEW_KNOWN])
        self.covered_voxels += int(counters[raycast.NEW_COVERED])
        esdf, occupancy, origin = self.submap()
        reachable = self.prepared.reachable_count if self.prepared is not None else 0
        return StepOutput(
            step_id=step_id, esdf=esdf, occupancy=occupancy, submap_origin=origin,
            new_voxels=int(counters[raycast.NEW_KNOWN]), collision=collision, pose=self.pose,
            known_voxels=self.known_voxels,
            coverage=self.covered_voxels / reachable if reachable else float("nan"))

    def _update_esdf(self, counters: np.ndarray) -> None:
        r0, c0 = int(counters[raycast.FLIP_R0]), int(counters[raycast.FLIP_C0])
        r1, c1 = int(counters[raycast.FLIP_R1]), int(counters[raycast.FLIP_C1])
        reach = 2 * esdf_field.influence_cells(self.config.resolution, self.config.esdf_max_distance)
        rs, cs = slice(max(r0 - reach, 0), r1 + reach + 1), slice(max(c0 - reach, 0), c1 + reach + 1)
        # Only the neighbourhood of the change is turned into an obstacle mask; offsets keep indices global.
        occupied = self.state[rs, cs] == OCCUPIED
        window = self.esdf[rs, cs]
        esdf_field.update_region(window, occupied, (r0 - rs.start, c0 - cs.start, r1 - rs.start, c1 - cs.start),
                                 self.config.resolution, self.config.esdf_max_distance)

    # ------------------------------------------------------------------------------------------------------ outputs
    @property
    def pose(self) -> tuple[float, float, float]:
        ox, oy = self.origin
        return (ox + float(self._position[0]), oy + float(self._position[1]), self._yaw)

    @property
    def origin(self) -> tuple[float, float]:
        return self.prepared.world.origin if self.prepared is not None else self._live_origin

    def submap(self) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
        """The window of submap_size cells centred on the robot's cell (copies), and its corner's position."""
        res, half = self.config.resolution, self.config.submap_size // 2
        r = int(math.floor(self._position[1] / res)) + self.pad
        c = int(math.floor(self._position[0] / res)) + self.pad
        rows, cols = slice(r - half, r - half + self.config.submap_size), slice(c - half, c - half + self.config.submap_size)
        ox, oy = self.origin
        origin = (ox + (c - half - self.pad) * res, oy + (r - half - self.pad) * res)
        return self.esdf[rows, cols].copy(), self.state[rows, cols].copy(), origin

    def known_map(self) -> tuple[np.ndarray, tuple[float, float]]:
        """The occupancy of the whole world (without the margin) and its corner's position."""
        p = self.pad
        return self.state[p:-p, p:-p], self.origin
