"""The global planners, on the known map and the move lattice:

- `frontier` (Yamauchi, 1997): the nearest reachable frontier, counted in moves; frontiers still there after two
  arrivals are blacklisted until the map around them changes (frontiers.FrontierMemory).
- `best-position` (the thesis): back to a promising past position (one where voxels were discovered, with a
  frontier still near it), then local exploration resumes; with no such position left, the nearest frontier.
  The thesis takes the one where the most voxels were discovered; here a position's discoveries count less the
  farther the robot must fly to it (halved at GAIN_HALVED_M of moves): most discoveries first flew the robot
  back and forth across whole maps (aws_bookstore: plans of 15-20 m from end to end, 90 % at 1,297 steps
  against the frontier baseline's 289). When the local agent discovered nothing after the last best position it
  was flown to, the next plan goes to the nearest frontier instead (a policy on its 0.5 m moves cannot pass a
  door that the planners' 0.1 m lattice lines up with).

A plan is a list of lattice moves (lattice.Move). A planned move that collides is kept out of the lattice
(`collided`) until the known map around it changes, and the plan is remade. Before a search gives up, the rules
that keep moves out relax one place at a time, never for a whole mission: a blocked move is let back in once, the
moves beside it once, and a plan with less clearance may pass anywhere but where such a plan's move collided.
`plan` returns the plan, or None and why none exists: `no_reachable_frontier` (the mission is complete), or
`only_blacklisted_frontiers` (reachable frontiers remain, but every one was looked at twice without being
explored: not complete, and said so; the evaluation counts it as a premature end when it leaves space unseen).
"""
from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np

from mav_explore_mapper.known_map import KnownMap
from mav_explore_planning.frontiers import REACH_M, FrontierMemory, frontier_mask, near_mask, nodes_near
from mav_explore_planning.lattice import BLOCKED_SIDE_M, COARSE_SPACING_M, HALF_WINDOW_M, SPACING_M, Move, \
    MoveLattice

NO_REACHABLE_FRONTIER = "no_reachable_frontier"
ONLY_BLACKLISTED_FRONTIERS = "only_blacklisted_frontiers"
FRONTIER_NEAR_M = 2.0  # a past position is still promising while a frontier lies this close to it
SQUEEZE_CLEARANCE_M = 0.1  # the clearance a last search gives up before no frontier counts as reachable
SQUEEZE_MISSES_ALLOWED = 3  # collisions of such plans in a row (none flown to its end between) before they stop
GAIN_HALVED_M = 10.0  # a promising position's discoveries count half when it is this far (in moves) away


@dataclass
class Plan:
    moves: list[Move]
    goal: np.ndarray  # world x, y
    kind: str         # "frontier", "best-position" or "home"
    frontier: bool = False  # the goal looks at a frontier (arriving counts an attempt)
    squeezed: bool = False  # found with SQUEEZE_CLEARANCE_M less clearance


