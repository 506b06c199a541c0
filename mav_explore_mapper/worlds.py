"""Ground-truth 2D worlds: the thesis' sliced primitives, indoor floors of rooms, mazes of corridors, forests of
thin trunks, and ROS map_server maps.

A world is a boolean grid, True where the robot cannot be, at a resolution of its own: generated worlds at the
resolution they are asked for (the mapper's voxel size), maps at their own pixels (or at the voxel size when they
are coarser), so that a map's doors are as wide as the map draws them. Every world is closed by a one-cell frame,
so rays and moves never leave the grid. A world may have at most MAX_WORLD_CELLS cells.
"""
from __future__ import annotations

import dataclasses

import inspect
import math
from dataclasses import dataclass

import cv2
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


# ------------------------------------------------------------------------------------------------------------------
# Kinds like the worlds users explore: offices, flats, warehouses, mines and caves. Axis-aligned kinds are laid out
# in metres and snapped to whole cells (a wall or a door is a whole number of cells, rounded half up, at least one);
# curved kinds are exact at cell centres (a cell is free when its centre lies inside the shape).

def _positive(**values: float) -> None:
    for name, value in values.items():
        if not (math.isfinite(value) and value > 0):
            raise WorldSpecError(f"option '{name}' must be a positive number of metres, got {value}")


def _fraction(**values: float) -> None:
    for name, value in values.items():
        if not (math.isfinite(value) and 0.0 <= value <= 1.0):
            raise WorldSpecError(f"option '{name}' must be a fraction in [0, 1], got {value}")


def _ordered(low_name: str, low: float, high_name: str, high: float) -> None:
    _positive(**{low_name: low, high_name: high})
    if low > high:
        raise WorldSpecError(f"options '{low_name}' {low} and '{high_name}' {high} must satisfy "
                             f"{low_name} <= {high_name}")


def _cells(metres: float, resolution: float) -> int:
    """Whole cells of a length, rounded half up, at least one."""
    return max(1, int(math.floor(metres / resolution + 0.5)))


def _cuts(rng: np.random.Generator, start: float, end: float, low: float, high: float) -> list[float]:
    """Positions from start to end (both included) whose gaps lie in [low, high] where the length allows."""
    positions, at = [start], start
    while end - at > high and end - at >= 2 * low:  # else one gap, a little longer than high rather than short
        at += rng.uniform(low, min(high, end - at - low))
        positions.append(at)
    positions.append(end)
    return positions


@dataclass(frozen=True)
class Door:
    """An opening (or a closed door) through a wall of a floor plan, in cells of the world grid: rows
    [r0, r1) x columns [c0, c1); `across_rows` when the robot passes it moving along the rows (a horizontal wall)."""
    r0: int
    c0: int
    r1: int
    c1: int
    across_rows: bool
    open: bool


@dataclass(frozen=True)
class FloorPlan:
    world: World
    doors: tuple[Door, ...]
    rooms: int


