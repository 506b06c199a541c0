"""Plans on the lattice of the moves the robot can make: nodes `spacing` apart along x and y, anchored at the
robot, an edge wherever a straight move between two neighbours is safe on the known map.

Why a lattice: paths planned on 0.2 m cells cannot be followed by 0.5 m moves (the robot oscillates), and a
lattice of 0.5 m moves anchored at the spawn misses passages whose centre it does not cross. This lattice is
0.1 m (the contract's `magnitude` makes the short moves that line the robot up with a passage) and a plan merges
up to five edges in the same direction into one 0.5 m move. Walls are seen about a voxel thicker than they are
(noise, discretisation), so a 1.2 m door may be known as a 0.8 m one, through which a robot needing 0.3 m on each
side passes only within 0.1 m of its centre line: a 0.25 m lattice missed such doors.

Safety on the known map: every point of a move (checked every 5 cm) lies in a FREE voxel and keeps the needed
clearance (the planners ask for the robot's radius) from OCCUPIED voxels (isolated ones excepted, see
clearance_field), bilinear in a distance field of half-voxel cells, measured to the centres of the obstacles'
cells: up to 0.05 m closer than to their voxels' edges. That is a deliberate allowance: walls are known about a
voxel thicker than they are on each side, and the mapper checks radius + margin against the true world, so a
1.2 m door known as 0.8 m wide with a jamb a voxel out must still be passable; where the true world disagrees,
the move collides and is blacklisted. Unknown voxels do not count as obstacles for the clearance: right after a
scan the robot's own surroundings are mostly unknown (the camera looks ahead), and a planner that fears them
cannot leave its start; what an unknown voxel hid shows as a collision too.

Those allowances are the fallback: a search takes a goal that a way with COMFORT_M more clearance reaches first,
then one with half of it more, and keeps just the needed clearance only where nothing else reaches a goal (most
collisions were moves that kept no more). A collided move keeps out the moves beside and along it.

Large maps: a search covers the window within HALF_WINDOW_M of the robot, then a coarse lattice over the whole
map, then the whole lattice (planners.FrontierPlanner chooses); each computes its clearance only around its nodes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from mav_explore_mapper.cells import FREE, OCCUPIED
from mav_explore_mapper.commands import ACTION_DIRECTIONS
from mav_explore_mapper.raycast import path_clearance

SPACING_M = 0.1
SAMPLE_EVERY_M = 0.05
ESCAPE_M = 1.0
# What a plan keeps from known obstacles when it can, beyond the needed clearance: the mapper's collision margin
# (0.05 m) and the half-voxel allowance of measuring to the obstacles' cell centres (0.05 m). Measured on five
# suite worlds, 82 % of the baseline's collisions were moves within these 0.1 m (docs/decisions/0008-comfortable-clearance-first.md).
COMFORT_M = 0.1
# A plan searches the lattice within HALF_WINDOW_M of the robot first (exact for goals at most that many metres of
# moves away: no shorter path leaves the window), then a coarse lattice of COARSE_SPACING_M over the whole map on
# a conservative clearance field (coarse_clearance_field), and the whole lattice only when both fail.
HALF_WINDOW_M = 10.0
BLOCKED_AHEAD_M, BLOCKED_SIDE_M = 0.5, 0.2  # what a collided move keeps out around it (see MoveLattice)
COARSE_SPACING_M = 1.0
COARSE_BOUND = 0.71 + 2.12 + 0.2 + 0.36  # voxels (see coarse_clearance_field)
# Clearance is computed only this far beyond what a move needs: no rule compares larger values, so the field
# can be cut around the lattice's nodes, this far plus the needed clearance away.
CLEARANCE_CAP_M = 1.0
# Lattice steps of each action (rows = +y, columns = +x): the mapper's action directions (numba takes these
# module arrays as constants).
STEP_COLS = ACTION_DIRECTIONS[:, 0].astype(np.int64)
STEP_ROWS = ACTION_DIRECTIONS[:, 1].astype(np.int64)
REVERSE = (1, 0, 3, 2)


def _obstacles(known: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(voxels that are obstacles, voxels that may be flown through). An occupied voxel without an occupied
    neighbour (of 8) is taken for a spurious return of the noisy sensor (about 1 % of the rays, and a door seen
    only a few times keeps them) and flown through: walls and obstacles are seen as more than one voxel. A real
    one shows as a collision, and that move is blacklisted."""
    occupied = (known == OCCUPIED).astype(np.uint8)
    neighbours = cv2.boxFilter(occupied, cv2.CV_16U, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)
    obstacle = (occupied == 1) & (neighbours > 1)
    return obstacle, (known == FREE) | ((occupied == 1) & ~obstacle)