class FrontierPlanner:
    name = "frontier"

    def __init__(self, needed_clearance: float, spacing: float = SPACING_M):
        """`spacing`: the lattice's (0.5: plans of whole 0.5 m moves, the learner's teacher)."""
        self.needed_clearance = needed_clearance
        self.spacing = spacing
        self.memory = FrontierMemory()
        # Moves that collided: [x, y, action, the known map when first planned around it (None until then), how
        # far beside it moves are kept out too (BLOCKED_SIDE_M, 0 once narrowed)]
        self.blocked_moves: list[list] = []
        self.released: set[tuple[float, float, int]] = set()  # blocked moves let back in once (see below)
        self.narrowed: set[tuple[float, float, int]] = set()  # blocked moves whose neighbours were let back in
        # Moves of plans with less clearance that collided: never in such a plan again; and how many collided
        # since such a plan was last flown to its end (see _nearest_frontier).
        self.squeeze_refused: list[tuple[float, float, int, float]] = []
        self.squeeze_misses = 0
        # Whether the last plan was found with less clearance. Every plan is made anew after a collision on it,
        # so the flag tells whose move collided.
        self.squeezed = False

    def _lattices(self, known: KnownMap, position, whole: bool = True, squeeze: bool = False):
        """The lattices a search tries in turn (see lattice.HALF_WINDOW_M): the window around the robot, the
        coarse lattice over the whole map, the whole lattice (unless `whole` is False); the last is complete
        when `whole`. `squeeze`: with SQUEEZE_CLEARANCE_M less clearance, the blocked moves kept out without the
        moves beside them, and the moves of such plans that collided kept out too."""
        self._forget_blocked_moves(known)
        blocked = [(x, y, action, 0.0 if squeeze else side) for x, y, action, _, side in self.blocked_moves]
        if squeeze:
            blocked += self.squeeze_refused

        def lattice(**options) -> MoveLattice:
            return MoveLattice(known.grid, known.origin, known.resolution, position,
                               self.needed_clearance - (SQUEEZE_CLEARANCE_M if squeeze else 0.0),
                               blocked_moves=blocked, **{"spacing": self.spacing, **options})
        window = lattice(half_window_m=HALF_WINDOW_M)
        yield window
        if window.complete:
            return
        if self.spacing < COARSE_SPACING_M:
            yield lattice(spacing=COARSE_SPACING_M, coarse=True)
        if whole:
            yield lattice()

    def _search(self, known: KnownMap, position, goals_of, squeeze: bool = False
                ) -> tuple[MoveLattice, tuple[int, int] | None]:
        """(the lattice, the goal node fewest moves away or None): `goals_of(lattice)` gives a lattice's goal
        nodes; `squeeze` as for _lattices."""
        for lattice in self._lattices(known, position, squeeze=squeeze):
            node = lattice.search(goals_of(lattice))
            if node is not None or lattice.complete:
                return lattice, node

    def _forget_blocked_moves(self, known: KnownMap) -> None:
        """A collided move stays out of the lattice until the known map within REACH_M of it changes after the
        scan that followed the collision: then what the robot ran into is known, or was a one-off."""
        kept = []
        for x, y, action, snapshot, side in self.blocked_moves:
            rows, cols = self._window(known, x, y)
            here = known.grid[rows, cols].copy()
            if snapshot is None or snapshot.shape != here.shape:
                kept.append([x, y, action, here, side])
            elif np.array_equal(snapshot, here):
                kept.append([x, y, action, snapshot, side])
        self.blocked_moves = kept

    @staticmethod
    def _window(known: KnownMap, x: float, y: float) -> tuple[slice, slice]:
        reach = int(np.ceil(REACH_M / known.resolution))
        c = int((x - known.origin[0]) / known.resolution)
        r = int((y - known.origin[1]) / known.resolution)
        return slice(max(0, r - reach), r + reach + 1), slice(max(0, c - reach), c + reach + 1)

    def plan(self, known: KnownMap, position, history=None) -> tuple[Plan | None, str]:
        return self._nearest_frontier(known, position)

    def _release_blocked_moves(self) -> bool:
        """Let the blocked moves not released before back into the lattice (whether there were any). When they
        are what cuts the robot off from every frontier, a mission would end as complete with the world
        unexplored (willow-full, spawn seed 11: one collided move out of a nook ended it at 0.44 coverage): a
        collision may have come from a move that its merged length or a wall seen late made unsafe, not from
        the way out. A move that collides again stays blocked."""
        keys = [self._key(move) for move in self.blocked_moves]
        fresh = [key not in self.released for key in keys]
        self.released.update(key for key, new in zip(keys, fresh) if new)
        self.blocked_moves = [move for move, new in zip(self.blocked_moves, fresh) if not new]
        return any(fresh)

    def _narrow_blocked_moves(self) -> bool:
        """Keep out only the blocked moves themselves, not the moves beside them, for the blocked moves not
        narrowed before (whether there were any). aws_bookstore, spawn 1: a move out of a 0.8 m corridor collided
        twice a little off its centre line, and the moves 0.1-0.2 m aside, the only way out on the lattice, were
        kept out with it. Once per blocked move, not once per mission: spent on one door, a mission-wide flag
        ended an office mission at 0.41 coverage at the next door whose first try collided (office:seed=4 from
        spawn 1). A move that collides is blocked in any case, so a gap tried 0.1 m further along costs one
        collision per lattice node across it."""
        fresh = [move for move in self.blocked_moves if move[4] > 0 and self._key(move) not in self.narrowed]
        for move in fresh:
            move[4] = 0.0
            self.narrowed.add(self._key(move))
        return bool(fresh)

    @staticmethod
    def _key(move) -> tuple[float, float, int]:
        return round(move[0], 2), round(move[1], 2), move[2]

    def _nearest_frontier(self, known: KnownMap, position) -> tuple[Plan | None, str]:
        self.squeezed = False
        frontier = frontier_mask(known.grid)
        near_allowed = near_mask(frontier & ~self.memory.blacklisted(known.grid, known.resolution),
                                 known.resolution)

        def goals(lattice: MoveLattice) -> np.ndarray:
            return nodes_near(near_allowed, lattice, known.origin, known.resolution)
        lattice, node = self._search(known, position, goals)
        if node is None and self._release_blocked_moves():
            lattice, node = self._search(known, position, goals)
        if node is None and self._narrow_blocked_moves():
            lattice, node = self._search(known, position, goals)
        if node is None and self.squeeze_misses < SQUEEZE_MISSES_ALLOWED:
            # The known map shows obstacles up to a voxel thicker than they are, so a passage the robot fits
            # through can look too narrow: once more with less clearance, for the whole plan, before the
            # frontiers count as unreachable. A move of such a plan that collides is kept out of every later
            # such plan (squeeze_refused, never forgotten: the true world refused it), and after
            # SQUEEZE_MISSES_ALLOWED such collisions with no such plan flown to its end between them there are
            # no more. Stopping at the first such collision of a mission ended missions at the next narrow
            # passage (mine:seed=2 from spawn 0: 0.08 coverage in a 1.2 m tunnel at 45 degrees, after a squeeze
            # collided at a dead end); without the count, the frontier baseline tried a gap it cannot pass 0.1 m
            # further along each time (aws_small_warehouse_005 from spawn 0: 87 collisions, 1 before); with no
            # bound at all, 310 collisions in 730 more steps from spawn 1, for 0.05 % more coverage.
            # - Pinched: primitives 2^41 from spawn 0, random + best-position, "complete" at 0.20 coverage. No
            #   move left the robot's node, which has the clearance while every move out of it loses some.
            # - A diagonal passage: the TurtleBot 4 maze from spawn 1, dqn + best-position, "complete" at 0.963
            #   with a 7 m² pocket left. The first move of the zigzag behind it collided twice, at 0.345 m true
            #   clearance (0.35 needed). The node 0.1 m beside it has 0.435, but only 0.29 from the known walls.
            lattice, node = self._search(known, position, goals, squeeze=True)
            self.squeezed = node is not None
        if node is None:
            near_any = near_mask(frontier, known.resolution)
            _, blacklisted = self._search(known, position, lambda lattice: nodes_near(
                near_any, lattice, known.origin, known.resolution) & ~goals(lattice))
            return None, NO_REACHABLE_FRONTIER if blacklisted is None else ONLY_BLACKLISTED_FRONTIERS
        return Plan(lattice.moves_to(node), lattice.position(node), self.name, frontier=True,
                    squeezed=self.squeezed), ""

    def plan_to(self, known: KnownMap, position, goal, kind: str) -> Plan | None:
        """A plan to the node nearest to `goal` (world x, y), or None when it is unreachable."""
        self.squeezed = False
        lattice, node = self._search(known, position, lambda lattice: lattice.point_goal(goal))
        if node is None:
            return None
        return Plan(lattice.moves_to(node), lattice.position(node), kind)

    def arrived(self, known: KnownMap, plan: Plan, position) -> None:
        if plan.squeezed:
            self.squeeze_misses = 0
        if plan.frontier:
            self.memory.arrived(known.grid, known.resolution, known.origin, position)

    def collided(self, position, action: int) -> None:
        self.blocked_moves.append([float(position[0]), float(position[1]), int(action), None, BLOCKED_SIDE_M])
        if self.squeezed:
            self.squeeze_refused.append((float(position[0]), float(position[1]), int(action), 0.0))
            self.squeeze_misses += 1


