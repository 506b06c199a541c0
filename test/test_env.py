"""MavExplore-v0: rewards and endings on scripted moves, the thesis' preprocessing on hand-made maps, frame
stacking, both transports, a mapper that dies or lies, and Gymnasium's and Stable-Baselines3's checkers."""
from __future__ import annotations

import signal
import sys
import warnings
from pathlib import Path

import cv2
import gymnasium as gym
from gymnasium.utils.env_checker import check_env as gym_check_env
import numpy as np
import pytest
from conftest import MAPS, wait_until

from mav_explore_mapper.cells import FREE, OCCUPIED, UNKNOWN
from mav_explore_mapper.client import MapperUnavailable
from mav_explore_mapper.commands import StepOutput
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.worlds import WorldSpecError
from mav_explore_planning.shield import RecentPositions, without_reverse
import mav_explore_rl  # noqa: F401  (registers MavExplore-v0)
from mav_explore_rl.env import MavExploreEnv
from mav_explore_rl.env_config import ENV_PRESETS, GENERATED_KINDS, MIXTURES, UNTUNED_KINDS, EnvConfig, check_world
from mav_explore_rl.episode_rules import EpisodeRules, step_reward
from mav_explore_rl.preprocessing import FrameStack, colour_map, normalise_esdf, observation_frame, wall_level

UP, DOWN, RIGHT, LEFT = range(4)
FAKE_MAPPER = [sys.executable, str(Path(__file__).with_name("fake_mapper.py"))]


@pytest.fixture
def small_room(tmp_path) -> str:
    """A 3 m x 3 m room as a map_server map: explored in a few steps, walls within reach everywhere."""
    image = np.full((60, 60), 254, dtype=np.uint8)
    image[[0, -1], :] = image[:, [0, -1]] = 0
    cv2.imwrite(str(tmp_path / "room.pgm"), image)
    (tmp_path / "room.yaml").write_text("image: room.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\n"
                                        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")
    return f"map:{tmp_path / 'room.yaml'}"


def test_colour_map_and_thresholds_on_a_hand_made_map():
    assert colour_map(np.array([0.0, 0.25, 0.375, 0.5, 0.9])).tolist() == [0.0, 0.0, 127.5, 255.0, 255.0]
    esdf = np.array([[-2.0, -0.2, 0.2], [2.0, -1.0, 0.0]], dtype=np.float32)
    occupancy = np.array([[OCCUPIED, OCCUPIED, FREE], [FREE, UNKNOWN, FREE]], dtype=np.uint8)
    np.testing.assert_allclose(normalise_esdf(esdf, 2.0), [[0.0, 0.45, 0.55], [1.0, 0.25, 0.5]], atol=1e-6)
    frame = observation_frame(esdf, occupancy, 2.0)
    assert frame.dtype == np.uint8 and frame.shape == (2, 2, 3)
    assert frame[0].tolist() == [[255, 255, 255], [255, 0, 255]]  # known mask
    assert frame[1].tolist() == [[255, 255, 0], [0, 0, 0]]  # walls: known and inside an obstacle
    # A threshold below the thin wall's colour (204) keeps only the deep inside.
    assert observation_frame(esdf, occupancy, 2.0, wall_threshold=150)[1].tolist() == [[255, 0, 0], [0, 0, 0]]


def test_the_wall_threshold_on_the_colour_map_equals_its_level_on_the_esdf():
    normalised = normalise_esdf(np.random.default_rng(0).uniform(-2.5, 2.5, (128, 128)).astype(np.float32), 2.0)
    for threshold in (1, 64, 150, 204, 230, 255):
        assert ((colour_map(normalised) < threshold) == (normalised < wall_level(threshold))).all(), threshold


def test_a_denoiser_sees_the_masked_esdf_and_the_mask():
    esdf = np.full((4, 4), 2.0, dtype=np.float32)
    occupancy = np.full((4, 4), FREE, dtype=np.uint8)
    occupancy[0] = UNKNOWN
    seen = {}

    def everything_is_wall(masked, mask):
        seen["masked"], seen["mask"] = masked, mask
        return np.zeros_like(masked)
    frame = observation_frame(esdf, occupancy, 2.0, denoiser=everything_is_wall)
    assert (seen["masked"][0] == 0).all() and (seen["masked"][1:] == 1).all() and not seen["mask"][0].any()
    assert (frame[1][1:] == 255).all() and (frame[1][0] == 0).all()


def test_frame_stacking_across_resets():
    stack = FrameStack(4, (2, 3, 3))
    a, b, c = (np.full((2, 3, 3), v, dtype=np.uint8) for v in (1, 2, 3))
    assert (stack.reset(a) == 1).all()
    obs = stack.push(b)
    assert obs.shape == (8, 3, 3) and [int(obs[2 * k, 0, 0]) for k in range(4)] == [1, 1, 1, 2]
    obs = stack.push(c)
    assert [int(obs[2 * k, 0, 0]) for k in range(4)] == [1, 1, 2, 3]
    assert (stack.reset(c) == 3).all(), "a reset must not keep frames of the last episode"


def test_no_ending_is_a_shortcut_under_the_thesis_rules():
    config = ENV_PRESETS["thesis"]
    gamma = 0.99
    idle_out = [step_reward(config, 0, False, k) for k in range(1, config.max_idle_steps + 1)]
    crash_out = [step_reward(config, 0, True, k) for k in range(1, config.max_consecutive_collisions + 2)]
    for discount in (1.0, gamma):
        def ret(rewards):
            return sum(r * discount ** t for t, r in enumerate(rewards))
        assert ret(crash_out) < ret(idle_out) < 0


def run(env, actions):
    rewards, infos, ends = [], [], []
    for action in actions:
        _, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward), infos.append(info), ends.append((terminated, truncated))
        if terminated or truncated:
            break
    return rewards, infos, ends


