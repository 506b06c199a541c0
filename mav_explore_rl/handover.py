"""The mission's regime in training (EnvConfig.handover_steps): when the policy is stuck, the best-position
planner flies the robot on, as missions did before their default became the frontier planner after 3 idle steps
(docs/decisions/0014), on the whole known map of the in-process mapper."""
from __future__ import annotations

from typing import Callable

import numpy as np

from mav_explore_mapper.commands import StepOutput
from mav_explore_planning.lattice import Move
from mav_explore_planning.planners import BestPositionPlanner


class HandOver:
    """The planner of one environment and its memory of where the robot discovered what (`record` every answer
    of an episode that `start` began)."""

    def __init__(self, transport, needed_clearance: float):
        """`transport`: the in-process mapper's (LocalTransport: its `known_map` and `step`)."""
        self.transport, self.needed_clearance = transport, needed_clearance

    def start(self, output: StepOutput) -> None:
        """A new episode, `output` its first answer."""
        self.planner = BestPositionPlanner(self.needed_clearance)
        self.history = [(output.pose[0], output.pose[1], output.new_voxels)]

    def record(self, output: StepOutput) -> None:
        self.history.append((output.pose[0], output.pose[1], output.new_voxels))

    def fly(self, output: StepOutput, budget: int,
            flown: Callable[[Move, StepOutput], None]) -> tuple[StepOutput, int, bool]:
        """The plan from where `output` left the robot, at most `budget` moves of it, each answer handed to
        `flown(move, answer)`; a move that collides ends it. (The last answer, the moves flown, whether no
        reachable frontier was left: the world is explored.)"""
        plan, _ = self.planner.plan(self.transport.known_map(), np.array(output.pose[:2]), self.history)
        if plan is None:
            return output, 0, True
        steps = 0
        for move in plan.moves[:budget]:
            start = np.array(output.pose[:2])
            output = self.transport.step(move.action, move.length)
            steps += 1
            flown(move, output)
            self.record(output)
            if output.collision:
                self.planner.collided(start, move.action)
                break
        else:
            self.planner.arrived(self.transport.known_map(), plan, np.array(output.pose[:2]))
        return output, steps, False