class BestPositionPlanner(FrontierPlanner):
    name = "best-position"

    def __init__(self, needed_clearance: float, gain_halved_m: float = GAIN_HALVED_M):
        """`gain_halved_m`: math.inf takes the most discoveries whatever the distance (the thesis' rule)."""
        super().__init__(needed_clearance)
        self.gain_halved_m = gain_halved_m
        self.used: set[tuple[float, float]] = set()
        self.arrival: int | None = None  # the history's length when the last best-position plan is flown

    def collided(self, position, action: int) -> None:
        super().collided(position, action)
        self.arrival = None  # the plan was not flown to its end: no verdict on it

    def plan(self, known: KnownMap, position, history=None) -> tuple[Plan | None, str]:
        """`history`: (x, y, new voxels) of every step so far."""
        self.squeezed = False
        arrival = self.arrival
        if history is not None:  # the mission's checks (no history) leave the verdict to its next plan
            self.arrival = None
        # After a collision on the way the plan is remade before the local agent had its turn: no verdict then.
        fruitless = history and arrival is not None and len(history) > arrival and \
            not any(voxels for _, _, voxels in history[arrival:])
        if history and not fruitless:
            near_frontier = near_mask(frontier_mask(known.grid), known.resolution, FRONTIER_NEAR_M)
            records = np.asarray(history, dtype=np.float64)
            cols = np.floor((records[:, 0] - known.origin[0]) / known.resolution).astype(int)
            rows = np.floor((records[:, 1] - known.origin[1]) / known.resolution).astype(int)
            inside = (rows >= 0) & (rows < known.grid.shape[0]) & (cols >= 0) & (cols < known.grid.shape[1])
            promising = np.zeros(len(records), dtype=bool)
            promising[inside] = near_frontier[rows[inside], cols[inside]]
            promising &= records[:, 2] > 0
            promising &= [(round(x, 2), round(y, 2)) not in self.used for x, y in records[:, :2]]
            # Every promising position's distance within the window from one search without a goal (every node
            # it reaches); beyond it, its straight-line distance, and at least the window's reach, as a bound:
            # a search of the coarse lattice runs only for the best of those, and stops at it (a search of the
            # whole coarse lattice of a 400 m x 400 m map took 0.3 s). One that only the whole lattice reaches is
            # passed over: it would cost a search of the whole map.
            lattices = list(self._lattices(known, position, whole=False))
            window = lattices[0]
            window.search(np.zeros(window.shape, dtype=bool))
            metres = np.full(len(records), np.inf)
            in_window = np.zeros(len(records), dtype=bool)
            for k in np.flatnonzero(promising):
                node = window.node_at(records[k, :2])
                if node != window.start and window.reachable(node):
                    metres[k], in_window[k] = window.steps[node] * window.spacing, True
                elif not window.complete:
                    metres[k] = max(float(np.hypot(*(records[k, :2] - np.asarray(position)))), HALF_WINDOW_M)
            score, known_way = np.full(len(records), -np.inf), np.isfinite(metres)
            score[known_way] = records[known_way, 2] / (1.0 + metres[known_way] / self.gain_halved_m)
            # Best first (the first of equals: the earliest); a bound that the coarse search finds too low goes back
            # in line with its true score, so a position is taken only when no other can beat it.
            queue = [(-score[k], k, bool(in_window[k])) for k in np.flatnonzero(np.isfinite(score))]
            heapq.heapify(queue)
            reached = None  # the coarse lattice's reachable nodes, once a search of it has failed
            while queue:
                _, k, exact = heapq.heappop(queue)
                lattice = window if in_window[k] else lattices[1]
                if not in_window[k]:
                    i, j = lattice.node_at(records[k, :2])
                    if not (0 <= i < lattice.shape[0] and 0 <= j < lattice.shape[1]) or (i, j) == lattice.start or \
                            (reached is not None and not reached[i, j]):
                        continue
                node = lattice.search_point(records[k, :2])  # the comfortable way when there is one
                if node is None:
                    if not in_window[k]:  # only the coarse lattice's nodes are looked up in `reached`
                        reached = lattice.steps >= 0
                    continue
                if not exact:
                    true = records[k, 2] / (1.0 + lattice.steps[node] * lattice.spacing / self.gain_halved_m)
                    if queue and -queue[0][0] > true:
                        heapq.heappush(queue, (-true, k, True))
                        continue
                self.used.add((round(records[k, 0], 2), round(records[k, 1], 2)))
                moves = lattice.moves_to(node)
                self.arrival = len(history) + len(moves)
                return Plan(moves, lattice.position(node), self.name), ""
        return self._nearest_frontier(known, position)


PLANNERS = {"frontier": FrontierPlanner, "best-position": BestPositionPlanner}


def planning_clearance(config) -> float:
    """What plans keep from known obstacles (a MapperConfig's robot): its radius. Known walls are thicker than
    true ones, and the mapper checks radius + margin against the true world (see lattice.py)."""
    return config.robot_radius


def make_planner(name: str, needed_clearance: float) -> FrontierPlanner | None:
    """A global planner by name ('none': None)."""
    if name == "none":
        return None
    if name not in PLANNERS:
        raise ValueError(f"unknown global planner '{name}' (none, {', '.join(PLANNERS)})")
    return PLANNERS[name](needed_clearance)