def test_rewards_and_collision_termination_on_scripted_moves(small_room):
    env = MavExploreEnv(world=small_room, config=ENV_PRESETS["thesis"])
    env.reset(seed=1)
    rewards, infos, ends = run(env, [UP] * 40)
    collided = [i for i, info in enumerate(infos) if info["collision"]]
    assert collided, "moving up in a 3 m room must hit the wall"
    first = collided[0]
    assert collided == list(range(first, first + 6)), "the robot keeps hitting the wall"
    assert ends[-1] == (True, False) and len(rewards) == first + 6, "the 6th collision in a row terminates"
    for reward, info in zip(rewards, infos):
        expected = -20.0 if info["collision"] else info["new_voxels"] / 100.0
        assert reward == pytest.approx(expected - 0.1 * info["idle_steps"])
    assert any(info["new_voxels"] > 0 and not info["collision"] for info in infos[:first])


def test_idle_termination_and_truncation(small_room):
    env = MavExploreEnv(world=small_room, config=ENV_PRESETS["thesis"])
    env.reset(seed=2)
    # Look around until the room is known, then pace: nothing new is discovered any more.
    rewards, infos, ends = run(env, [UP, DOWN, LEFT, RIGHT, RIGHT, LEFT, LEFT, RIGHT] * 3 + [LEFT, RIGHT] * 40)
    assert ends[-1] == (True, False)
    assert [info["idle_steps"] for info in infos[-30:]] == list(range(1, 31))
    assert infos[-31]["new_voxels"] > 0 or len(infos) == 30
    expected = [(-20.0 if info["collision"] else 0.0) - 0.1 * k for k, info in enumerate(infos[-30:], 1)]
    assert rewards[-30:] == pytest.approx(expected)
    big = MavExploreEnv(world="primitives:seed=3", max_episode_steps=20)
    big.reset(seed=3)
    _, _, ends = run(big, [UP, RIGHT, DOWN, LEFT] * 10)
    assert len(ends) == 20 and ends[-1] == (False, True)


def test_default_rules_truncate_at_the_limits_with_rewards_in_the_loss_scale(small_room):
    """The default rules: a collision costs -1 and a step without discoveries a constant -0.01, and the idle and
    collision limits end the episode as a truncation (bootstrapped), never as a termination. (The frontier
    shaping, off here, has tests of its own.)"""
    env = MavExploreEnv(world=small_room, shield=False, frontier_shaping=0.0)  # without the shield it may hit the wall
    env.reset(seed=1)
    rewards, infos, ends = run(env, [UP] * 40)
    assert ends[-1] == (False, True) and sum(info["collision"] for info in infos[-6:]) == 6
    for reward, info in zip(rewards, infos):
        expected = -1.0 if info["collision"] else info["new_voxels"] / 100.0
        assert reward == pytest.approx(expected - (0.01 if info["new_voxels"] == 0 else 0.0))
    env = MavExploreEnv(world=small_room, frontier_shaping=0.0)
    env.reset(seed=2)
    rewards, infos, ends = run(env, [UP, DOWN, LEFT, RIGHT, RIGHT, LEFT, LEFT, RIGHT] * 3 + [LEFT, RIGHT] * 40)
    assert ends[-1] == (False, True) and [info["idle_steps"] for info in infos[-30:]] == list(range(1, 31))
    assert set(np.round(rewards[-30:], 6)) <= {-0.01, -1.01}


