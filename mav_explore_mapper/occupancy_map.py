"""The robot's knowledge: log-odds occupancy on voxels, the exact truncated ESDF kept up to date incrementally,
the counters of what became known, and the local submap. It knows nothing of a true world; the simulated and
the live mapper both feed it rays and swept footprints.

The cost of an update depends on the rays and the submap, not on the size of the map: rays are traversed cell by
cell, counters are kept as cells change, and the ESDF is recomputed only around cells whose occupancy flipped.
"""
from __future__ import annotations

import math

import numpy as np

from mav_explore_mapper import esdf as esdf_field
from mav_explore_mapper import raycast
from mav_explore_mapper.cells import OCCUPIED
from mav_explore_mapper.config import MapperConfig


class OccupancyMap:
    """A voxel grid of `shape` whose corner lies at `origin` (world frame), with `pad` cells of margin on every
    side so that a submap never leaves it. Positions given to it are metres from the grid's corner.

    `region` (uint8, `shape`) marks the voxels that count for coverage (raycast.OBSERVABLE / CONNECTED bits); the
    live map has none.
    """

    def __init__(self, config: MapperConfig, shape: tuple[int, int], origin: tuple[float, float],
                 region: np.ndarray | None = None):
        self.config = config
        self.shape = shape
        self.origin = (float(origin[0]), float(origin[1]))
        self.pad = config.submap_size // 2 + 2
        padded = (shape[0] + 2 * self.pad, shape[1] + 2 * self.pad)
        self.logodds = np.zeros(padded, dtype=np.float32)
        self.state = np.zeros(padded, dtype=np.uint8)
        self.esdf = np.full(padded, config.esdf_max_distance, dtype=np.float32)
        self._stamp = np.full(padded, -1, dtype=np.int32)  # scans * 3 + pass; int32 keeps big maps in cache
        self._region = np.zeros(padded, dtype=np.uint8)
        if region is not None:
            self._region[self.pad:-self.pad, self.pad:-self.pad] = region
        self._scans = 0
        self.known_voxels = 0
        self.covered_voxels = 0
        self.connected_voxels = 0

    def sweep(self, start: np.ndarray, end: np.ndarray, counters: np.ndarray) -> None:
        """The cells the robot's disc passes over moving from `start` to `end` are free: it flew through them."""
        cfg = self.config
        raycast.mark_footprint(self.logodds, self.state, self._region, self._stamp, self._scans, self.pad,
                               cfg.resolution, start[0], start[1], end[0], end[1], cfg.robot_radius,
                               -cfg.log_odds_clamp, cfg.log_odds_clamp, counters)

    def integrate(self, position: np.ndarray, angles: np.ndarray, ranges: np.ndarray, hits: np.ndarray,
                  counters: np.ndarray) -> None:
        """Rays from `position`: free up to their range, occupied at the end of a return; NaN integrates nothing."""
        cfg = self.config
        raycast.integrate_rays(self.logodds, self.state, self._region, self._stamp, self._scans, self.pad,
                               cfg.resolution, position[0], position[1], angles, ranges, hits,
                               cfg.log_odds_miss, cfg.log_odds_hit, -cfg.log_odds_clamp, cfg.log_odds_clamp,
                               counters)

    def finish(self, counters: np.ndarray) -> int:
        """Close one update (a step's sweeps and scan): bring the ESDF up to date, count; returns new voxels."""
        self._scans += 1
        if counters[raycast.FLIP_R1] >= 0:
            self._update_esdf(counters)
        self.known_voxels += int(counters[raycast.NEW_KNOWN])
        self.covered_voxels += int(counters[raycast.NEW_COVERED])
        self.connected_voxels += int(counters[raycast.NEW_CONNECTED])
        return int(counters[raycast.NEW_KNOWN])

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

    def contains(self, position: np.ndarray) -> bool:
        rows, cols = self.shape
        res = self.config.resolution
        return 0.0 <= position[0] < cols * res and 0.0 <= position[1] < rows * res

    def distance_at(self, position: np.ndarray) -> float:
        """The ESDF at the voxel holding `position`."""
        res = self.config.resolution
        return float(self.esdf[int(position[1] / res) + self.pad, int(position[0] / res) + self.pad])

    def submap(self, position: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
        """The window of submap_size cells centred on the cell of `position` (copies), and its corner's position."""
        res, size = self.config.resolution, self.config.submap_size
        half = size // 2
        r = int(math.floor(position[1] / res)) + self.pad
        c = int(math.floor(position[0] / res)) + self.pad
        rows, cols = slice(r - half, r - half + size), slice(c - half, c - half + size)
        ox, oy = self.origin
        origin = (ox + (c - half - self.pad) * res, oy + (r - half - self.pad) * res)
        return self.esdf[rows, cols].copy(), self.state[rows, cols].copy(), origin

    def known_map(self) -> np.ndarray:
        """The occupancy of the whole grid, without the margin (a view)."""
        p = self.pad
        return self.state[p:-p, p:-p]

    def esdf_map(self) -> np.ndarray:
        p = self.pad
        return self.esdf[p:-p, p:-p]