def _distance(clear: np.ndarray) -> np.ndarray:
    """Cells from each cell of `clear` to the nearest cell that is not, the grid's edge counting as one."""
    rim = np.zeros((clear.shape[0] + 2, clear.shape[1] + 2), dtype=np.uint8)
    rim[1:-1, 1:-1] = clear
    return cv2.distanceTransform(rim, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1].astype(np.float64)


def clearance_field(known: np.ndarray, resolution: float, cap: float = math.inf, obstacle: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray, float]:
    """(distance from each half-voxel cell centre to the nearest obstacle cell's centre in metres, at most `cap`,
    whether the cell may be flown through, the cell size). The grid's edge counts as an obstacle. `obstacle`:
    other voxels than the planners' to count as obstacles (what-ifs of the evaluation's collision audit)."""
    planners_obstacle, passable = _obstacles(known)
    obstacle = planners_obstacle if obstacle is None else obstacle

    def split(mask: np.ndarray) -> np.ndarray:
        return np.repeat(np.repeat(mask, 2, axis=0), 2, axis=1)
    fine = resolution / 2.0
    return np.minimum(_distance(split(~obstacle)) * fine, cap), np.ascontiguousarray(split(passable)), fine


def coarse_clearance_field(known: np.ndarray, resolution: float, cap: float = math.inf
                           ) -> tuple[np.ndarray, np.ndarray, float]:
    """clearance_field on the voxels themselves, lowered by COARSE_BOUND voxels, so that a move safe in it is
    safe by the rule of clearance_field, on four times fewer cells: with d a point's distance to the obstacle
    voxels' squares, bilinear in the half-voxel field is at least d - 0.71 voxel (the obstacles' cell centres lie
    inside their squares; a point is within 0.71 voxel of the cell centres it interpolates), bilinear in the
    voxel field at most d + 2.12 voxels (0.71 from a voxel centre to its square, 1.41 to the point); the
    distance transform's 5x5 mask (five times faster than the exact one) errs by less than 0.2 voxel here; and
    a coarse move is sampled every half voxel, not every 5 cm (0.36 voxel between samples, bilinear being
    at most 1.41 voxel per voxel steep). Every voxel a move crosses still holds a sample."""
    obstacle, passable = _obstacles(known)
    rim = np.zeros((known.shape[0] + 2, known.shape[1] + 2), dtype=np.uint8)
    rim[1:-1, 1:-1] = ~obstacle
    distance = cv2.distanceTransform(rim, cv2.DIST_L2, cv2.DIST_MASK_5)[1:-1, 1:-1]
    distance -= COARSE_BOUND  # float32 in place: the field of a 400 m map has 4 million voxels
    distance *= resolution
    np.minimum(distance, cap, out=distance)
    return distance, np.ascontiguousarray(passable), resolution


@njit(cache=True)
def _safe(clearance, free, cell, x0, y0, x1, y1, samples, needed):
    """Whether every sample of the straight move lies in a free cell with `needed` clearance."""
    rows, cols = free.shape
    for k in range(samples):
        s = k / (samples - 1) if samples > 1 else 0.0
        x, y = x0 + s * (x1 - x0), y0 + s * (y1 - y0)
        c, r = int(math.floor(x / cell)), int(math.floor(y / cell))
        if r < 0 or c < 0 or r >= rows or c >= cols or not free[r, c]:
            return False
    return path_clearance(clearance, cell, x0, y0, x1, y1, samples) >= needed


