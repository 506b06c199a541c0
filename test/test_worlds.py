"""Worlds: the thesis' primitives, rooms, mazes, forests, the kinds users explore (offices, flats, warehouses,
mines, caves), and every real map in ../shared/maps, read as map_server reads them.

`python test/test_worlds.py` writes one seeded picture per world kind to docs/img/worlds/ (for
docs/reference/worlds.md)."""
from __future__ import annotations

import hashlib
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import MAPS

from mav_explore_mapper import raycast
from mav_explore_mapper.commands import DOWN, LEFT, RIGHT, UP
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.map_files import FREE, OCCUPIED, UNKNOWN, load_map_yaml, resample_occupancy
from mav_explore_mapper.simulation import SimulatedMapper
from mav_explore_mapper.ground_truth import GroundTruth
from mav_explore_mapper.worlds import (World, WorldSpecError, close_with_frame, flat_layout, make_world, mine_layout,
                                       office_layout)

MAP_FILES = sorted(MAPS.glob("*/*.yaml"))


def test_the_shared_maps_are_all_there_and_intact():
    assert len(MAP_FILES) == 11
    for line in (MAPS / "SHA256SUMS").read_text().splitlines():
        digest, name = line.split()
        assert hashlib.sha256((MAPS / name.lstrip("*")).read_bytes()).hexdigest() == digest, name


def test_primitives_follow_the_thesis_box_and_are_seeded():
    a, b, c = make_world("primitives:seed=7"), make_world("primitives:seed=7"), make_world("primitives:seed=8")
    assert a.shape == (200, 500) and a.size_m == (100.0, 40.0)
    assert (a.occupied == b.occupied).all() and (a.occupied != c.occupied).any()
    interior = a.occupied[1:-1, 1:-1]
    assert 0.02 < interior.mean() < 0.3
    assert a.occupied[0].all() and a.occupied[-1].all() and a.occupied[:, 0].all() and a.occupied[:, -1].all()
    low = make_world("primitives:seed=7,slice_height=0.2")
    assert (low.occupied != a.occupied).any(), "the slice height must matter"
    small = make_world("primitives:seed=7,width=20,height=10,max_objects=4")
    assert small.shape == (50, 100)


def free_regions(world: World) -> int:
    """How many 4-connected regions the world's free cells make."""
    return cv2.connectedComponents((~world.occupied).astype(np.uint8), connectivity=4)[0] - 1


def test_rooms_are_connected_floors_with_walls_and_doors():
    for seed in range(5):
        world = make_world(f"rooms:seed={seed}")
        assert free_regions(world) == 1, f"rooms:seed={seed} has {free_regions(world)} separate free regions"
        # Closing the doors (one cell wider walls) must split the floor into many rooms.
        closed = cv2.dilate(world.occupied.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=3)
        rooms, _ = cv2.connectedComponents(1 - closed, connectivity=4)
        assert rooms - 1 >= 6


