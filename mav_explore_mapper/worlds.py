"""Ground-truth 2D worlds: the thesis' sliced primitives, indoor floors of rooms, mazes of corridors, forests of
thin trunks, and ROS map_server maps.

A world is a boolean grid, True where the robot cannot be, at a resolution of its own: generated worlds at the
resolution they are asked for (the mapper's voxel size), maps at their own pixels (or at the voxel size when they
are coarser), so that a map's doors are as wide as the map draws them. Every world is closed by a one-cell frame,
so rays and moves never leave the grid. A world may have at most MAX_WORLD_CELLS cells.
"""
from __future__ import annotations

import inspect
import math
from dataclasses import dataclass

import numpy as np

from mav_explore_mapper.cells import FREE
from mav_explore_mapper.map_files import load_map_yaml, resample_occupancy

# 1,000 m x 1,000 m at 0.2 m: a world, its distance field and the mapper's grids need about 0.7 GB there.
MAX_WORLD_CELLS = 25_000_000


class WorldSpecError(ValueError):
    """A world spec that names no known kind, has bad options, or points at an unreadable map."""


def grid_shape(width: float, height: float, resolution: float) -> tuple[int, int]:
    """(rows, columns) of a generated world; WorldSpecError naming the option or the cell limit otherwise."""
    for name, value in (("width", width), ("height", height)):
        if not (math.isfinite(value) and value > 0):
            raise WorldSpecError(f"option '{name}' must be a positive number of metres, got {value}")
    shape = (int(round(height / resolution)), int(round(width / resolution)))
    if shape[0] < 3 or shape[1] < 3:
        raise WorldSpecError(f"a {width} m x {height} m world is under 3 x 3 cells of {resolution} m")
    if shape[0] * shape[1] > MAX_WORLD_CELLS:
        raise WorldSpecError(f"a {width} m x {height} m world at {resolution} m has {shape[0] * shape[1]:,} cells, "
                             f"more than the limit of {MAX_WORLD_CELLS:,} (options 'width' and 'height')")
    return shape


@dataclass(frozen=True)
class World:
    occupied: np.ndarray  # bool, rows = y, columns = x
    resolution: float  # metres per cell
    origin: tuple[float, float]  # world position of the corner of cell (0, 0)
    spec: str

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape

    @property
    def size_m(self) -> tuple[float, float]:
        return self.occupied.shape[1] * self.resolution, self.occupied.shape[0] * self.resolution


def close_with_frame(occupied: np.ndarray) -> np.ndarray:
    occupied = occupied.copy()
    occupied[[0, -1], :] = True
    occupied[:, [0, -1]] = True
    return occupied


