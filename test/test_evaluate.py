"""`mav-explore evaluate` as a user runs it: the installed command, real maps from ../shared/maps, the JSON it
writes, the pictures, and a bad world spec refused before any episode runs."""
from __future__ import annotations

import json
import subprocess

import numpy as np

import pytest
import torch

from mav_explore_cli.processes import ros2_run_path
from mav_explore_mapper.cells import FREE, OCCUPIED, UNKNOWN
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.simulation import SimulatedMapper
from mav_explore_mapper.worlds import make_world
from mav_explore_missions.evaluation import PREMATURE_M2, SHARED_MAPS, collision_rule, largest_unobserved_m2
from mav_explore_planning.lattice import Move
from mav_explore_rl.checkpoints import policy_checkpoint
from mav_explore_rl.learner import DQNLearner
from mav_explore_rl.learner_config import LearnerConfig

MAZE = SHARED_MAPS / "turtlebot4_maze" / "maze.yaml"
EPISODE_KEYS = {"world", "seed", "coverage", "final_coverage", "steps_to_90", "distance_m", "collisions",
                "planner_calls", "decision_ms_p50", "largest_unobserved_m2", "premature_end", "collisions_by_rule",
                "step_sources", "step_sources_to_90"}
SUMMARY_KEYS = {"mean_final_coverage", "median_steps_to_90", "collisions_per_100_steps", "premature_ends",
                "collisions_by_rule", "decision_ms_p50", "step_sources", "step_sources_to_90"}


def evaluate(*args) -> subprocess.CompletedProcess:
    return subprocess.run([ros2_run_path("mav-explore"), "evaluate", *map(str, args)], capture_output=True,
                          text=True, timeout=600)


def check_result(result: dict, agent: str, episodes: int, max_steps: int) -> None:
    assert result["agent"] == agent and len(result["episodes"]) == episodes
    for episode in result["episodes"]:
        assert EPISODE_KEYS <= set(episode)
        coverage = episode["coverage"]
        assert len(coverage) == episode["steps"] + 1 <= max_steps + 1
        assert all(0.0 <= c <= 1.0 for c in coverage)
        assert all(b >= a for a, b in zip(coverage, coverage[1:])), "coverage decreased"
        assert episode["final_coverage"] == coverage[-1]
        reached = [k for k, c in enumerate(coverage) if c >= 0.9]
        assert episode["steps_to_90"] == (reached[0] if reached else None)
        assert sum(episode["collisions_by_rule"].values()) == episode["collisions"]
        steps = episode["step_sources"]
        assert steps["local"]["steps"] + steps["planner"]["steps"] == episode["steps"]
        assert episode["premature_end"] == (episode["end_reason"] not in ("step_budget", "distance_budget")
                                            and episode["largest_unobserved_m2"] >= PREMATURE_M2)
    assert SUMMARY_KEYS <= set(result["summary"])
    assert result["summary"]["premature_ends"] == sum(e["premature_end"] for e in result["episodes"])
    finals = [e["final_coverage"] for e in result["episodes"]]
    assert result["summary"]["mean_final_coverage"] == pytest.approx(sum(finals) / len(finals), abs=1e-4)
    kinds = {e["world"].partition(":")[0] for e in result["episodes"]}
    assert set(result["by_kind"]) == kinds
    by_kind = [k["step_sources"] for k in result["by_kind"].values()]
    assert sum(k["local_steps"] + k["planner_steps"] for k in by_kind) == sum(e["steps"] for e in result["episodes"])


