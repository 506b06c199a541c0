"""The live mapper: another stack's laser scans at its odometry poses, integrated into an occupancy map of a fixed
extent; actions become goal poses for the robot's own controller. There is no true world, so no coverage.

The robot's footprint is swept only along a continuous motion: not before the first scan (where the robot was
before is unknown), and not across a jump of the odometry longer than `max_jump` (a relocalisation), so free
space is never carved through walls the robot did not fly through.

A scan is integrated at the odometry pose of its own time stamp (OdometryTrack), as tf's message filter would:
scans and odometry come on separate best-effort topics, and pairing a scan with whichever odometry came last put
it 0.1-0.5 m off on a loaded machine (a robot flying 5 m/s), smearing walls into frontiers that never closed.
"""
from __future__ import annotations

import bisect
import math

import numpy as np

from mav_explore_mapper import raycast
from mav_explore_mapper.commands import ACTION_DIRECTIONS, CommandError, StepOutput, check_scan_layout, \
    move_length, next_step_id
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.occupancy_map import OccupancyMap


class OdometryTrack:
    """The odometry poses of the last `keep_ns` nanoseconds by stamp (and the one before), for the pose at a
    scan's stamp."""

    def __init__(self, keep_ns: int = 2 * 10**9):
        self.keep_ns = keep_ns
        self.stamps: list[int] = []
        self.poses: list[tuple[float, float, float]] = []

    def add(self, stamp_ns: int, x: float, y: float, yaw: float) -> None:
        """Odometry in stamp order; an older stamp than the newest starts the track again (the clock went back:
        a bag played again, a simulation reset)."""
        if self.stamps and stamp_ns < self.stamps[-1]:
            self.stamps, self.poses = [], []
        self.stamps.append(stamp_ns)
        self.poses.append((x, y, yaw))
        # Kept: the poses of the last keep_ns, and the one before them (a scan of the window's first moments
        # lies between the two).
        let_go = bisect.bisect_left(self.stamps, stamp_ns - self.keep_ns) - 1
        if let_go > 0:
            del self.stamps[:let_go], self.poses[:let_go]

    @property
    def newest_ns(self) -> int | None:
        return self.stamps[-1] if self.stamps else None

    def waits_for(self, stamp_ns: int) -> bool:
        """Whether no odometry at or after `stamp_ns` came yet."""
        return not self.stamps or stamp_ns > self.stamps[-1]

    def pose_at(self, stamp_ns: int) -> tuple[float, float, float] | None:
        """The pose at `stamp_ns`: the newest odometry of that stamp, else interpolated between the two around
        it (yaw the short way round); None when it is older than the track (or the track is empty)."""
        if not self.stamps or stamp_ns < self.stamps[0] or stamp_ns > self.stamps[-1]:
            return None
        after = bisect.bisect_right(self.stamps, stamp_ns)
        if self.stamps[after - 1] == stamp_ns:
            return self.poses[after - 1]
        (t0, (x0, y0, yaw0)), (t1, (x1, y1, yaw1)) = ((self.stamps[i], self.poses[i]) for i in (after - 1, after))
        f = (stamp_ns - t0) / (t1 - t0)
        turn = math.remainder(yaw1 - yaw0, 2 * math.pi)
        return (x0 + f * (x1 - x0), y0 + f * (y1 - y0), math.remainder(yaw0 + f * turn, 2 * math.pi))


class LiveMapper:
    def __init__(self, config: MapperConfig, width_m: float, height_m: float, origin: tuple[float, float],
                 max_jump: float = 1.0):
        self.config = config
        res = config.resolution
        self.map = OccupancyMap(config, (int(round(height_m / res)), int(round(width_m / res))), origin)
        self.max_jump = max_jump
        self.episode_id = 1
        self.step_id = 0  # the last commanded step: scans integrated after it answer it
        self.last_jump: float | None = None  # the length of the last odometry jump that was not swept
        self._position: np.ndarray | None = None  # metres from the grid's corner; None before the first scan
        self._yaw = 0.0

    @property
    def pose(self) -> tuple[float, float, float]:
        ox, oy = self.map.origin
        if self._position is None:
            return (float("nan"), float("nan"), 0.0)
        return (ox + float(self._position[0]), oy + float(self._position[1]), self._yaw)

    def command(self, action: int, magnitude: float, step_id: int) -> tuple[float, float, float]:
        """Accept a move as the step `step_id`; returns the goal pose (x, y, yaw) for the robot's controller."""
        length = move_length(self.config, action, magnitude)
        step_id = next_step_id(step_id, self.step_id)
        if self._position is None:
            raise CommandError("no scan integrated yet: the robot's pose is unknown")
        x, y, _ = self.pose
        dx, dy = ACTION_DIRECTIONS[int(action)] * length
        self.step_id = step_id
        return (x + dx, y + dy, math.atan2(dy, dx))

    def integrate_scan(self, x: float, y: float, yaw: float, ranges: np.ndarray, angle_min: float,
                       angle_max: float, angle_increment: float, range_min: float, range_max: float,
                       intensities: int = 0) -> StepOutput:
        """Integrate a laser scan taken at a pose (world frame); refuses bad input before changing anything.

        +inf is REP 117's 'no return within range' and clears up to the range; NaN ranges are refused.
        """
        ranges = np.asarray(ranges, dtype=np.float64)
        if not all(math.isfinite(v) for v in (x, y, yaw, angle_min, angle_increment, range_min, range_max)):
            raise CommandError("scan pose or angles are not finite")
        if ranges.ndim != 1 or ranges.size == 0:
            raise CommandError("scan has no ranges")
        check_scan_layout(ranges.size, intensities, angle_min, angle_max, angle_increment)
        if np.isnan(ranges).any():
            raise CommandError(f"scan has {int(np.isnan(ranges).sum())} NaN ranges of {ranges.size}")
        ox, oy = self.map.origin
        position = np.array([x - ox, y - oy])
        if not self.map.contains(position):
            raise CommandError(f"pose ({x:.2f}, {y:.2f}) is outside the live map")
        reach = min(range_max, self.config.max_range)
        hits = (ranges >= range_min) & (ranges < reach)
        ranges = np.where(hits, ranges, np.where(ranges < range_min, np.nan, reach))
        angles = yaw + angle_min + np.arange(ranges.size) * angle_increment
        counters = raycast.new_counters()
        jump = None if self._position is None else float(np.hypot(*(position - self._position)))
        self.last_jump = jump if jump is not None and jump > self.max_jump else None
        start = position if jump is None or jump > self.max_jump else self._position
        self.map.sweep(start, position, counters)
        self._position, self._yaw = position, float(yaw)
        self.map.integrate(position, angles, ranges, hits, counters)
        new_voxels = self.map.finish(counters)
        esdf, occupancy, origin = self.map.submap(position)
        collision = self.map.distance_at(position) < self.config.robot_radius + self.config.collision_margin
        return StepOutput(
            step_id=self.step_id, esdf=esdf, occupancy=occupancy, submap_origin=origin,
            resolution=self.config.resolution, max_distance=self.config.esdf_max_distance, new_voxels=new_voxels,
            collision=bool(collision), pose=self.pose, known_voxels=self.map.known_voxels, coverage=float("nan"))

    def known_map(self) -> tuple[np.ndarray, tuple[float, float]]:
        return self.map.known_map(), self.map.origin