@njit(cache=True)
def _move_allowed(clearance, free, cell, x, y, a, spacing, needed, samples, escape, keep_clearance):
    """Whether the lattice move from (x, y) in direction `a` is safe; within the escape window (escape True) a
    node without the clearance may also be left by a move that stays in free cells and gains clearance, and
    that never comes closer to an obstacle than the node is (keep_clearance) or touches none."""
    ex, ey = x + STEP_COLS[a] * spacing, y + STEP_ROWS[a] * spacing
    if _safe(clearance, free, cell, x, y, ex, ey, samples, needed):
        return True
    if not escape:
        return False
    here = path_clearance(clearance, cell, x, y, x, y, 1)
    return here < needed and path_clearance(clearance, cell, ex, ey, ex, ey, 1) > here and \
        _safe(clearance, free, cell, x, y, ex, ey, samples, here if keep_clearance else 1e-6)


@njit(cache=True)
def _search(clearance, free, cell, ax, ay, spacing, i0, j0, rows, cols, needed, samples, escape_nodes,
            keep_clearance, max_steps, blocked, goals, steps, entered_by):
    """Breadth-first from node (i0, j0), testing each move as it is reached, until the first goal node other
    than the start (its flat index) or the end of the reachable lattice within max_steps (-1). Fills `steps`
    (-1: not reached) and `entered_by` (the action entering a node on a shortest path)."""
    queue = np.empty(rows * cols, dtype=np.int64)
    steps[i0, j0] = 0
    queue[0] = i0 * cols + j0
    head, tail = 0, 1
    while head < tail:
        node = queue[head]
        head += 1
        i, j = node // cols, node % cols
        if goals[i, j] and steps[i, j] > 0:
            return node
        if steps[i, j] >= max_steps:
            continue
        x, y = ax + (j - j0) * spacing, ay + (i - i0) * spacing
        escape = abs(i - i0) <= escape_nodes and abs(j - j0) <= escape_nodes
        for a in range(4):
            ni, nj = i + STEP_ROWS[a], j + STEP_COLS[a]
            if ni < 0 or nj < 0 or ni >= rows or nj >= cols or steps[ni, nj] >= 0 or blocked[a, i, j]:
                continue
            if _move_allowed(clearance, free, cell, x, y, a, spacing, needed, samples, escape, keep_clearance):
                steps[ni, nj] = steps[i, j] + 1
                entered_by[ni, nj] = a
                queue[tail] = ni * cols + nj
                tail += 1
    return -1


@dataclass(frozen=True)
class Move:
    action: int
    length: float  # metres


