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
MIN_OPENING_VOXELS = 3   # a passage's mouth: 0.6 m of frontier...
MIN_UNKNOWN_BEHIND = 25  # ...onto at least a square metre of unknown


def frontier_mask(known: np.ndarray) -> np.ndarray:
    """FREE voxels with an UNKNOWN 4-neighbour (the map's edge counts as known: nothing lies beyond it), in
    clusters (8-connected) of at least MIN_FRONTIER_VOXELS, or of at least MIN_OPENING_VOXELS that open onto
    an unknown region (4-connected) of at least MIN_UNKNOWN_BEHIND voxels. Smaller ones are the sensor's noise
    (an unknown voxel or two among free ones) and chasing them cost the baseline most of its steps on the
    primitives worlds; but the mouth of a passage seen at an angle, a little wider than the robot, is a
    cluster of 3 or 4 voxels, and dropping it ended missions on the TurtleBot 4 maze with a room unseen."""
    unknown = known == UNKNOWN
    count_unknown, unknown_labels, unknown_stats, _ = cv2.connectedComponentsWithStats(unknown.astype(np.uint8),
                                                                                        connectivity=4)
    unknown_area = unknown_stats[:, cv2.CC_STAT_AREA].copy()
    unknown_area[0] = 0  # label 0: the known voxels
    behind = np.zeros(known.shape, dtype=np.int64)  # the largest unknown region a voxel's 4-neighbours are in
    area = unknown_area[unknown_labels]
    np.maximum(behind[1:], area[:-1], out=behind[1:])
    np.maximum(behind[:-1], area[1:], out=behind[:-1])
    np.maximum(behind[:, 1:], area[:, :-1], out=behind[:, 1:])
    np.maximum(behind[:, :-1], area[:, 1:], out=behind[:, :-1])
    frontier = ((known == FREE) & (behind > 0)).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(frontier, connectivity=8)
    opening = np.zeros(count, dtype=np.int64)
    np.maximum.at(opening, labels[frontier == 1], behind[frontier == 1])
    sizes = stats[:, cv2.CC_STAT_AREA]
    kept = (sizes >= MIN_FRONTIER_VOXELS) | ((sizes >= MIN_OPENING_VOXELS) & (opening >= MIN_UNKNOWN_BEHIND))
    kept[0] = False
    return kept[labels]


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