def _floor_plan(rng: np.random.Generator, shape: tuple[int, int], rooms: list[tuple[int, int, int, int]],
                wall: int, door: int, extra: float, closed: float,
                corridor_bias: float) -> tuple[np.ndarray, list[Door]]:
    """Walls around `rooms` (wall lines (r0, c0, r1, c1): the walls occupy rows [r0, r0 + wall) and [r1, r1 + wall)
    and columns alike; the interior lies between) with doors: a random spanning tree of the rooms and the corridor
    (the free space outside every room) is all open doors, so the floor is one connected region; every other
    wall long enough for a door gets one with probability `extra`, closed (left as wall) with probability `closed`.
    Corridor doors come first in the tree by a factor `corridor_bias` on their random weights."""
    occupied = np.zeros(shape, dtype=bool)
    label = np.full(shape, -1, dtype=np.int32)  # -1: corridor, -2: wall, k: inside room k
    for r0, c0, r1, c1 in rooms:
        occupied[r0:r0 + wall, c0:c1 + wall] = True
        occupied[r1:r1 + wall, c0:c1 + wall] = True
        occupied[r0:r1 + wall, c0:c0 + wall] = True
        occupied[r0:r1 + wall, c1:c1 + wall] = True
    label[occupied] = -2
    for k, (r0, c0, r1, c1) in enumerate(rooms):
        label[r0 + wall:r1, c0 + wall:c1] = k
    rows, cols = shape
    # Candidate doors: for each room edge, the runs along it where the same neighbour lies beyond the wall.
    candidates: dict[tuple[int, int], tuple[int, int, int, bool]] = {}  # (room, other) -> (line, lo, hi, across)
    for k, (r0, c0, r1, c1) in enumerate(rooms):
        for line, beyond, across in ((r0, r0 - 1, True), (r1, r1 + wall, True),
                                     (c0, c0 - 1, False), (c1, c1 + wall, False)):
            if not (0 <= beyond < (rows if across else cols)):
                continue
            lo, hi = (c0 + wall, c1) if across else (r0 + wall, r1)
            labels = label[beyond, lo:hi] if across else label[lo:hi, beyond]
            start = 0
            for i in range(1, len(labels) + 1):
                if i < len(labels) and labels[i] == labels[start]:
                    continue
                other = int(labels[start])
                if other != -2 and other != k and i - start >= door + 2:
                    key = (min(k, other), max(k, other)) if other >= 0 else (k, -1)
                    if key not in candidates or i - start > candidates[key][2] - candidates[key][1]:
                        candidates[key] = (line, lo + start, lo + i, across)
                start = i
    parent = list(range(len(rooms) + 1))  # union-find; the corridor is node len(rooms)

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a
    keys = sorted(candidates)
    weights = [rng.random() * (corridor_bias if key[1] < 0 else 1.0) for key in keys]
    doors: list[Door] = []
    for index in np.argsort(weights, kind="stable"):
        a, b = keys[index]
        b = len(rooms) if b < 0 else b
        in_tree = find(a) != find(b)
        if in_tree:
            parent[find(a)] = find(b)
        elif rng.random() >= extra:
            continue
        line, lo, hi, across = candidates[keys[index]]
        size = door
        at = lo + 1 + int(rng.integers(0, hi - lo - size - 1))
        is_open = in_tree or rng.random() >= closed
        if across:
            doors.append(Door(line, at, line + wall, at + size, True, is_open))
        else:
            doors.append(Door(at, line, at + size, line + wall, False, is_open))
        if is_open:
            occupied[doors[-1].r0:doors[-1].r1, doors[-1].c0:doors[-1].c1] = False
    return occupied, doors


def _strip_rooms(rng: np.random.Generator, x0: float, y0: float, x1: float, y1: float, along_x: bool,
                 widths: tuple[float, float], depth_split: float, min_depth: float,
                 resolution: float) -> list[tuple[int, int, int, int]]:
    """A block cut across its long direction into strips of `widths`, each strip cut in depth with probability
    `depth_split` (at most into three rooms, none shallower than min_depth): wall lines in cells."""
    rooms = []
    a0, a1, b0, b1 = (x0, x1, y0, y1) if along_x else (y0, y1, x0, x1)
    cuts = _cuts(rng, a0, a1, *widths)
    for s0, s1 in zip(cuts[:-1], cuts[1:]):
        depth_cuts = [b0, b1]
        while rng.random() < depth_split and len(depth_cuts) < 4:
            gaps = np.diff(depth_cuts)
            i = int(np.argmax(gaps))
            if gaps[i] < 2 * min_depth:
                break
            depth_cuts.insert(i + 1, depth_cuts[i] + rng.uniform(min_depth, gaps[i] - min_depth))
        for d0, d1 in zip(depth_cuts[:-1], depth_cuts[1:]):
            box = (s0, d0, s1, d1) if along_x else (d0, s0, d1, s1)
            rooms.append((int(round(box[1] / resolution)), int(round(box[0] / resolution)),
                          int(round(box[3] / resolution)), int(round(box[2] / resolution))))
    return rooms


