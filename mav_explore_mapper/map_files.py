"""Reading ROS map_server map files (YAML + PGM/PNG) the way map_server does, and resampling a map that is coarser
than the voxel size."""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

import cv2
import numpy as np
import yaml

from mav_explore_mapper.cells import FREE, OCCUPIED, UNKNOWN


@dataclass(frozen=True)
class LoadedMap:
    cells: np.ndarray  # uint8 FREE / OCCUPIED / UNKNOWN, rows = y going up (row 0 is the image's bottom row)
    resolution: float
    origin: tuple[float, float]


def load_map_yaml(path: str) -> LoadedMap:
    """Classify every pixel as map_server does: trinary, scale and raw modes, negate and both thresholds.

    Raises ValueError with the file's name for anything unreadable or missing.
    """
    try:
        with open(path, encoding="utf-8") as handle:
            meta = yaml.safe_load(handle)
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"cannot read map YAML '{path}': {exc}") from exc
    if not isinstance(meta, dict):
        raise ValueError(f"map YAML '{path}' is not a mapping")
    for key in ("image", "resolution", "origin"):
        if key not in meta:
            raise ValueError(f"map YAML '{path}' has no '{key}'")
    image_path = meta["image"]
    if not os.path.isabs(image_path):
        image_path = os.path.join(os.path.dirname(os.path.abspath(path)), image_path)
    image = cv2.imread(image_path, cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f"cannot read map image '{image_path}' named by '{path}'")
    resolution = float(meta["resolution"])
    if not resolution > 0:
        raise ValueError(f"map YAML '{path}': resolution must be > 0, got {resolution}")
    mode = meta.get("mode", "trinary")
    if mode not in ("trinary", "scale", "raw"):
        raise ValueError(f"map YAML '{path}': unknown mode '{mode}' (trinary, scale, raw)")
    negate = bool(int(meta.get("negate", 0)))
    occupied_thresh = float(meta.get("occupied_thresh", 0.65))
    free_thresh = float(meta.get("free_thresh", 0.196))

    alpha = None
    if image.ndim == 3:
        if image.shape[2] == 4:
            alpha = image[:, :, 3]
        # map_server averages the colour channels (OpenCV keeps them as BGR, the mean is the same).
        image = image[:, :, :3].mean(axis=2)
    value = image.astype(np.float64)
    if image.dtype == np.uint16:
        value = value / 257.0

    cells = np.full(value.shape, UNKNOWN, dtype=np.uint8)
    if mode == "raw":
        cells[value <= free_thresh * 100.0] = FREE
        cells[(value >= occupied_thresh * 100.0) & (value <= 100.0)] = OCCUPIED
    else:
        occupancy = value / 255.0 if negate else (255.0 - value) / 255.0
        cells[occupancy < free_thresh] = FREE
        cells[occupancy > occupied_thresh] = OCCUPIED
        if alpha is not None:
            cells[alpha < 255] = UNKNOWN
    origin = meta["origin"]
    # Images are stored top row first; the grid's row 0 is the bottom (smallest y), as in nav_msgs/OccupancyGrid.
    return LoadedMap(np.ascontiguousarray(cells[::-1]), resolution, (float(origin[0]), float(origin[1])))


def resample_occupancy(loaded: LoadedMap, resolution: float) -> np.ndarray:
    """Blocked cells at `resolution`: True where the map is occupied or unknown (used for maps coarser than the
    voxels, and to measure what a conservative resampling loses).

    Voxel i covers the pixels from floor(i * k) on (k = voxel size / pixel size), so every pixel falls in exactly
    one voxel: a voxel is free only when none of its pixels blocks, a one-pixel wall stays a wall, and a door
    loses at most the voxels it shares with its frame. Going finer than the map, a voxel takes its pixel's value.
    """
    blocked = loaded.cells != FREE
    k = resolution / loaded.resolution

    def starts(pixels: int) -> np.ndarray:
        count = max(1, int(math.ceil(pixels / k - 1e-9)))
        return np.minimum(np.floor(np.arange(count) * k + 1e-9).astype(np.intp), pixels - 1)

    rows = np.logical_or.reduceat(blocked, starts(blocked.shape[0]), axis=0)
    return np.logical_or.reduceat(rows, starts(blocked.shape[1]), axis=1)
