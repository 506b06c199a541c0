"""The frontier baseline as a teacher on the learner's own action set: 0.5 m moves along the axes.

The mission's frontier agent flies plans on a 0.1 m lattice with short moves that line the robot up with a
passage; the DQN has only four 0.5 m moves, so demonstrations must be made of those. The teacher plans with the
same planner (planners.FrontierPlanner: the nearest reachable frontier on the known map) on a lattice of 0.5 m
anchored at the robot, so every move of a plan is one of the learner's actions, and flies the plan. It replans
when the plan is used up (an arrival at the frontier, which the planner's blacklist counts), when a move
collided, or when the allowed moves (the shield's; under no_reverse, not the move back) refuse the plan's
next move. A plan without moves (the frontier is beside the
robot, but the camera looks the other way) becomes one move toward the nearest frontier voxel, which turns the
camera to it; the arrival is counted, so a frontier that stays blacklists itself. With no reachable frontier
left it moves at random among the allowed moves. It reads the simulated mapper's whole known map, so it
teaches in-process (LocalTransport) only.
"""
from __future__ import annotations

import numpy as np

from mav_explore_mapper.known_map import KnownMap
from mav_explore_planning.frontiers import frontier_mask
from mav_explore_planning.planners import FrontierPlanner

MOVE_M = 0.5


class FrontierTeacher:
    def __init__(self, needed_clearance: float = 0.3, seed: int = 0):
        self.planner = FrontierPlanner(needed_clearance, spacing=MOVE_M)
        self.rng = np.random.default_rng(seed)
        self.plan = None
        self.stopped = ""

    def act(self, env, info) -> int:
        """The next move after `info` (the environment's last info: pose, collision, allowed moves)."""
        position = np.asarray(info["pose"][:2], dtype=np.float64)
        allowed = np.asarray(info["allowed"], dtype=bool)
        if self.plan is not None and info["collision"] and info["last_action"] >= 0:
            self.planner.collided(position, int(info["last_action"]))
            self.plan = None
        if self.plan is not None and not self.plan.moves:
            self.planner.arrived(env.transport.known_map(), self.plan, position)
            self.plan = None
        if self.plan is None:
            known = env.transport.known_map()
            self.plan, self.stopped = self.planner.plan(known, position)
            if self.plan is not None and not self.plan.moves:
                self.planner.arrived(known, self.plan, position)
                self.plan = None
                return self._toward(self._nearest_frontier(known, position) - position, allowed)
        if self.plan is None:
            return int(self.rng.choice(np.nonzero(allowed)[0]))
        action = self.plan.moves.pop(0).action
        if not allowed[action]:
            self.plan = None
            return int(self.rng.choice(np.nonzero(allowed)[0]))
        return action

    @staticmethod
    def _nearest_frontier(known: KnownMap, position: np.ndarray) -> np.ndarray:
        rows, cols = np.nonzero(frontier_mask(known.grid))
        if rows.size == 0:
            return position
        centres = (np.stack([cols, rows], axis=1) + 0.5) * known.resolution + np.asarray(known.origin)
        return centres[np.argmin(np.square(centres - position).sum(axis=1))]

    def _toward(self, offset: np.ndarray, allowed: np.ndarray) -> int:
        """The allowed move along the axis of the larger offset (0 up +y, 1 down -y, 2 right +x, 3 left -x),
        else along the other axis, else a random allowed move."""
        dx, dy = offset
        along_x, along_y = (2 if dx > 0 else 3), (0 if dy > 0 else 1)
        for action in ((along_x, along_y) if abs(dx) >= abs(dy) else (along_y, along_x)):
            if allowed[action]:
                return action
        return int(self.rng.choice(np.nonzero(allowed)[0]))
