"""The signed Euclidean distance field of the known map, and its update limited to what changed.

Distances are between cell centres, in metres: positive outside obstacles (to the nearest occupied cell), negative
inside them (to the nearest cell that is not occupied), truncated at +-max_distance. Unknown cells are not
obstacles; consumers mask them with the occupancy that travels beside the ESDF.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

# The transforms run on windows of about 100 x 100 cells: OpenCV's thread pool costs more than it gives there,
# and in vectorised training one process per core is the parallelism.
cv2.setNumThreads(1)


def signed_distance(occupied: np.ndarray, resolution: float, max_distance: float) -> np.ndarray:
    """The exact truncated ESDF of a boolean obstacle grid (OpenCV's precise two-pass transform)."""
    free = np.ascontiguousarray(~occupied, dtype=np.uint8)
    limit = np.float32(max_distance / resolution + 1.0)
    outside = _exact(cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE), limit)
    inside = _exact(cv2.distanceTransform(1 - free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE), limit)
    return np.clip((outside - inside) * np.float32(resolution), -max_distance, max_distance).astype(np.float32)


def _exact(distance: np.ndarray, limit: np.float32) -> np.ndarray:
    """OpenCV's precise transform differs between calls by an ulp or so (seen on this machine even on one
    thread); distances between cell centres are square roots of integers, so snapping the square makes the
    field exact and the same on every run."""
    distance = np.minimum(distance, limit)
    return np.sqrt(np.rint(distance * distance))


def influence_cells(resolution: float, max_distance: float) -> int:
    """How far, in cells, a change of one cell can change the truncated field."""
    return int(math.ceil(max_distance / resolution)) + 1


def update_region(esdf: np.ndarray, occupied: np.ndarray, changed: tuple[int, int, int, int],
                  resolution: float, max_distance: float) -> None:
    """Recompute `esdf` in place where cells in rows r0..r1, columns c0..c1 (inclusive) changed occupancy.

    A truncated distance depends only on obstacles within max_distance, so the field can change only within
    `influence_cells` of the change, and that band needs sources from one more band around it.
    """
    r0, c0, r1, c1 = changed
    reach = influence_cells(resolution, max_distance)
    rows, cols = esdf.shape
    tr0, tc0, tr1, tc1 = max(r0 - reach, 0), max(c0 - reach, 0), min(r1 + reach + 1, rows), min(c1 + reach + 1, cols)
    sr0, sc0, sr1, sc1 = max(tr0 - reach, 0), max(tc0 - reach, 0), min(tr1 + reach, rows), min(tc1 + reach, cols)
    local = signed_distance(occupied[sr0:sr1, sc0:sc1], resolution, max_distance)
    esdf[tr0:tr1, tc0:tc1] = local[tr0 - sr0:tr1 - sr0, tc0 - sc0:tc1 - sc0]