def test_the_missions_hand_over_flies_the_planner_once_stuck_and_an_explored_world_ends(small_room):
    """handover_steps: after 10 steps in a row without discoveries the best-position planner flies the robot on,
    within the same env step; its steps count toward the budget, its discoveries are not the policy's reward,
    and the policy goes on unstuck. With no reachable frontier left the episode terminates."""
    env = MavExploreEnv(world="rooms:seed=3", handover_steps=10, max_episode_steps=400, denoiser=None,
                        frontier_shaping=0.0, no_reverse=False, no_revisit_steps=0)  # the idle penalty alone; pacing
    _, info = env.reset(seed=5)
    rewards, infos, ends = [], [], []
    while not ends or ends[-1] == (False, False):  # pace left and right, as a stuck policy does
        allowed = [move for move in (LEFT, RIGHT) if info["allowed"][move] and move != info["last_action"]]
        _, reward, terminated, truncated, info = env.step(allowed[0] if allowed else int(np.argmax(info["allowed"])))
        rewards.append(reward), infos.append(info), ends.append((terminated, truncated))
    handovers = [i for i, info in enumerate(infos) if info["planned_steps"]]
    assert len(handovers) >= 5, "pacing never handed over"
    for i in handovers:
        before, after = infos[i - 1], infos[i]
        assert before["idle_steps"] == 9 and after["idle_steps"] == 0
        assert after["episode_step"] == before["episode_step"] + 1 + after["planned_steps"]
        assert rewards[i] == pytest.approx(-0.01)  # the policy's own idle move, not the plan's discoveries
    assert not any(info["planned_steps"] for info in infos if 0 < info["idle_steps"] < 10)
    assert infos[-1]["episode_step"] == 400 and ends[-1] == (False, True) and len(infos) < 400
    assert infos[-1]["coverage"] > 2 * infos[handovers[0] - 1]["coverage"]  # the plans took it somewhere new
    explored = MavExploreEnv(world=small_room, handover_steps=10, denoiser=None)
    explored.reset(seed=2)
    _, infos, ends = run(explored, [UP, DOWN, LEFT, RIGHT, RIGHT, LEFT, LEFT, RIGHT] * 3 + [LEFT, RIGHT] * 40)
    assert ends[-1] == (True, False) and infos[-1]["idle_steps"] == 10 and infos[-1]["planned_steps"] == 0