def test_agents_on_a_real_map_share_their_coverage_plot(tmp_path):
    plots = tmp_path / "plots"
    frontier = evaluate("--agent", "frontier", "--worlds", f"map:{MAZE}", "rooms:seed=3", "--max-steps", 1200,
                        "--json", tmp_path / "frontier.json", "--plots", plots)
    assert frontier.returncode == 0, frontier.stdout + frontier.stderr
    result = json.loads((tmp_path / "frontier.json").read_text())
    check_result(result, "frontier", 2, 1200)
    table = frontier.stdout.splitlines()  # where the steps went: a row per episode, then per world kind
    assert table[0] == "where the steps went, whole missions:"
    assert table[1].split()[:4] == ["episode", "coverage", "to", "90"]
    assert table[2].startswith("turtlebot4_maze/maze #0") and table[3].startswith("rooms:seed=3 #0")
    assert table[4].startswith("map (all)") and table[5].startswith("rooms (all)")
    assert table[6] == "where the steps went, up to 90 % coverage:"
    maze = result["episodes"][0]
    assert maze["world"] == f"map:{MAZE}" and maze["final_coverage"] >= 0.9 and maze["steps_to_90"] is not None
    assert maze["end_reason"] == "no_reachable_frontier" and not maze["premature_end"]
    random = evaluate("--agent", "random", "--global-planner", "best-position", "--worlds", f"map:{MAZE}",
                      "--max-steps", 300, "--episodes", 2, "--seed", 5, "--json", tmp_path / "random.json",
                      "--plots", plots)
    assert random.returncode == 0, random.stdout + random.stderr
    result = json.loads((tmp_path / "random.json").read_text())
    check_result(result, "random", 2, 300)
    assert [e["seed"] for e in result["episodes"]] == [5, 6]
    curves = json.loads((plots / "curves.json").read_text())
    assert set(curves["turtlebot4_maze/maze"]) == {"frontier (seed 0)", "random + best-position (seed 5)",
                                                   "random + best-position (seed 6)"}
    pictures = {p.name for p in plots.glob("*.png")}
    assert {"coverage_turtlebot4_maze_maze.png", "coverage_rooms_seed_3.png", "steps_frontier.png",
            "steps_random_best_position.png"} <= pictures
    assert len([p for p in pictures if p.startswith("trajectory_")]) == 4
    assert all((plots / p).stat().st_size > 10_000 for p in pictures)


def test_an_end_as_complete_with_observable_space_left_is_premature(tmp_path, monkeypatch):
    """A mission told 'complete' by a planner that sees no frontier at all (the bug the check is for) is caught;
    the unobserved patch is measured against the ground truth."""
    mapper = SimulatedMapper()
    mapper.reset(seed=0, world=make_world("rooms:seed=3"))
    assert largest_unobserved_m2(mapper) > 100.0  # one scan: most of the rooms are still to be seen
    from mav_explore_missions import evaluation
    from mav_explore_missions.agents import FrontierAgent
    from mav_explore_missions.mission import MissionConfig
    monkeypatch.setattr(FrontierAgent, "act", lambda self, known_map, position: None)  # "nothing left" at once
    entry, _, _ = evaluation.run_episode(make_world("rooms:seed=3"), "frontier", "none", 0, MissionConfig())
    assert entry["end_reason"] == "no_reachable_frontier" and entry["premature_end"]
    assert evaluation.summary([entry])["premature_ends"] == 1


@pytest.mark.parametrize("x, rule", [(2.6, "escape_near_the_robot"), (2.52, "radius_without_margin"),
                                     (2.48, "half_voxel_allowance"), (2.2, "isolated_voxel_flown_through"),
                                     (1.2, "unknown_voxel"), (0.42, "not_on_the_known_map")])
def test_a_collision_is_put_down_to_the_clearance_rule_that_let_its_move_through(x, rule):
    """A wall from x = 2.8 m (its half-voxel cells' centres from x = 2.85 m), a lone occupied voxel at
    x = 1.8-2.0 m and an unknown one at x = 0.8-1.0 m (both y = 2.0-2.2 m); a 1 m move up from y = 1.5 m at `x`:
    the rule is the first that the move's smallest clearance passes."""
    known = np.full((30, 30), FREE, dtype=np.uint8)
    known[:, 14:16] = OCCUPIED
    known[10, 9] = OCCUPIED
    known[10, 4] = UNKNOWN
    assert collision_rule(known, 0.2, (x, 1.5), Move(0, 1.0), MapperConfig()) == rule


def write_model(path) -> None:
    path.parent.mkdir(parents=True)
    torch.save(policy_checkpoint(DQNLearner(LearnerConfig())), path)