def _check_room_fits_door(min_room: float, door_width: float, wall: float, resolution: float) -> None:
    """WorldSpecError unless the smallest room's wall holds a door with a cell of wall either side."""
    if min_room < door_width + 2 * wall + 2 * resolution:
        raise WorldSpecError(f"option 'min_room' {min_room} m leaves no wall long enough for a {door_width} m door")


def office_layout(seed: int, resolution: float = 0.2, width: float = 36.0, height: float = 24.0,
                  corridors: int = 1, corridor_width: float = 2.0, door_width: float = 1.0, wall: float = 0.15,
                  min_room: float = 2.5, max_room: float = 5.0, closed: float = 0.3,
                  extra_doors: float = 0.35) -> FloorPlan:
    """The office world and its doors (see office_world)."""
    shape = grid_shape(width, height, resolution)
    _positive(corridor_width=corridor_width, door_width=door_width, wall=wall)
    _ordered("min_room", min_room, "max_room", max_room)
    _fraction(closed=closed, extra_doors=extra_doors)
    if corridors not in (1, 2):
        raise WorldSpecError(f"option 'corridors' must be 1 or 2, got {corridors}")
    _check_room_fits_door(min_room, door_width, wall, resolution)
    if 3 * min_room + corridor_width > min(width, height) if corridors == 2 else 2 * min_room + corridor_width > height:
        raise WorldSpecError(f"a {width} m x {height} m office has no room for {corridors} corridor(s) of "
                             f"{corridor_width} m between rooms of {min_room} m (options 'width', 'height')")
    rng = np.random.default_rng(seed)
    w = _cells(wall, resolution) * resolution
    edge_x, edge_y = shape[1] * resolution - w, shape[0] * resolution - w
    yc = height / 2 + rng.uniform(-0.15, 0.15) * (height - 2 * min_room - corridor_width)
    rooms: list[tuple[int, int, int, int]] = []
    widths, split = (min_room, max_room), 0.75
    below, above = (yc - corridor_width / 2 - w, yc + corridor_width / 2)
    if corridors == 1:
        rooms += _strip_rooms(rng, 0.0, 0.0, edge_x, below, True, widths, split, min_room, resolution)
        rooms += _strip_rooms(rng, 0.0, above, edge_x, edge_y, True, widths, split, min_room, resolution)
    else:
        xc = width / 2 + rng.uniform(-0.2, 0.2) * (width - 2 * min_room - corridor_width)
        left, right = xc - corridor_width / 2 - w, xc + corridor_width / 2
        for bx0, bx1 in ((0.0, left), (right, edge_x)):
            for by0, by1 in ((0.0, below), (above, edge_y)):
                rooms += _strip_rooms(rng, bx0, by0, bx1, by1, bx1 - bx0 >= by1 - by0, widths, split, min_room,
                                      resolution)
    occupied, doors = _floor_plan(rng, shape, rooms, _cells(wall, resolution), _cells(door_width, resolution),
                                  extra_doors, closed, corridor_bias=0.4)
    return FloorPlan(World(close_with_frame(occupied), resolution, (0.0, 0.0), f"office:seed={seed}"),
                     tuple(doors), len(rooms))


def office_world(seed: int, resolution: float = 0.2, width: float = 36.0, height: float = 24.0,
                 corridors: int = 1, corridor_width: float = 2.0, door_width: float = 1.0, wall: float = 0.15,
                 min_room: float = 2.5, max_room: float = 5.0, closed: float = 0.3,
                 extra_doors: float = 0.35) -> World:
    """An office floor: thin walls (`wall`, one cell at 0.2 m), offices of `min_room`..`max_room` along one
    corridor (or two crossing ones), two or three deep, so that some are reached only through another office;
    `door_width` doors at random places along their walls (not on any lattice), a random spanning tree of them
    open and further doors with probability `extra_doors`, of which a share `closed` are shut (left as wall)."""
    return office_layout(seed, resolution, width, height, corridors, corridor_width, door_width, wall, min_room,
                         max_room, closed, extra_doors).world


