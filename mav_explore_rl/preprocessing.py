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

Beyond the thesis, a third channel can show the robot's own recent path (`PathTrail`): a robot-centred window of
an explored room looks the same whatever the robot did there, so a greedy policy on it repeats itself (squares
in an explored room, docs/decisions/0004-path-trail.md); the trail tells it where it has been.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from numba import njit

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
                      wall_threshold: float = DEFAULT_WALL_THRESHOLD, denoiser: DenoiseFn | None = None,
                      out: np.ndarray | None = None) -> np.ndarray:
    """(2, H, W) uint8: channel 0 the known mask, channel 1 the walls; 255 where set (written into `out`, when
    given)."""
    masked, known = denoiser_input(esdf, occupancy, max_distance)
    normalised = masked if denoiser is None else denoiser(masked, known)
    walls = wall_cells(normalised, known, wall_threshold)
    frame = np.empty((2,) + esdf.shape, dtype=np.uint8) if out is None else out
    # True (1) negated in uint8 is 255: one pass, where multiplying by 255 went through a cast
    np.negative(known.view(np.uint8), out=frame[0])
    np.negative(walls.view(np.uint8), out=frame[1])
    return frame


# Each pose is drawn as its 3 x 3 cells (0.6 m at 0.2 m: the robot's size), so that the 0.5 m steps join up in
# the full-resolution centre view.
_FOOTPRINT_REACH = 1


@njit(cache=True)
def _draw_trail(cells, out):
    """255 on the footprints of the (row, column) `cells` that lie in the window, the rest of `out` 0."""
    size = out.shape[0]
    out[:] = 0
    for k in range(cells.shape[0]):
        row, col = cells[k, 0], cells[k, 1]
        if 0 <= row < size and 0 <= col < size:
            for r in range(max(row - _FOOTPRINT_REACH, 0), min(row + _FOOTPRINT_REACH + 1, size)):
                for c in range(max(col - _FOOTPRINT_REACH, 0), min(col + _FOOTPRINT_REACH + 1, size)):
                    out[r, c] = 255


