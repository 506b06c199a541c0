"""The mapper core without ROS: ESDF exactness, incremental updates, occlusion, collisions, footprint, counters,
determinism and refused commands."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.esdf import signed_distance
from mav_explore_mapper.mapper import DOWN, LEFT, OCCUPIED, RIGHT, UNKNOWN, UP, CommandError, Mapper
from mav_explore_mapper.worlds import World, close_with_frame, make_world

RES = 0.2


def brute_force_esdf(occupied: np.ndarray, resolution: float, max_distance: float) -> np.ndarray:
    rows, cols = np.indices(occupied.shape)
    cells = np.stack([rows.ravel(), cols.ravel()], axis=1).astype(float)
    out = np.empty(occupied.size)
    flat = occupied.ravel()
    for i, (cell, blocked) in enumerate(zip(cells, flat)):
        others = cells[flat != blocked]
        d = np.sqrt(((others - cell) ** 2).sum(axis=1)).min() * resolution if len(others) else np.inf
        out[i] = -d if blocked else d
    return np.clip(out, -max_distance, max_distance).reshape(occupied.shape)


@pytest.mark.parametrize("seed", range(5))
def test_esdf_matches_brute_force_within_half_a_voxel(seed):
    rng = np.random.default_rng(seed)
    occupied = rng.random((24, 31)) < rng.uniform(0.02, 0.3)
    occupied[rng.integers(24), :10] = True  # a wall, so that some cells lie deep inside and far outside
    expected = brute_force_esdf(occupied, RES, 2.0)
    got = signed_distance(occupied, RES, 2.0)
    assert np.abs(got - expected).max() <= RES / 2
    assert (got[occupied] < 0).all() and (got[~occupied] > 0).all()


def open_room(width_m: float, height_m: float) -> np.ndarray:
    return close_with_frame(np.zeros((int(round(height_m / RES)), int(round(width_m / RES))), dtype=bool))


def world_of(occupied: np.ndarray, name: str = "test") -> World:
    return World(occupied, RES, (0.0, 0.0), name)


def test_incremental_esdf_equals_a_full_recompute_after_a_run():
    mapper = Mapper()
    mapper.reset(3, make_world("primitives:seed=3"))
    rng = np.random.default_rng(3)
    for action in rng.integers(0, 4, size=400):
        mapper.step(int(action))
    full = signed_distance(mapper.state == OCCUPIED, RES, mapper.config.esdf_max_distance)
    np.testing.assert_allclose(mapper.esdf, full, atol=1e-6)


def test_a_wall_hides_what_lies_behind_it():
    occupied = open_room(20.0, 10.0)
    occupied[:, 60] = True  # a wall at x = 12 m, the whole height
    mapper = Mapper(MapperConfig(dropout_prob=0.0, spurious_prob=0.0))
    mapper.reset(0, world_of(occupied), spawn=(9.1, 5.1))
    for _ in range(3):
        out = mapper.step(RIGHT)
    state, _ = mapper.known_map()
    assert (state[:, 62:] == UNKNOWN).all(), "cells behind the wall became known"
    assert (state[20:31, 60] == OCCUPIED).all(), "the wall in front of the camera was not mapped"
    assert out.pose[0] == pytest.approx(10.6)
    assert not out.collision


def test_the_camera_looks_where_the_robot_moved():
    mapper = Mapper(MapperConfig(dropout_prob=0.0, spurious_prob=0.0, range_noise_std=0.0))
    mapper.reset(0, world_of(open_room(30.0, 30.0)), spawn=(15.1, 15.1))
    before = mapper.known_map()[0].copy()
    mapper.step(UP)  # to y = 15.6, facing +y
    rows, cols = np.nonzero((mapper.known_map()[0] != UNKNOWN) & (before == UNKNOWN))
    y = (rows + 0.5) * RES
    assert y.max() > 15.6 + 5.5 and y.min() > 15.1 - mapper.config.robot_radius  # ~6 m ahead, nothing behind
    x = (cols + 0.5) * RES
    half_width = 6.0 * math.sin(math.radians(50.0))  # 100 degree field of view
    assert x.max() - 15.1 == pytest.approx(half_width, abs=0.3)


@pytest.mark.parametrize("gap_m, passes", [(0.6, False), (1.2, True)])
def test_collisions_in_a_narrow_passage(gap_m, passes):
    occupied = open_room(12.0, 6.0)
    occupied[:, 30] = True  # a wall at x = 6.0..6.2 m
    gap = int(round(gap_m / RES))
    occupied[15 - gap // 2:15 - gap // 2 + gap, 30] = False  # a gap centred on y = 3 m
    mapper = Mapper()
    mapper.reset(0, world_of(occupied), spawn=(4.1, 3.0))
    outputs = [mapper.step(RIGHT) for _ in range(8)]
    x = outputs[-1].pose[0]
    if passes:
        assert x == pytest.approx(8.1) and not any(o.collision for o in outputs)
    else:
        assert x < 6.0 - 0.3 and outputs[-1].collision
        assert sum(o.collision for o in outputs) >= 4


def test_the_robot_never_enters_an_obstacle_and_its_footprint_becomes_known():
    world = make_world("rooms:seed=4")
    mapper = Mapper()
    mapper.reset(4, world)
    rng = np.random.default_rng(4)
    for action in rng.integers(0, 4, size=600):
        before = mapper.pose
        out = mapper.step(int(action))
        x, y = out.pose[0], out.pose[1]
        r, c = int(y / RES), int(x / RES)
        assert mapper.prepared.clearance[r, c] >= mapper.config.robot_radius - RES, out
        if out.collision:
            assert out.pose == (before[0], before[1], out.pose[2])
        state, _ = mapper.known_map()
        assert state[r, c] != UNKNOWN


def test_counters_agree_with_the_map():
    mapper = Mapper()
    first = mapper.reset(5, make_world("primitives:seed=5"))
    total = first.new_voxels
    rng = np.random.default_rng(5)
    for action in rng.integers(0, 4, size=300):
        out = mapper.step(int(action))
        total += out.new_voxels
    state, _ = mapper.known_map()
    assert out.known_voxels == total == int((state != UNKNOWN).sum())
    covered = int(((state != UNKNOWN) & mapper.prepared.reachable).sum())
    assert out.coverage == pytest.approx(covered / mapper.prepared.reachable_count)
    assert 0.0 < out.coverage < 1.0


def test_submap_is_centred_on_the_robot_and_unknown_outside_the_world():
    mapper = Mapper()
    out = mapper.reset(1, world_of(open_room(10.0, 8.0)), spawn=(1.1, 1.1))
    assert out.esdf.shape == out.occupancy.shape == (128, 128)
    assert out.esdf.dtype == np.float32 and out.occupancy.dtype == np.uint8
    cx = out.submap_origin[0] + 64 * RES
    cy = out.submap_origin[1] + 64 * RES
    assert cx <= 1.1 < cx + RES and cy <= 1.1 < cy + RES
    assert (out.occupancy[:, :50] == UNKNOWN).all()  # x < 0: outside the world
    assert (out.esdf[out.occupancy == UNKNOWN] == mapper.config.esdf_max_distance).any()


def run(seed: int, actions) -> list:
    mapper = Mapper()
    outputs = [mapper.reset(seed, make_world(f"primitives:seed={seed}"))]
    outputs += [mapper.step(int(a)) for a in actions]
    return outputs


def test_same_seed_and_actions_give_identical_outputs():
    actions = np.random.default_rng(9).integers(0, 4, size=150)
    a, b = run(9, actions), run(9, actions)
    for x, y in zip(a, b):
        assert x.esdf.tobytes() == y.esdf.tobytes() and x.occupancy.tobytes() == y.occupancy.tobytes()
        assert (x.pose, x.new_voxels, x.collision, x.coverage) == (y.pose, y.new_voxels, y.collision, y.coverage)
    c = run(10, actions)
    assert a[-1].pose != c[-1].pose


@pytest.mark.parametrize("action, magnitude, why", [
    (4, 0.0, "unknown action"), (-1, 0.0, "unknown action"), (UP, float("nan"), "not a finite"),
    (UP, -0.5, "outside"), (UP, 99.0, "outside"), (UP, float("inf"), "not a finite")])
def test_bad_commands_are_refused_and_change_nothing(action, magnitude, why):
    mapper = Mapper()
    mapper.reset(2, make_world("rooms:seed=2"))
    mapper.step(DOWN)
    pose, state, esdf = mapper.pose, mapper.state.copy(), mapper.esdf.copy()
    with pytest.raises(CommandError, match=why):
        mapper.step(action, magnitude)
    assert mapper.pose == pose and (mapper.state == state).all() and (mapper.esdf == esdf).all()
    assert mapper.step(LEFT).step_id == 2  # still serving


def test_magnitude_zero_means_the_default_step():
    mapper = Mapper()
    mapper.reset(0, world_of(open_room(10.0, 10.0)), spawn=(5.1, 5.1))
    assert mapper.step(RIGHT, 0.0).pose[0] == pytest.approx(5.6)
    assert mapper.step(LEFT, 1.0).pose[0] == pytest.approx(4.6)


def test_invalid_settings_are_refused_with_their_name():
    with pytest.raises(ValueError, match="resolution.*range"):
        MapperConfig(resolution=5.0)
    with pytest.raises(ValueError, match="rays"):
        MapperConfig(rays=1.5)
    with pytest.raises(ValueError, match="step_size"):
        MapperConfig(step_size=3.0)


def test_live_scans_build_a_map_and_bad_scans_are_refused():
    mapper = Mapper()
    mapper.start_live(20.0, 20.0, (-10.0, -10.0))
    ranges = np.full(360, 4.0)
    ranges[:10] = np.inf  # REP 117: no return within range
    out = mapper.integrate_scan(0.0, 0.0, 0.0, ranges, -math.pi, 2 * math.pi / 360, 0.1, 8.0)
    assert out.known_voxels > 1000 and math.isnan(out.coverage) and not out.collision
    state, origin = mapper.known_map()
    assert origin == (-10.0, -10.0) and (state == OCCUPIED).sum() > 100
    before = state.copy()
    with pytest.raises(CommandError, match="NaN"):
        mapper.integrate_scan(0.0, 0.0, 0.0, np.full(360, np.nan), -math.pi, 0.01, 0.1, 8.0)
    with pytest.raises(CommandError, match="outside"):
        mapper.integrate_scan(50.0, 0.0, 0.0, ranges, -math.pi, 0.01, 0.1, 8.0)
    assert (mapper.known_map()[0] == before).all()


def test_laser_scan_layouts_that_do_not_add_up_are_refused():
    from mav_explore_mapper.mapper import check_scan_layout
    check_scan_layout(360, 0, -math.pi, math.pi - 2 * math.pi / 360, 2 * math.pi / 360)
    check_scan_layout(360, 360, -math.pi, math.pi - 2 * math.pi / 360, 2 * math.pi / 360)
    with pytest.raises(CommandError, match="359 ranges"):
        check_scan_layout(359, 0, -math.pi, math.pi - 2 * math.pi / 360, 2 * math.pi / 360)
    with pytest.raises(CommandError, match="intensities"):
        check_scan_layout(360, 12, -math.pi, math.pi - 2 * math.pi / 360, 2 * math.pi / 360)
    with pytest.raises(CommandError, match="angle_increment"):
        check_scan_layout(360, 0, 0.0, 1.0, 0.0)
