"""The thesis' observation pipeline (§3.2): from a local ESDF submap and its occupancy to a 2-channel binary frame.

1. mask known / unknown cells;
2. normalise the ESDF from [-d, +d] (d = the mapper's truncation) to [0, 1], so 0.5 is an obstacle's surface;
3. (optionally) smooth it with the denoising auto-encoder, which sees the masked ESDF and the mask
   (`denoiser_input`: what the auto-encoder is trained on and what it is given here);
4. colour-map it: X_new = 255 * min(max(4 (X_old - 0.25), 0), 1), which spreads the band from d/2 inside an
   obstacle to its surface over the whole grey range;
5. threshold the walls: known cells whose colour is below `wall_threshold` (default 230: the ESDF below about
   -0.1 m, i.e. inside an obstacle by more than half a 0.2 m voxel);
6. concatenate mask and walls. Both channels are 0 or 255 (uint8), as image-based learners expect.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from mav_explore_mapper.cells import UNKNOWN

DenoiseFn = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (masked normalised ESDF, mask) -> smoothed ESDF
DEFAULT_WALL_THRESHOLD = 230


def normalise_esdf(esdf: np.ndarray, max_distance: float) -> np.ndarray:
    normalised = (esdf + np.float32(max_distance)) * np.float32(0.5 / max_distance)
    return np.clip(normalised, 0.0, 1.0, out=normalised).astype(np.float32, copy=False)


def colour_map(normalised: np.ndarray) -> np.ndarray:
    return 255.0 * np.clip(4.0 * (normalised - 0.25), 0.0, 1.0)


def wall_level(wall_threshold: float) -> float:
    """The normalised ESDF below which the colour map falls below `wall_threshold` (0 < threshold <= 255).

    The colour map is monotone, so thresholding its output equals thresholding its input here; the step uses
    this and saves computing the colour map of every cell."""
    return 0.25 + wall_threshold / (4.0 * 255.0)


def denoiser_input(esdf: np.ndarray, occupancy: np.ndarray, max_distance: float) -> tuple[np.ndarray, np.ndarray]:
    """The denoiser's input: (masked normalised ESDF (float32, 0 on unknown cells), known mask (bool)).

    The one definition of it: the observation gives it to the denoiser, training samples its pairs with it."""
    known = occupancy != UNKNOWN
    normalised = normalise_esdf(esdf, max_distance)
    return np.where(known, normalised, np.float32(0.0)).astype(np.float32, copy=False), known


def wall_cells(normalised: np.ndarray, known: np.ndarray, wall_threshold: float = DEFAULT_WALL_THRESHOLD) -> np.ndarray:
    """The walls (bool): known cells whose normalised ESDF is below `wall_level(wall_threshold)`."""
    return known & (normalised < wall_level(wall_threshold))


def observation_frame(esdf: np.ndarray, occupancy: np.ndarray, max_distance: float,
                      wall_threshold: float = DEFAULT_WALL_THRESHOLD, denoiser: DenoiseFn | None = None) -> np.ndarray:
    """(2, H, W) uint8: channel 0 the known mask, channel 1 the walls; 255 where set."""
    masked, known = denoiser_input(esdf, occupancy, max_distance)
    normalised = masked if denoiser is None else denoiser(masked, known)
    walls = wall_cells(normalised, known, wall_threshold)
    frame = np.empty((2,) + esdf.shape, dtype=np.uint8)
    np.multiply(known, 255, out=frame[0], casting="unsafe")
    np.multiply(walls, 255, out=frame[1], casting="unsafe")
    return frame


class FrameStack:
    """The last `frames` observation frames, oldest first, as one (frames * 2, H, W) array.

    A reset fills every slot with the first frame, so an episode never sees frames of the one before.
    """

    def __init__(self, frames: int, frame_shape: tuple[int, ...]):
        self.frames = frames
        self._ring = np.zeros((frames,) + frame_shape, dtype=np.uint8)
        self._newest = frames - 1

    def reset(self, frame: np.ndarray) -> np.ndarray:
        self._ring[:] = frame
        self._newest = self.frames - 1
        return self.observation()

    def push(self, frame: np.ndarray) -> np.ndarray:
        self._newest = (self._newest + 1) % self.frames
        self._ring[self._newest] = frame
        return self.observation()

    def observation(self) -> np.ndarray:
        order = [(self._newest + 1 + k) % self.frames for k in range(self.frames)]
        stacked = self._ring[order]
        return stacked.reshape((-1,) + stacked.shape[2:])