def flat_layout(seed: int, resolution: float = 0.2, width: float = 24.0, height: float = 16.0,
                hall_width: float = 1.4, door_width: float = 0.9, wall: float = 0.1, min_room: float = 1.6,
                max_room: float = 4.5, closed: float = 0.0, extra_doors: float = 0.15) -> FloorPlan:
    """The flat world and its doors (see flat_world)."""
    shape = grid_shape(width, height, resolution)
    _positive(hall_width=hall_width, door_width=door_width, wall=wall)
    _ordered("min_room", min_room, "max_room", max_room)
    _fraction(closed=closed, extra_doors=extra_doors)
    _check_room_fits_door(min_room, door_width, wall, resolution)
    if 2 * min_room + hall_width > height or 3 * min_room > width:
        raise WorldSpecError(f"a {width} m x {height} m flat has no room for a {hall_width} m hall between rooms "
                             f"of {min_room} m (options 'width', 'height')")
    rng = np.random.default_rng(seed)
    w = _cells(wall, resolution) * resolution
    edge_x, edge_y = shape[1] * resolution - w, shape[0] * resolution - w
    yc = height / 2 + rng.uniform(-0.2, 0.2) * (height - 2 * min_room - hall_width)
    below, above = yc - hall_width / 2 - w, yc + hall_width / 2
    # The living room and the kitchen fill the end the hall leads to; bedrooms, bath and closets line the hall.
    xl = rng.uniform(0.25, 0.35) * width
    living = [(0, 0, int(round(edge_y / resolution)), int(round(xl / resolution)))]
    if rng.random() < 0.6 and edge_y > 2 * max(min_room, 3.0):  # a kitchen beside the living room
        split = int(round(rng.uniform(0.35, 0.55) * edge_y / resolution))
        living = [(0, 0, split, living[0][3]), (split, 0, living[0][2], living[0][3])]
    rooms = living + _strip_rooms(rng, xl, 0.0, edge_x, below, True, (min_room, max_room), 0.5, min_room,
                                  resolution)
    rooms += _strip_rooms(rng, xl, above, edge_x, edge_y, True, (min_room, max_room), 0.5, min_room, resolution)
    wall_cells = _cells(wall, resolution)
    occupied, doors = _floor_plan(rng, shape, rooms, wall_cells, _cells(door_width, resolution), extra_doors,
                                  closed, corridor_bias=0.3)
    # The hall ends in the living room through an opening as wide as the hall.
    end = Door(int(round(below / resolution)) + wall_cells, living[0][3], int(round(above / resolution)),
               living[0][3] + wall_cells, False, True)
    occupied[end.r0:end.r1, end.c0:end.c1] = False
    doors = [d for d in doors if not (end.r0 <= d.r0 and d.r1 <= end.r1 and end.c0 <= d.c0 and d.c1 <= end.c1)]
    doors.append(end)
    return FloorPlan(World(close_with_frame(occupied), resolution, (0.0, 0.0), f"flat:seed={seed}"),
                     tuple(doors), len(rooms))


def flat_world(seed: int, resolution: float = 0.2, width: float = 24.0, height: float = 16.0,
               hall_width: float = 1.4, door_width: float = 0.9, wall: float = 0.1, min_room: float = 1.6,
               max_room: float = 4.5, closed: float = 0.0, extra_doors: float = 0.15) -> World:
    """A flat: a hall from the entrance (one end) to a living room (and often a kitchen) at the other, which it
    opens into at its full width; bedrooms, a bath and closets of `min_room`..`max_room` on both sides of the hall,
    some reached through another room; `door_width` doors (0.9 m: five cells at 0.2 m) at random places in thin
    walls."""
    return flat_layout(seed, resolution, width, height, hall_width, door_width, wall, min_room, max_room, closed,
                       extra_doors).world


