"""What the learner needs to learn to explore: exploration before learning starts, the shield, demonstrations in
the replay, the two-view input, the evaluation's intervals, and the peers' learners writing the same
evaluation."""
from __future__ import annotations

import dataclasses
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import MAPS, ros2_run_path
from mav_explore_planning.shield import allowed_from_output, allowed_moves, mask_bits
import mav_explore_rl
from mav_explore_rl.action_masks import allowed_actions
from mav_explore_rl.checkpoints import load_checkpoint
from mav_explore_rl.env import MavExploreEnv
from mav_explore_rl.env_config import ENV_PRESETS
from mav_explore_rl.evaluation import eval_episodes, random_factory, run_episodes
from mav_explore_rl.learner import DQNLearner
from mav_explore_rl.networks import network_input
from mav_explore_rl.peers import load_peer
from mav_explore_rl.replay import ReplayBuffer
from mav_explore_rl.reports import interval, summarise
from mav_explore_rl.training import RunConfig, Trainer, load_learner_config, preset_path, saved_run_config

DEFAULT = load_learner_config(preset_path("default"))


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_before_learning_starts_the_acting_network_tries_all_four_moves():
    """An untrained noisy network is one fixed random policy (two actions 76 % / 24 %, the others never): before
    learning starts the learner moves uniformly among the allowed moves, and noisy layers draw new noise at every
    training decision afterwards."""
    learner = DQNLearner(DEFAULT, seed=3)
    observation = np.zeros((1, 8, 128, 128), dtype=np.uint8)
    observation[:, :, 40:90, 40:90] = 255
    counts = np.bincount([int(learner.act(observation, [-1], [False])[0]) for _ in range(400)], minlength=4)
    assert counts.min() >= 60, f"moves before learning starts: {counts}"
    learner.steps = DEFAULT.learning_starts
    later = {int(learner.act(observation, [-1], [False])[0]) for _ in range(200)}
    assert len(later) >= 2, "noisy nets must draw new noise at every training decision"
    greedy = {int(learner.act(observation, [-1], [False], greedy=True)[0]) for _ in range(20)}
    assert len(greedy) == 1, "the greedy policy uses the mean weights"


def test_the_learner_never_chooses_a_move_the_shield_masks():
    learner = DQNLearner(DEFAULT, seed=0)
    images = np.zeros((64, 8, 128, 128), dtype=np.uint8)
    rng = np.random.default_rng(0)
    allowed = rng.random((64, 4)) < 0.5
    allowed[~allowed.any(axis=1), 0] = True
    for steps in (0, DEFAULT.learning_starts):
        learner.steps = steps
        for greedy in (False, True):
            actions = learner.act(images, np.full(64, -1), np.zeros(64, dtype=bool), greedy=greedy, allowed=allowed)
            assert allowed[np.arange(64), actions].all()
    # The refused move joins the mask; a state left with no move gets every move but the refused one back.
    mask = allowed_actions([2, 1], [True, True], [[False, False, True, False], [True, True, True, True]])
    assert mask.tolist() == [[True, True, False, True], [True, False, True, True]]


def _blocked_by_known_obstacles(known: np.ndarray, origin, resolution: float, position, action: int) -> bool:
    """Brute force: some point of the 0.5 m move lies within a voxel of the centre of a known OCCUPIED voxel,
    so a robot of radius 0.3 m would overlap that voxel."""
    rows, cols = np.nonzero(known == 2)
    centres = (np.stack([cols, rows], axis=1) + 0.5) * resolution + np.asarray(origin)
    direction = np.array([(0, 1), (0, -1), (1, 0), (-1, 0)][action], dtype=float)
    points = np.asarray(position)[None] + np.linspace(0, 0.5, 11)[:, None] * direction
    distances = np.sqrt(np.square(points[:, None, :] - centres[None]).sum(axis=2))
    return bool((distances < resolution).any())


