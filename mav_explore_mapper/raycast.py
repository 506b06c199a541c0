"""Compiled kernels of the mapper step: exact grid traversal of rays, their integration into the occupancy
log-odds, the robot's swept footprint, and the clearance along a move.

Positions are in metres relative to the world grid's corner; a knowledge grid is the world grid with `pad` cells
of margin on every side, so that windows around the robot never leave it. Every kernel keeps the step's counters
itself (cells that became known, how many of them lie in the coverage regions, and the box of cells whose occupied
state flipped), so nothing is recounted over the map.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from mav_explore_mapper.cells import FREE, OCCUPIED, UNKNOWN

# counters: [newly known, of which observable, of which connected to the spawn, flip box row0, col0, row1, col1]
NEW_KNOWN, NEW_COVERED, NEW_CONNECTED, FLIP_R0, FLIP_C0, FLIP_R1, FLIP_C1 = range(7)
# Bits of a cell's coverage region (see ground_truth): observable from where the robot can go; free and connected.
OBSERVABLE, CONNECTED = 1, 2


def new_counters() -> np.ndarray:
    counters = np.zeros(7, dtype=np.int64)
    counters[FLIP_R0] = counters[FLIP_C0] = np.iinfo(np.int64).max
    counters[FLIP_R1] = counters[FLIP_C1] = -1
    return counters


@njit(cache=True, inline="always")
def _traversal_start(p: float, d: float):
    """First boundary crossing (t), its spacing and the cell step of a DDA along one axis, in cell units."""
    cell = int(math.floor(p))
    if d > 0.0:
        return cell, 1, (cell + 1.0 - p) / d, 1.0 / d
    if d < 0.0:
        return cell, -1, (p - cell) / -d, -1.0 / d
    return cell, 0, np.inf, np.inf


@njit(cache=True)
def simulate_scan(blocked, resolution, x, y, angles, max_range, normal, uniform, range_noise_std, spurious_prob,
                  dropout_prob, out_ranges, out_hits):
    """The depth slice against the true world: exact distance to the first blocked cell along each ray, then noise.

    `normal` (n) and `uniform` (3, n) are the step's draws from the episode's random stream: range noise on
    returns, a spurious return at a uniformly shorter range, a dropout (NaN, no return at all).
    """
    px, py, limit = x / resolution, y / resolution, max_range / resolution
    for i in range(angles.size):
        dx, dy = math.cos(angles[i]), math.sin(angles[i])
        cx, sx, tx, ddx = _traversal_start(px, dx)
        cy, sy, ty, ddy = _traversal_start(py, dy)
        t = 0.0
        while t < limit and not blocked[cy, cx]:
            if tx < ty:
                t, tx, cx = tx, tx + ddx, cx + sx
            else:
                t, ty, cy = ty, ty + ddy, cy + sy
        hit = t < limit
        distance = min(t, limit) * resolution
        if hit:
            distance = max(distance + range_noise_std * normal[i], 0.0)
        if uniform[0, i] < spurious_prob:
            distance, hit = uniform[1, i] * distance, True
        if uniform[2, i] < dropout_prob:
            distance = np.nan
        out_ranges[i] = distance
        out_hits[i] = hit


@njit(cache=True)
def _update_cell(logodds, state, region, stamp, stamp_value, r, c, delta, l_min, l_max, counters):
    if r < 0 or c < 0 or r >= state.shape[0] or c >= state.shape[1] or stamp[r, c] == stamp_value:
        return
    stamp[r, c] = stamp_value
    old = state[r, c]
    value = min(max(logodds[r, c] + delta, l_min), l_max)
    logodds[r, c] = value
    new = OCCUPIED if value > 0.0 else FREE
    state[r, c] = new
    if old == UNKNOWN:
        counters[NEW_KNOWN] += 1
        if region[r, c] & OBSERVABLE:
            counters[NEW_COVERED] += 1
        if region[r, c] & CONNECTED:
            counters[NEW_CONNECTED] += 1
    if (old == OCCUPIED) != (new == OCCUPIED):
        counters[FLIP_R0] = min(counters[FLIP_R0], r)
        counters[FLIP_C0] = min(counters[FLIP_C0], c)
        counters[FLIP_R1] = max(counters[FLIP_R1], r)
        counters[FLIP_C1] = max(counters[FLIP_C1], c)


@njit(cache=True)
def integrate_rays(logodds, state, region, stamp, scan, pad, resolution, x, y, angles, ranges, hits,
                   l_miss, l_hit, l_min, l_max, counters):
    """Free updates for every cell a ray passes before its end, then an occupied update at each hit's end cell.

    A NaN range is a dropout and integrates nothing. Each cell is updated at most once per scan and pass.
    """
    px, py = x / resolution + pad, y / resolution + pad
    free_stamp, hit_stamp = 3 * scan, 3 * scan + 1
    for i in range(angles.size):
        reach = ranges[i] / resolution
        if not reach >= 0.0:
            continue
        dx, dy = math.cos(angles[i]), math.sin(angles[i])
        cx, sx, tx, ddx = _traversal_start(px, dx)
        cy, sy, ty, ddy = _traversal_start(py, dy)
        t = 0.0
        while t < reach:
            exit_t = min(tx, ty)
            if hits[i] and exit_t >= reach:
                break  # the end cell of a return is the hit pass's
            # Rays fan out from one cell, so most cells near the robot were already updated by this scan:
            # skip them before the (not inlined, argument-heavy) call.
            if stamp[cy, cx] != free_stamp:
                _update_cell(logodds, state, region, stamp, free_stamp, cy, cx, l_miss, l_min, l_max, counters)
            if tx < ty:
                t, tx, cx = tx, tx + ddx, cx + sx
            else:
                t, ty, cy = ty, ty + ddy, cy + sy
    for i in range(angles.size):
        if hits[i] and ranges[i] >= 0.0:
            # End cell of the return: nudged back a hair, so a range on a cell boundary names the cell it ends in.
            reach = ranges[i] / resolution - 1e-6
            r = int(math.floor(py + reach * math.sin(angles[i])))
            c = int(math.floor(px + reach * math.cos(angles[i])))
            _update_cell(logodds, state, region, stamp, hit_stamp, r, c, l_hit, l_min, l_max, counters)


@njit(cache=True)
def mark_footprint(logodds, state, region, stamp, scan, pad, resolution, x0, y0, x1, y1, radius,
                   l_min, l_max, counters):
    """Cells whose centre lies within `radius` of the swept segment are free: the robot flew through them."""
    ax, ay, bx, by = x0 / resolution + pad, y0 / resolution + pad, x1 / resolution + pad, y1 / resolution + pad
    rad = radius / resolution
    ex, ey = bx - ax, by - ay
    length2 = ex * ex + ey * ey
    for r in range(int(math.floor(min(ay, by) - rad)), int(math.ceil(max(ay, by) + rad)) + 1):
        for c in range(int(math.floor(min(ax, bx) - rad)), int(math.ceil(max(ax, bx) + rad)) + 1):
            qx, qy = c + 0.5 - ax, r + 0.5 - ay
            s = 0.0 if length2 == 0.0 else min(max((qx * ex + qy * ey) / length2, 0.0), 1.0)
            ddx, ddy = qx - s * ex, qy - s * ey
            if ddx * ddx + ddy * ddy <= rad * rad:
                _update_cell(logodds, state, region, stamp, 3 * scan + 2, r, c, l_min - l_max, l_min, l_max,
                             counters)


@njit(cache=True)
def path_clearance(clearance, resolution, x0, y0, x1, y1, samples):
    """Smallest clearance (metres) along a straight move, bilinear in the cell-centre distance field."""
    rows, cols = clearance.shape
    smallest = np.inf
    for k in range(samples):
        s = k / (samples - 1) if samples > 1 else 0.0
        gx = (x0 + s * (x1 - x0)) / resolution - 0.5
        gy = (y0 + s * (y1 - y0)) / resolution - 0.5
        c, r = int(math.floor(gx)), int(math.floor(gy))
        if r < 0 or c < 0 or r + 1 >= rows or c + 1 >= cols:
            return 0.0
        fx, fy = gx - c, gy - r
        value = ((1 - fx) * (1 - fy) * clearance[r, c] + fx * (1 - fy) * clearance[r, c + 1]
                 + (1 - fx) * fy * clearance[r + 1, c] + fx * fy * clearance[r + 1, c + 1])
        smallest = min(smallest, value)
    return smallest



@njit(cache=True)
def mark_in_sight(blocked, cells_r, cells_c, from_r, from_c, limit, scale, out):
    """For each cell (cells_r[i], cells_c[i]): when the straight line from the centre of (from_r[i], from_c[i])
    to its centre crosses no blocked cell and is at most `limit` cells long, mark the voxel holding the cell in
    `out` (voxel index = cell centre * scale)."""
    for i in range(cells_r.size):
        r, c, fr, fc = cells_r[i], cells_c[i], from_r[i], from_c[i]
        dx, dy = float(c - fc), float(r - fr)
        length = math.sqrt(dx * dx + dy * dy)
        if length > limit:
            continue
        clear = True
        if length > 0.0:
            cx, sx, tx, ddx = _traversal_start(fc + 0.5, dx / length)
            cy, sy, ty, ddy = _traversal_start(fr + 0.5, dy / length)
            while cx != c or cy != r:
                if blocked[cy, cx]:
                    clear = False
                    break
                if tx < ty:
                    tx, cx = tx + ddx, cx + sx
                else:
                    ty, cy = ty + ddy, cy + sy
                if min(tx, ty) > length + 2.0:
                    break  # numerically past the target: it was reached through a corner
        if clear:
            out[int((r + 0.5) * scale), int((c + 0.5) * scale)] = True