def warehouse_world(seed: int, resolution: float = 0.2, width: float = 40.0, height: float = 30.0,
                    min_aisle: float = 1.2, max_aisle: float = 2.5, shelf: float = 1.0, cross_aisles: int = 2,
                    cross_width: float = 2.5, dock: float = 5.0, pallets: int = 8) -> World:
    """Shelving: racks `shelf` deep running along the width in rows, aisles of `min_aisle`..`max_aisle` between
    them, `cross_aisles` aisles `cross_width` wide across the racks at random places, walkways at both ends, a
    loading dock `dock` deep along one side with building columns and `pallets` pallets on it."""
    shape = grid_shape(width, height, resolution)
    _ordered("min_aisle", min_aisle, "max_aisle", max_aisle)
    _positive(shelf=shelf, cross_width=cross_width, dock=dock)
    for name, value in (("cross_aisles", cross_aisles), ("pallets", pallets)):
        if not 0 <= value <= 1000:
            raise WorldSpecError(f"option '{name}' must be a whole number in [0, 1000], got {value}")
    side = 2.0
    if dock + 2 * side + shelf + max_aisle > height or 2 * side + (cross_aisles + 1) * 2.0 > width:
        raise WorldSpecError(f"a {width} m x {height} m warehouse has no room for a {dock} m dock and racks "
                             f"(options 'width', 'height', 'dock')")
    rng = np.random.default_rng(seed)
    rows, cols = shape
    occupied = np.zeros(shape, dtype=bool)
    x0, x1 = rng.uniform(1.5, 2.5), width - rng.uniform(1.5, 2.5)
    flip = rng.random() < 0.5  # the dock along the bottom or the top
    y, top = dock, height - rng.uniform(1.5, 2.5)
    racks = []
    while y + shelf <= top:
        racks.append((y, y + shelf))
        y += shelf + rng.uniform(min_aisle, max_aisle)
    cross = sorted(rng.uniform(x0 + 2.0, x1 - 2.0 - cross_width, size=cross_aisles)) if x1 - x0 > 4 + cross_width \
        else []
    gaps = [(c, c + cross_width) for c in cross]
    for ya, yb in racks:
        r0, r1 = int(round(ya / resolution)), max(int(round(yb / resolution)), int(round(ya / resolution)) + 1)
        occupied[r0:r1, int(round(x0 / resolution)):int(round(x1 / resolution))] = True
        for ga, gb in gaps:
            occupied[r0:r1, int(round(ga / resolution)):int(round(gb / resolution))] = False
    # Building columns along the dock, and pallets (1.2 m x 1.0 m) placed at least 1.5 m from everything.
    column = _cells(0.4, resolution)
    for cx in np.arange(rng.uniform(3.0, 6.0), width - 2.0, 8.0):
        r = int(round(dock * 0.5 / resolution))
        c = int(round(cx / resolution))
        occupied[r:r + column, c:c + column] = True
    keep = int(round(1.5 / resolution))
    for _ in range(pallets * 20):
        if pallets <= 0:
            break
        pw, ph = (1.2, 1.0) if rng.random() < 0.5 else (1.0, 1.2)
        px, py = rng.uniform(1.6, width - 1.6 - pw), rng.uniform(1.6, dock - 1.6 - ph) if dock > 3.2 + ph else -1
        if py < 0:
            break
        r0, c0 = int(round(py / resolution)), int(round(px / resolution))
        r1, c1 = r0 + _cells(ph, resolution), c0 + _cells(pw, resolution)
        if occupied[max(r0 - keep, 0):r1 + keep, max(c0 - keep, 0):c1 + keep].any():
            continue
        occupied[r0:r1, c0:c1] = True
        pallets -= 1
    if flip:
        occupied = occupied[::-1].copy()
    return World(close_with_frame(occupied), resolution, (0.0, 0.0), f"warehouse:seed={seed}")


