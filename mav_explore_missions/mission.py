"""A whole exploration mission, ROS-free: the local agent moves until it is stuck (no discoveries for
`stuck_steps` steps in a row, or `stuck_collisions` collisions in a row), then the global planner flies a plan
on the move lattice and local exploration resumes.

A mission ends when no reachable frontier is left (`no_reachable_frontier`), when only blacklisted ones are
(`only_blacklisted_frontiers`: not complete, and said so), or at its step or distance budget (`step_budget`,
`distance_budget`); it never ends as complete while a reachable frontier remains. Without a global planner the
frontiers are checked every `check_every` steps (a lattice over the whole known map: kept out of the agent's
decision time). `return_home` flies back to the start at the end; `pause` / `resume` are the caller's: a
mission only moves when `step` is called.

The mapper is anything with `step(action, magnitude) -> StepOutput` and `known_map() -> KnownMap`: the
simulated mapper in-process (SimulatedIO), or mapper_node over ROS (explore_node).
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from mav_explore_mapper.commands import ACTION_DIRECTIONS, StepOutput
from mav_explore_mapper.known_map import KnownMap
from mav_explore_mapper.simulation import SimulatedMapper
from mav_explore_missions.agents import FrontierAgent
from mav_explore_planning.lattice import Move
from mav_explore_planning.planners import NO_REACHABLE_FRONTIER, ONLY_BLACKLISTED_FRONTIERS, FrontierPlanner, Plan
from mav_explore_ros.settings import check_settings, setting

STEP_BUDGET, DISTANCE_BUDGET = "step_budget", "distance_budget"
MISSION_PLANNER = "frontier"  # the global planner of a mission that names none (decision 0014)


@dataclass(frozen=True)
class MissionConfig:
    max_steps: int = setting(3000, "the mission step budget: moves before a mission ends at `step_budget`", 1, 10**7)
    max_distance_m: float = setting(0.0, "distance budget in metres (0: none)", 0.0, 1e6)
    # 3, not the thesis' 10: with the frontier planner a stuck DQN handed over after 3 idle steps reached 90 % on the
    # suite in 0.99x the frontier baseline's median steps, after 10 in 1.23x with best-position (most of its idle
    # steps were the wait; docs/experiments/mission-handover.md). With best-position, 3 mostly adds barren plans.
    stuck_steps: int = setting(3, "steps without discoveries before the global planner takes over", 1, 10**6)
    stuck_collisions: int = setting(3, "collisions in a row before the global planner takes over", 1, 10**6)
    check_every: int = setting(25, "steps between frontier checks when there is no global planner", 1, 10**6)
    return_home: bool = setting(False, "fly back to the start when the mission ends")

    def __post_init__(self) -> None:
        check_settings(self, "mission setting")


@dataclass
class MissionResult:
    coverage: list[float] = field(default_factory=list)  # after every step, the start included
    path: list[tuple[float, float]] = field(default_factory=list)
    decision_ms: list[float] = field(default_factory=list)  # the local agent's decisions
    distance_m: float = 0.0
    collisions: int = 0
    planner_calls: int = 0  # of the global planner and of an agent that plans
    end_reason: str = ""
    sources: list[str] = field(default_factory=list)  # each step's: "local", or the kind of the plan it flew

    def planned_segments(self) -> list[tuple[int, int, str]]:
        """(first step, last step, plan kind) of every run of steps flown from a global plan (steps from 1)."""
        segments: list[tuple[int, int, str]] = []
        for step, source in enumerate(self.sources, start=1):
            if source == "local":
                continue
            if segments and segments[-1][1] == step - 1 and segments[-1][2] == source:
                segments[-1] = (segments[-1][0], step, source)
            else:
                segments.append((step, step, source))
        return segments

    @property
    def steps(self) -> int:
        return len(self.coverage) - 1


class SimulatedIO:
    """The in-process simulated mapper as a mission's mapper."""

    def __init__(self, mapper: SimulatedMapper):
        self.mapper = mapper

    def step(self, action: int, magnitude: float) -> StepOutput:
        return self.mapper.step(action, magnitude)

    def known_map(self) -> KnownMap:
        grid, origin = self.mapper.known_map()
        return KnownMap(grid, origin, self.mapper.config.resolution)