@njit(cache=True)
def _draw_packed_trails(corners, steps, resolution, size, out):
    """PathTrail's drawing for many frames at once, into packed bits (np.packbits order, the first cell of a row
    in the top bit of its byte): frame p of stack b is the trail of corners[b, p : p + steps], its own corner
    the last. The offsets are computed as PathTrail.frame computes them, so the cells are the same."""
    half = size // 2
    row_bytes = size // 8
    for b in range(out.shape[0]):
        for p in range(out.shape[1]):
            now_x, now_y = corners[b, p + steps - 1, 0], corners[b, p + steps - 1, 1]
            for k in range(p, p + steps):
                row = half + np.int64(np.rint((corners[b, k, 1] - now_y) / resolution))
                col = half + np.int64(np.rint((corners[b, k, 0] - now_x) / resolution))
                if 0 <= row < size and 0 <= col < size:
                    for r in range(max(row - _FOOTPRINT_REACH, 0), min(row + _FOOTPRINT_REACH + 1, size)):
                        for c in range(max(col - _FOOTPRINT_REACH, 0), min(col + _FOOTPRINT_REACH + 1, size)):
                            out[b, p, r * row_bytes + c // 8] |= np.uint8(0x80 >> (c % 8))


def draw_packed_trails(corners: np.ndarray, steps: int, resolution: float, size: int, out: np.ndarray) -> None:
    """The path trails of stacks of frames, bit-packed into `out` ((B, frames, size * size / 8) uint8, zeroed),
    from the window corners (x, y) of each stack's frames and the `steps` - 1 before its oldest ((B, frames +
    steps - 1, 2) float64, oldest first; an episode's first corner repeated where it is shorter): the replay's
    redrawing of what PathTrail drew."""
    if corners.shape[:2] != (out.shape[0], out.shape[1] + steps - 1) or size % 8:
        raise ValueError(f"corners {corners.shape} do not give trails of {steps} poses for {out.shape[:2]} frames, "
                         f"or rows of {size} cells are not whole bytes")
    _draw_packed_trails(np.ascontiguousarray(corners, dtype=np.float64), steps, float(resolution), size, out)


class PathTrail:
    """The cells of the window where the robot was in its last `steps` poses, its current one included.

    Fed the corner of each window (its `submap_origin`): windows are centred on the robot's cell and snapped to
    the mapper's grid, so a past window's corner gives the robot's past cell in the current window exactly, and
    ROS callers need nothing the LocalMap does not carry. A bounded ring: the cost of a frame does not grow with
    the mission's length."""

    def __init__(self, steps: int, size: int):
        if steps < 1:
            raise ValueError(f"a trail needs at least 1 pose, got {steps}")
        self.steps, self.size = steps, size
        self._corners = np.zeros((steps, 2), dtype=np.float64)
        self._count = self._next = 0

    def reset(self) -> None:
        self._count = self._next = 0

    def frame(self, origin: tuple[float, float], resolution: float, out: np.ndarray | None = None) -> np.ndarray:
        """(H, W) uint8, 255 on the trail, after adding the window whose corner is `origin` (x, y) (written into
        `out`, when given)."""
        self._corners[self._next] = origin
        self._next = (self._next + 1) % self.steps
        self._count = min(self._count + 1, self.steps)
        offsets = np.rint((self._corners[:self._count] - self._corners[self._next - 1]) / resolution).astype(np.int64)
        # The robot sits in cell (size // 2, size // 2) of every window: (row, column) = its centre + (dy, dx).
        cells = self.size // 2 + offsets[:, ::-1]
        image = np.empty((self.size, self.size), dtype=np.uint8) if out is None else out
        _draw_trail(cells, image)
        return image


class FrameStack:
    """The last `frames` observation frames, oldest first, as one (frames * channels, H, W) array.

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


def frame_channels(trail_steps: int) -> int:
    """Channels per frame: the known mask and the walls, and the path trail when there is one."""
    return 3 if trail_steps else 2


class ObservationStack:
    """One episode's stacked observation as the policy sees it, made from the mapper's submaps: the frame of each
    (observation_frame, with the path trail as a third channel when `trail_steps`), the last `frames` of them.
    The one definition of it for the environment, the policy server (one per actor) and the offline reader."""

    def __init__(self, frames: int, size: int, trail_steps: int = 0,
                 wall_threshold: float = DEFAULT_WALL_THRESHOLD, denoiser: DenoiseFn | None = None):
        self.channels = frame_channels(trail_steps)
        self.wall_threshold, self.denoiser = wall_threshold, denoiser
        self._stack = FrameStack(frames, (self.channels, size, size))
        self._frame_buffer = np.empty((self.channels, size, size), dtype=np.uint8)  # pushed: copied into the stack
        self._trail = PathTrail(trail_steps, size) if trail_steps else None

    def reset(self, esdf: np.ndarray, occupancy: np.ndarray, max_distance: float,
              origin: tuple[float, float] | None = None, resolution: float = 0.0) -> np.ndarray:
        """The first observation of an episode; `origin` (the corner of the submap's cell (0, 0)) and
        `resolution` are needed with a trail only."""
        if self._trail is not None:
            self._trail.reset()
        return self._stack.reset(self._frame(esdf, occupancy, max_distance, origin, resolution))

    def push(self, esdf: np.ndarray, occupancy: np.ndarray, max_distance: float,
             origin: tuple[float, float] | None = None, resolution: float = 0.0) -> np.ndarray:
        return self._stack.push(self._frame(esdf, occupancy, max_distance, origin, resolution))

    def observation(self) -> np.ndarray:
        return self._stack.observation()

    def _frame(self, esdf, occupancy, max_distance, origin, resolution) -> np.ndarray:
        frame = self._frame_buffer
        observation_frame(esdf, occupancy, max_distance, self.wall_threshold, self.denoiser, out=frame[:2])
        if self._trail is None:
            return frame
        if origin is None or not resolution > 0:
            raise ValueError("this observation shows the robot's path: every submap's origin and resolution are "
                             "needed")
        self._trail.frame(origin, resolution, out=frame[2])
        return frame
