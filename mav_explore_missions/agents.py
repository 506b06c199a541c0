"""Local agents: what decides the next move while no global plan is being followed.

- `random`: a uniformly random move, never the one the mapper just refused.
- `frontier`: the nearest-frontier baseline (planners.FrontierPlanner) on the same lattice, no learning: it
  follows its plan and makes a new one when it is used up or a move collided.
- `dqn`: a trained policy (a model.pt of `mav-explore train`), greedy, 0.5 m moves, the refused move masked
  (and the move back, for a model trained so);
  through the policy server's own code (mav_explore_rl.policy_server.PolicyServer), so in-process decisions are the
  ones policy_server_node would give.

Each agent sees every step's StepOutput (`observe`) and is asked for a move (`act`); `act` returns None when
it has no move left to make, with the reason in `stopped`.
"""
from __future__ import annotations


import numpy as np

from mav_explore_mapper.commands import StepOutput
from mav_explore_mapper.config import MapperConfig
from mav_explore_planning.lattice import Move
from mav_explore_planning.planners import FrontierPlanner
from mav_explore_planning.shield import ALL_ALLOWED, MOVE_M, SHIELD_CLEARANCE, RecentPositions, allowed_from_output
from mav_explore_rl.checkpoints import PolicyError
from mav_explore_rl.policy_server import PolicyServer

AGENTS = ("random", "frontier", "dqn")
DQN_MOVE_M = MOVE_M  # the moves it was trained on
# The DQN's shield in missions: the mapper's collision distance, training's clearance (the robot's radius) plus
# the mapper's collision margin. Known walls are about a voxel thicker than true ones, so a known clearance of
# radius to radius + margin is often a true one under the mapper's: at the radius alone, with the best-position
# planner on the suite, the policy's own moves collided 2.3 times per 100 steps, the planner's 0.4
# (docs/decisions/0006-mission-shield-0.35.md).
SHIELD_CLEARANCE_M = SHIELD_CLEARANCE + MapperConfig().collision_margin


class RandomAgent:
    name = "random"

    def __init__(self, seed: int = 0):
        self.rng = np.random.default_rng(seed)
        self.stopped = ""
        self._refused = -1

    def observe(self, output: StepOutput, move: Move | None) -> None:
        self._refused = move.action if move is not None and output.collision else -1

    def act(self, known_map, position) -> Move:
        return Move(int(self.rng.choice([a for a in range(4) if a != self._refused])), DQN_MOVE_M)


class FrontierAgent:
    name = "frontier"

    def __init__(self, planner: FrontierPlanner):
        self.planner = planner
        self.plan = None
        self.stopped = ""
        self.planner_calls = 0
        self._last: Move | None = None  # the move it gave last, and where from
        self._from = None
        self._collided = False

    def observe(self, output: StepOutput, move: Move | None) -> None:
        self._collided = bool(output.collision) and move is not None
        if move is not None and move is not self._last:
            self.plan = None  # a move of a global plan: its own plan's moves no longer start where the robot is

    def act(self, known_map, position) -> Move | None:
        """`known_map()` gives the KnownMap (fetched only when a plan is made)."""
        if self.plan is not None and self._collided:
            self.planner.collided(self._from, self._last.action)
            self.plan = None
        if self.plan is not None and not self.plan.moves:
            self.planner.arrived(known_map(), self.plan, position)
            self.plan = None
        if self.plan is None:
            self.planner_calls += 1
            self.plan, self.stopped = self.planner.plan(known_map(), position)
            if self.plan is None:
                return None
        self._from, self._last = np.array(position[:2]), self.plan.moves.pop(0)
        return self._last


def shielded_moves(output: StepOutput, shield: bool = True) -> np.ndarray:
    """The moves the DQN may choose after `output`: those its known submap does not show blocked
    (mav_explore_planning.shield), or all four without the shield (the thesis' behaviour)."""
    return allowed_from_output(output, SHIELD_CLEARANCE_M) if shield else ALL_ALLOWED.copy()


