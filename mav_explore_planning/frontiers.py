"""Frontiers (known free voxels next to unknown ones), the lattice nodes from which one is within reach, and a
blacklist of frontiers that stayed frontiers after the robot went to look at them.

A blacklisted frontier is retried as soon as the known map around it changes (within the reach), not kept out
for ever: what was unobservable from one side may be observable once a new passage is known.
"""
from __future__ import annotations

import cv2
import numpy as np

from mav_explore_mapper.cells import FREE, UNKNOWN
from mav_explore_planning.lattice import MoveLattice

REACH_M = 1.0        # a frontier is looked at from a node this close to it
ATTEMPTS_ALLOWED = 2  # arrivals after which a frontier that is still there is blacklisted
MIN_FRONTIER_VOXELS = 5  # one metre of frontier


def frontier_mask(known: np.ndarray) -> np.ndarray:
    """FREE voxels with an UNKNOWN 4-neighbour (the map's edge counts as known: nothing lies beyond it), in
    clusters (8-connected) of at least MIN_FRONTIER_VOXELS: smaller ones are the sensor's noise and the unknown
    insides of obstacles seen through a gap of their outline, and chasing them cost the baseline most of its
    steps on the primitives worlds."""
    unknown = known == UNKNOWN
    near = np.zeros_like(unknown)
    near[1:] |= unknown[:-1]
    near[:-1] |= unknown[1:]
    near[:, 1:] |= unknown[:, :-1]
    near[:, :-1] |= unknown[:, 1:]
    frontier = ((known == FREE) & near).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(frontier, connectivity=8)
    large = np.zeros(count, dtype=bool)
    large[1:] = stats[1:, cv2.CC_STAT_AREA] >= MIN_FRONTIER_VOXELS
    return large[labels]


def distance_to(mask: np.ndarray, resolution: float) -> np.ndarray:
    """Metres from each voxel centre to the nearest voxel of `mask` (inf without any)."""
    if not mask.any():
        return np.full(mask.shape, np.inf)
    return cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * resolution


def sample_nodes(grid: np.ndarray, lattice: MoveLattice, origin, resolution: float, fill) -> np.ndarray:
    """The value of a voxel grid at every lattice node (`fill` outside the grid)."""
    xs, ys = lattice.positions()
    cols = np.floor((xs - origin[0]) / resolution).astype(np.int64)
    rows = np.floor((ys - origin[1]) / resolution).astype(np.int64)
    inside = (rows >= 0) & (rows < grid.shape[0]) & (cols >= 0) & (cols < grid.shape[1])
    out = np.full(xs.shape, fill, dtype=grid.dtype)
    out[inside] = grid[rows[inside], cols[inside]]
    return out


class FrontierMemory:
    """Counts, per frontier voxel, the arrivals near it after which it was still a frontier; blacklists those
    seen ATTEMPTS_ALLOWED times, and forgets the count when the known map around the voxel changes."""

    def __init__(self):
        self.attempts: np.ndarray | None = None
        self._snapshot: np.ndarray | None = None

    def _forget_changed(self, known: np.ndarray, resolution: float) -> None:
        if self.attempts is None or self.attempts.shape != known.shape:
            self.attempts = np.zeros(known.shape, dtype=np.uint8)
        elif self._snapshot is not None:
            changed = known != self._snapshot
            if changed.any():
                self.attempts[distance_to(changed, resolution) <= REACH_M] = 0
        self._snapshot = known.copy()

    def blacklisted(self, known: np.ndarray, resolution: float) -> np.ndarray:
        self._forget_changed(known, resolution)
        return self.attempts >= ATTEMPTS_ALLOWED

    def arrived(self, known: np.ndarray, resolution: float, origin, position) -> None:
        """The robot reached a frontier goal at `position`: the frontiers within reach still there count."""
        self._forget_changed(known, resolution)
        frontier = frontier_mask(known)
        rows, cols = np.nonzero(frontier)
        if rows.size == 0:
            return
        x = origin[0] + (cols + 0.5) * resolution
        y = origin[1] + (rows + 0.5) * resolution
        near = np.hypot(x - position[0], y - position[1]) <= REACH_M + resolution
        self.attempts[rows[near], cols[near]] = np.minimum(self.attempts[rows[near], cols[near]] + 1, 255)


def frontier_goals(known: np.ndarray, origin, resolution: float, lattice: MoveLattice,
                   excluded: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(nodes within REACH_M of a frontier voxel that is not excluded, nodes within reach of any frontier) as
    (rows, cols) boolean arrays: the goals of a frontier search, and those of the search that tells a mission
    with blacklisted frontiers left from a complete one."""
    frontier = frontier_mask(known)
    allowed = frontier & ~excluded if excluded is not None else frontier
    near_allowed = sample_nodes(distance_to(allowed, resolution), lattice, origin, resolution, np.inf) <= REACH_M
    near_any = sample_nodes(distance_to(frontier, resolution), lattice, origin, resolution, np.inf) <= REACH_M
    return near_allowed, near_any