def test_two_models_evaluated_into_one_folder_keep_their_own_curves_and_trajectories(tmp_path):
    plots = tmp_path / "plots"
    for run in ("run_a", "run_b"):
        write_model(tmp_path / run / "model.pt")
        done = evaluate("--agent", "dqn", "--model", tmp_path / run / "model.pt", "--global-planner", "best-position",
                        "--worlds", "rooms:seed=3", "--max-steps", 30, "--json", tmp_path / f"{run}.json",
                        "--plots", plots)
        assert done.returncode == 0, done.stdout + done.stderr
    curves = json.loads((plots / "curves.json").read_text())
    assert set(curves["rooms:seed=3"]) == {"dqn (run_a/model.pt) + best-position (seed 0)",
                                           "dqn (run_b/model.pt) + best-position (seed 0)"}
    trajectories = sorted(p.name for p in plots.glob("trajectory_*.png"))
    assert len(trajectories) == 2 and "run_a" in trajectories[0] and "run_b" in trajectories[1]


def test_the_dqn_agent_runs_a_model_of_mav_explore_train(tmp_path):
    model = tmp_path / "model.pt"
    torch.save(policy_checkpoint(DQNLearner(LearnerConfig())), model)
    run = evaluate("--agent", "dqn", "--model", model, "--worlds", "rooms:seed=3", "--max-steps", 60,
                   "--json", tmp_path / "dqn.json")
    assert run.returncode == 0, run.stdout + run.stderr
    check_result(json.loads((tmp_path / "dqn.json").read_text()), "dqn", 1, 60)


def test_the_handover_to_the_global_planner_is_set_on_the_command_line(tmp_path):
    """--stuck-steps and --stuck-collisions (MissionConfig's fields): set out of reach, no step is the planner's;
    the JSON says what the missions flew with; a value out of range is refused, naming the setting."""
    run = evaluate("--agent", "random", "--global-planner", "best-position", "--worlds", "rooms:seed=3",
                   "--max-steps", 200, "--stuck-steps", 10**6, "--stuck-collisions", 10**6,
                   "--json", tmp_path / "never.json")
    assert run.returncode == 0, run.stdout + run.stderr
    result = json.loads((tmp_path / "never.json").read_text())
    assert result["mission"]["stuck_steps"] == result["mission"]["stuck_collisions"] == 10**6
    episode = result["episodes"][0]
    assert episode["step_sources"]["planner"]["steps"] == 0 and episode["planned_segments"] == []
    assert episode["step_sources"]["local"]["steps"] == episode["steps"] == 200
    run = evaluate("--agent", "random", "--worlds", "rooms:seed=3", "--stuck-steps", 0, "--json", tmp_path / "o.json")
    assert run.returncode == 2 and "'stuck_steps' = 0 is outside its range" in run.stdout, run.stdout + run.stderr


def test_a_world_that_cannot_be_loaded_fails_before_any_episode(tmp_path):
    run = evaluate("--agent", "frontier", "--worlds", "rooms:seed=3", "map:/nonexistent/floor.yaml",
                   "--json", tmp_path / "out.json")
    assert run.returncode == 2
    assert "/nonexistent/floor.yaml" in run.stdout and "episode/s" not in run.stderr
    assert not (tmp_path / "out.json").exists()
    truncated = tmp_path / "model.pt"
    truncated.write_bytes(b"PK\x03\x04 not a whole checkpoint")
    run = evaluate("--agent", "dqn", "--model", truncated, "--worlds", "rooms:seed=3", "--json", tmp_path / "o.json")
    assert run.returncode == 2 and str(truncated) in run.stdout


def test_the_steps_flown_from_a_global_plan_are_recorded_and_drawn_in_their_own_colour(tmp_path):
    from mav_explore_rl import reports
    from mav_explore_missions import evaluation
    from mav_explore_missions.mission import MissionConfig, MissionResult
    result = MissionResult(sources=["local", "best-position", "best-position", "local", "frontier", "home"])
    assert result.planned_segments() == [(2, 3, "best-position"), (5, 5, "frontier"), (6, 6, "home")]
    world = make_world("rooms:seed=3")
    entry, path, known = evaluation.run_episode(world, "random", "best-position", 0, MissionConfig(max_steps=300))
    segments = entry["planned_segments"]
    assert segments and all(1 <= first <= last <= entry["steps"] for first, last, _ in segments)
    assert {kind for _, _, kind in segments} <= {"best-position", "frontier", "home"}
    picture = reports.trajectory_plot(world, known.grid, known.origin, known.resolution, np.array(path),
                                      tmp_path / "t.png", segments=segments)
    assert picture.read_bytes()[:4] == b"\x89PNG"