def door_submap(door: bool, robot_cell=(80, 40)) -> StepOutput:
    """A 128 x 128 submap of 0.2 m voxels: known free up to column 79, unknown beyond; a wall along column 50
    with, if `door`, a 1.4 m door in rows 90..96; the robot at `robot_cell` (row, column) left of the wall."""
    occupancy = np.full((128, 128), FREE, dtype=np.uint8)
    occupancy[:, 80:] = UNKNOWN
    occupancy[:, 50] = OCCUPIED
    if door:
        occupancy[90:97, 50] = FREE
    free_distance = cv2.distanceTransform((occupancy != OCCUPIED).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    row, col = robot_cell
    return StepOutput(step_id=1, esdf=(free_distance * 0.2).astype(np.float32), occupancy=occupancy,
                      submap_origin=(0.0, 0.0), resolution=0.2, max_distance=2.0, new_voxels=0, collision=False,
                      pose=((col + 0.5) * 0.2, (row + 0.5) * 0.2, 0.0), known_voxels=0, coverage=0.0)


def test_the_frontier_distance_goes_through_the_door_and_keeps_the_clearance():
    """The shaping's distance: the 4-connected path over known free voxels 0.3 m from the walls, to a voxel
    within 1 m of a frontier. Here: 8 voxels right (column 48: column 49 is 0.2 m from the wall), 11 down
    (row 91, the first row 0.4 m from the door's jamb), then 26 right to column 74 (5 voxels from the frontier
    in column 79): 45 voxels, 9 m, where the straight way would be 34. A closed wall leaves none within half the
    window: 12.8 m."""
    from mav_explore_rl.shaping import frontier_distance
    assert frontier_distance(door_submap(door=True), 0.3) == pytest.approx(45 * 0.2)
    assert frontier_distance(door_submap(door=False), 0.3) == pytest.approx(64 * 0.2)
    assert frontier_distance(door_submap(door=True, robot_cell=(60, 75)), 0.3) == 0.0  # within reach already


def test_the_frontier_shaping_pays_the_distance_gained_and_adds_up_to_its_potential():
    """frontier_shaping = w: each step's reward is the unshaped one plus w * (d before - d after), so over an
    episode the shaping adds up to w * (d at the start - d at the end), whatever the path."""
    from mav_explore_rl.shaping import frontier_distance
    rules = EpisodeRules(EnvConfig(frontier_shaping=0.5))
    rules.reset(door_submap(door=True))
    reward, _, _ = rules.step(0, False, door_submap(door=True, robot_cell=(80, 48)))
    assert reward == pytest.approx(-0.01 + 0.5 * 8 * 0.2)  # 8 voxels nearer, less the idle penalty
    actions = [UP, UP, RIGHT, RIGHT, DOWN, LEFT] * 10 + [RIGHT] * 20
    shaped = MavExploreEnv(world="rooms:seed=3", frontier_shaping=0.1)
    plain = MavExploreEnv(world="rooms:seed=3", frontier_shaping=0.0)
    shaped.reset(seed=4), plain.reset(seed=4)
    start = frontier_distance(shaped._last_output, 0.3)
    shaped_rewards, shaped_infos, _ = run(shaped, actions)
    plain_rewards, plain_infos, _ = run(plain, actions)
    assert [i["pose"].tolist() for i in shaped_infos] == [i["pose"].tolist() for i in plain_infos]
    gained = np.subtract(shaped_rewards, plain_rewards)
    assert np.count_nonzero(gained) > 10
    assert gained.sum() == pytest.approx(0.1 * (start - frontier_distance(shaped._last_output, 0.3)))


def test_no_reverse_masks_the_move_back_unless_it_is_the_only_one(small_room):
    """no_reverse: after a move the opposite one is masked (besides the rest of the mask), but never the last
    allowed move, and not after a refused move (the robot did not go anywhere to come back from)."""
    assert without_reverse(np.ones(4, dtype=bool), UP).tolist() == [True, False, True, True]
    assert without_reverse(np.array([True, True, False, False]), RIGHT).tolist() == [True, True, False, False]
    assert without_reverse(np.array([False, False, True, False]), LEFT).tolist() == [False, False, True, False]
    # Without the shield the robot can fly into the wall: the mask after a refused move is checked too.
    plain = MavExploreEnv(world=small_room, frontier_shaping=0.0, denoiser=None, no_reverse=False, shield=False,
                          no_revisit_steps=0)
    masked = MavExploreEnv(world=small_room, frontier_shaping=0.0, denoiser=None, no_reverse=True, shield=False,
                           no_revisit_steps=0)
    _, info = plain.reset(seed=2)
    _, masked_info = masked.reset(seed=2)
    assert masked_info["allowed"].tolist() == info["allowed"].tolist()
    reverses = refused = 0
    for move in [UP, RIGHT, DOWN, DOWN, LEFT, LEFT] + [UP] * 12:
        if not masked_info["allowed"][move]:
            continue
        _, _, _, _, info = plain.step(move)
        _, _, _, _, masked_info = masked.step(move)
        expected = info["allowed"] if info["collision"] else without_reverse(info["allowed"], move)
        assert masked_info["allowed"].tolist() == expected.tolist()
        reverses += bool(info["allowed"][move ^ 1] and not masked_info["allowed"][move ^ 1])
        refused += bool(info["collision"])
    assert reverses >= 5 and refused >= 1, (reverses, refused)


def test_no_revisit_masks_the_moves_back_to_the_last_poses_and_keeps_one_when_all_would_go(small_room):
    """no_revisit_steps: a move ending where the robot was in its last N poses is masked (a square of four moves
    cannot close), older poses are free again, a mask that would leave nothing is kept whole, and a new episode
    forgets the last one's poses."""
    recent = RecentPositions(3)
    for pose in [(0.0, 0.0), (0.0, 0.5), (0.5, 0.5)]:
        recent.add(pose)
    # From (0.5, 0.0): up ends at (0.5, 0.5), left at (0.0, 0.0), both visited; down and right are new.
    assert recent.mask(np.ones(4, dtype=bool), (0.5, 0.0)).tolist() == [False, True, True, False]
    assert recent.mask(np.array([True, False, False, True]), (0.5, 0.0)).tolist() == [True, False, False, True]
    recent.add((0.5, 0.0))  # (0.0, 0.0) leaves the ring of 3
    assert recent.mask(np.ones(4, dtype=bool), (0.5, 0.0)).tolist() == [False, True, True, True]
    env = MavExploreEnv(world=small_room, frontier_shaping=0.0, denoiser=None, no_reverse=False, shield=False,
                        no_revisit_steps=8)
    for _ in range(2):
        _, info = env.reset(seed=2)
        assert info["allowed"].all()  # nothing visited yet, in either episode
        poses = [info["pose"][:2]]
        for move in (UP, RIGHT, DOWN):
            _, _, _, _, info = env.step(move)
            assert not info["collision"]
            poses.append(info["pose"][:2])
        assert not info["allowed"][LEFT] and not info["allowed"][UP]  # back to the spawn, back where it was
        assert info["allowed"][DOWN] and info["allowed"][RIGHT]
        np.testing.assert_allclose(poses[-1] + (-0.5, 0.0), poses[0])


def test_the_path_trail_marks_the_cells_of_the_last_poses_and_a_reset_clears_it(small_room):
    """trail_steps: a third channel per frame with the robot's cells (3 x 3 around each) in its last poses,
    placed in the window from the pose alone; the oldest poses leave the ring; a new episode starts afresh."""
    env = MavExploreEnv(world=small_room, denoiser=None, trail_steps=3, no_reverse=False, frontier_shaping=0.0)
    observation, info = env.reset(seed=4)
    assert observation.shape == (12, 128, 128) and env.observation_space.contains(observation)
    assert np.flatnonzero(observation[2].ravel()).size == 9  # the spawn alone, in every stacked frame
    poses = [info["pose"][:2]]
    for move in [UP, RIGHT, RIGHT, DOWN]:
        observation, _, _, _, info = env.step(move)
        if not info["collision"]:
            poses.append(info["pose"][:2])
    assert len(poses) >= 4
    expected = np.zeros((128, 128), dtype=bool)
    here = np.floor(np.array(poses[-1]) / 0.2).astype(int)
    for pose in poses[-3:]:
        column, row = np.floor(np.array(pose) / 0.2).astype(int) - here + 64
        expected[row - 1:row + 2, column - 1:column + 2] = True
    assert ((observation[-1] > 0) == expected).all()
    assert set(np.unique(observation[-1])) == {0, 255}
    observation, _ = env.reset(seed=5)
    assert np.flatnonzero(observation[-1].ravel()).size == 9


def test_worlds_change_on_schedule_and_seeds_fix_everything():
    env = MavExploreEnv(world="rooms", world_change_steps=30, max_episode_steps=20)
    _, info = env.reset(seed=4)
    first = info["world"]
    assert first.startswith("rooms:seed=")
    run(env, [UP, RIGHT] * 10)
    _, info = env.reset()
    assert info["world"] == first  # 20 steps < 30
    run(env, [DOWN, LEFT] * 10)
    _, info = env.reset()
    assert info["world"] != first
    again = MavExploreEnv(world="rooms")
    obs_a, info_a = env.reset(seed=4)
    obs_b, info_b = again.reset(seed=4)
    assert info_a["world"] == info_b["world"] == first and (obs_a == obs_b).all()
    assert (info_a["pose"] == info_b["pose"]).all()


@pytest.mark.parametrize("kind", UNTUNED_KINDS)
def test_the_new_generated_kinds_draw_a_new_world_each_episode(kind):
    env = MavExploreEnv(world=kind, max_episode_steps=2)
    _, info = env.reset(seed=1)
    first = info["world"]
    run(env, [UP, RIGHT])
    _, info = env.reset()
    assert first.startswith(f"{kind}:seed=") and info["world"].startswith(f"{kind}:seed=") and info["world"] != first


def test_an_unknown_world_kind_is_refused_naming_every_kind_the_environment_takes():
    with pytest.raises(WorldSpecError) as refused:
        check_world("romos", MapperConfig().resolution)
    for kind in (*GENERATED_KINDS, "map", *MIXTURES):
        assert kind in str(refused.value)


def test_registered_checked_and_vectorised():
    env = gym.make("MavExplore-v0", world="rooms:seed=1")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped, skip_render_check=False)
        from stable_baselines3.common.env_checker import check_env
        check_env(env.unwrapped)
    obs, info = env.reset(seed=0)
    assert obs.shape == (12, 128, 128) and obs.dtype == np.uint8 and set(np.unique(obs)) <= {0, 255}
    assert {"new_voxels", "collision", "coverage", "coverage_connected", "pose"} <= set(info)
    with pytest.warns(UserWarning, match="render_mode='rgb_array'"):
        assert env.render() is None
    vec = gym.make_vec("MavExplore-v0", num_envs=2, vectorization_mode="sync", world="rooms")
    obs, _ = vec.reset(seed=5)
    obs, rewards, terminated, truncated, infos = vec.step(np.array([UP, DOWN]))
    assert obs.shape == (2, 12, 128, 128) and rewards.shape == (2,)
    vec.close()
    with pytest.raises(ValueError, match="not one of"):
        env.unwrapped.step(7)