def test_the_shield_never_allows_a_move_the_known_map_shows_blocked_and_cuts_collisions():
    results = {}
    for shield in (False, True):
        env = MavExploreEnv(world="rooms:seed=5", denoiser=None, shield=shield, max_episode_steps=400,
                            max_idle_steps=400)
        _, info = env.reset(seed=5)
        rng = np.random.default_rng(5)
        collisions = 0
        for _ in range(400):
            action = int(rng.choice(np.nonzero(info["allowed"])[0]))
            if shield:
                known, origin = env.transport.mapper.known_map()
                assert not _blocked_by_known_obstacles(known, origin, 0.2, info["pose"][:2], action)
            _, _, terminated, truncated, info = env.step(action)
            collisions += info["collision"]
            if terminated or truncated:
                _, info = env.reset()
        results[shield] = collisions
    assert results[False] >= 20 and results[True] * 5 <= results[False], results


def test_the_shield_lets_a_robot_closer_than_its_clearance_leave_only_by_moving_away():
    """0.25 m from a wall (the mapper accepts the robot there: known walls are thicker than true ones) every move
    keeps less than 0.3 m; only the move that gains clearance and never loses any on the way is allowed (before,
    all four were blocked, so none was masked and the policy could fly into the wall)."""
    resolution = 0.2
    esdf = np.tile((np.arange(40) + 0.5) * resolution, (40, 1)).astype(np.float32)  # a wall along x = 0
    allowed = allowed_moves(esdf, (0.0, 0.0), resolution, (0.25, 4.0), 0.3)
    assert allowed.tolist() == [False, False, True, False]  # up, down, right (away), left
    assert allowed_moves(esdf, (0.0, 0.0), resolution, (2.0, 4.0), 0.3).all()  # clear of it: every move


def test_the_shield_works_from_the_submap_alone():
    """The same mask from the StepOutput's submap whatever the map around it: what a policy server has."""
    # The shield's mask alone.
    env = MavExploreEnv(world="rooms:seed=2", denoiser=None, no_reverse=False, no_revisit_steps=0)
    _, info = env.reset(seed=2)
    for action in [0, 0, 2, 2, 1, 3, 3, 0]:
        _, _, _, _, info = env.step(action)
        output = env._last_output
        expected = allowed_from_output(output, 0.3)
        if output.collision:
            expected[action] = False
            if not expected.any():  # all but the refused move blocked: the true world decides (env.allowed)
                expected = np.arange(4) != action
        assert (info["allowed"] == expected).all()


def test_demonstrations_enter_the_replay_with_their_flag_and_their_margin_loss(tmp_path):
    config = DEFAULT.replace(buffer_size=2_000, learning_starts=100, batch_size=16)
    run = RunConfig(steps=160, envs=1, world="rooms", eval_worlds=0, demo_steps=120, demo_pretrain_updates=3,
                    progress=False, checkpoint_every=0)
    trainer = Trainer(config, run, tmp_path / "run")
    trainer.run()
    replay = trainer.replay
    flags = replay._fields["demonstration"][:replay._written]
    assert flags[:120].sum() >= 118 and not flags[121:].any()  # the teacher's steps first, then the learner's
    assert trainer.learner.steps == 160
    batch = replay.sample(64, np.random.default_rng(0), pool=4, centre=True)
    assert batch.demonstrations.any() and batch.observations.shape == (64, 24, 32, 32)  # 4 frames x 3, two views
    # The large-margin loss: max_a [Q(s, a) + 0.8 (a != a_E)] - Q(s, a_E), only on demonstrations.
    q = torch.tensor([[1.0, 2.0, 0.0, 0.0], [1.0, 2.0, 0.0, 0.0]])
    batch.demonstrations = np.array([True, False])
    batch.last_actions, batch.collisions = np.array([-1, -1]), np.array([False, False])
    batch.allowed = np.ones((2, 4), dtype=bool)
    losses = trainer.learner._margin_losses(q, torch.tensor([0, 0]), batch)
    assert losses.tolist() == pytest.approx([1.8, 0.0])