def episode(world: str, seed: int, coverage: float, steps_to_90: int | None) -> dict:
    return {"world": world, "seed": seed, "final_coverage": coverage, "steps_to_90": steps_to_90}


def test_per_world_counts_the_worlds_reached_beaten_tied_and_no_later(tmp_path):
    """World a: reached, beats random, later than the baseline once; b: a tie with random won by 110 steps against
    170, no later from both spawns; c: not reached from spawn 0 and below random; d: reached from both spawns,
    where the baseline reaches 90 % from spawn 1 only, later: no later than the baseline; e: reached from spawn 1
    only, the baseline neither from spawn 0: not no later, that episode not counted."""
    agent = [episode("a", 0, 0.95, 100), episode("a", 1, 0.92, 200), episode("b", 0, 1.0, 50),
             episode("b", 1, 1.0, 60), episode("c", 0, 0.6, None), episode("c", 1, 0.95, 300),
             episode("d", 0, 0.95, 40), episode("d", 1, 0.96, 45), episode("e", 0, 0.7, None),
             episode("e", 1, 0.95, 30)]
    random = [episode("a", 0, 0.5, None), episode("a", 1, 0.4, None), episode("b", 0, 1.0, 80),
              episode("b", 1, 0.998, 90), episode("c", 0, 0.8, None), episode("c", 1, 0.8, None),
              episode("d", 0, 0.5, None), episode("d", 1, 0.5, None), episode("e", 0, 0.5, None),
              episode("e", 1, 0.5, None)]
    baseline = [episode("a", 0, 1.0, 150), episode("a", 1, 1.0, 150), episode("b", 0, 1.0, 60),
                episode("b", 1, 1.0, 70), episode("c", 0, 1.0, 100), episode("c", 1, 0.85, None),
                episode("d", 0, 0.85, None), episode("d", 1, 0.95, 50), episode("e", 0, 0.6, None),
                episode("e", 1, 0.95, 60)]
    paths = []
    for name, episodes in (("agent", agent), ("random", random), ("baseline", baseline)):
        paths.append(tmp_path / f"{name}.json")
        paths[-1].write_text(json.dumps({"episodes": episodes}))
    run = subprocess.run([ros2_run_path("mav-explore"), "per-world", str(paths[0]), "--random", str(paths[1]),
                          "--baseline", str(paths[2])], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    result = json.loads(run.stdout)
    assert {k: v for k, v in result.items() if k != "per_world"} == {
        "worlds": 5, "reaching_90": 3, "beating_random": 3, "ties_with_random": 1, "ties_won_by_steps_to_90": 1,
        "episodes_both_reach_90": 6, "median_steps_to_90_ratio": round(55 / 65, 3),
        "episodes_no_later_than_baseline": 7, "worlds_no_later_than_baseline": 2}
    assert [r["world"] for r in result["per_world"] if r["no_later_than_baseline"]] == ["b", "d"]
    # Not the same episodes: refused, naming what to make equal; a file that is not an evaluation: refused too.
    paths[2].write_text(json.dumps({"episodes": baseline[:-1]}))
    run = subprocess.run([ros2_run_path("mav-explore"), "per-world", str(paths[0]), "--random", str(paths[1]),
                          "--baseline", str(paths[2])], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "did not fly the same episodes" in run.stdout, run.stdout + run.stderr
    paths[2].write_text("{not json")
    run = subprocess.run([ros2_run_path("mav-explore"), "per-world", str(paths[0]), "--random", str(paths[1]),
                          "--baseline", str(paths[2])], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "is not an evaluation of mav-explore evaluate" in run.stdout, run.stdout
    assert "Traceback" not in run.stdout + run.stderr
