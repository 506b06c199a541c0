"""Worlds: the thesis' primitives, rooms, and every real map in ../shared/maps, read as map_server reads them."""
from __future__ import annotations

import hashlib

import cv2
import numpy as np
import pytest
from conftest import MAPS

from mav_explore_mapper import raycast
from mav_explore_mapper.commands import DOWN, LEFT, RIGHT, UP
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.map_files import FREE, OCCUPIED, UNKNOWN, load_map_yaml, resample_occupancy
from mav_explore_mapper.simulation import SimulatedMapper
from mav_explore_mapper.worlds import World, WorldSpecError, close_with_frame, make_world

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
    ("caves:seed=1", "unknown world kind"), ("rooms:seed", "key=value"), ("rooms:seed=x", "not a number"),
    ("rooms:seed=1,colour=3", "colour"), ("map:", "needs a path"), ("map:/nonexistent/map.yaml", "cannot read"),
    ("rooms:width=-5", "option 'width' must be a positive"), ("primitives:height=0", "option 'height'"),
    ("primitives:width=1e9", "more than the limit of 25,000,000"), ("rooms:seed=-1", "option 'seed'"),
    ("maze:corridor_width=0", "option 'corridor_width'"), ("maze:width=2", "no room for one corridor"),
    ("forest:trees=-1", "option 'trees'"), ("forest:min_radius=0.5,max_radius=0.2", "min_radius"),
    ("rooms:door_width=nan", "option 'door_width'"), ("primitives:max_objects=2.5", "max_objects")])
def test_bad_world_specs_are_refused_clearly(spec, message):
    with pytest.raises(WorldSpecError, match=message):
        make_world(spec)


def test_a_truncated_map_image_is_refused(tmp_path):
    path = write_map(tmp_path, np.full((50, 50), 254, dtype=np.uint8))
    data = (tmp_path / "m.pgm").read_bytes()
    (tmp_path / "m.pgm").write_bytes(data[:len(data) // 3])
    with pytest.raises(WorldSpecError, match="cannot read map image"):
        make_world(f"map:{path}")
