"""Frontiers (known free voxels next to unknown ones), the lattice nodes from which one is within reach, and a
blacklist of frontiers that stayed frontiers after the robot went to look at them.

A blacklisted frontier is retried as soon as the known map around it changes (within the reach), not kept out
for ever: what was unobservable from one side may be observable once a new passage is known.
"""
from __future__ import annotations

import math

import cv2
import numpy as np
from numba import njit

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
    cluster of 3 or 4 voxels, and dropping it ended missions on the TurtleBot 4 maze with a room unseen.

    The clusters are labelled within the frontier voxels' bounding box, MIN_UNKNOWN_BEHIND voxels wider on each
    side: an unknown region reaching out of it holds at least that many voxels inside it, so the result is
    the whole map's, at the cost of the explored part only."""
    unknown = known == UNKNOWN
    near = np.zeros_like(unknown)
    near[1:] |= unknown[:-1]
    near[:-1] |= unknown[1:]
    near[:, 1:] |= unknown[:, :-1]
    near[:, :-1] |= unknown[:, 1:]
    raw = (known == FREE) & near
    mask = np.zeros(known.shape, dtype=bool)
    rows, cols = _box(raw, MIN_UNKNOWN_BEHIND)
    if rows is None:
        return mask
    unknown, raw = unknown[rows, cols], raw[rows, cols]
    _, unknown_labels, unknown_stats, _ = cv2.connectedComponentsWithStats(unknown.astype(np.uint8), connectivity=4)
    area = unknown_stats[:, cv2.CC_STAT_AREA].copy()
    area[0] = 0  # label 0: the known voxels
    area = area[unknown_labels]
    behind = np.zeros(raw.shape, dtype=area.dtype)  # the largest unknown region a voxel's 4-neighbours are in
    np.maximum(behind[1:], area[:-1], out=behind[1:])
    np.maximum(behind[:-1], area[1:], out=behind[:-1])
    np.maximum(behind[:, 1:], area[:, :-1], out=behind[:, 1:])
    np.maximum(behind[:, :-1], area[:, 1:], out=behind[:, :-1])
    count, labels, stats, _ = cv2.connectedComponentsWithStats(raw.astype(np.uint8), connectivity=8)
    opening = np.zeros(count, dtype=behind.dtype)
    np.maximum.at(opening, labels[raw], behind[raw])
    sizes = stats[:, cv2.CC_STAT_AREA]
    kept = (sizes >= MIN_FRONTIER_VOXELS) | ((sizes >= MIN_OPENING_VOXELS) & (opening >= MIN_UNKNOWN_BEHIND))
    kept[0] = False
    mask[rows, cols] = kept[labels]
    return mask


def _box(mask: np.ndarray, margin: int) -> tuple[slice | None, slice | None]:
    """The bounding box of a mask's voxels, `margin` voxels wider on each side (None, None without any)."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return None, None
    return (slice(max(rows[0] - margin, 0), rows[-1] + margin + 1),
            slice(max(cols[0] - margin, 0), cols[-1] + margin + 1))


@njit(cache=True)
def _stamp(rows, cols, offsets, out):
    for k in range(rows.size):
        for d in range(offsets.shape[0]):
            r, c = rows[k] + offsets[d, 0], cols[k] + offsets[d, 1]
            if 0 <= r < out.shape[0] and 0 <= c < out.shape[1]:
                out[r, c] = True


def near_mask(mask: np.ndarray, resolution: float, radius_m: float = REACH_M) -> np.ndarray:
    """The voxels whose centre lies within `radius_m` of the centre of a voxel of `mask`: stamped around the
    mask's voxels (frontiers are few, a distance transform would cover the whole map)."""
    reach = int(math.floor(radius_m / resolution + 1e-9))
    dr, dc = np.mgrid[-reach:reach + 1, -reach:reach + 1]
    inside = (dr * dr + dc * dc) * resolution ** 2 <= radius_m ** 2 + 1e-9
    offsets = np.stack([dr[inside], dc[inside]], axis=1).astype(np.int64)
    rows, cols = np.nonzero(mask)
    out = np.zeros(mask.shape, dtype=np.bool_)
    _stamp(rows.astype(np.int64), cols.astype(np.int64), offsets, out)
    return out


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
    seen ATTEMPTS_ALLOWED times, and forgets the count when a voxel near it is discovered. Known voxels turning
    from free to occupied and back do not count: rays grazing a wall flip its surface voxels as the robot passes,
    and with every flip forgetting, a live robot went back and forth between two unobservable frontiers for a
    whole mission (985 plans in 1,500 steps on a loaded machine)."""

    def __init__(self):
        self.attempts: np.ndarray | None = None
        self._known: np.ndarray | None = None  # which voxels were known when last looked at

    def _forget_near_discoveries(self, known: np.ndarray, resolution: float) -> None:
        now_known = known != UNKNOWN
        if self.attempts is None or self.attempts.shape != known.shape:
            self.attempts = np.zeros(known.shape, dtype=np.uint8)
        elif self._known is not None:
            discovered = now_known & ~self._known
            if discovered.any():
                self.attempts[near_mask(discovered, resolution)] = 0
        self._known = now_known

    def blacklisted(self, known: np.ndarray, resolution: float) -> np.ndarray:
        self._forget_near_discoveries(known, resolution)
        return self.attempts >= ATTEMPTS_ALLOWED

    def arrived(self, known: np.ndarray, resolution: float, origin, position) -> None:
        """The robot reached a frontier goal at `position`: the frontiers within reach still there count."""
        self._forget_near_discoveries(known, resolution)
        frontier = frontier_mask(known)
        rows, cols = np.nonzero(frontier)
        if rows.size == 0:
            return
        x = origin[0] + (cols + 0.5) * resolution
        y = origin[1] + (rows + 0.5) * resolution
        near = np.hypot(x - position[0], y - position[1]) <= REACH_M + resolution
        self.attempts[rows[near], cols[near]] = np.minimum(self.attempts[rows[near], cols[near]] + 1, 255)


def nodes_near(near: np.ndarray, lattice: MoveLattice, origin, resolution: float) -> np.ndarray:
    """The lattice nodes in the voxels of `near` (a near_mask): the goals of a frontier search."""
    return sample_nodes(near, lattice, origin, resolution, False)
