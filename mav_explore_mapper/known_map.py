"""The mapper's whole known map, as what plans on it (the planners, the teacher, a mission's hand-over) gets it."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class KnownMap:
    """The mapper's whole known map: occupancy voxels (rows = y), its corner's world position, voxel size."""
    grid: np.ndarray
    origin: tuple[float, float]
    resolution: float
