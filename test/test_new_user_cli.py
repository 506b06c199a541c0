"""The command line as a new user meets it: an option spelt wrong or shortened is refused with the usage of the
command it was given to, `evaluate` takes a run folder as `compare` does, the torch paths say their thread count,
and two demos of the same world and seed fly the same mission and say so, beside the frontier baseline."""
from __future__ import annotations

import json
import subprocess

import pytest
import torch

from conftest import MAPS, REPO, ros2_run_path
from mav_explore_rl.checkpoints import policy_checkpoint
from mav_explore_rl.learner import DQNLearner
from mav_explore_rl.learner_config import LearnerConfig


def mav_explore(*args, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([ros2_run_path("mav-explore"), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def test_a_shortened_option_is_refused_before_anything_runs(tmp_path):
    # `--max-step` for `--max-steps`: argparse took it silently, and a typo could start a run
    run = mav_explore("evaluate", "--agent", "frontier", "--worlds", "rooms:seed=3", "--max-step", 5,
                      "--json", tmp_path / "out.json")
    assert run.returncode == 2, run.stdout + run.stderr
    assert "mav-explore evaluate: error: unrecognized arguments: --max-step 5" in run.stderr
    assert not (tmp_path / "out.json").exists()


@pytest.mark.parametrize("argv, usage", [
    (("train", "--stpes", "3000"), "usage: mav-explore train [-h]"),
    (("launch", "--bogus", "x"), "usage: mav-explore launch [-h]"),
    (("bag", "info", "--bogus", "some_bag"), "usage: mav-explore bag info [-h]")])
def test_a_misspelt_option_prints_the_usage_of_its_command(argv, usage):
    run = mav_explore(*argv)
    assert run.returncode == 2, run.stdout + run.stderr
    assert run.stderr.startswith(usage), run.stderr
    assert f"{usage[len('usage: '):-len(' [-h]')]}: error: unrecognized arguments: --" in run.stderr


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    """A run folder as mav-explore train leaves it, its model.pt an untrained network."""
    folder = tmp_path_factory.mktemp("run_a")
    torch.save(policy_checkpoint(DQNLearner(LearnerConfig())), folder / "model.pt")
    return folder


def test_evaluate_takes_a_run_folder_and_says_its_torch_threads(tmp_path, run_folder):
    run = mav_explore("evaluate", "--agent", "dqn", "--model", run_folder, "--worlds", "rooms:seed=3",
                      "--max-steps", 20, "--threads", 2, "--json", tmp_path / "dqn.json")
    assert run.returncode == 0, run.stdout + run.stderr
    assert "mav-explore evaluate: torch uses 2 threads (--threads)" in run.stdout
    assert json.loads((tmp_path / "dqn.json").read_text())["model"] == str(run_folder / "model.pt")
    run = mav_explore("evaluate", "--agent", "dqn", "--model", run_folder, "--worlds", "rooms:seed=3",
                      "--max-steps", 20, "--json", tmp_path / "dqn.json")
    assert "mav-explore evaluate: torch uses 1 thread (--threads)" in run.stdout  # the default
    empty = tmp_path / "empty_run"
    empty.mkdir()
    run = mav_explore("evaluate", "--agent", "dqn", "--model", empty, "--worlds", "rooms:seed=3",
                      "--json", tmp_path / "none.json")
    assert run.returncode == 2 and f"'{empty}' is a folder without model.pt" in run.stdout, run.stdout
    assert not (tmp_path / "none.json").exists()


def test_compare_says_its_torch_threads(tmp_path, run_folder):
    run = mav_explore("compare", run_folder, "--no-baselines", "--kinds", "rooms", "--worlds", 1, "--spawns", 1,
                      "--threads", 1, "--out", tmp_path / "compare.json", "--env", "max_episode_steps=20")
    assert run.returncode == 0, run.stdout + run.stderr
    assert "mav-explore compare: torch uses 1 thread (--threads)" in run.stdout


DEMO_WORLD = f"map:{MAPS / 'aws_small_house' / 'map.yaml'}"


@pytest.fixture(scope="module")
def two_demos(tmp_path_factory):
    """Two short demos of the same world and seed, one after the other: (their stdout, their summary.json)."""
    demos = []
    for _ in range(2):
        output = tmp_path_factory.mktemp("demo")
        run = mav_explore("demo", "--steps", 60, "--world", DEMO_WORLD, "--output", output)
        assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
        demos.append((run.stdout, json.loads((output / "summary.json").read_text()), output))
    return demos


def test_two_demos_fly_the_same_mission_and_say_which(two_demos):
    (first_out, first, _), (second_out, second, _) = two_demos
    line = first_out.splitlines()[-1]
    assert line == second_out.splitlines()[-1]
    # mapper_node starts episode 1 of --seed (0) itself; the mission's reset takes the next seed
    assert first["seed"] == second["seed"] == 1 and first["spawn"] == second["spawn"]
    assert set(first["spawn"]) == {"x", "y", "yaw"}
    assert (first["final_coverage"], first["collisions"]) == (second["final_coverage"], second["collisions"])
    spawn = first["spawn"]
    assert f"seed 1, spawn ({spawn['x']:.2f}, {spawn['y']:.2f}, yaw {spawn['yaw']:.2f})" in line
    assert f"coverage {first['final_coverage']:.3f}" in line and f"{first['collisions']} collisions" in line
    assert "the policy server on 1 torch thread (--threads)" in first_out


def test_the_demo_draws_and_names_the_frontier_baseline_from_the_same_spawn(two_demos):
    stdout, summary, output = two_demos[0]
    baseline = summary["baseline"]
    assert baseline["agent"] == "frontier" and 1 <= baseline["steps"] <= 60
    # the in-process mission from the seed the demo flew starts where the bag's step 0 is
    assert baseline["seed"] == summary["seed"]
    assert (baseline["spawn"]["x"], baseline["spawn"]["y"]) == (summary["spawn"]["x"], summary["spawn"]["y"])
    assert 0.0 < baseline["final_coverage"] <= 1.0
    line = stdout.splitlines()[-1]
    lead = summary["final_coverage"] - baseline["final_coverage"]
    assert (f"the frontier baseline from the same spawn: {baseline['final_coverage']:.3f} after "
            f"{baseline['steps']} steps") in line
    assert f"{'ahead' if lead > 0 else 'behind' if lead < 0 else 'level'} by {abs(lead):.3f}" in line
    assert (output / "coverage.png").read_bytes()[:4] == b"\x89PNG"