def _cell_centres(shape: tuple[int, int], resolution: float) -> tuple[np.ndarray, np.ndarray]:
    ys = (np.arange(shape[0]) + 0.5) * resolution
    xs = (np.arange(shape[1]) + 0.5) * resolution
    return xs, ys


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random 3D rotation (from a random unit quaternion)."""
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def primitives_world(seed: int, resolution: float = 0.2, width: float = 100.0, height: float = 40.0,
                     box_height: float = 4.0, slice_height: float = 1.5, max_objects: int = 100) -> World:
    """Cylinders, spheres and cubes of random size, position and 3D orientation in a box, sliced at one height.

    Each kind gets between max_objects/2 and max_objects objects; a shape blocks a cell when the cell centre at
    slice_height lies inside it.
    """
    shape = grid_shape(width, height, resolution)
    rng = np.random.default_rng(seed)
    occupied = np.zeros(shape, dtype=bool)
    xs, ys = _cell_centres(shape, resolution)

    def rasterise(centre: np.ndarray, reach: float, inside) -> None:
        if abs(centre[2] - slice_height) > reach:
            return
        c0, c1 = np.searchsorted(xs, [centre[0] - reach, centre[0] + reach])
        r0, r1 = np.searchsorted(ys, [centre[1] - reach, centre[1] + reach])
        if c0 >= c1 or r0 >= r1:
            return
        gx, gy = np.meshgrid(xs[c0:c1], ys[r0:r1])
        rel = np.stack([gx - centre[0], gy - centre[1], np.full_like(gx, slice_height - centre[2])], axis=-1)
        occupied[r0:r1, c0:c1] |= inside(rel)

    def random_centre() -> np.ndarray:
        return rng.uniform([0.0, 0.0, 0.0], [width, height, box_height])

    low = max_objects // 2
    for _ in range(rng.integers(low, max_objects + 1)):  # cylinders
        centre, axis = random_centre(), _random_rotation(rng)[:, 2]
        radius, half_length = rng.uniform(0.2, 1.0), rng.uniform(0.5, 3.0)

        def inside_cylinder(rel, axis=axis, radius=radius, half_length=half_length):
            along = rel @ axis
            radial = np.linalg.norm(rel - along[..., None] * axis, axis=-1)
            return (np.abs(along) <= half_length) & (radial <= radius)
        rasterise(centre, math.hypot(radius, half_length), inside_cylinder)
    for _ in range(rng.integers(low, max_objects + 1)):  # spheres
        centre, radius = random_centre(), rng.uniform(0.3, 2.0)
        rasterise(centre, radius, lambda rel, radius=radius: np.linalg.norm(rel, axis=-1) <= radius)
    for _ in range(rng.integers(low, max_objects + 1)):  # cubes
        centre, rotation, half_side = random_centre(), _random_rotation(rng), rng.uniform(0.25, 1.5)
        rasterise(centre, half_side * math.sqrt(3.0),
                  lambda rel, rotation=rotation, half_side=half_side:
                  np.abs(rel @ rotation).max(axis=-1) <= half_side)
    return World(close_with_frame(occupied), resolution, (0.0, 0.0), f"primitives:seed={seed}")


def rooms_world(seed: int, resolution: float = 0.2, width: float = 40.0, height: float = 25.0,
                min_room: float = 3.0, door_width: float = 1.2, corridor_width: float = 2.0) -> World:
    """An indoor floor: a corridor through the middle, rooms partitioned off on both sides, doors in every wall."""
    shape = grid_shape(width, height, resolution)
    for name, value in (("min_room", min_room), ("door_width", door_width), ("corridor_width", corridor_width)):
        if not (math.isfinite(value) and value > 0):
            raise WorldSpecError(f"option '{name}' must be a positive number of metres, got {value}")
    rng = np.random.default_rng(seed)
    occupied = np.zeros(shape, dtype=bool)
    door = max(1, int(round(door_width / resolution)))
    min_cells = int(round(min_room / resolution))

    def wall_with_door(r0: int, c0: int, r1: int, c1: int, vertical: bool, doors: int = 1) -> None:
        """A one-cell wall from (r0, c0) to (r1, c1) inclusive, with `doors` openings of the door width."""
        if vertical:
            occupied[r0:r1 + 1, c0] = True
            length, start = r1 - r0 + 1, r0
        else:
            occupied[r0, c0:c1 + 1] = True
            length, start = c1 - c0 + 1, c0
        for _ in range(doors):
            if length <= door + 2:
                continue
            at = start + 1 + int(rng.integers(0, length - door - 1))
            if vertical:
                occupied[at:at + door, c0] = False
            else:
                occupied[r0, at:at + door] = False

    def split(r0: int, c0: int, r1: int, c1: int, depth: int) -> None:
        """Binary space partition of the interior [r0, r1) x [c0, c1) into rooms."""
        h, w = r1 - r0, c1 - c0
        can_rows, can_cols = h >= 2 * min_cells + 1, w >= 2 * min_cells + 1
        if depth > 6 or not (can_rows or can_cols) or (depth > 1 and rng.random() < 0.15):
            return
        if can_cols and (not can_rows or w >= h):
            at = int(rng.integers(c0 + min_cells, c1 - min_cells))
            wall_with_door(r0, at, r1 - 1, at, vertical=True)
            split(r0, c0, r1, at, depth + 1)
            split(r0, at + 1, r1, c1, depth + 1)
        else:
            at = int(rng.integers(r0 + min_cells, r1 - min_cells))
            wall_with_door(at, c0, at, c1 - 1, vertical=False)
            split(r0, c0, at, c1, depth + 1)
            split(at + 1, c0, r1, c1, depth + 1)

    rows, cols = shape
    corridor = int(round(corridor_width / resolution))
    low = rows // 2 - corridor // 2
    high = low + corridor + 1
    # A corridor along the floor; its walls have a door every couple of rooms, so both sides connect to it,
    # and every wall of the partition below has a door of its own, so the whole floor is connected.
    doors_per_wall = max(1, int(width // (2 * min_room)))
    wall_with_door(low, 0, low, cols - 1, vertical=False, doors=doors_per_wall)
    wall_with_door(high, 0, high, cols - 1, vertical=False, doors=doors_per_wall)
    split(0, 0, low, cols, 0)
    split(high + 1, 0, rows, cols, 0)
    return World(close_with_frame(occupied), resolution, (0.0, 0.0), f"rooms:seed={seed}")


def maze_world(seed: int, resolution: float = 0.2, width: float = 30.0, height: float = 20.0,
               corridor_width: float = 1.6, wall: float = 0.4) -> World:
    """A perfect maze (one path between any two places: a depth-first spanning tree of a grid of corridor
    cells), corridors `corridor_width` wide between walls `wall` thick: dead ends and long detours, the
    opposite of the primitives' open space."""
    shape = grid_shape(width, height, resolution)
    for name, value in (("corridor_width", corridor_width), ("wall", wall)):
        if not (math.isfinite(value) and value > 0):
            raise WorldSpecError(f"option '{name}' must be a positive number of metres, got {value}")
    rng = np.random.default_rng(seed)
    free, thick = max(1, int(round(corridor_width / resolution))), max(1, int(round(wall / resolution)))
    pitch = free + thick
    rows, cols = (shape[0] - thick) // pitch, (shape[1] - thick) // pitch
    if rows < 1 or cols < 1:
        raise WorldSpecError(f"a {width} m x {height} m maze has no room for one corridor of {corridor_width} m")
    occupied = np.ones(shape, dtype=bool)

    def carve(r: int, c: int, dr: int = 0, dc: int = 0) -> None:
        """Open cell (r, c), and the wall towards its neighbour (r + dr, c + dc) when one is given."""
        top, left = thick + r * pitch, thick + c * pitch
        occupied[top:top + free, left:left + free] = False
        if dr or dc:
            occupied[top + (free if dr > 0 else -thick if dr < 0 else 0):
                     top + (free + thick if dr > 0 else 0 if dr < 0 else free),
                     left + (free if dc > 0 else -thick if dc < 0 else 0):
                     left + (free + thick if dc > 0 else 0 if dc < 0 else free)] = False
    seen = np.zeros((rows, cols), dtype=bool)
    stack = [(int(rng.integers(rows)), int(rng.integers(cols)))]
    seen[stack[0]] = True
    carve(*stack[0])
    while stack:
        r, c = stack[-1]
        options = [(dr, dc) for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1))
                   if 0 <= r + dr < rows and 0 <= c + dc < cols and not seen[r + dr, c + dc]]
        if not options:
            stack.pop()
            continue
        dr, dc = options[int(rng.integers(len(options)))]
        carve(r, c, dr, dc)
        seen[r + dr, c + dc] = True
        carve(r + dr, c + dc)
        stack.append((r + dr, c + dc))
    return World(close_with_frame(occupied), resolution, (0.0, 0.0), f"maze:seed={seed}")