class MoveLattice:
    """The lattice over the known free space around the robot. Moves are tested as a search reaches them, and
    a search stops at its first goal: the nearest frontier is usually close, and the cost of a plan then grows
    with the distance to it, not with the size of the map."""

    def __init__(self, known: np.ndarray, origin: tuple[float, float], resolution: float,
                 position: tuple[float, float], needed_clearance: float, spacing: float = SPACING_M,
                 blocked_moves: list[tuple[float, float, int, float]] = (), half_window_m: float | None = None,
                 coarse: bool = False):
        """`position` (world frame) anchors the lattice; `blocked_moves` are (x, y, action, side_m) moves that
        collided, kept out of the lattice with the moves beside them up to side_m (BLOCKED_SIDE_M, or 0 for the
        move alone). `half_window_m`: only the nodes this close to the robot along x and y, and a
        search then finds only goals within that many metres of moves. `coarse`: the conservative clearance
        field of coarse_clearance_field."""
        self.origin = np.asarray(origin, dtype=np.float64)
        self.spacing = spacing
        self.needed = needed_clearance
        self.anchor = np.asarray(position, dtype=np.float64) - self.origin  # relative to the map's corner
        free = known == FREE
        rows_free, cols_free = np.flatnonzero(free.any(axis=1)), np.flatnonzero(free.any(axis=0))
        if rows_free.size == 0:
            raise ValueError("the known map has no free voxel to plan on")
        low = np.array([cols_free[0], rows_free[0]]) * resolution
        high = (np.array([cols_free[-1], rows_free[-1]]) + 1) * resolution
        before = np.maximum(np.floor((self.anchor - low) / spacing).astype(int), 0)  # nodes left of / below
        after = np.maximum(np.floor((high - self.anchor) / spacing).astype(int), 0)
        self.max_steps = np.iinfo(np.int32).max
        if half_window_m is not None:
            self.max_steps = int(round(half_window_m / spacing))
            clipped_before, clipped_after = np.minimum(before, self.max_steps), np.minimum(after, self.max_steps)
            if (clipped_before == before).all() and (clipped_after == after).all():
                self.max_steps = np.iinfo(np.int32).max  # the window holds the whole lattice
            before, after = clipped_before, clipped_after
        # Whether a search that finds nothing proves that no goal is reachable.
        self.complete = self.max_steps == np.iinfo(np.int32).max and not coarse
        cols, rows = before + 1 + after
        self.start = (int(before[1]), int(before[0]))
        # The voxels the nodes' clearance depends on (see CLEARANCE_CAP_M).
        cap = needed_clearance + COMFORT_M + CLEARANCE_CAP_M
        margin = cap + 2 * resolution
        corner = np.maximum(np.floor((self.anchor - before * spacing - margin) / resolution).astype(int), 0)
        far = np.minimum(np.ceil((self.anchor + after * spacing + margin) / resolution).astype(int),
                         (known.shape[1], known.shape[0]))
        self._corner = corner * resolution  # metres from the map's corner
        field = coarse_clearance_field if coarse else clearance_field
        every = resolution / 2 if coarse else SAMPLE_EVERY_M
        self._samples = max(2, int(math.ceil(self.spacing / every)) + 1)
        self._clearance, self._free, self._cell = field(known[corner[1]:far[1], corner[0]:far[0]], resolution, cap)
        self.steps = np.full((int(rows), int(cols)), -1, dtype=np.int32)
        self.entered_by = np.full((int(rows), int(cols)), -1, dtype=np.int8)
        self._blocked = np.zeros((4, int(rows), int(cols)), dtype=np.bool_)
        # A collided move is kept out with the moves in its direction beside it and along it: retried 0.1 m
        # aside or a step further on, the same narrow passage collided again and again (willow-full: four
        # collisions in a row at offsets of 0.1 m).
        ahead = max(1, int(round(BLOCKED_AHEAD_M / spacing)))
        for x, y, action, side_m in blocked_moves:
            side = int(round(side_m / spacing))
            i0, j0 = self.node_at((x, y))
            if np.hypot(*(self.position((i0, j0)) - (x, y))) >= spacing / 2:
                continue
            along, across = (STEP_ROWS[action], STEP_COLS[action]), (STEP_COLS[action], STEP_ROWS[action])
            for k in range(ahead):
                for lateral in range(-side, side + 1):
                    i = i0 + k * along[0] + lateral * across[0]
                    j = j0 + k * along[1] + lateral * across[1]
                    if 0 <= i < rows and 0 <= j < cols:
                        self._blocked[action, i, j] = True
                    ni, nj = i + along[0], j + along[1]
                    if 0 <= ni < rows and 0 <= nj < cols:
                        self._blocked[REVERSE[action], ni, nj] = True

    def search(self, goals: np.ndarray) -> tuple[int, int] | None:
        """The goal node (a (rows, cols) mask) fewest moves away, other than the robot's own, or None when none
        is reachable. Afterwards `steps` holds the move counts of the nodes searched (-1: not reached).

        A goal reachable with the comfortable clearance (COMFORT_M more) is taken first, even when one that
        only the needed clearance reaches is nearer, then one reachable with half of it more: most collisions
        came from moves that kept just the needed clearance. Without goals (every reachable node) only the
        needed clearance is searched."""
        goals = np.ascontiguousarray(goals, dtype=np.bool_)
        if goals.any():
            for extra in (COMFORT_M, COMFORT_M / 2):
                found = self._search(goals, self.needed + extra, keep_clearance=True)
                if found is not None:
                    return found
        return self._search(goals, self.needed, keep_clearance=False)

    def _search(self, goals: np.ndarray, needed: float, keep_clearance: bool) -> tuple[int, int] | None:
        self.steps.fill(-1)
        self.entered_by.fill(-1)
        rows, cols = self.shape
        # Near the robot (ESCAPE_M) a node without the clearance may still be left by a move through known free
        # space that gains clearance (and, with the comfortable clearance, never comes closer to an obstacle):
        # the true world accepted the robot where it is, and a spurious return of the noisy sensor, or a wall
        # seen thicker than it is, would otherwise trap it. One that does collide is blacklisted (blocked_moves).
        ax, ay = self.anchor - self._corner
        found = _search(self._clearance, self._free, self._cell, ax, ay, self.spacing,
                        self.start[0], self.start[1], rows, cols, needed,
                        self._samples, int(round(ESCAPE_M / self.spacing)),
                        keep_clearance, self.max_steps, self._blocked, goals, self.steps, self.entered_by)
        return None if found < 0 else (int(found // cols), int(found % cols))

    def point_goal(self, point) -> np.ndarray:
        """The goals of a search for the node nearest to a world point (none when it lies outside)."""
        node = self.node_at(point)
        goals = np.zeros(self.shape, dtype=bool)
        if 0 <= node[0] < self.shape[0] and 0 <= node[1] < self.shape[1]:
            goals[node] = True
        return goals

    def search_point(self, point) -> tuple[int, int] | None:
        """The node nearest to a world point, if reachable and not the robot's own."""
        return self.search(self.point_goal(point))

    @property
    def shape(self) -> tuple[int, int]:
        return self.steps.shape

    def positions(self) -> tuple[np.ndarray, np.ndarray]:
        """World x and y of every node, as (rows, cols) arrays."""
        rows, cols = self.shape
        xs = self.origin[0] + self.anchor[0] + (np.arange(cols) - self.start[1]) * self.spacing
        ys = self.origin[1] + self.anchor[1] + (np.arange(rows) - self.start[0]) * self.spacing
        return np.broadcast_to(xs, (rows, cols)), np.broadcast_to(ys[:, None], (rows, cols))

    def position(self, node: tuple[int, int]) -> np.ndarray:
        i, j = node
        return self.origin + self.anchor + np.array([j - self.start[1], i - self.start[0]]) * self.spacing

    def node_at(self, point: tuple[float, float]) -> tuple[int, int]:
        """The node nearest to a world point (possibly outside the lattice)."""
        rel = (np.asarray(point, dtype=np.float64) - self.origin - self.anchor) / self.spacing
        return int(round(rel[1])) + self.start[0], int(round(rel[0])) + self.start[1]

    def reachable(self, node: tuple[int, int]) -> bool:
        """Reached by the last search."""
        i, j = node
        return 0 <= i < self.shape[0] and 0 <= j < self.shape[1] and self.steps[i, j] >= 0

    def moves_to(self, node: tuple[int, int], merge_m: float = 0.5) -> list[Move]:
        """The moves of a shortest path from the robot to a node the last search reached: same-direction lattice
        steps merged into moves of at most `merge_m`, a step longer than that split into equal moves."""
        if not self.reachable(node):
            raise ValueError(f"node {node} is not reachable")
        actions = []
        i, j = node
        while (i, j) != self.start:
            a = int(self.entered_by[i, j])
            actions.append(a)
            i, j = i - STEP_ROWS[a], j - STEP_COLS[a]
        actions.reverse()
        if self.spacing > merge_m:
            pieces = int(math.ceil(self.spacing / merge_m - 1e-9))
            return [Move(a, self.spacing / pieces) for a in actions for _ in range(pieces)]
        per_move = max(1, int(round(merge_m / self.spacing)))
        moves: list[Move] = []
        k = 0
        while k < len(actions):
            run = 1
            while k + run < len(actions) and actions[k + run] == actions[k] and run < per_move:
                run += 1
            moves.append(Move(actions[k], run * self.spacing))
            k += run
        return moves


def moved(position: tuple[float, float], move: Move) -> np.ndarray:
    return np.asarray(position, dtype=np.float64) + ACTION_DIRECTIONS[move.action] * move.length