class SubmapMosaic:
    """The known map of a mapper that is only seen through its answers (over ROS): every answer's submap pasted
    at its place, the grid grown when a submap falls outside it. The mapper changes its map only within sensor
    range of the robot, well inside a submap, so the mosaic is the mapper's known map as of the last answer."""

    def __init__(self, resolution: float):
        self.resolution = resolution
        self.grid: np.ndarray | None = None
        self.origin = np.zeros(2)

    def paste(self, output: StepOutput) -> None:
        res = self.resolution
        rows, cols = output.occupancy.shape
        corner = np.asarray(output.submap_origin, dtype=np.float64)
        if self.grid is None:
            self.grid, self.origin = output.occupancy.copy(), corner.copy()
            return
        offset = np.rint((corner - self.origin) / res).astype(int)  # (columns, rows) of the submap's corner
        low = np.minimum(offset, 0)
        high = np.maximum(offset + (cols, rows), (self.grid.shape[1], self.grid.shape[0]))
        if low.any() or (high > (self.grid.shape[1], self.grid.shape[0])).any():
            grown = np.zeros((high[1] - low[1], high[0] - low[0]), dtype=self.grid.dtype)
            grown[-low[1]:-low[1] + self.grid.shape[0], -low[0]:-low[0] + self.grid.shape[1]] = self.grid
            self.grid, self.origin, offset = grown, self.origin + low * res, offset - low
        self.grid[offset[1]:offset[1] + rows, offset[0]:offset[0] + cols] = output.occupancy

    def known_map(self) -> KnownMap:
        return KnownMap(self.grid, (float(self.origin[0]), float(self.origin[1])), self.resolution)


class FlownMove:
    """A move flown by a robot's own controller (live mode), followed through the positions the mapper reports:
    arrived within `tolerance` of the goal, or stopped short (no progress over `settle` reports: the controller
    refused the rest, which counts as a collision). New voxels add up over the reports."""

    def __init__(self, start, action: int, length: float, tolerance: float, settle: int):
        self.goal = np.asarray(start, dtype=np.float64) + ACTION_DIRECTIONS[int(action)] * length
        self.tolerance, self.settle = tolerance, settle
        self.new_voxels, self._still, self._last = 0, 0, None

    def report(self, output: StepOutput) -> StepOutput | None:
        """The move's answer once it is over (collision set when stopped short), else None."""
        self.new_voxels += output.new_voxels
        position = np.array(output.pose[:2])
        arrived = np.hypot(*(position - self.goal)) <= self.tolerance
        moved = self._last is None or np.hypot(*(position - self._last)) >= 1e-3
        self._still, self._last = 0 if moved else self._still + 1, position
        if arrived or self._still >= self.settle:
            return dataclasses.replace(output, new_voxels=self.new_voxels, collision=not arrived)
        return None


