"""Reward shaping toward the nearest frontier: a dense signal where discoveries are rare.

In a rooms world the room the robot is in is soon explored, and the rest lies behind a door: for the steps to
that door every reward is the same idle penalty, so nothing tells the way out from a corner. The shaping term
pays `frontier_shaping` per metre that a step brings the robot closer to the nearest frontier of its submap,
and charges as much per metre away: F = w · (d(s) − d(s')), the difference of a potential −w · d (Ng et al.
1999), so it adds up over an episode to w · (d(start) − d(end)) whatever the path and no loop can earn from
it. It is undiscounted on purpose: a discounted difference (γ d(s') with d the capped distance) pays
(1 − γ) · w · cap for every step where no frontier is in sight, a bonus for idling.

d is the length of the shortest path (4-connected, the robot's own axes, 0.2 m voxels) over the submap's known
free voxels that keep the robot's clearance from the known obstacles (the ESDF), from the robot's voxel to one
within REACH_M of a frontier (planning.frontiers: the planners' own frontiers and reach), capped at half the
window (no frontier within it reads as that far). Only the submap is read, so its cost does not depend on the
size of the map and it is the same in-process, over ROS and from a recording.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
from numba import njit

from mav_explore_mapper.cells import FREE, UNKNOWN
from mav_explore_planning.frontiers import (MIN_FRONTIER_VOXELS, MIN_OPENING_VOXELS, MIN_UNKNOWN_BEHIND, REACH_M,
                                            near_mask)

# The goal voxels, near_mask(frontier_mask(occupancy)), are not built: the search asks of each voxel it reaches
# whether it is a goal, and frontier_mask's rule (a free voxel next to an unknown one, in a cluster large enough
# or opening onto enough unknown space) is decided for the clusters it asks about only. Building the whole mask
# was half of an environment step; the search stops at the first goal, usually a few clusters away.
_UNDECIDED, _KEPT, _DROPPED = 0, 1, 2
_NEIGHBOURS_4 = np.array([(1, 0), (-1, 0), (0, 1), (0, -1)], dtype=np.int64)
_NEIGHBOURS_8 = np.array([(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc], dtype=np.int64)


@lru_cache(maxsize=8)
def _reach_offsets(resolution: float) -> np.ndarray:
    """(K, 2) the (row, column) offsets of the voxels within REACH_M of a voxel: near_mask's own disc."""
    size = 2 * int(REACH_M / resolution) + 3
    single = np.zeros((size, size), dtype=bool)
    single[size // 2, size // 2] = True
    return (np.argwhere(near_mask(single, resolution, REACH_M)) - size // 2).astype(np.int64)


@njit(cache=True)
def _raw_frontier(occupancy):
    """frontier_mask's candidates: FREE voxels with an UNKNOWN 4-neighbour (the map's edge counts as known)."""
    rows, cols = occupancy.shape
    raw = np.zeros((rows, cols), dtype=np.bool_)
    for r in range(rows):
        for c in range(cols):
            if occupancy[r, c] == FREE and (
                    (r > 0 and occupancy[r - 1, c] == UNKNOWN) or (r + 1 < rows and occupancy[r + 1, c] == UNKNOWN)
                    or (c > 0 and occupancy[r, c - 1] == UNKNOWN)
                    or (c + 1 < cols and occupancy[r, c + 1] == UNKNOWN)):
                raw[r, c] = True
    return raw


@njit(cache=True)
def _unknown_area_reaches(occupancy, start, box, enough, mark, stamp, queue):
    """Whether the 4-connected UNKNOWN region of voxel `start`, counted inside `box` (r0, r1, c0, c1) as
    frontier_mask labels it, holds at least `enough` voxels."""
    cols = occupancy.shape[1]
    queue[0], mark[start // cols, start % cols] = start, stamp
    head, tail = 0, 1
    while head < tail:
        r, c = queue[head] // cols, queue[head] % cols
        head += 1
        if tail >= enough:
            return True
        for k in range(4):
            nr, nc = r + _NEIGHBOURS_4[k, 0], c + _NEIGHBOURS_4[k, 1]
            if box[0] <= nr < box[1] and box[2] <= nc < box[3] and mark[nr, nc] != stamp \
                    and occupancy[nr, nc] == UNKNOWN:
                mark[nr, nc] = stamp
                queue[tail] = nr * cols + nc
                tail += 1
    return tail >= enough


@njit(cache=True)
def _decide_cluster(occupancy, raw, status, row, col, box, queue, fill, mark, enough, stamp):
    """frontier_mask's verdict on the 8-connected cluster of raw frontier voxel (row, col), written into `status`
    for all of its voxels. An unknown region's count is kept: `mark` holds the stamp of the count that reached a
    voxel, `enough[stamp]` its answer; the last stamp used is returned."""
    rows, cols = raw.shape
    queue[0], status[row, col] = row * cols + col, _DROPPED  # _DROPPED for now: marks the cluster's voxels seen
    head, tail = 0, 1
    while head < tail:
        r, c = queue[head] // cols, queue[head] % cols
        head += 1
        for k in range(8):
            nr, nc = r + _NEIGHBOURS_8[k, 0], c + _NEIGHBOURS_8[k, 1]
            if 0 <= nr < rows and 0 <= nc < cols and raw[nr, nc] and status[nr, nc] == _UNDECIDED:
                status[nr, nc] = _DROPPED
                queue[tail] = nr * cols + nc
                tail += 1
    kept = tail >= MIN_FRONTIER_VOXELS
    if not kept and tail >= MIN_OPENING_VOXELS:
        for i in range(tail):
            r, c = queue[i] // cols, queue[i] % cols
            for k in range(4):
                nr, nc = r + _NEIGHBOURS_4[k, 0], c + _NEIGHBOURS_4[k, 1]
                if box[0] <= nr < box[1] and box[2] <= nc < box[3] and occupancy[nr, nc] == UNKNOWN \
                        and mark[nr, nc] == 0:
                    stamp += 1
                    if _unknown_area_reaches(occupancy, nr * cols + nc, box, MIN_UNKNOWN_BEHIND, mark, stamp, fill):
                        kept = True
                        break
            if kept:
                break
    if kept:
        for i in range(tail):
            status[queue[i] // cols, queue[i] % cols] = _KEPT
    return stamp


@njit(cache=True)
def _is_goal(row, col, near_raw, searched, stamp):
    """(whether voxel (row, col) is within reach of a frontier voxel, the last stamp used): the clusters of the
    raw frontier voxels within reach are decided as the question needs them."""
    occupancy, raw, status, box, cluster, fill, mark, enough, offsets = searched
    if not near_raw[row, col]:
        return False, stamp
    rows, cols = raw.shape
    for k in range(offsets.shape[0]):
        fr, fc = row + offsets[k, 0], col + offsets[k, 1]
        if 0 <= fr < rows and 0 <= fc < cols and raw[fr, fc]:
            if status[fr, fc] == _UNDECIDED:
                stamp = _decide_cluster(occupancy, raw, status, fr, fc, box, cluster, fill, mark, enough, stamp)
            if status[fr, fc] == _KEPT:
                return True, stamp
    return False, stamp


@njit(cache=True)
def _steps_to_frontier(occupancy, esdf, clearance, row, col, limit, offsets):
    """Breadth-first steps from (row, col) over the known free voxels with `clearance` in `esdf` to the nearest
    voxel within reach (`offsets`) of a frontier (frontier_mask's); `limit` if none is nearer."""
    rows, cols = occupancy.shape
    raw = _raw_frontier(occupancy)
    box = np.array([rows, 0, cols, 0], dtype=np.int64)  # frontier_mask's box: the raw voxels', widened
    near_raw = np.zeros((rows, cols), dtype=np.bool_)  # within reach of a raw voxel: the only goal candidates
    for r in range(rows):
        for c in range(cols):
            if raw[r, c]:
                box[0], box[1] = min(box[0], r), max(box[1], r + 1)
                box[2], box[3] = min(box[2], c), max(box[3], c + 1)
                for k in range(offsets.shape[0]):
                    nr, nc = r + offsets[k, 0], c + offsets[k, 1]
                    if 0 <= nr < rows and 0 <= nc < cols:
                        near_raw[nr, nc] = True
    if box[1] == 0:
        return limit
    box[0], box[1] = max(box[0] - MIN_UNKNOWN_BEHIND, 0), min(box[1] + MIN_UNKNOWN_BEHIND, rows)
    box[2], box[3] = max(box[2] - MIN_UNKNOWN_BEHIND, 0), min(box[3] + MIN_UNKNOWN_BEHIND, cols)
    status = np.zeros((rows, cols), dtype=np.int8)
    mark = np.zeros((rows, cols), dtype=np.int64)  # _decide_cluster's counts of unknown regions
    enough = np.zeros(rows * cols + 1, dtype=np.bool_)
    cluster, fill = np.empty(rows * cols, dtype=np.int64), np.empty(rows * cols, dtype=np.int64)
    stamp = 0
    searched = (occupancy, raw, status, box, cluster, fill, mark, enough, offsets)
    goal, stamp = _is_goal(row, col, near_raw, searched, stamp)
    if goal:
        return 0
    seen = np.zeros((rows, cols), dtype=np.bool_)
    queue = np.empty(rows * cols, dtype=np.int64)
    depth = np.empty(rows * cols, dtype=np.int64)
    queue[0], depth[0], seen[row, col] = row * cols + col, 0, True
    head, tail = 0, 1
    while head < tail:
        cell, d = queue[head], depth[head]
        head += 1
        if d + 1 >= limit:
            break
        r, c = cell // cols, cell % cols
        for n in range(4):
            nr, nc = r + _NEIGHBOURS_4[n, 0], c + _NEIGHBOURS_4[n, 1]
            if 0 <= nr < rows and 0 <= nc < cols and not seen[nr, nc] and occupancy[nr, nc] == FREE \
                    and esdf[nr, nc] >= clearance:
                goal, stamp = _is_goal(nr, nc, near_raw, searched, stamp)
                if goal:
                    return d + 1
                seen[nr, nc] = True
                queue[tail], depth[tail] = nr * cols + nc, d + 1
                tail += 1
    return limit


def frontier_distance(output, needed_clearance: float) -> float:
    """d of the module docstring, in metres, for a mapper answer (StepOutput)."""
    # A submap that came over ROS carries its resolution as float32 (0.2000000030): rounded, the reach to a
    # frontier and the distances are the in-process ones.
    occupancy, resolution = output.occupancy, round(float(output.resolution), 6)
    limit = occupancy.shape[0] // 2
    col = int(min(max((output.pose[0] - output.submap_origin[0]) // resolution, 0), occupancy.shape[1] - 1))
    row = int(min(max((output.pose[1] - output.submap_origin[1]) // resolution, 0), occupancy.shape[0] - 1))
    # The clearance in the ESDF's own type, as numpy compares an array with a Python float
    clearance = output.esdf.dtype.type(needed_clearance)
    return _steps_to_frontier(occupancy, output.esdf, clearance, row, col, limit, _reach_offsets(resolution)) \
        * resolution
