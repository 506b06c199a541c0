"""Planners that finish (issue 29): a mission that ends with reachable, observable space left is a premature end
whatever its end reason, and the frontier baseline crosses a narrow tunnel at an angle to the lattice."""
from __future__ import annotations

from mav_explore_mapper.worlds import make_world
from mav_explore_missions import evaluation
from mav_explore_missions.mission import DISTANCE_BUDGET, STEP_BUDGET, MissionConfig
from mav_explore_planning import frontiers
from mav_explore_planning.planners import NO_REACHABLE_FRONTIER, ONLY_BLACKLISTED_FRONTIERS


def test_an_end_with_only_blacklisted_frontiers_and_the_world_unseen_is_a_premature_end(monkeypatch):
    """Every frontier blacklisted from the start: the mission ends at once with reachable frontiers left, and the
    evaluation counts it as premature (only `no_reachable_frontier` was counted, so such ends went unflagged)."""
    monkeypatch.setattr(frontiers, "ATTEMPTS_ALLOWED", 0)
    entry, _, _ = evaluation.run_episode(make_world("office:seed=1"), "frontier", "none", 0,
                                         MissionConfig(max_steps=200))
    assert entry["end_reason"] == ONLY_BLACKLISTED_FRONTIERS and entry["final_coverage"] < 0.5
    assert entry["premature_end"]


def test_only_an_end_at_a_budget_is_never_premature():
    large = evaluation.PREMATURE_M2
    assert evaluation.premature_end(NO_REACHABLE_FRONTIER, large)
    assert evaluation.premature_end(ONLY_BLACKLISTED_FRONTIERS, large)
    assert not evaluation.premature_end(ONLY_BLACKLISTED_FRONTIERS, large / 2)
    assert not evaluation.premature_end(STEP_BUDGET, large) and not evaluation.premature_end(DISTANCE_BUDGET, large)


def test_the_frontier_baseline_crosses_a_narrow_tunnel_at_45_degrees():
    """mine:seed=2 from spawn 0 starts in a 1.2 m tunnel at about 45 degrees: its way on passes only with less
    clearance than the robot's radius on the known walls (a voxel thicker than the true ones, and staircased).
    One such plan collided at a dead end first, and the mission-wide stop on such plans ended the mission there
    at 0.08 coverage as complete; with the stop kept to the moves that collided it explores the whole mine."""
    entry, path, _ = evaluation.run_episode(make_world("mine:seed=2"), "frontier", "none", 0, MissionConfig())
    assert entry["final_coverage"] > 0.95 and not entry["premature_end"]
    assert entry["end_reason"] == NO_REACHABLE_FRONTIER