def forest_world(seed: int, resolution: float = 0.2, width: float = 40.0, height: float = 30.0,
                 trees: float = 15.0, min_radius: float = 0.15, max_radius: float = 0.4) -> World:
    """Trunks: discs of random radius, `trees` per 100 m^2, placed uniformly (they may touch): clutter that
    hides what lies behind it, seen as many one- or two-voxel obstacles."""
    shape = grid_shape(width, height, resolution)
    if not (math.isfinite(trees) and trees >= 0):
        raise WorldSpecError(f"option 'trees' must be a number of trunks per 100 m^2 >= 0, got {trees}")
    if not (0 < min_radius <= max_radius and math.isfinite(max_radius)):
        raise WorldSpecError(f"options 'min_radius' {min_radius} and 'max_radius' {max_radius} must satisfy "
                             "0 < min_radius <= max_radius")
    rng = np.random.default_rng(seed)
    xs, ys = _cell_centres(shape, resolution)
    occupied = np.zeros(shape, dtype=bool)
    for _ in range(int(round(trees * width * height / 100.0))):
        x, y = rng.uniform(0, width), rng.uniform(0, height)
        radius = rng.uniform(min_radius, max_radius)
        reach = int(math.ceil(radius / resolution)) + 1
        r, c = int(y / resolution), int(x / resolution)
        rows, cols = slice(max(r - reach, 0), r + reach + 1), slice(max(c - reach, 0), c + reach + 1)
        occupied[rows, cols] |= np.hypot(xs[None, cols] - x, ys[rows, None] - y) <= radius
    return World(close_with_frame(occupied), resolution, (0.0, 0.0), f"forest:seed={seed}")