def test_validation_worlds_choose_the_best_model_and_the_test_episodes_only_report_it(tmp_path, monkeypatch):
    """Scores scripted per evaluation: validation 0.2, 0.5, 0.3 and test 0.9, 0.1, 0.4 choose the second policy
    (not the test's best, not the last), whose weights best_model.pt holds; validation worlds are never test ones."""
    from mav_explore_rl import evaluation
    scores = {"validation": iter([0.2, 0.5, 0.3]), "test": iter([0.9, 0.1, 0.4])}
    flown = {"validation": set(), "test": set()}

    def scripted(factory, episodes, env_config=None, progress=None):
        split = "validation" if episodes[0].spawn >= evaluation.VALIDATION_SEED_BASE else "test"
        flown[split] |= {e.world for e in episodes}
        score = next(scores[split])
        return [{"world": e.world, "spawn": e.spawn, "kind": e.kind, "coverage": [0.0, score],
                 "final_coverage": score, "steps": 1, "collisions": 0, "ended": "truncated"} for e in episodes]
    monkeypatch.setattr(evaluation, "run_episodes", scripted)
    config = DEFAULT.replace(buffer_size=2_000, learning_starts=50, batch_size=8, train_freq=2)
    run = RunConfig(steps=300, envs=1, world="mixed", eval_every=100, eval_worlds=2, eval_spawns=1,
                    validation_worlds=3, progress=False, checkpoint_every=0)
    trainer = Trainer(config, run, tmp_path / "run")
    weights_at = {}
    evaluate = trainer.evaluate

    def keeping_weights():
        weights_at[trainer.learner.steps] = {k: v.clone() for k, v in trainer.learner.online.state_dict().items()}
        return evaluate()
    trainer.evaluate = keeping_weights
    summary = trainer.run()
    assert summary["best"]["step"] == 200
    assert (summary["best"]["validation_mean"], summary["best"]["test_mean"]) == (0.5, 0.1)
    best = torch.load(tmp_path / "run" / "best_model.pt", weights_only=False)
    assert best["steps"] == 200
    for name, value in best["online"].items():
        assert torch.equal(value, weights_at[200][name]), name
    assert not all(torch.equal(weights_at[200][k], weights_at[300][k]) for k in weights_at[200])
    assert len(flown["validation"]) == 6 and len(flown["test"]) == 4  # 3 and 2 worlds of each of the two kinds
    assert not flown["validation"] & flown["test"]
    saved = json.loads((tmp_path / "run" / "evaluations.json").read_text())
    assert [e["validation"]["mean"] for e in saved] == [0.2, 0.5, 0.3]
    resumed = Trainer(config, run, tmp_path / "run", resume=tmp_path / "run")  # keeps the choice and its weights
    assert resumed.best()["step"] == resumed.best_policy["steps"] == 200
    assert all(torch.equal(v, weights_at[200][k]) for k, v in resumed.best_policy["online"].items())


def test_the_replay_rebuilds_the_two_view_input_the_network_makes():
    rng = np.random.default_rng(1)
    replay = ReplayBuffer(50, frames=4, n_step=1)
    frames = [(rng.random((2, 128, 128)) < 0.3).astype(np.uint8) * 255 for _ in range(6)]
    replay.start_episode(0, frames[0], allowed=mask_bits([True, False, True, True]))
    for k, frame in enumerate(frames[1:]):
        replay.add(0, k % 4, 0.0, frame, False, False, k % 4, False, mask_bits([True, True, k % 2 == 0, True]))
    batch = replay.sample(8, rng, pool=4, centre=True)
    for i, serial in enumerate(batch.indices):
        newest = int(serial)
        stack = np.concatenate([frames[max(newest - 3 + j, 0)] for j in range(4)])
        expected = network_input(torch.from_numpy(stack[None]), 4, True)[0].numpy()
        assert (batch.observations[i] == expected).all()
        assert batch.allowed[i].tolist() == ([True, False, True, True] if newest == 0 else
                                             [True, True, (newest - 1) % 2 == 0, True])


def test_the_interval_of_the_mean():
    assert interval([0.3, 0.3, 0.3]) == (0.3, 0.3, 0.3)
    values = np.random.default_rng(0).normal(0.5, 0.1, 400)
    mean, low, high = interval(values)
    half = 1.96 * values.std(ddof=1) / np.sqrt(values.size)
    assert low < mean < high and (high - low) / 2 == pytest.approx(half, rel=0.1)


