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

import numpy as np
from numba import njit

from mav_explore_mapper.cells import FREE
from mav_explore_planning.frontiers import REACH_M, frontier_mask, near_mask


@njit(cache=True)
def _steps_to_goal(passable, goal, row, col, limit):
    """Breadth-first steps from (row, col) over `passable` to the nearest `goal` voxel; `limit` if none is
    nearer."""
    rows, cols = passable.shape
    if goal[row, col]:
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
        for nr, nc in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if 0 <= nr < rows and 0 <= nc < cols and not seen[nr, nc] and passable[nr, nc]:
                if goal[nr, nc]:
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
    goal = near_mask(frontier_mask(occupancy), resolution, REACH_M)
    if not goal.any():
        return limit * resolution
    passable = (occupancy == FREE) & (output.esdf >= needed_clearance)
    col = int(np.clip((output.pose[0] - output.submap_origin[0]) // resolution, 0, occupancy.shape[1] - 1))
    row = int(np.clip((output.pose[1] - output.submap_origin[1]) // resolution, 0, occupancy.shape[0] - 1))
    return _steps_to_goal(passable, goal, row, col, limit) * resolution
