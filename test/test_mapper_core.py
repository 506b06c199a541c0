"""The mapper core without ROS: ESDF exactness, incremental updates, occlusion, collisions, footprint, counters,
determinism and refused commands."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.esdf import signed_distance
from mav_explore_mapper import raycast
from mav_explore_mapper.cells import FREE, OCCUPIED, UNKNOWN
from mav_explore_mapper.commands import DOWN, LEFT, RIGHT, UP, CommandError, check_scan_layout
from mav_explore_mapper.live import LiveMapper, OdometryTrack
from mav_explore_mapper.simulation import SimulatedMapper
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
    mapper = SimulatedMapper()
    mapper.reset(3, make_world("primitives:seed=3"))
    rng = np.random.default_rng(3)
    for action in rng.integers(0, 4, size=400):
        mapper.step(int(action))
    full = signed_distance(mapper.map.state == OCCUPIED, RES, mapper.config.esdf_max_distance)
    np.testing.assert_allclose(mapper.map.esdf, full, atol=1e-6)


def test_a_wall_hides_what_lies_behind_it():
    occupied = open_room(20.0, 10.0)
    occupied[:, 60] = True  # a wall at x = 12 m, the whole height
    mapper = SimulatedMapper(MapperConfig(dropout_prob=0.0, spurious_prob=0.0))
    mapper.reset(0, world_of(occupied), spawn=(9.1, 5.1))
    for _ in range(3):
        out = mapper.step(RIGHT)
    state, _ = mapper.known_map()
    assert (state[:, 62:] == UNKNOWN).all(), "cells behind the wall became known"
    assert (state[20:31, 60] == OCCUPIED).all(), "the wall in front of the camera was not mapped"
    assert out.pose[0] == pytest.approx(10.6)
    assert not out.collision


def test_the_camera_looks_where_the_robot_moved():
    mapper = SimulatedMapper(MapperConfig(dropout_prob=0.0, spurious_prob=0.0, range_noise_std=0.0))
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
    mapper = SimulatedMapper()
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
    mapper = SimulatedMapper()
    mapper.reset(4, world)
    rng = np.random.default_rng(4)
    for action in rng.integers(0, 4, size=600):
        before = mapper.pose
        out = mapper.step(int(action))
        x, y = out.pose[0], out.pose[1]
        r, c = int(y / RES), int(x / RES)
        assert mapper.truth.clearance[r, c] >= mapper.config.robot_radius + mapper.config.collision_margin - RES / 2, out
        if out.collision:
            assert out.pose == (before[0], before[1], out.pose[2])
        state, _ = mapper.known_map()
        assert state[r, c] != UNKNOWN


def test_counters_agree_with_the_map():
    mapper = SimulatedMapper()
    first = mapper.reset(5, make_world("primitives:seed=5"))
    total = first.new_voxels
    rng = np.random.default_rng(5)
    for action in rng.integers(0, 4, size=300):
        out = mapper.step(int(action))
        total += out.new_voxels
    state, _ = mapper.known_map()
    assert out.known_voxels == total == int((state != UNKNOWN).sum())
    region = mapper.truth.region
    covered = int(((state != UNKNOWN) & (region & raycast.OBSERVABLE > 0)).sum())
    connected = int(((state != UNKNOWN) & (region & raycast.CONNECTED > 0)).sum())
    assert out.coverage == pytest.approx(covered / mapper.truth.observable_count)
    assert out.coverage_connected == pytest.approx(connected / mapper.truth.connected_count)
    assert 0.0 < out.coverage_connected <= out.coverage < 1.0


def test_submap_is_centred_on_the_robot_and_unknown_outside_the_world():
    mapper = SimulatedMapper()
    out = mapper.reset(1, world_of(open_room(10.0, 8.0)), spawn=(1.1, 1.1))
    assert out.esdf.shape == out.occupancy.shape == (128, 128)
    assert out.esdf.dtype == np.float32 and out.occupancy.dtype == np.uint8
    cx = out.submap_origin[0] + 64 * RES
    cy = out.submap_origin[1] + 64 * RES
    assert cx <= 1.1 < cx + RES and cy <= 1.1 < cy + RES
    assert (out.occupancy[:, :50] == UNKNOWN).all()  # x < 0: outside the world
    assert (out.esdf[:, :40] == mapper.config.esdf_max_distance).all()  # more than 2 m from any wall
    assert (out.resolution, out.max_distance) == (RES, mapper.config.esdf_max_distance)


def run(seed: int, actions) -> list:
    mapper = SimulatedMapper()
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
    mapper = SimulatedMapper()
    mapper.reset(2, make_world("rooms:seed=2"))
    mapper.step(DOWN)
    pose, state, esdf = mapper.pose, mapper.map.state.copy(), mapper.map.esdf.copy()
    with pytest.raises(CommandError, match=why):
        mapper.step(action, magnitude)
    assert mapper.pose == pose and (mapper.map.state == state).all() and (mapper.map.esdf == esdf).all()
    assert mapper.step(LEFT).step_id == 2  # still serving


def test_magnitude_zero_means_the_default_step():
    mapper = SimulatedMapper()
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


FULL_CIRCLE = (-math.pi, math.pi - 2 * math.pi / 360, 2 * math.pi / 360)  # angle_min, angle_max, increment


def test_live_scans_build_a_map_and_bad_scans_are_refused():
    mapper = LiveMapper(SimulatedMapper().config, 20.0, 20.0, (-10.0, -10.0))
    ranges = np.full(360, 4.0)
    ranges[:10] = np.inf  # REP 117: no return within range
    out = mapper.integrate_scan(0.0, 0.0, 0.0, ranges, *FULL_CIRCLE, 0.1, 8.0)
    assert out.known_voxels > 1000 and math.isnan(out.coverage) and not out.collision
    state, origin = mapper.known_map()
    assert origin == (-10.0, -10.0) and (state == OCCUPIED).sum() > 100
    before = state.copy()
    with pytest.raises(CommandError, match="NaN"):
        mapper.integrate_scan(0.0, 0.0, 0.0, np.full(360, np.nan), *FULL_CIRCLE, 0.1, 8.0)
    with pytest.raises(CommandError, match="outside"):
        mapper.integrate_scan(50.0, 0.0, 0.0, ranges, *FULL_CIRCLE, 0.1, 8.0)
    with pytest.raises(CommandError, match="359 ranges"):
        mapper.integrate_scan(0.0, 0.0, 0.0, ranges[:359], *FULL_CIRCLE, 0.1, 8.0)
    assert (mapper.known_map()[0] == before).all()


def lidar_scan(world: World, x: float, y: float, yaw: float = 0.0, max_range: float = 6.0) -> np.ndarray:
    """A noise-free 360-ray scan of `world` from (x, y, yaw) (world frame), as another stack's lidar sends it."""
    angles = yaw + FULL_CIRCLE[0] + np.arange(360) * FULL_CIRCLE[2]
    ranges, hits = np.empty(360), np.empty(360, dtype=bool)
    raycast.simulate_scan(world.occupied, world.resolution, x - world.origin[0], y - world.origin[1], angles,
                          max_range, np.zeros(360), np.ones((3, 360)), 0.0, 0.0, 0.0, ranges, hits)
    return np.where(hits, ranges, np.inf)