def _carve_capsules(free: np.ndarray, label: np.ndarray | None, k: int, points: np.ndarray, radius: float,
                    resolution: float) -> None:
    """Mark free (and label k) every cell whose centre lies within `radius` of the polyline `points`."""
    rows, cols = free.shape
    for (ax, ay), (bx, by) in zip(points[:-1], points[1:]):
        c0 = max(int((min(ax, bx) - radius) / resolution), 0)
        c1 = min(int((max(ax, bx) + radius) / resolution) + 2, cols)
        r0 = max(int((min(ay, by) - radius) / resolution), 0)
        r1 = min(int((max(ay, by) + radius) / resolution) + 2, rows)
        if r0 >= r1 or c0 >= c1:
            continue
        px = (np.arange(c0, c1) + 0.5)[None, :] * resolution - ax
        py = (np.arange(r0, r1) + 0.5)[:, None] * resolution - ay
        dx, dy = bx - ax, by - ay
        t = np.clip((px * dx + py * dy) / max(dx * dx + dy * dy, 1e-12), 0.0, 1.0)
        inside = (px - t * dx) ** 2 + (py - t * dy) ** 2 <= radius * radius
        free[r0:r1, c0:c1] |= inside
        if label is not None:
            label[r0:r1, c0:c1][inside & (label[r0:r1, c0:c1] < 0)] = k


@dataclass(frozen=True)
class MinePlan:
    world: World
    tunnels: tuple[tuple[np.ndarray, float], ...]  # (centreline points (N, 2) in metres, width in metres)


def mine_layout(seed: int, resolution: float = 0.2, width: float = 40.0, height: float = 30.0,
                tunnels: int = 14, min_width: float = 1.2, max_width: float = 2.4, min_length: float = 8.0,
                max_length: float = 25.0, bend: float = 4.0) -> MinePlan:
    """The mine world and its tunnels (see mine_world)."""
    shape = grid_shape(width, height, resolution)
    _ordered("min_width", min_width, "max_width", max_width)
    _ordered("min_length", min_length, "max_length", max_length)
    if not (math.isfinite(bend) and 0 <= bend <= 45):
        raise WorldSpecError(f"option 'bend' must be a number of degrees per metre in [0, 45], got {bend}")
    if not 1 <= tunnels <= 1000:
        raise WorldSpecError(f"option 'tunnels' must be a whole number in [1, 1000], got {tunnels}")
    margin = max_width / 2 + 2 * resolution
    if min(width, height) < 2 * margin + 2 * max_width:
        raise WorldSpecError(f"a {width} m x {height} m mine has no room for tunnels of {max_width} m "
                             f"(options 'width', 'height', 'max_width')")
    rng = np.random.default_rng(seed)
    free = np.zeros(shape, dtype=bool)
    label = np.full(shape, -1, dtype=np.int32)
    lo, hi = np.array([margin, margin]), np.array([width - margin, height - margin])
    step, bend_rad = 0.5, math.radians(bend) * 0.5  # metres per centreline point, largest turn per step
    plans: list[tuple[np.ndarray, float]] = []

    def cell_label(p: np.ndarray) -> int:
        r, c = int(p[1] / resolution), int(p[0] / resolution)
        return int(label[r, c]) if 0 <= r < shape[0] and 0 <= c < shape[1] else -2

    for _attempt in range(tunnels * 4):
        if len(plans) >= tunnels:
            break
        tunnel_width = rng.uniform(min_width, max_width)
        if not plans:
            point = np.array([width, height]) / 2 + rng.uniform(-0.1, 0.1, 2) * [width, height]
            heading, parent, parent_width = rng.uniform(-math.pi, math.pi), -1, 0.0
        else:
            # Of a few random places along the tunnels so far, branch off where the rock 5 m ahead is deepest,
            # so that the mine spreads over the world instead of knotting.
            depth = cv2.distanceTransform((~free).astype(np.uint8), cv2.DIST_L2, 3)
            lengths = np.array([len(p) for p, _ in plans], dtype=float)
            best = None
            for _ in range(6):
                k = int(rng.choice(len(plans), p=lengths / lengths.sum()))
                points = plans[k][0]
                i = int(rng.integers(1, len(points) - 1))
                along = math.atan2(*(points[i + 1] - points[i - 1])[::-1])
                angle = along + rng.choice([-1, 1]) * rng.uniform(math.radians(50), math.radians(130))
                probe = points[i] + 5.0 * np.array([math.cos(angle), math.sin(angle)])
                r, c = int(probe[1] / resolution), int(probe[0] / resolution)
                score = float(depth[r, c]) if 0 <= r < shape[0] and 0 <= c < shape[1] else -1.0
                if best is None or score > best[0]:
                    best = (score, k, points[i].copy(), angle)
            _, parent, point, heading = best
            parent_width = plans[parent][1]
        points = [point]
        turn = rng.uniform(-bend_rad, bend_rad)
        for _ in range(int(rng.uniform(min_length, max_length) / step)):
            turn = float(np.clip(turn + rng.normal(0, bend_rad / 3), -bend_rad, bend_rad))
            heading += turn
            ahead = points[-1] + step * np.array([math.cos(heading), math.sin(heading)])
            if not ((ahead >= lo) & (ahead <= hi)).all():  # steer back in off the rock's edge, or stop
                for _ in range(6):
                    heading += math.copysign(math.radians(20), turn if turn else 1.0)
                    ahead = points[-1] + step * np.array([math.cos(heading), math.sin(heading)])
                    if ((ahead >= lo) & (ahead <= hi)).all():
                        break
                else:
                    break
                turn = 0.0
            points.append(ahead)
            direction = np.array([math.cos(heading), math.sin(heading)])
            seen = cell_label(ahead + (tunnel_width / 2 + 0.3) * direction)
            clear_of_parent = np.linalg.norm(ahead - point) > parent_width / 2 + tunnel_width / 2 + 1.0
            if seen >= 0 and (seen != parent or clear_of_parent):  # run into a tunnel: a junction, a loop
                points.append(ahead + (tunnel_width / 2) * direction)
                break
        if len(points) < 5:
            continue
        line = np.array(points)
        _carve_capsules(free, label, len(plans), line, tunnel_width / 2, resolution)
        plans.append((line, tunnel_width))
    return MinePlan(World(close_with_frame(~free), resolution, (0.0, 0.0), f"mine:seed={seed}"), tuple(plans))