def test_random_and_policies_are_scored_on_the_same_unseen_episodes_split_by_kind():
    episodes = eval_episodes(worlds=2, spawns=2)
    assert len(episodes) == 8 and len(set(episodes)) == 8
    assert all(int(e.world.split("seed=")[1]) >= 2**40 for e in episodes)  # never a training world
    results = run_episodes(random_factory(), episodes[:2], MavExploreEnv(world="rooms").config)
    summary = summarise(results)
    assert set(summary) == {"all", "primitives"} and summary["all"]["episodes"] == 2
    assert summary["all"]["low"] <= summary["all"]["mean"] <= summary["all"]["high"]


@pytest.mark.parametrize("algo", ["dqn", "sb3-dqn"])
def test_train_algos_write_the_same_evaluation_schema(algo, tmp_path):
    out = tmp_path / algo
    run = subprocess.run([ros2_run_path("mav-explore"), "train", "--algo", algo, "--steps", "200", "--envs", "1",
                          "--world", "rooms", "--eval-worlds", "1", "--eval-spawns", "1", "--out", str(out),
                          "--env", "handover_steps=10", "--env", "shield=false"],
                         capture_output=True, text=True, timeout=900, env={**__import__("os").environ,
                                                                           "OMP_NUM_THREADS": "1"})
    assert run.returncode == 0, run.stdout + run.stderr
    (entry,) = json.loads((out / "evaluations.json").read_text())
    assert set(entry) == {"step", "mean_final_coverage", "summary", "final_coverage"}
    assert entry["step"] == 200 and len(entry["final_coverage"]) == 1
    assert set(entry["summary"]) == {"all", "rooms"}
    assert set(entry["summary"]["rooms"]) == {"episodes", "mean", "low", "high", "collisions_per_100_steps"}
    assert (out / ("model.zip" if algo.startswith("sb3") else "model.pt")).is_file()
    # The changed rules are the run's: kept with it, for --resume and for compare's scoring under its own rules.
    rules = load_peer(out)[1] if algo.startswith("sb3") else saved_run_config(load_checkpoint(out)["run"]).env_config
    assert rules == dataclasses.replace(ENV_PRESETS["default"], handover_steps=10, shield=False)


def test_a_run_keeps_the_rules_it_trained_under_when_a_preset_changes(monkeypatch):
    """A checkpoint (or peer.json) keeps every EnvConfig field: --resume and compare use the rules the run
    trained under, not the preset's of today. A rule added since keeps the value it had before it was added:
    runs saved before `env_config` trained without the frontier shaping, and before no_reverse without it."""
    trained = dataclasses.replace(ENV_PRESETS["default"], shield=False, no_reverse=False)
    saved = {"rules": "default", "env_changes": {"shield": False}, "env_config": dataclasses.asdict(trained)}
    monkeypatch.setitem(ENV_PRESETS, "default", dataclasses.replace(ENV_PRESETS["default"], frontier_shaping=0.5,
                                                                     max_idle_steps=40, no_reverse=True))
    assert saved_run_config(saved).env_config == trained
    before_no_reverse = {k: v for k, v in dataclasses.asdict(trained).items() if k != "no_reverse"}
    saved_earlier = {**saved, "env_config": before_no_reverse}
    assert saved_run_config(saved_earlier).env_config == trained
    legacy = saved_run_config({"rules": "default", "env_changes": {"shield": False}}).env_config
    assert (legacy.frontier_shaping, legacy.shield, legacy.max_idle_steps, legacy.no_reverse) == (0.0, False, 40,
                                                                                                  False)


def test_the_mission_s_dqn_agent_never_flies_a_move_the_shield_masks():
    from mav_explore_mapper.simulation import SimulatedMapper
    from mav_explore_mapper.worlds import make_world
    from mav_explore_missions.agents import SHIELD_CLEARANCE_M, DQNAgent
    from mav_explore_rl.checkpoints import load_policy, weights_bytes
    agent = DQNAgent(load_policy(weights_bytes(DQNLearner(DEFAULT, seed=4))))
    mapper = SimulatedMapper()
    output, move, masked = mapper.reset(4, make_world("rooms:seed=4")), None, 0
    for _ in range(150):
        agent.observe(output, move)
        move = agent.act(None, output.pose[:2])
        allowed = allowed_from_output(output, SHIELD_CLEARANCE_M)
        assert allowed[move.action] or not allowed.any()
        masked += int((~allowed).sum())
        output = mapper.step(move.action)
    assert masked > 0, "the episode must have met walls for the test to mean anything"