def two_rooms_behind_a_wall() -> World:
    """20 m x 20 m with corner (-10, -10); a wall at x = -1.0..-0.6 m cuts it in two (no door), so the live map's
    centre (0, 0) lies on its right."""
    occupied = open_room(20.0, 20.0)
    occupied[:, 45:47] = True
    return World(occupied, RES, (-10.0, -10.0), "two rooms")


def free_behind_the_wall(mapper: LiveMapper) -> int:
    state, _ = mapper.known_map()
    return int((state[1:-1, 47:-1] == FREE).sum())


def test_live_odometry_far_from_the_centre_carves_nothing_through_a_wall():
    """The live map's centre (0, 0) lies right of the wall; odometry starts on its left: the first scan sweeps no
    footprint from the centre, so no free cell appears on the right."""
    world = two_rooms_behind_a_wall()
    mapper = LiveMapper(SimulatedMapper().config, 20.0, 20.0, (-10.0, -10.0))
    for x in (-5.0, -4.5, -4.0):
        out = mapper.integrate_scan(x, 0.0, 0.3, lidar_scan(world, x, 0.0, 0.3), *FULL_CIRCLE, 0.1, 8.0)
        assert mapper.last_jump is None
    assert out.known_voxels > 500
    assert free_behind_the_wall(mapper) == 0