@pytest.fixture
def mapper_node(start_node):
    return start_node("mapper_node")


def test_both_transports_give_the_same_episode(mapper_node):
    world = f"map:{MAPS / 'turtlebot4_maze' / 'maze.yaml'}"
    local, ros = MavExploreEnv(world=world), gym.make("MavExplore-v0", transport="ros", world=world).unwrapped
    try:
        obs_l, info_l = local.reset(seed=6)
        obs_r, info_r = ros.reset(seed=6)
        assert (obs_l == obs_r).all() and info_l["known_voxels"] == info_r["known_voxels"]
        for action in np.random.default_rng(6).integers(0, 4, size=40):
            step_l, step_r = local.step(int(action)), ros.step(int(action))
            assert (step_l[0] == step_r[0]).all()
            assert step_l[1:4] == step_r[1:4]
            assert step_l[4]["new_voxels"] == step_r[4]["new_voxels"]
            assert step_l[4]["pose"][:2] == pytest.approx(step_r[4]["pose"][:2])
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            gym_check_env(ros)
            from stable_baselines3.common.env_checker import check_env
            check_env(ros)
    finally:
        ros.close()


def test_render_draws_the_newest_frame_with_up_as_plus_y():
    env = MavExploreEnv(world="rooms:seed=1", render_mode="rgb_array")
    env.reset(seed=2)
    for action in (UP, UP, RIGHT):
        obs, *_ = env.step(action)
    image = env.render()
    assert image.shape == (128, 128, 3) and image.dtype == np.uint8
    known, walls, trail = obs[-3], obs[-2], obs[-1]
    expected = np.full(known.shape + (3,), 128, dtype=np.uint8)  # unknown: grey
    expected[known > 0] = 255
    expected[walls > 0] = 0
    expected[(trail > 0) & (walls == 0)] = (60, 120, 255)  # the path trail: blue
    assert (trail[63:66, 63:66] > 0).all()  # where the robot is
    assert (image == expected[::-1]).all(), "not the newest frame, flipped so that up is +y"
    assert {0, 128, 255} <= set(np.unique(image))