class Mission:
    def __init__(self, io, agent, planner: FrontierPlanner | None, config: MissionConfig, first: StepOutput,
                 needed_clearance: float):
        self.io, self.agent, self.planner, self.config = io, agent, planner, config
        self.checker = planner or FrontierPlanner(needed_clearance)
        self.result = MissionResult(coverage=[first.coverage], path=[tuple(first.pose[:2])])
        self.start = np.array(first.pose[:2])
        self.position = self.start.copy()
        self.plan: Plan | None = None
        self.history: list[tuple[float, float, int]] = []
        self.idle_steps = self.collisions_in_a_row = 0
        # An agent that plans itself (frontier) travels without discovering, checks the frontiers itself, and
        # counts its plans in the mission's planner calls.
        self._agent_plans = isinstance(agent, FrontierAgent)
        self._global_planner_calls = 0
        self.agent.observe(first, None)

    @property
    def done(self) -> bool:
        return bool(self.result.end_reason) and self.plan is None

    def run(self, on_step=None) -> MissionResult:
        while not self.done:
            self.step()
            if on_step is not None:
                on_step(self)
        return self.result

    def step(self) -> None:
        """One move: from the global plan being followed, else from the local agent."""
        if self.done:
            raise RuntimeError(f"the mission has ended ({self.result.end_reason})")
        if self.plan is None and self.planner is not None and self._stuck():
            self._plan_globally()
            if self.done:
                return
        source = "local" if self.plan is None else self.plan.kind
        if self.plan is not None:
            move = self.plan.moves.pop(0)
        else:
            started = time.perf_counter()
            move = self.agent.act(self.io.known_map, self.position)
            self.result.decision_ms.append((time.perf_counter() - started) * 1e3)
            self._count_planner_calls()
            if move is None:
                self._end(self.agent.stopped or NO_REACHABLE_FRONTIER)
                return
        output = self.io.step(move.action, move.length)
        self.result.sources.append(source)
        self._record(move, output)
        if self.plan is not None:
            self._follow_up(move, output)
        self._check_end()

    # ---------------------------------------------------------------------------------------------- internals
    def _stuck(self) -> bool:
        """No discoveries for stuck_steps, or stuck_collisions collisions in a row. An agent flying a plan of its
        own (frontier) travels without discovering on the way: only collisions count for it (sending it back to
        a best position whenever it crossed explored space cost the baseline half its coverage)."""
        if self.collisions_in_a_row >= self.config.stuck_collisions:
            return True
        return not self._agent_plans and self.idle_steps >= self.config.stuck_steps

    def _count_planner_calls(self) -> None:
        self.result.planner_calls = self._global_planner_calls + (self.agent.planner_calls if self._agent_plans else 0)

    def _plan_globally(self) -> None:
        self._global_planner_calls += 1
        self._count_planner_calls()
        self.plan, reason = self.planner.plan(self.io.known_map(), self.position, self.history)
        if self.plan is None:
            self._end(reason)

    def _record(self, move: Move, output: StepOutput) -> None:
        before = self.position
        self.position = np.array(output.pose[:2])
        self.result.distance_m += float(np.hypot(*(self.position - before)))
        self.result.collisions += int(output.collision)
        self.result.coverage.append(output.coverage)
        self.result.path.append(tuple(self.position))
        self.history.append((float(self.position[0]), float(self.position[1]), int(output.new_voxels)))
        self.idle_steps = 0 if output.new_voxels > 0 else self.idle_steps + 1
        self.collisions_in_a_row = self.collisions_in_a_row + 1 if output.collision else 0
        self._last_from = before
        self.agent.observe(output, move)

    def _follow_up(self, move: Move, output: StepOutput) -> None:
        plan = self.plan
        if output.collision:
            self.checker.collided(self._last_from, move.action)
            self.plan = None
            if plan.kind != "home":
                self._plan_globally()
        elif not plan.moves:
            self.checker.arrived(self.io.known_map(), plan, self.position)
            self.plan = None
            self.idle_steps = self.collisions_in_a_row = 0

    def _check_end(self) -> None:
        c, r = self.config, self.result
        if r.end_reason:  # flying home: only the step budget still applies
            if r.steps >= c.max_steps:
                self.plan = None
            return
        if r.steps >= c.max_steps:
            self._end(STEP_BUDGET, home=False)
        elif c.max_distance_m and r.distance_m >= c.max_distance_m:
            self._end(DISTANCE_BUDGET, home=False)
        elif self.plan is None and not self._agent_plans and r.steps % c.check_every == 0:
            plan, reason = self.checker.plan(self.io.known_map(), self.position)
            if plan is None:
                self._end(reason)

    def _end(self, reason: str, home: bool = True) -> None:
        self.result.end_reason = reason
        self.plan = None
        if home and self.config.return_home and reason in (NO_REACHABLE_FRONTIER, ONLY_BLACKLISTED_FRONTIERS):
            self.plan = self.checker.plan_to(self.io.known_map(), self.position, self.start, "home")
            if self.plan is not None and not self.plan.moves:
                self.plan = None
