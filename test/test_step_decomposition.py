"""Where a mission's steps go (evaluate's `step_sources`): a crafted episode whose every count is known, and seeded
missions whose decomposition adds up against what the episode records elsewhere (its coverage, its plans, its
collisions). In-process, no ROS."""
from __future__ import annotations

import pytest

from mav_explore_mapper.worlds import make_world
from mav_explore_missions import evaluation
from mav_explore_missions.mission import MissionConfig


def test_a_crafted_episode_decomposes_as_counted_by_hand():
    """Steps: 1 local to a new cell, discovering; 2 local back to the start, idle; 3 planner to a new cell, idle;
    4 planner back to the start, discovering (a revisit); 5 local, a collision (it stays: a revisit), idle; 6 home
    to step 1's cell (a revisit), idle; 7 local to a new cell, idle. Positions off the 0.5 m lattice by less than
    a quarter move count as its cell. The plans of steps 3-4 and 6 each came after one local idle step (the
    handover's wait: 2), and after each the local agent found nothing (step 5; step 7, the end): both barren.
    Discoveries at 0 (the start), 1 and 4: gaps 1 and 3; the idle runs are 2-3 and 5-7, the later one the
    longest, at the end of the mission (not a gap: nothing was found after it)."""
    sources = ["local", "local", "best-position", "best-position", "local", "home", "local"]
    new_voxels = [5, 0, 0, 3, 0, 0, 0]
    path = [(1.0, 2.0), (1.53, 2.0), (1.0, 2.02), (1.0, 2.5), (1.0, 2.0), (1.0, 2.0), (1.5, 2.0), (1.5, 2.5)]
    decomposition = evaluation.step_decomposition(sources, new_voxels, path, 0.5)
    assert decomposition == {"local": {"steps": 4, "idle": 3, "revisits": 2},
                             "planner": {"steps": 3, "idle": 2, "revisits": 2}, "handover_wait": 2,
                             "plans": 2, "barren_plans": 2, "discoveries": 3, "gap_median": 2.0, "gap_max": 3,
                             "longest_idle_run": {"first_step": 5, "steps": 3, "local": 2, "planner": 1}}
    assert evaluation.runs_of([voxels == 0 for voxels in new_voxels]) == [(2, 3), (5, 7)]
    quiet = evaluation.step_decomposition(["local"] * 2, [0, 0], [(0.0, 0.0), (0.5, 0.0), (1.0, 0.0)], 0.5)
    assert quiet["discoveries"] == 1 and quiet["gap_median"] is None and quiet["gap_max"] is None
    assert quiet["longest_idle_run"] == {"first_step": 1, "steps": 2, "local": 2, "planner": 0}
    # a plan after which the local agent discovers (step 4) is not barren; the wait before plan 2 was cut by it
    found = evaluation.step_decomposition(["local", "frontier", "local", "local", "frontier", "local"],
                                          [0, 0, 0, 4, 0, 0], [(0.5 * k, 0.0) for k in range(7)], 0.5)
    assert (found["plans"], found["barren_plans"], found["handover_wait"]) == (2, 1, 1)
    summed = evaluation.steps_summary([decomposition, quiet])
    assert summed["local_steps"] == 6 and summed["planner_idle"] == 2 and summed["local_revisits"] == 2
    assert (summed["handover_wait"], summed["plans"], summed["barren_plans"]) == (2, 2, 2)
    assert summed["local_steps_share"] == pytest.approx(6 / 9, abs=1e-4)
    assert (summed["gap_median"], summed["gap_max"]) == (2.0, 3)
    assert summed["longest_idle_run"] == decomposition["longest_idle_run"]


def check_adds_up(entry: dict, decomposition: dict, steps: int) -> None:
    local, planner = decomposition["local"], decomposition["planner"]
    assert local["steps"] + planner["steps"] == steps
    for counts in (local, planner):
        assert 0 <= counts["idle"] <= counts["steps"] and 0 <= counts["revisits"] <= counts["steps"]
    idle = local["idle"] + planner["idle"]
    assert decomposition["discoveries"] == steps - idle + 1  # the start's scan, and every step that found voxels
    coverage = entry["coverage"][:steps + 1]
    assert idle <= sum(b == a for a, b in zip(coverage, coverage[1:]))  # a step that raised coverage found voxels
    run = decomposition["longest_idle_run"]
    assert run["local"] + run["planner"] == run["steps"] <= idle
    assert decomposition["handover_wait"] <= local["idle"]
    assert decomposition["barren_plans"] <= decomposition["plans"] <= planner["steps"]
    if steps == entry["steps"]:  # the whole episode: its idle runs are the idle steps
        assert sum(last - first + 1 for first, last in entry["idle_runs"]) == idle
        assert max((last - first + 1 for first, last in entry["idle_runs"]), default=0) == run["steps"]
    if decomposition["gap_max"] is not None:
        assert 1 <= decomposition["gap_median"] <= decomposition["gap_max"] <= run["steps"] + 1


def test_a_seeded_mission_decomposition_adds_up():
    entry, _, _ = evaluation.run_episode(make_world("rooms:seed=3"), "random", "best-position", 0,
                                         MissionConfig(max_steps=300))
    decomposition = entry["step_sources"]
    check_adds_up(entry, decomposition, entry["steps"])
    planned = sum(last - first + 1 for first, last, _ in entry["planned_segments"])
    assert decomposition["planner"]["steps"] == planned > 0
    # the handover waits at most stuck_steps local idle steps before each plan
    assert 0 < decomposition["handover_wait"] <= MissionConfig().stuck_steps * len(entry["planned_segments"])
    assert 0 < decomposition["plans"] <= len(entry["planned_segments"])
    # a collision leaves the robot where it was: every collided step is a revisit
    assert decomposition["local"]["revisits"] + decomposition["planner"]["revisits"] >= entry["collisions"] > 0
    assert entry["step_sources_to_90"] is None and entry["steps_to_90"] is None
    summed = evaluation.summary([entry])["step_sources"]
    assert summed["local_steps"] + summed["planner_steps"] == entry["steps"]
    assert summed["local_steps_share"] + summed["planner_steps_share"] == pytest.approx(1.0, abs=1e-3)


def test_the_steps_up_to_90_percent_are_decomposed_apart_and_kinds_summarised_apart():
    small = evaluation.run_episode(make_world("rooms:seed=0,width=12,height=8"), "frontier", "none", 0,
                                   MissionConfig(max_steps=400))[0]
    assert small["steps_to_90"] is not None and small["steps_to_90"] < small["steps"]
    check_adds_up(small, small["step_sources_to_90"], small["steps_to_90"])
    check_adds_up(small, small["step_sources"], small["steps"])
    assert small["step_sources"]["planner"]["steps"] == 0  # the frontier agent plans itself: local choices
    office = evaluation.run_episode(make_world("office:seed=3000"), "random", "best-position", 1,
                                    MissionConfig(max_steps=100))[0]
    kinds = evaluation.summary_by_kind([small, office, small])
    assert list(kinds) == ["rooms", "office"]
    assert kinds["rooms"]["step_sources"]["local_steps"] == 2 * small["steps"]
    assert kinds["office"] == evaluation.summary([office])
