"""Worlds: the thesis' primitives, rooms, and every real map in ../shared/maps, read as map_server reads them."""
from __future__ import annotations

import hashlib

import cv2
import numpy as np
import pytest
from conftest import MAPS

from mav_explore_mapper.simulation import SimulatedMapper
from mav_explore_mapper.map_files import FREE, OCCUPIED, UNKNOWN, load_map_yaml
from mav_explore_mapper.worlds import WorldSpecError, make_world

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


def test_rooms_are_connected_floors_with_walls_and_doors():
    for seed in range(5):
        world = make_world(f"rooms:seed={seed}")
        free = (~world.occupied).astype(np.uint8)
        count, _ = cv2.connectedComponents(free, connectivity=4)
        assert count == 2, f"rooms:seed={seed} has {count - 1} separate free regions"
        # Closing the doors (one cell wider walls) must split the floor into many rooms.
        closed = cv2.dilate(world.occupied.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=3)
        rooms, _ = cv2.connectedComponents(1 - closed, connectivity=4)
        assert rooms - 1 >= 6


def voxel_blocks(cells: np.ndarray, factor: int) -> np.ndarray:
    rows, cols = cells.shape[0] // factor, cells.shape[1] // factor
    return cells[:rows * factor, :cols * factor].reshape(rows, factor, cols, factor).transpose(0, 2, 1, 3).reshape(
        rows, cols, factor * factor)


@pytest.mark.parametrize("path", MAP_FILES, ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_every_shared_map_loads_with_free_space_where_the_map_says_free(path):
    loaded = load_map_yaml(str(path))
    world = make_world(f"map:{path}")
    assert world.origin == loaded.origin
    assert world.size_m[0] == pytest.approx(loaded.cells.shape[1] * loaded.resolution, abs=0.2)
    factor = 0.2 / loaded.resolution
    inner = world.occupied[1:-1, 1:-1]
    if float(factor).is_integer():
        blocks = voxel_blocks(loaded.cells, int(factor))[1:-1, 1:-1]
        rows, cols = min(blocks.shape[0], inner.shape[0]), min(blocks.shape[1], inner.shape[1])
        blocks, inner = blocks[:rows, :cols], inner[:rows, :cols]
        all_free = (blocks == FREE).all(axis=2)
        assert all_free.any()
        assert not inner[all_free].any(), "a voxel made only of free pixels is blocked"
        assert inner[(blocks == OCCUPIED).any(axis=2)].all(), "a voxel holding a wall pixel is free"
    else:
        assert (~inner).sum() > 0.5 * (loaded.cells == FREE).sum() / factor ** 2
    mapper = SimulatedMapper()
    out = mapper.reset(0, world)
    assert out.new_voxels > 0 and mapper.truth.observable_count > 100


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


def test_resampling_keeps_a_one_pixel_wall_and_an_open_door(tmp_path):
    image = np.full((200, 200), 254, dtype=np.uint8)  # 10 m x 10 m at 5 cm
    image[:, 101] = 0  # a 5 cm wall, off the voxel grid
    image[90:106, 101] = 254  # an 80 cm door in it
    world = make_world(f"map:{write_map(tmp_path, image)}")
    column = world.occupied[1:-1, 101 // 4]
    assert column.sum() >= 40 - 5, "the thin wall was lost"
    assert (~column).sum() >= 3, "the door was closed"


@pytest.mark.parametrize("spec, message", [
    ("caves:seed=1", "unknown world kind"), ("rooms:seed", "key=value"), ("rooms:seed=x", "not a number"),
    ("rooms:seed=1,colour=3", "colour"), ("map:", "needs a path"), ("map:/nonexistent/map.yaml", "cannot read")])
def test_bad_world_specs_are_refused_clearly(spec, message):
    with pytest.raises((WorldSpecError, ValueError), match=message):
        make_world(spec)


def test_a_truncated_map_image_is_refused(tmp_path):
    path = write_map(tmp_path, np.full((50, 50), 254, dtype=np.uint8))
    data = (tmp_path / "m.pgm").read_bytes()
    (tmp_path / "m.pgm").write_bytes(data[:len(data) // 3])
    with pytest.raises(ValueError, match="cannot read map image"):
        make_world(f"map:{path}")