def map_world(path: str, resolution: float = 0.2) -> World:
    """A ROS map_server map at its own pixels (resampled to `resolution` only when it is coarser); unknown pixels
    (the inside of walls and shelves in SLAM maps) block like walls."""
    loaded = load_map_yaml(path)
    if loaded.cells.size > MAX_WORLD_CELLS:
        raise WorldSpecError(f"map '{path}' has {loaded.cells.size:,} pixels, more than the limit of "
                             f"{MAX_WORLD_CELLS:,}")
    if loaded.resolution <= resolution:
        occupied, cell_size = loaded.cells != FREE, loaded.resolution
    else:
        occupied, cell_size = resample_occupancy(loaded, resolution), resolution
    return World(close_with_frame(occupied), cell_size, loaded.origin, f"map:{path}")


def _parse_options(kind: str, text: str) -> dict[str, float]:
    options: dict[str, float] = {}
    for item in filter(None, text.split(",")):
        key, sep, value = item.partition("=")
        if not sep:
            raise WorldSpecError(f"world spec '{kind}:{text}': option '{item}' is not key=value")
        try:
            options[key.strip()] = float(value)
        except ValueError as exc:
            raise WorldSpecError(f"world spec '{kind}:{text}': option '{key}' is not a number") from exc
    return options


def make_world(spec: str, resolution: float = 0.2) -> World:
    """Build the world named by a spec: 'primitives:seed=7', 'rooms:seed=3,width=30', 'map:PATH.yaml'."""
    kind, _, rest = spec.partition(":")
    if kind == "map":
        if not rest:
            raise WorldSpecError("world spec 'map:' needs a path to a map_server YAML file")
        try:
            return map_world(rest, resolution)
        except WorldSpecError:
            raise
        except ValueError as exc:
            raise WorldSpecError(str(exc)) from exc
    builders = {"primitives": primitives_world, "rooms": rooms_world, "maze": maze_world, "forest": forest_world}
    if kind not in builders:
        raise WorldSpecError(f"unknown world kind '{kind}' in spec '{spec}' (known: {', '.join(builders)}, map)")
    options = _parse_options(kind, rest)
    known = [name for name in inspect.signature(builders[kind]).parameters if name != "resolution"]
    unknown = [name for name in options if name not in known]
    if unknown:
        raise WorldSpecError(f"world spec '{spec}': {kind} worlds have no option {', '.join(map(repr, unknown))} "
                             f"(options: {', '.join(known)})")
    seed = options.pop("seed", 0)
    if not (float(seed).is_integer() and 0 <= seed < 2**63):
        raise WorldSpecError(f"world spec '{spec}': option 'seed' must be a whole number >= 0, got {seed}")
    seed = int(seed)
    integer_options = {"max_objects"}
    for name in integer_options & set(options):
        if not (options[name].is_integer() and 0 <= options[name] <= 100_000):
            raise WorldSpecError(f"world spec '{spec}': option '{name}' must be a whole number in [0, 100000]")
    kwargs = {k: int(v) if k in integer_options else v for k, v in options.items()}
    return builders[kind](seed, resolution=resolution, **kwargs)