def test_mazes_are_one_connected_tree_of_corridors_and_forests_are_trunks_at_their_density():
    for seed in range(3):
        maze = make_world(f"maze:seed={seed}")
        assert free_regions(maze) == 1, f"maze:seed={seed} has {free_regions(maze)} separate free regions"
        # A perfect maze: corridors of 1.6 m (8 cells) whose open space is a tree, so the robot's navigable
        # region (eroded by the corridor's half width less a cell) has no cycle: Euler number 1.
        core = passable_for(~maze.occupied, maze.resolution, 1.2).astype(np.uint8)
        regions, _ = cv2.connectedComponents(core, connectivity=8)
        _, hierarchy = cv2.findContours(core, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
        holes = int((hierarchy[0][:, 3] >= 0).sum()) if hierarchy is not None else 0
        assert regions == 2 and holes == 0, f"maze:seed={seed}: {regions - 1} regions, {holes} loops"
        assert make_world(f"maze:seed={seed}").occupied.tobytes() == maze.occupied.tobytes()
    forest = make_world("forest:seed=1,trees=15")
    trunks, _ = cv2.connectedComponents(forest.occupied[1:-1, 1:-1].astype(np.uint8), connectivity=8)
    assert 0.6 * 180 <= trunks - 1 <= 180  # 15 per 100 m^2 on 40 m x 30 m; touching trunks merge
    assert 0.01 < forest.occupied[1:-1, 1:-1].mean() < 0.08


def passable_for(free: np.ndarray, resolution: float, width_m: float) -> np.ndarray:
    """Free pixels whose disc of radius width_m / 2 is all free (an erosion: independent of the mapper's
    distance field): the centres of a robot that passes anything at least width_m wide."""
    radius = int(np.ceil(width_m / 2 / resolution))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.erode(free.astype(np.uint8), disc, borderValue=0).astype(bool)


@pytest.mark.parametrize("path", MAP_FILES, ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_every_shared_map_is_the_world_at_its_own_pixels_and_its_passages_can_be_passed(path):
    loaded = load_map_yaml(str(path))
    world = make_world(f"map:{path}")
    assert world.origin == loaded.origin and world.resolution == loaded.resolution
    inner = world.occupied[1:-1, 1:-1]
    assert (inner == (loaded.cells != FREE)[1:-1, 1:-1]).all(), "the world is not the map's pixels"
    mapper = SimulatedMapper()
    out = mapper.reset(0, world)
    assert out.new_voxels > 0 and mapper.truth.observable_count > 100
    # Every passage at least 2 x (radius + margin) + 0.1 m wide in the map's pixels is navigable: the largest
    # region of such places lies inside the robot's navigable region.
    config = mapper.config
    wide = passable_for(~world.occupied, world.resolution, 2 * (config.robot_radius + config.collision_margin) + 0.1)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(wide.astype(np.uint8), connectivity=4)
    largest = labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    navigable = np.zeros(world.shape, dtype=bool)
    navigable[tuple(mapper.truth.spawn_cells.T)] = True
    assert navigable[largest].all(), f"{(~navigable[largest]).sum()} places of wide passages are not navigable"


def test_a_door_as_wide_as_the_robot_needs_can_be_flown_through_off_the_voxel_grid(tmp_path):
    """0.05 m pixels, a 0.8 m door (2 x 0.35 m + 0.1 m) whose edges fall inside voxels: the robot flies through."""
    image = np.full((160, 200), 254, dtype=np.uint8)  # 10 m x 8 m
    image[:, 101:103] = 0  # a 10 cm wall at x = 5.05..5.15 m (origin x = 1.0)
    image[160 - 1 - np.arange(67, 83), 101:103] = 254  # the door: rows 67..82 -> y = 3.35..4.15 m above -2.0
    world = make_world(f"map:{write_map(tmp_path, image)}")
    mapper = SimulatedMapper(MapperConfig(dropout_prob=0.0, spurious_prob=0.0))
    door_centre_y = -2.0 + 0.05 * 75.0  # the door's centre line: pixel edge between rows 74 and 75
    mapper.reset(0, world, spawn=(1.0 + 3.0, door_centre_y))
    outputs = [mapper.step(RIGHT) for _ in range(8)]
    assert not any(o.collision for o in outputs), [o.collision for o in outputs]
    assert outputs[-1].pose[0] == pytest.approx(1.0 + 3.0 + 4.0)


def test_coverage_counts_what_the_robot_can_observe_not_a_room_behind_a_too_narrow_gap():
    """A front room and a back room joined only by a 0.4 m wide L-shaped passage (too narrow for the robot, and no
    line of sight through it): the back room is free and connected, but not observable."""
    occupied = np.zeros((60, 100), dtype=bool)  # 20 m x 12 m at 0.2 m
    occupied[:, 50:53] = True  # a wall at x = 10.0..10.6 m
    occupied[20:22, 45:58] = False  # the passage: 0.4 m high, along x from 9.0 to 11.6 m ...
    occupied[20:22, 45:50] = True
    occupied[20:40, 48:50] = False  # ... down a 0.4 m wide vertical leg in front of the wall
    occupied[20:40, 47] = True
    occupied[40, 48:50] = True
    occupied[20:22, 50:58] = False
    world = World(close_with_frame(occupied), 0.2, (0.0, 0.0), "two rooms")
    mapper = SimulatedMapper(MapperConfig(dropout_prob=0.0, spurious_prob=0.0))
    mapper.set_world(world)
    region = mapper.truth.region
    back = np.zeros(world.shape, dtype=bool)
    back[1:-1, 58:-1] = True
    assert (region[back] & raycast.CONNECTED).all(), "the back room is connected free space"
    assert not (region[back] & raycast.OBSERVABLE).any(), "the back room counts as observable"
    assert mapper.truth.observable_count < mapper.truth.connected_count - back.sum() + 1
    mapper.reset(0, spawn=(5.1, 6.1))
    for action in [UP] * 8 + [DOWN] * 20 + [UP] * 12 + [LEFT] * 8 + [RIGHT] * 14:
        out = mapper.step(action)
    assert out.coverage > 0.9 and out.coverage_connected < 0.6, (out.coverage, out.coverage_connected)


def write_map(tmp_path, image: np.ndarray, **meta) -> str:
    cv2.imwrite(str(tmp_path / "m.pgm"), image)
    fields = {"image": "m.pgm", "resolution": 0.05, "origin": [1.0, -2.0, 0.0], "negate": 0,
              "occupied_thresh": 0.65, "free_thresh": 0.196, **meta}
    (tmp_path / "m.yaml").write_text("\n".join(f"{k}: {v}" for k, v in fields.items()))
    return str(tmp_path / "m.yaml")


def test_trinary_negate_and_raw_modes_classify_like_map_server(tmp_path):
    image = np.array([[0, 205, 254, 40, 100]], dtype=np.uint8)
    assert load_map_yaml(write_map(tmp_path, image)).cells.tolist() == [[OCCUPIED, UNKNOWN, FREE, OCCUPIED, UNKNOWN]]
    negated = load_map_yaml(write_map(tmp_path, image, negate=1)).cells.tolist()
    assert negated == [[FREE, OCCUPIED, OCCUPIED, FREE, UNKNOWN]]
    raw = np.array([[0, 100, 50, 255]], dtype=np.uint8)
    assert load_map_yaml(write_map(tmp_path, raw, mode="raw")).cells.tolist() == [[FREE, OCCUPIED, UNKNOWN, UNKNOWN]]
    tall = np.array([[0], [254]], dtype=np.uint8)  # the image's top row is the grid's last
    assert load_map_yaml(write_map(tmp_path, tall)).cells[:, 0].tolist() == [FREE, OCCUPIED]


def test_a_map_coarser_than_the_voxels_is_resampled_pixel_for_voxels(tmp_path):
    image = np.full((10, 20), 254, dtype=np.uint8)  # 8 m x 4 m at 0.4 m
    image[:, 7] = 0
    world = make_world(f"map:{write_map(tmp_path, image, resolution=0.4)}")
    assert world.resolution == 0.2 and world.shape == (20, 40)
    inner = world.occupied[1:-1, 1:-1]
    assert inner[:, 13:15].all() and not inner[:, 15:].any() and not inner[:, :13].any()
    np.testing.assert_array_equal(world.occupied, close_with_frame(resample_occupancy(
        load_map_yaml(str(tmp_path / "m.yaml")), 0.2)))


@pytest.mark.parametrize("spec, message", [
    ("volcano:seed=1", "unknown world kind"), ("rooms:seed", "key=value"), ("rooms:seed=x", "not a number"),
    ("rooms:seed=1,colour=3", "colour"), ("map:", "needs a path"), ("map:/nonexistent/map.yaml", "cannot read"),
    ("rooms:width=-5", "option 'width' must be a positive"), ("primitives:height=0", "option 'height'"),
    ("primitives:width=1e9", "more than the limit of 25,000,000"), ("rooms:seed=-1", "option 'seed'"),
    ("maze:corridor_width=0", "option 'corridor_width'"), ("maze:width=2", "no room for one corridor"),
    ("forest:trees=-1", "option 'trees'"), ("forest:min_radius=0.5,max_radius=0.2", "min_radius"),
    ("rooms:door_width=nan", "option 'door_width'"), ("primitives:max_objects=2.5", "max_objects"),
    ("office:corridors=3", "option 'corridors'"), ("office:door_width=0", "option 'door_width'"),
    ("office:closed=1.5", "option 'closed'"), ("office:min_room=5,max_room=3", "min_room"),
    ("office:min_room=1", "option 'min_room'"), ("office:height=6", "options 'width', 'height'"),
    ("office:corridors=1.5", "corridors"), ("office:wall=-0.1", "option 'wall'"),
    ("flat:hall_width=-1", "option 'hall_width'"), ("flat:extra_doors=2", "option 'extra_doors'"),
    ("flat:width=3", "options 'width', 'height'"), ("flat:tunnels=3", "tunnels"),
    ("warehouse:min_aisle=3,max_aisle=2", "min_aisle"), ("warehouse:pallets=2.5", "pallets"),
    ("warehouse:shelf=0", "option 'shelf'"), ("warehouse:dock=40", "dock"),
    ("mine:min_width=0", "option 'min_width'"), ("mine:tunnels=0", "option 'tunnels'"),
    ("mine:bend=90", "option 'bend'"), ("mine:min_length=30", "min_length"), ("mine:width=3", "max_width"),
    ("cave:porosity=0.99", "option 'porosity'"), ("cave:squeeze=0.1", "option 'squeeze'"),
    ("cave:scale=inf", "option 'scale'"), ("cave:colour=1", "colour")])
def test_bad_world_specs_are_refused_clearly(spec, message):
    with pytest.raises(WorldSpecError, match=message):
        make_world(spec)


def test_a_truncated_map_image_is_refused(tmp_path):
    path = write_map(tmp_path, np.full((50, 50), 254, dtype=np.uint8))
    data = (tmp_path / "m.pgm").read_bytes()
    (tmp_path / "m.pgm").write_bytes(data[:len(data) // 3])
    with pytest.raises(WorldSpecError, match="cannot read map image"):
        make_world(f"map:{path}")


# ------------------------------------------------------------------------------ kinds like the worlds users explore
NEW_KINDS = ("office", "flat", "warehouse", "mine", "cave")
ALL_KINDS = ("primitives", "rooms", "maze", "forest") + NEW_KINDS
PICTURES = Path(__file__).resolve().parents[1] / "docs" / "img" / "worlds"
NEEDED = MapperConfig().robot_radius + MapperConfig().collision_margin  # 0.35 m


@pytest.mark.parametrize("kind", NEW_KINDS)
def test_new_kinds_are_seeded_closed_and_of_the_existing_kinds_size(kind):
    a, b, c = make_world(f"{kind}:seed=4"), make_world(f"{kind}:seed=4"), make_world(f"{kind}:seed=5")
    assert a.occupied.tobytes() == b.occupied.tobytes() and (a.occupied != c.occupied).any()
    assert a.spec == f"{kind}:seed=4" and a.resolution == 0.2 and a.origin == (0.0, 0.0)
    assert a.occupied[0].all() and a.occupied[-1].all() and a.occupied[:, 0].all() and a.occupied[:, -1].all()
    assert 20.0 <= a.size_m[0] <= 40.0 and 15.0 <= a.size_m[1] <= 30.0
    assert 0.1 < (~a.occupied).mean() < 0.95
    small = make_world(f"{kind}:seed=4,width=30,height=20")
    assert small.size_m == (30.0, 20.0)
    fine = make_world(f"{kind}:seed=4", resolution=0.1)
    assert fine.shape == (2 * a.shape[0], 2 * a.shape[1])


@pytest.mark.parametrize("kind", NEW_KINDS)
def test_all_free_space_of_a_new_kind_is_reachable_from_any_spawn_at_the_robots_clearance(kind):
    """One free region; the robot's navigable region (radius + margin) is one piece holding every place it fits,
    and what it can observe from there is every free cell (so coverage can reach 1 from every spawn)."""
    for seed in range(5):
        world = make_world(f"{kind}:seed={seed}")
        assert free_regions(world) == 1, f"{world.spec}: {free_regions(world)} free regions"
        truth = GroundTruth(world, MapperConfig())
        fits = (truth.clearance >= NEEDED).astype(np.uint8)
        count, _, stats, _ = cv2.connectedComponentsWithStats(fits, connectivity=4)
        assert len(truth.spawn_cells) >= 0.995 * fits.sum(), \
            f"{world.spec}: the spawn region holds {len(truth.spawn_cells)} of {fits.sum()} places the robot fits"
        assert truth.observable_count >= 0.995 * truth.connected_count, \
            f"{world.spec}: {truth.observable_count} of {truth.connected_count} free voxels observable"


@pytest.mark.parametrize("spec", [
    "office:seed=3,corridors=2", "office:seed=4,min_room=3,max_room=3,width=20,height=15", "office:seed=5,closed=1",
    "office:seed=6,extra_doors=1,door_width=1.2,wall=0.1", "flat:seed=3,width=60,height=45",
    "flat:seed=4,min_room=2,max_room=2.2,hall_width=1.2", "warehouse:seed=3,min_aisle=1.2,max_aisle=1.2",
    "warehouse:seed=4,cross_aisles=0,dock=3,width=25,height=40", "mine:seed=3,tunnels=40,bend=20",
    "mine:seed=4,min_width=1.2,max_width=1.2,width=20,height=15", "cave:seed=3,porosity=0.35,scale=1.5",
    "cave:seed=4,squeeze=1.4,scale=6,width=60,height=45"])
def test_option_variants_stay_one_navigable_region(spec):
    world = make_world(spec)
    truth = GroundTruth(world, MapperConfig())
    assert free_regions(world) == 1
    assert len(truth.spawn_cells) >= 0.995 * (truth.clearance >= NEEDED).sum()
    assert truth.observable_count >= 0.99 * truth.connected_count


def door_is_off_lattice(door, res: float, spawn: tuple[float, float], step: float = 0.5) -> bool:
    """True when no row (or column) of the moves' lattice from the spawn passes the door with the robot's clearance
    on both sides: the door's span shrunk by the clearance holds no lattice position."""
    lo, hi, start = ((door.c0 * res, door.c1 * res, spawn[0]) if door.across_rows else
                     (door.r0 * res, door.r1 * res, spawn[1]))
    lo, hi = lo + NEEDED, hi - NEEDED
    return math.floor((hi - start) / step) < math.ceil((lo - start) / step)


def door_gap(world: World, door) -> tuple[bool, bool]:
    """(the door's cells are free, the wall is closed on both ends of it): the gap is exactly the door."""
    o = world.occupied
    if door.across_rows:
        return (not o[door.r0:door.r1, door.c0:door.c1].any(),
                bool(o[door.r0:door.r1, door.c0 - 1].all() and o[door.r0:door.r1, door.c1].all()))
    return (not o[door.r0:door.r1, door.c0:door.c1].any(),
            bool(o[door.r0 - 1, door.c0:door.c1].all() and o[door.r1, door.c0:door.c1].all()))


def test_office_doors_are_one_metre_gaps_in_thin_walls_at_random_places_some_off_the_lattice_some_closed():
    off_lattice = on_lattice = closed = 0
    for seed in range(5):
        plan = office_layout(seed)
        world, res = plan.world, plan.world.resolution
        assert plan.rooms >= 12 and len(plan.doors) >= plan.rooms
        mapper = SimulatedMapper()
        spawn = mapper.reset(seed, world).pose[:2]
        for door in plan.doors:
            span = (door.c1 - door.c0) if door.across_rows else (door.r1 - door.r0)
            thickness = (door.r1 - door.r0) if door.across_rows else (door.c1 - door.c0)
            assert span * res == pytest.approx(1.0) and thickness == 1  # a 1.0 m door in a 0.15 m wall
            is_free, bounded = door_gap(world, door)
            assert bounded and is_free == door.open
            if door.open:
                off = door_is_off_lattice(door, res, spawn)
                off_lattice, on_lattice = off_lattice + off, on_lattice + (not off)
            else:
                closed += 1
        # Door places are not on any 0.5 m lattice: their edges take many offsets modulo 0.5 m.
        offsets = {round((d.c0 if d.across_rows else d.r0) * res % 0.5, 3) for d in plan.doors}
        assert len(offsets) >= 3, offsets
    assert off_lattice >= 10 and on_lattice >= 10 and closed >= 5, (off_lattice, on_lattice, closed)
    # Two crossing corridors; at 5 cm the walls are 15 cm (three cells) and the doors exactly 1.0 m.
    two = office_layout(1, corridors=2)
    assert free_regions(two.world) == 1 and two.rooms >= 12
    fine = office_layout(2, resolution=0.05)
    assert free_regions(fine.world) == 1
    for door in fine.doors:
        assert {door.r1 - door.r0, door.c1 - door.c0} == {3, 20}


def test_flat_rooms_open_off_a_hall_through_point_nine_metre_doors():
    for seed in range(5):
        plan = flat_layout(seed)
        world = plan.world
        assert plan.rooms >= 6
        spans = sorted((d.c1 - d.c0) if d.across_rows else (d.r1 - d.r0) for d in plan.doors if d.open)
        assert spans.count(5) >= len(spans) - 1, spans  # 0.9 m: 4.5 cells, rounded up; one wide opening
        assert all(door_gap(world, d)[1] for d in plan.doors)
        # Close every door: the flat falls apart into its rooms and the hall.
        shut = world.occupied.copy()
        for d in plan.doors:
            shut[d.r0:d.r1, d.c0:d.c1] = True
        pieces = cv2.connectedComponents((~shut).astype(np.uint8), connectivity=4)[0] - 1
        assert pieces == plan.rooms + 1
    fine = flat_layout(0, resolution=0.1)  # at 0.1 m a 0.9 m door is exactly nine cells
    spans = sorted((d.c1 - d.c0) if d.across_rows else (d.r1 - d.r0) for d in fine.doors)
    assert spans.count(9) >= len(spans) - 1, spans


def test_warehouse_aisles_between_long_shelves_are_within_their_range():
    for seed in range(5):
        world = make_world(f"warehouse:seed={seed}")
        res = world.resolution
        # Along a column through the racks (the one crossing the most shelves), between its first and last shelf:
        # shelves 1.0 m deep alternate with aisles of 1.2-2.5 m.
        def runs(column: int) -> tuple[np.ndarray, np.ndarray]:
            line = np.concatenate([[1], world.occupied[:, column].astype(np.int8), [1]])
            edges = np.flatnonzero(np.diff(line))  # blocked->free at even places, free->blocked at odd ones
            free_runs = np.stack([edges[0::2], edges[1::2]], axis=1)
            return free_runs[:, 0], free_runs[:, 1]  # starts and ends of the free runs
        def shelves(column: int) -> int:
            starts, ends = runs(column)
            return int(np.isclose((starts[1:] - ends[:-1]) * res, 1.0).sum())
        column = max(range(1, world.shape[1] - 1), key=shelves)
        starts, ends = runs(column)
        blocked = (starts[1:] - ends[:-1]) * res
        is_shelf = np.flatnonzero(np.isclose(blocked, 1.0))
        inside = slice(is_shelf[0], is_shelf[-1] + 1)
        assert len(is_shelf) >= 6 and np.allclose(blocked[inside], 1.0), blocked
        aisles = ((ends - starts) * res)[is_shelf[0] + 1:is_shelf[-1] + 1]
        assert aisles.min() >= 1.2 - 1e-9 and aisles.max() <= 2.5 + res, aisles
        # Shelves are long thin rectangles: each at least 10 times as long as deep.
        count, _, stats, _ = cv2.connectedComponentsWithStats(world.occupied[1:-1, 1:-1].astype(np.uint8), 4)
        long_ones = stats[1:][stats[1:, cv2.CC_STAT_WIDTH] >= 10 * stats[1:, cv2.CC_STAT_HEIGHT]]
        assert len(long_ones) >= 6


def test_mine_tunnels_are_at_least_their_width_along_every_centreline_and_at_every_angle():
    headings = []
    for seed in range(5):
        plan = mine_layout(seed)
        world, res = plan.world, plan.world.resolution
        assert len(plan.tunnels) >= 10
        distance = cv2.distanceTransform((~world.occupied).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        for points, width in plan.tunnels:
            assert 1.2 <= width <= 2.4
            # Dense samples of the centreline: the nearest blocked cell centre is farther than half the width
            # (less the sample's distance to its cell centre, at most res / sqrt(2)).
            t = np.linspace(0, 1, 5)[:, None]
            samples = (points[:-1, None] * (1 - t.T[..., None]) + points[1:, None] * t.T[..., None]).reshape(-1, 2)
            rows, cols = (samples[:, 1] / res).astype(int), (samples[:, 0] / res).astype(int)
            narrowest = 2 * distance[rows, cols].min() * res
            assert narrowest >= width - 2 * res / math.sqrt(2) - 1e-6, (world.spec, width, narrowest)
            assert narrowest >= 1.2 - 2 * res / math.sqrt(2) - 1e-6
            steps = np.diff(points, axis=0)
            headings.extend(np.degrees(np.arctan2(steps[:, 1], steps[:, 0])) % 90.0)
    headings = np.array(headings)
    assert (np.minimum(headings, 90 - headings) > 10).mean() > 0.5, "most tunnel steps lie > 10 deg off the axes"
    assert np.histogram(headings, bins=9, range=(0, 90))[0].min() > 0.03 * len(headings), "every angle occurs"


def test_cave_squeezes_are_at_least_a_metre_and_its_chambers_of_every_size():
    offsets = np.arange(-2, 3)
    disc = (np.hypot(*np.meshgrid(offsets, offsets)) <= 2.5).astype(np.uint8)  # cell centres of a 1.0 m disc
    for seed in range(5):
        world = make_world(f"cave:seed={seed}")
        free = (~world.occupied).astype(np.uint8)
        roam = cv2.erode(free, disc, borderValue=0)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(roam, connectivity=8)
        largest = (labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))).astype(np.uint8)
        reached = cv2.dilate(largest, disc).astype(bool)
        assert reached[free.astype(bool)].mean() > 0.995, f"{world.spec}: free space behind a squeeze under 1 m"
        widest = 2 * cv2.distanceTransform(free, cv2.DIST_L2, 5).max() * world.resolution
        assert widest >= 3.0, f"{world.spec}: no chamber ({widest:.1f} m)"
        assert 0.3 < free.mean() < 0.7


def test_every_world_kind_has_its_picture_in_the_docs():
    for kind in ALL_KINDS:
        picture = PICTURES / f"{kind}.png"
        assert picture.is_file() and picture.stat().st_size < 60_000, picture


def write_world_pictures(directory: Path = PICTURES, seed: int = 1) -> None:
    """One picture per kind at its defaults (free white, blocked black, closed doors red, metres on the axes)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    directory.mkdir(parents=True, exist_ok=True)
    for kind in ALL_KINDS:
        if kind in ("office", "flat"):
            plan = (office_layout if kind == "office" else flat_layout)(seed)
            world, doors = plan.world, [d for d in plan.doors if not d.open]
        else:
            world, doors = make_world(f"{kind}:seed={seed}"), []
        image = np.where(world.occupied, 0.0, 1.0)[..., None].repeat(3, axis=2)
        for d in doors:
            image[d.r0:d.r1, d.c0:d.c1] = (0.85, 0.1, 0.1)
        width, height = world.size_m
        scale = 7.0 / max(width, 1.6 * height)
        fig, ax = plt.subplots(figsize=(width * scale + 0.6, height * scale + 0.6), dpi=90)
        ax.imshow(image, origin="lower", extent=(0, width, 0, height), interpolation="nearest")
        ax.set_title(world.spec + (" (closed doors red)" if doors else ""), fontsize=9)
        ax.set_xlabel("x [m]", fontsize=8)
        ax.set_ylabel("y [m]", fontsize=8)
        ax.tick_params(labelsize=7)
        fig.tight_layout()
        fig.savefig(directory / f"{kind}.png")
        plt.close(fig)


if __name__ == "__main__":
    write_world_pictures()


def test_a_world_made_with_options_is_named_with_them():
    """Evaluations key their episodes by the world's name: two rooms worlds of seed 0 and other sizes must not
    share one (the name kept only the seed)."""
    assert make_world("rooms:seed=0,width=12,height=8").spec == "rooms:seed=0,width=12,height=8"
    assert make_world("rooms:seed=0").spec == "rooms:seed=0"