def test_a_non_default_truncation_over_ros_equals_the_local_transport_and_a_mismatch_is_refused(start_node):
    """The submap says its truncation: an environment built for it gets over ROS what the local transport gives;
    one built for the default truncation refuses the mapper, naming the field and both values."""
    start_node("mapper_node", ["-p", "esdf_max_distance:=1.5", "-p", "world:=rooms:seed=2"])
    config = MapperConfig(esdf_max_distance=1.5)

    def cubed(masked, mask):  # a denoiser that is no threshold: it sees how the ESDF was normalised
        return masked ** 3

    world = "rooms:seed=2"
    local = MavExploreEnv(world=world, mapper_config=config, denoiser=cubed)
    over_ros = MavExploreEnv(transport="ros", world=world, mapper_config=config, denoiser=cubed)
    mismatched = MavExploreEnv(transport="ros", world=world, denoiser=cubed)
    try:
        obs_l, _ = local.reset(seed=4)
        obs_r, _ = over_ros.reset(seed=4)
        assert (obs_l == obs_r).all()
        for action in np.random.default_rng(4).integers(0, 4, size=30):
            assert (local.step(int(action))[0] == over_ros.step(int(action))[0]).all()
        with pytest.raises(ValueError, match="submap max_distance is 1.5, the environment was built for 2"):
            mismatched.reset(seed=4)
    finally:
        over_ros.close()
        mismatched.close()