def test_a_live_odometry_jump_across_a_wall_is_not_swept():
    world = two_rooms_behind_a_wall()
    mapper = LiveMapper(SimulatedMapper().config, 20.0, 20.0, (-10.0, -10.0), max_jump=1.0)
    mapper.integrate_scan(-2.0, 0.0, 0.0, lidar_scan(world, -2.0, 0.0), *FULL_CIRCLE, 0.1, 3.0)
    assert free_behind_the_wall(mapper) == 0
    # A relocalisation puts the robot 4 m further, on the other side of the wall; its scan there is short-ranged,
    # so any free cell in the wall's column band can only come from a swept footprint.
    mapper.integrate_scan(2.0, 0.0, 0.0, lidar_scan(world, 2.0, 0.0, max_range=1.0), *FULL_CIRCLE, 0.1, 1.0)
    assert mapper.last_jump == pytest.approx(4.0)
    state, _ = mapper.known_map()
    assert (state[:, 45:47] != FREE).all(), "free space carved through the wall"
    # A continuous motion is swept: its footprint becomes known.
    mapper.integrate_scan(2.5, 0.0, 0.0, np.full(360, np.inf), *FULL_CIRCLE, 0.1, 0.2)
    assert mapper.last_jump is None
    state, _ = mapper.known_map()
    assert state[50, 61] == FREE  # x = 2.3 m, y = 0.1 m: between the two poses, beyond the last scan's reach


def test_a_scan_takes_the_odometry_pose_of_its_own_stamp():
    track = OdometryTrack(keep_ns=2 * 10**9)
    assert track.waits_for(0) and track.pose_at(0) is None
    track.add(1 * 10**9, 1.0, 0.0, 3.0)
    track.add(2 * 10**9, 2.0, 4.0, -3.0)
    assert not track.waits_for(2 * 10**9) and track.waits_for(2 * 10**9 + 1)  # newer than any odometry: wait
    x, y, yaw = track.pose_at(1_500_000_000)  # between two: interpolated, the yaw the short way round
    assert (x, y) == pytest.approx((1.5, 2.0)) and abs(yaw) == pytest.approx(math.pi, abs=1e-6)
    assert track.pose_at(1 * 10**9) == (1.0, 0.0, 3.0)
    track.add(2 * 10**9, 2.5, 4.0, 0.0)  # a driver that stamps twice alike: the newer of the two
    assert track.pose_at(2 * 10**9) == (2.5, 4.0, 0.0)
    track.add(3_500_000_000, 3.0, 4.0, 0.0)  # the poses older than 2 s before the newest are let go, but for
    track.add(4_500_000_000, 3.0, 5.0, 0.0)  # the last of them: a scan of 2.6 s lies between it and the next
    assert track.pose_at(1 * 10**9) is None and track.pose_at(2 * 10**9) == (2.5, 4.0, 0.0)
    assert track.pose_at(2_750_000_000) == pytest.approx((2.75, 4.0, 0.0))
    track.add(5, 9.0, 9.0, 0.0)  # the clock went back (a bag played again): a new track
    assert track.pose_at(2 * 10**9) is None and track.pose_at(5) == (9.0, 9.0, 0.0)


def test_laser_scan_layouts_that_do_not_add_up_are_refused():
    check_scan_layout(360, 0, -math.pi, math.pi - 2 * math.pi / 360, 2 * math.pi / 360)
    check_scan_layout(360, 360, -math.pi, math.pi - 2 * math.pi / 360, 2 * math.pi / 360)
    with pytest.raises(CommandError, match="359 ranges"):
        check_scan_layout(359, 0, -math.pi, math.pi - 2 * math.pi / 360, 2 * math.pi / 360)
    with pytest.raises(CommandError, match="intensities"):
        check_scan_layout(360, 12, -math.pi, math.pi - 2 * math.pi / 360, 2 * math.pi / 360)
    with pytest.raises(CommandError, match="angle_increment"):
        check_scan_layout(360, 0, 0.0, 1.0, 0.0)