def test_the_mission_s_dqn_agent_masks_the_moves_back_to_its_last_poses_when_its_model_was_trained_so():
    """A model trained under no_revisit_steps says so, and a mission then never flies it back to one of its last
    poses while another move is open; the same network without the rule does (the test can fail)."""
    from mav_explore_mapper.commands import ACTION_DIRECTIONS
    from mav_explore_mapper.simulation import SimulatedMapper
    from mav_explore_mapper.worlds import make_world
    from mav_explore_missions.agents import SHIELD_CLEARANCE_M, DQNAgent
    from mav_explore_rl.checkpoints import load_policy, weights_bytes
    learner = DQNLearner(DEFAULT, seed=4)

    def revisits(no_revisit_steps: int) -> int:
        policy = load_policy(weights_bytes(learner, no_revisit_steps=no_revisit_steps))
        assert policy.no_revisit_steps == no_revisit_steps
        agent, mapper, count = DQNAgent(policy), SimulatedMapper(), 0
        output, move, poses, refused = mapper.reset(4, make_world("rooms:seed=4")), None, [], set()
        for _ in range(150):
            agent.observe(output, move)
            poses.append(np.asarray(output.pose[:2]))
            move = agent.act(None, output.pose[:2])
            ends = np.asarray(output.pose[:2]) + ACTION_DIRECTIONS * 0.5
            back = np.array([any(np.abs(end - p).max() < 0.05 for p in poses[-8:]) for end in ends])
            here = (round(output.pose[0] / 0.05), round(output.pose[1] / 0.05))
            open_moves = allowed_from_output(output, SHIELD_CLEARANCE_M) & ~back
            open_moves &= np.array([(*here, a) not in refused for a in range(4)])
            if back[move.action]:
                count += 1
                assert not (no_revisit_steps and open_moves.any()), f"flown back to {ends[move.action]}"
            output = mapper.step(move.action)
            if output.collision:
                refused.add((*here, move.action))
        return count
    assert revisits(0) > 10 and revisits(8) < revisits(0)


def test_the_shipped_model_is_served_under_the_rules_it_was_trained_with():
    """explore_node's agent asks policy_server_node, which does not know the robot's poses: its own
    no_revisit_steps must be the shipped model's, which the default rules are too."""
    from mav_explore_missions.explore_node import NO_REVISIT_STEPS
    from mav_explore_rl.env_config import EnvConfig
    from mav_explore_rl.checkpoints import load_policy
    shipped = load_policy(Path(mav_explore_rl.__file__).parent / "models" / "dqn.pt")
    rules = EnvConfig()
    assert shipped.no_revisit_steps == NO_REVISIT_STEPS == rules.no_revisit_steps
    assert (shipped.trail_steps, shipped.no_reverse) == (rules.trail_steps, rules.no_reverse)


def test_the_mission_s_dqn_agent_never_tries_again_a_move_refused_from_where_it_stands():
    """A move the shield allows can still collide (an obstacle within the mapper's margin); the shipped policy,
    masked for one step only, flew two such moves in turn from spawn 0 of aws_small_warehouse_002 (2,986
    collisions in 3,000 steps). Remembered by place, each is refused once."""
    from mav_explore_mapper.simulation import SimulatedMapper
    from mav_explore_mapper.worlds import make_world
    from mav_explore_missions.agents import DQNAgent
    from mav_explore_rl.checkpoints import load_policy
    agent = DQNAgent(load_policy(Path(mav_explore_rl.__file__).parent / "models" / "dqn.pt"))
    mapper = SimulatedMapper()
    output, move, tried = mapper.reset(0, make_world(f"map:{MAPS}/aws_small_warehouse_002/map.yaml")), None, set()
    for _ in range(200):
        agent.observe(output, move)
        move = agent.act(None, output.pose[:2])
        output = mapper.step(move.action)
        if output.collision:
            place = (round(output.pose[0] / 0.05), round(output.pose[1] / 0.05), move.action)
            assert place not in tried, f"move {move.action} refused again from {output.pose[:2]}"
            tried.add(place)
    assert tried, "the trap must have been met for the test to mean anything"