class RefusedMoves:
    """The moves the mapper refused, by where they were tried from: masked whenever the robot is there again.
    The shield sees the known map only, so a move it allows can still collide (an obstacle within the margin the
    mapper adds to the radius, or one not seen yet); masked for the next step alone, a greedy policy flew two
    such moves in turn for a whole mission (aws_small_warehouse_002: 2,986 collisions in 3,000 steps). A
    refused move leaves the robot where it was, so the answer's pose is where the move was tried from."""

    def __init__(self):
        self._refused: set[tuple[int, int, int]] = set()

    @staticmethod
    def _key(pose, action: int) -> tuple[int, int, int]:
        return round(pose[0] / 0.05), round(pose[1] / 0.05), action  # within 5 cm: the same place

    def observe(self, output: StepOutput, move: Move | None) -> None:
        if move is not None and output.collision:
            self._refused.add(self._key(output.pose, move.action))

    def mask(self, allowed: np.ndarray, pose) -> np.ndarray:
        """`allowed` less the moves refused from `pose`; `allowed` itself when that leaves none."""
        kept = np.array([bool(ok) and self._key(pose, a) not in self._refused for a, ok in enumerate(allowed)])
        return kept if kept.any() else allowed


class MissionMoves:
    """The moves the dqn agent may choose in a mission after each answer: the shield's (shielded_moves), less the
    moves refused from where it stands (RefusedMoves), less the moves back to its last `no_revisit_steps` poses
    (shield.RecentPositions, as its model was trained: EnvConfig.no_revisit_steps; 0: none)."""

    def __init__(self, no_revisit_steps: int = 0, shield: bool = True):
        self.shield = shield
        self.refused = RefusedMoves()
        self.recent = RecentPositions(no_revisit_steps)  # 0: it keeps none and masks nothing

    def observe(self, output: StepOutput, move: Move | None) -> np.ndarray:
        """(4,) bool after `output`, the answer to `move` (None: an episode's first)."""
        self.refused.observe(output, move)
        allowed = self.refused.mask(shielded_moves(output, self.shield), output.pose)
        if move is None:
            self.recent.reset()
        self.recent.add(output.pose)
        return self.recent.mask(allowed, output.pose)


class DQNAgent:
    name = "dqn"

    def __init__(self, policy, shield: bool = True):
        """`policy`: a LoadedPolicy (mav_explore_rl.checkpoints.load_policy), loaded once for many missions;
        `shield`: mask the moves the known map shows blocked (shielded_moves)."""
        self.server = PolicyServer.serving(policy)
        self.stopped = ""
        self._last_action, self._collision = -1, False
        self.moves = MissionMoves(policy.no_revisit_steps, shield)

    def observe(self, output: StepOutput, move: Move | None) -> None:
        self._last_action = -1 if move is None else move.action
        self._collision = bool(output.collision) and move is not None
        size = output.esdf.shape[0]
        self._observation = self.server.observe(0, output.esdf, output.occupancy, size, size, output.max_distance,
                                                self._last_action, self._collision, output.submap_origin,
                                                output.resolution)
        self._allowed = self.moves.observe(output, move)

    def act(self, known_map, position) -> Move:
        answer = self.server.act(self._observation, self._last_action, self._collision, self._allowed)
        if answer.error:
            raise PolicyError(answer.error)
        return Move(answer.action, DQN_MOVE_M)


def make_agent(name: str, needed_clearance: float, policy=None, seed: int = 0, shield: bool = True):
    """`policy`: the dqn agent's LoadedPolicy; `shield`: the dqn agent's."""
    if name == "random":
        return RandomAgent(seed)
    if name == "frontier":
        return FrontierAgent(FrontierPlanner(needed_clearance))
    if name == "dqn":
        if policy is None:
            raise ValueError("the dqn agent needs a policy (load_policy of a model.pt of mav-explore train)")
        return DQNAgent(policy, shield)
    raise ValueError(f"unknown agent '{name}' ({', '.join(AGENTS)})")