def test_impossible_environment_settings_are_refused_by_name():
    for field, value in (("frames", 0), ("max_episode_steps", 0), ("reward_scale", 0.0), ("idle_penalty", -1.0),
                         ("wall_threshold", 300), ("max_idle_steps", 2.5), ("collision_reward", float("nan"))):
        with pytest.raises(ValueError, match=f"EnvConfig.{field}"):
            EnvConfig(**{field: value})
        with pytest.raises(ValueError, match=f"EnvConfig.{field}"):
            MavExploreEnv(world="rooms:seed=1", **{field: value})


def test_a_mapper_killed_mid_episode_is_a_clear_error_and_reset_works_once_it_is_back(start_node, ros, tmp_path):
    first = start_node("mapper_node")
    # The first reset may wait for discovery and the world's ground truth on a loaded machine; only the wait for
    # the killed mapper's answer is kept short.
    env = MavExploreEnv(transport="ros", world="rooms:seed=2", timeout=30.0)
    try:
        env.reset(seed=1)
        env.step(UP)
        env.transport.client.timeout = 3.0
        first.proc.send_signal(signal.SIGKILL)
        first.proc.wait()
        with pytest.raises(MapperUnavailable, match="step_result"):
            env.step(DOWN)
        start_node("mapper_node")
        env.transport.client.timeout = 30.0
        obs, info = env.reset(seed=1)
        assert obs.shape == (12, 128, 128) and info["known_voxels"] > 0
        assert env.step(DOWN)[4]["episode_step"] == 1
    finally:
        env.close()


def test_an_absent_mapper_is_named_and_a_malformed_one_refused(start_node):
    env = MavExploreEnv(transport="ros", world="rooms:seed=2", timeout=1.0, namespace="/nobody")
    try:
        with pytest.raises(MapperUnavailable, match="/nobody/reset"):
            env.reset(seed=0)
    finally:
        env.close()
    start_node("fake_mapper", command=FAKE_MAPPER, node_name="mapper_node")
    env = MavExploreEnv(transport="ros", world="rooms:seed=2", timeout=10.0)
    try:
        with pytest.raises(ValueError, match="malformed answer on service 'reset'"):
            env.reset(seed=0)
    finally:
        env.close()


def test_env_node_runs_episodes_over_ros_and_publishes_observations(start_node, ros):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image
    images = []
    subscription = ros.create_subscription(Image, "observation", images.append,
                                           QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
    start_node("mapper_node")
    actor = start_node("env_node", ["-p", "world:=rooms:seed=1", "-p", "seed:=3"])
    wait_until(lambda: subscription.get_publisher_count() > 0, 20, "the observation publisher", spin_node=ros)
    wait_until(lambda: len(images) > 10, 30, "observation images", spin_node=ros, process=actor)
    image = images[-1]
    assert (image.height, image.width, image.encoding, image.step) == (128, 128, "rgb8", 384)
    pixels = np.frombuffer(bytes(image.data), dtype=np.uint8).reshape(128, 128, 3)
    trail = (pixels == (60, 120, 255)).all(axis=2)  # the path trail: blue (render)
    assert set(np.unique(pixels[~trail])) <= {0, 128, 255} and (pixels == 255).any() and trail.any()
    wait_until(lambda: "episode 1:" in actor.output(), 60, "a finished episode", spin_node=ros, process=actor)
    actor.stop()
    # With a number of episodes the actor ends by itself. It may be done before a graph query would see it.
    counted = start_node("env_node", ["-p", "episodes:=2", "-p", "world:=rooms:seed=1"], wait=False)
    wait_until(lambda: counted.proc.poll() is not None, 120, "env_node to finish 2 episodes", spin_node=ros)
    assert counted.proc.returncode == 0 and "2 episodes done" in counted.output(), counted.output()