def mine_world(seed: int, resolution: float = 0.2, width: float = 40.0, height: float = 30.0,
               tunnels: int = 14, min_width: float = 1.2, max_width: float = 2.4, min_length: float = 8.0,
               max_length: float = 25.0, bend: float = 4.0) -> World:
    """A mine: `tunnels` tunnels, each `min_width`..`max_width` wide and `min_length`..`max_length` long, at any
    angle and gently curved (the heading turns by up to `bend` degrees per metre, the turn itself drifting), each
    branching off an earlier one at 35-145 degrees; a tunnel that runs into another ends there (a junction and a
    loop), the others end blind (dead ends). A cell is free when its centre lies within half the width of a
    centreline."""
    return mine_layout(seed, resolution, width, height, tunnels, min_width, max_width, min_length, max_length,
                       bend).world


def _disc(radius: int) -> np.ndarray:
    offsets = np.arange(-radius, radius + 1)
    return (offsets[:, None] ** 2 + offsets[None, :] ** 2 <= (radius + 0.5) ** 2).astype(np.uint8)


def cave_world(seed: int, resolution: float = 0.2, width: float = 40.0, height: float = 30.0,
               scale: float = 3.0, porosity: float = 0.5, squeeze: float = 1.0) -> World:
    """A cave: smooth random noise (two octaves, features about `scale` m, fading to rock at the edges)
    thresholded so that a share `porosity` is free, then opened by a disc `squeeze` wide (no passage narrower than
    that), and kept to the largest region a disc of that width can roam: chambers of every size joined by squeezes
    of at least `squeeze` metres."""
    shape = grid_shape(width, height, resolution)
    _positive(scale=scale, squeeze=squeeze)
    if not (math.isfinite(porosity) and 0.05 <= porosity <= 0.95):
        raise WorldSpecError(f"option 'porosity' must be a fraction in [0.05, 0.95], got {porosity}")
    if squeeze < 2 * resolution or min(width, height) < 2 * squeeze + 2 * resolution:
        raise WorldSpecError(f"option 'squeeze' {squeeze} m must be at least two cells ({2 * resolution} m) and "
                             f"fit the {width} m x {height} m world")
    rng = np.random.default_rng(seed)
    rows, cols = shape
    field = np.zeros(shape, dtype=np.float32)
    for feature, amplitude in ((scale, 1.0), (scale / 2.5, 0.45)):
        coarse = rng.normal(size=(int(math.ceil(height / feature)) + 3, int(math.ceil(width / feature)) + 3))
        big = cv2.resize(coarse.astype(np.float32), None, fx=feature / resolution, fy=feature / resolution,
                         interpolation=cv2.INTER_CUBIC)
        r0, c0 = int(rng.integers(0, big.shape[0] - rows + 1)), int(rng.integers(0, big.shape[1] - cols + 1))
        field += amplitude * big[r0:r0 + rows, c0:c0 + cols]
    ys, xs = (np.arange(rows) + 0.5) * resolution, (np.arange(cols) + 0.5) * resolution
    edge = np.minimum.outer(np.minimum(ys, height - ys), np.minimum(xs, width - xs))
    field -= 1.5 * np.clip(1.0 - edge / scale, 0.0, 1.0)
    free = field > np.quantile(field, 1.0 - porosity)
    disc = _disc(int(math.ceil((squeeze / resolution - 1) / 2)))
    roam = cv2.erode(free.astype(np.uint8), disc, borderValue=0)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(roam, connectivity=4)
    if count < 2:
        raise WorldSpecError(f"cave:seed={seed} has no place a {squeeze} m disc fits (raise option 'porosity')")
    # Chambers: regions the disc roams; the largest is the cave, and every other chamber of at least 4 m^2 is joined
    # to the cave so far by a straight squeeze (the disc swept from its nearest place to the cave's), nearest first.
    keep = (labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))).astype(np.uint8)
    chambers = {k for k in range(1, count) if stats[k, cv2.CC_STAT_AREA] * resolution ** 2 >= 4.0} - \
        {1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))}
    squeezes = np.zeros_like(keep)
    while chambers:
        distance, nearest = cv2.distanceTransformWithLabels(1 - keep, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
        inside = keep.astype(bool)
        target = np.zeros((int(nearest.max()) + 1, 2), dtype=np.intp)  # the cave's cell of each label
        target[nearest[inside]] = np.argwhere(inside)
        best = min(chambers, key=lambda k: float(distance[labels == k].min()))
        cells = np.argwhere(labels == best)
        r, c = cells[int(np.argmin(distance[labels == best]))]
        tr, tc = target[nearest[r, c]]
        cv2.line(squeezes, (int(c), int(r)), (int(tc), int(tr)), 1, lineType=4)
        keep |= (labels == best).astype(np.uint8) | squeezes
        chambers.discard(best)
    free = cv2.dilate(keep, disc).astype(bool) & (free | cv2.dilate(squeezes, disc).astype(bool))
    return World(close_with_frame(~free), resolution, (0.0, 0.0), f"cave:seed={seed}")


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
    builders = {"primitives": primitives_world, "rooms": rooms_world, "maze": maze_world, "forest": forest_world,
                "office": office_world, "flat": flat_world, "warehouse": warehouse_world, "mine": mine_world,
                "cave": cave_world}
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
    integer_options = {"max_objects", "corridors", "cross_aisles", "pallets", "tunnels"}
    for name in integer_options & set(options):
        if not (options[name].is_integer() and 0 <= options[name] <= 100_000):
            raise WorldSpecError(f"world spec '{spec}': option '{name}' must be a whole number in [0, 100000]")
    kwargs = {k: int(v) if k in integer_options else v for k, v in options.items()}
    world = builders[kind](seed, resolution=resolution, **kwargs)
    # named as given: the builder's name keeps only the seed, and two worlds of other options would share it
    return dataclasses.replace(world, spec=spec) if kwargs else world
