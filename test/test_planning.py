"""The exploration core without ROS: plans on the move lattice, frontiers and their blacklist, the global planners
and whole missions, on hand-made maps and worlds and on generated ones."""
from __future__ import annotations

import numpy as np
import pytest

from mav_explore_mapper.cells import FREE, OCCUPIED, UNKNOWN
from mav_explore_mapper.commands import ACTION_DIRECTIONS
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.known_map import KnownMap
from mav_explore_mapper.simulation import SimulatedMapper
from mav_explore_mapper.worlds import World, close_with_frame, make_world
from mav_explore_missions.agents import FrontierAgent, RandomAgent
from mav_explore_missions.mission import STEP_BUDGET, FlownMove, Mission, MissionConfig, SimulatedIO
from mav_explore_planning import planners
from mav_explore_planning.frontiers import FrontierMemory, frontier_mask
from mav_explore_planning.lattice import COMFORT_M, MoveLattice
from mav_explore_planning.planners import NO_REACHABLE_FRONTIER, ONLY_BLACKLISTED_FRONTIERS, BestPositionPlanner, \
    FrontierPlanner, planning_clearance

RES = 0.2
RADIUS = planning_clearance(MapperConfig())  # what the planners keep from known obstacles: 0.3 m


def door_map() -> np.ndarray:
    """8 m x 8 m known free, a wall at x = 4.0-4.2 m with a 0.8 m door centred on y = 4.0 m."""
    known = np.full((40, 40), FREE, dtype=np.uint8)
    known[:, 20] = OCCUPIED
    known[18:22, 20] = FREE
    return known


def distance_to_occupied(known: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Exact distance from each point to the nearest occupied voxel's square (an independent check)."""
    rows, cols = np.nonzero(known == OCCUPIED)
    low_x, low_y = cols * RES, rows * RES
    dx = np.maximum(np.maximum(low_x[None] - points[:, :1], 0.0), points[:, :1] - (low_x[None] + RES))
    dy = np.maximum(np.maximum(low_y[None] - points[:, 1:], 0.0), points[:, 1:] - (low_y[None] + RES))
    return np.hypot(dx, dy).min(axis=1)


def swept_points(start, moves, every: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    position, points = np.asarray(start, dtype=float), [np.asarray(start, dtype=float)]
    for move in moves:
        end = position + ACTION_DIRECTIONS[move.action] * move.length
        for s in np.arange(every, move.length + 1e-9, every):
            points.append(position + ACTION_DIRECTIONS[move.action] * s)
        position = end
    return np.array(points), position


def test_a_door_off_the_lattice_of_half_metre_moves_is_passed_with_short_moves():
    known, start, goal = door_map(), (2.03, 2.27), (6.0, 6.0)
    coarse = MoveLattice(known, (0.0, 0.0), RES, start, RADIUS, spacing=0.5)
    assert coarse.search_point(goal) is None  # its node rows pass 0.23 m and 0.27 m off the door's centre
    plan = FrontierPlanner(RADIUS).plan_to(KnownMap(known, (0.0, 0.0), RES), start, goal, "test")
    assert plan is not None
    lengths = [move.length for move in plan.moves]
    assert max(lengths) <= 0.5 + 1e-9 and min(lengths) < 0.5  # short moves line the robot up with the door
    points, end = swept_points(start, plan.moves)
    assert np.hypot(*(end - goal)) <= 0.05 + 1e-9
    # the planners' allowance: clearance measured to the obstacles' half-voxel cell centres (see lattice.py)
    assert distance_to_occupied(known, points).min() >= RADIUS - RES / 4 - 1e-6


def test_a_collided_move_is_kept_out_until_the_map_around_it_changes():
    known = np.full((30, 30), FREE, dtype=np.uint8)
    known[[0, -1], :] = known[:, [0, -1]] = OCCUPIED
    planner, start, goal = FrontierPlanner(RADIUS), np.array([3.0, 3.0]), (3.0, 5.0)
    first = planner.plan_to(KnownMap(known, (0.0, 0.0), RES), start, goal, "test").moves[0]
    assert first.action == 0  # straight up
    planner.collided(start, first.action)
    replanned = planner.plan_to(KnownMap(known, (0.0, 0.0), RES), start, goal, "test")
    assert replanned.moves[0].action != 0
    assert planner.plan_to(KnownMap(known, (0.0, 0.0), RES), start, goal, "test").moves[0].action != 0
    changed = known.copy()
    changed[17, 15] = OCCUPIED  # what the robot ran into is now on the map, beside the move
    again = planner.plan_to(KnownMap(changed, (0.0, 0.0), RES), start, goal, "test")
    assert again.moves[0].action == 0 and not planner.blocked_moves


def test_frontiers_seen_twice_are_blacklisted_and_retried_when_a_voxel_near_them_is_discovered():
    known = np.full((30, 30), FREE, dtype=np.uint8)
    known[:, 20:] = UNKNOWN  # a frontier along x = 4.0 m
    memory, here = FrontierMemory(), (3.5, 3.0)
    assert frontier_mask(known)[:, 19].all()
    for _ in range(2):
        assert not memory.blacklisted(known, RES)[15, 19]
        memory.arrived(known, RES, (0.0, 0.0), here)
    blacklisted = memory.blacklisted(known, RES)
    assert blacklisted[15, 19] and not blacklisted[0, 19]  # only the frontier within reach of the robot
    known[14, 18] = OCCUPIED  # a grazing ray flips a known voxel beside it, and the next scan flips it back
    assert memory.blacklisted(known, RES)[15, 19]
    known[14, 18] = FREE
    assert memory.blacklisted(known, RES)[15, 19]
    known[15, 20] = FREE  # something new is known beside it
    assert not memory.blacklisted(known, RES)[15, 19]


def test_tiny_frontiers_are_noise():
    known = np.full((20, 20), FREE, dtype=np.uint8)
    known[5, 5] = UNKNOWN  # one unknown voxel: four frontier voxels, one cluster of 4 < 5
    assert not frontier_mask(known).any()
    known[10:12, 10:12] = UNKNOWN  # 8 frontier voxels around it
    assert frontier_mask(known).sum() == 8


def test_the_narrow_mouth_of_a_passage_onto_unknown_space_is_a_frontier():
    """A passage a little wider than the robot, seen at an angle, shows 3 or 4 frontier voxels: dropping them as
    noise ended the baseline's mission on the TurtleBot 4 maze with a room unseen (premature_end)."""
    known = np.full((20, 40), UNKNOWN, dtype=np.uint8)
    known[:, :20] = FREE
    known[:, 19] = OCCUPIED
    known[9:12, 19] = FREE  # a 0.6 m opening in the wall onto 20 x 20 unknown voxels
    assert frontier_mask(known)[9:12, 19].all() and frontier_mask(known).sum() == 3
    known[:, 21:] = OCCUPIED  # behind it only a one-voxel-deep slot: noise
    assert not frontier_mask(known).any()


def test_moves_blocked_around_the_robot_are_let_back_once_rather_than_ending_the_mission_as_complete():
    """willow-full, spawn seed 11: the collided moves out of a nook cut the robot off from every frontier and
    the mission ended as complete at 0.44 coverage."""
    known = np.full((30, 30), FREE, dtype=np.uint8)
    known[:, 25:] = UNKNOWN
    known_map, start = KnownMap(known, (0.0, 0.0), RES), np.array([2.0, 3.0])
    planner = FrontierPlanner(RADIUS)
    for action in range(4):
        planner.collided(start, action)
    plan, reason = planner.plan(known_map, start)
    assert plan is not None and reason == ""
    for action in range(4):  # they collide again: now they stay out
        planner.collided(start, action)
    plan, reason = planner.plan(known_map, start)
    assert plan is None and reason == NO_REACHABLE_FRONTIER


def test_moves_that_collide_again_beside_the_centre_of_a_narrow_passage_leave_its_centre_line_open():
    """aws_bookstore, spawn 1: a move out of a narrow corridor collided twice, a little off its centre line, and
    the moves beside it were kept out with it: the only way out on the lattice, so the mission ended with no
    reachable frontier. A 0.6 m gap (centre line y = 3.1 m) in a wall is the only way to the unknown; moves
    through it collided from 0.1 m below and above the centre line, each again after its release. When the
    centre line collides too, again after its release, the mission ends: no line through the gap is left, not
    even with less clearance."""
    known = np.full((30, 40), FREE, dtype=np.uint8)
    known[:, 25:] = UNKNOWN
    known[:, 15] = OCCUPIED
    known[14:17, 15] = FREE
    known_map, start = KnownMap(known, (0.0, 0.0), RES), np.array([1.0, 3.0])
    planner = FrontierPlanner(RADIUS)
    beside = [np.array([2.5, 3.0]), np.array([2.5, 3.2])]
    for attempt in range(2):
        for place in beside:
            planner.collided(place, 2)
        plan, reason = planner.plan(known_map, start)
        assert plan is not None and reason == "", attempt
        points, end = swept_points(start, plan.moves)
        through = points[np.abs(points[:, 0] - 3.1) < 0.05]
        assert through.size and np.abs(through[:, 1] - 3.1).max() < 0.05 + 1e-9, attempt  # on the centre line
    for attempt in range(2):  # the centre line collides too
        planner.collided(np.array([2.5, 3.1]), 2)
        plan, reason = planner.plan(known_map, start)
        assert (plan is not None) == (attempt == 0), attempt
    assert reason == NO_REACHABLE_FRONTIER


def test_a_plan_keeps_the_comfortable_clearance_where_a_way_has_it():
    """A wall with a 0.6 m door (passable with the robot's radius to the cells' centres, no more) on the
    straight way and a 1.6 m door 2 m aside: the plan takes the wide door (most collisions were moves that kept
    just the radius), and the narrow one when it is the only way."""
    known = np.full((40, 40), FREE, dtype=np.uint8)
    known[:, 20] = OCCUPIED
    known[18:21, 20] = FREE  # narrow door, centred on y = 3.9 m
    known[2:10, 20] = FREE   # wide door, y = 0.4-2.0 m
    start, goal = (2.0, 3.9), (6.0, 3.9)
    plan = FrontierPlanner(RADIUS).plan_to(KnownMap(known, (0.0, 0.0), RES), start, goal, "test")
    points, end = swept_points(start, plan.moves)
    assert np.hypot(*(end - goal)) <= 0.05 + 1e-9
    assert distance_to_occupied(known, points).min() >= RADIUS + COMFORT_M - RES / 4 - 1e-6
    known[2:10, 20] = OCCUPIED
    plan = FrontierPlanner(RADIUS).plan_to(KnownMap(known, (0.0, 0.0), RES), start, goal, "test")
    points, end = swept_points(start, plan.moves)
    assert np.hypot(*(end - goal)) <= 0.05 + 1e-9 and distance_to_occupied(known, points).min() < RADIUS


def closed_world(with_window: bool = False) -> World:
    """A 10 m x 6 m room at 0.2 m; optionally a second room behind a wall with a 0.4 m window (seen through,
    never flown through: the robot needs 0.7 m)."""
    occupied = np.zeros((30, 50 if not with_window else 80), dtype=bool)
    if with_window:
        occupied[:, 50] = True
        occupied[14:16, 50] = False
    return World(close_with_frame(occupied), RES, (0.0, 0.0), "test:closed")


def run_mission(world: World, agent, planner=None, config=MissionConfig(max_steps=1500), seed: int = 0,
                spawn=(2.1, 3.1)):
    mapper = SimulatedMapper()
    first = mapper.reset(seed=seed, world=world, spawn=spawn)
    mission = Mission(SimulatedIO(mapper), agent, planner, config, first, RADIUS)
    return mission, mission.run(), mapper


def test_a_mission_ends_when_no_frontier_is_left_and_can_fly_home():
    mission, result, mapper = run_mission(closed_world(), FrontierAgent(FrontierPlanner(RADIUS)),
                                          config=MissionConfig(max_steps=1500, return_home=True))
    assert result.end_reason == NO_REACHABLE_FRONTIER and result.steps < 1500
    assert result.coverage[-1] >= 0.95
    assert not frontier_mask(mapper.known_map()[0]).any()
    assert np.hypot(*(np.array(result.path[-1]) - (2.1, 3.1))) <= 0.05 + 1e-9


def test_a_frontier_seen_through_a_window_is_blacklisted_and_the_mission_says_so():
    """The window's frontier is within reach from this side, but looking at it twice explores nothing behind it:
    it is blacklisted, the robot never flies through, and the mission does not call itself complete."""
    mission, result, mapper = run_mission(closed_world(with_window=True), FrontierAgent(FrontierPlanner(RADIUS)))
    assert result.end_reason == ONLY_BLACKLISTED_FRONTIERS and result.steps < 1500
    known, _ = mapper.known_map()
    assert frontier_mask(known)[:, 49:].any()  # frontiers are left, at and behind the window
    assert max(x for x, _ in result.path) < 10.0 - RADIUS  # and the robot never went there


def test_the_best_position_is_reached_without_collisions():
    world = make_world("rooms:seed=5")
    mapper = SimulatedMapper()
    output = mapper.reset(seed=0, world=world)
    agent, history = RandomAgent(seed=0), []
    agent.observe(output, None)
    for _ in range(150):
        move = agent.act(None, None)
        output = mapper.step(move.action, move.length)
        agent.observe(output, move)
        history.append((output.pose[0], output.pose[1], output.new_voxels))
    grid, origin = mapper.known_map()
    planner = BestPositionPlanner(RADIUS)
    plan, _ = planner.plan(KnownMap(grid, origin, RES), np.array(output.pose[:2]), history)
    assert plan is not None and plan.kind == "best-position" and plan.moves
    chosen = min(history, key=lambda h: np.hypot(h[0] - plan.goal[0], h[1] - plan.goal[1]))
    assert chosen[2] >= np.percentile([h[2] for h in history], 90)  # one of the places that discovered most
    for move in plan.moves:
        output = mapper.step(move.action, move.length)
        assert not output.collision
    assert np.hypot(output.pose[0] - plan.goal[0], output.pose[1] - plan.goal[1]) <= 1e-6


# The known map around a robot that a random + best-position mission left pinched (primitives 2^41, spawn 0, at
# step 1,700): its node keeps 0.32 m from the known walls, every move out of it comes closer than 0.3 m.
PINCH = np.array([[1, 1, 1, 1, 1, 1, 2, 2, 0, 0, 0, 0, 0], [1, 1, 1, 1, 1, 1, 2, 2, 0, 0, 0, 0, 0],
                  [1, 1, 1, 1, 1, 1, 2, 2, 0, 0, 0, 0, 0], [1, 1, 1, 1, 1, 1, 2, 2, 2, 0, 0, 0, 0],
                  [1, 1, 1, 1, 1, 1, 1, 2, 2, 0, 0, 0, 0], [1, 1, 1, 1, 1, 1, 1, 2, 2, 2, 0, 0, 0],
                  [1, 1, 1, 1, 1, 1, 1, 1, 2, 2, 0, 0, 0], [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 2, 2, 0],
                  [1, 1, 1, 2, 2, 1, 1, 1, 1, 1, 1, 1, 1], [2, 2, 2, 2, 2, 1, 1, 1, 1, 1, 1, 1, 1],
                  [2, 2, 0, 0, 2, 2, 2, 2, 1, 1, 1, 1, 1], [0, 0, 0, 0, 0, 0, 0, 2, 1, 1, 1, 2, 2],
                  [0, 0, 0, 0, 0, 0, 0, 0, 2, 1, 2, 2, 2]], dtype=np.uint8)


def test_a_robot_pinched_between_known_walls_still_finds_the_frontiers():
    """It used to end the mission as complete at 0.20 coverage: no move left the robot's node with the clearance."""
    grid = np.full((40, 40), FREE, dtype=np.uint8)
    grid[[0, -1], :], grid[:, [0, -1]] = OCCUPIED, OCCUPIED
    grid[1:6, 30:39] = UNKNOWN  # a frontier across the room
    grid[14:27, 14:27] = PINCH
    position = np.array([4.0, 4.2])  # the corner of voxels it was at
    lattice = MoveLattice(grid, (0.0, 0.0), RES, position, RADIUS, half_window_m=10.0)
    lattice.search(np.zeros(lattice.shape, dtype=bool))
    assert (lattice.steps >= 0).sum() == 1, "the robot must be pinched for the test to mean anything"
    plan, reason = FrontierPlanner(RADIUS).plan(KnownMap(grid, (0.0, 0.0), RES), position)
    assert plan is not None and plan.moves, reason


# The known map around a robot that a dqn + best-position mission left "complete" at 0.963 coverage (the TurtleBot 4
# maze from spawn 1, step 862), north up ("?" unknown, "." free, "#" occupied), 31 x 45 voxels. The robot is at
# (4.525, 3.375) m; the way to the frontiers at the top starts down a diagonal passage, where the move down out of
# the robot's node collided twice (0.345 m true clearance, 0.35 needed), while the nodes beside it keep less than
# the robot's radius from the known walls.
DIAGONAL_PASSAGE = [
    "???????????????????##.##.......", "???????????????????............", "???????????????????............",
    "???????????????????............", "?????????###########.........#.", "?????????###########........##?",
    "????????##..................##?", "????????##..................##?", "????????##..................##?",
    "????????##..............#..####", "????????##.............###?????", "????????##.............###?????",
    "????????##.............###?????", "????????#..............###?????", "???#######.........#######???##",
    "???#######.........######????##", "???##..............#?????????#.", "???#...............#?????????#.",
    "???#...............#?????????#.", "#####.........######????######.", "#####.........######????######.",
    "..............#????????##......", "..............#????????##......", "..............#????????#.......",
    ".........######???#######......", ".........######???#######......", ".........#????????##...........",
    ".........#????????###..........", ".........##???????##...........", ".........##??#######....######.",
    ".........##??#####......######.", ".........##??##.........##??##.", ".........##??##........###???#.",
    ".........##??##........###???#.", ".........######........###???#.", ".........####.#........###???#.",
    ".......................###???#.", ".......................###???#.", ".......................###???#.",
    "....######################???##", "....#####################????##", "....#??????????????????????????",
    "....##?????????????????????????", "....#??????????????????????????", "....#???#######################",
]


def test_a_frontier_behind_a_passage_the_known_walls_narrow_is_still_reached(monkeypatch):
    """The move that collided twice stays blocked; the plan goes round it with 0.1 m less clearance than the
    robot's radius, also when the moves beside another blocked move were let back in earlier in the mission.
    Without that last search the frontiers count as unreachable, as they did."""
    grid = np.array([[{"?": UNKNOWN, ".": FREE, "#": OCCUPIED}[c] for c in row] for row in DIAGONAL_PASSAGE[::-1]],
                    dtype=np.uint8)
    known, position, down = KnownMap(grid, (0.0, 0.0), RES), np.array([4.525, 3.375]), 1

    def after_two_collisions(narrowed_before: bool = False) -> FrontierPlanner:
        planner = FrontierPlanner(RADIUS)
        if narrowed_before:  # a move far from here, narrowed earlier
            planner.narrowed.add((0.5, 0.5, down))
        planner.collided(position, down)
        first, _ = planner.plan(known, position)  # the collided move is let back in once
        assert first is not None and first.moves[0].action == down and not planner.squeezed
        planner.collided(position, down)
        return planner
    for narrowed_before in (False, True):
        planner = after_two_collisions(narrowed_before)
        plan, reason = planner.plan(known, position)
        assert plan is not None and reason == "" and plan.moves[0].action != down, narrowed_before
        assert planner.squeezed and plan.goal[1] > 6.0  # at the frontiers at the top
    monkeypatch.setattr(planners, "SQUEEZE_CLEARANCE_M", 0.0)
    assert after_two_collisions().plan(known, position) == (None, NO_REACHABLE_FRONTIER)


def test_a_move_of_a_plan_with_less_clearance_that_collided_is_kept_out_of_such_plans_for_good():
    """A wall whose only door is 0.4 m wide, passable with 0.1 m less clearance than the robot's radius: the plan
    goes through it. Once its move into the door collides, the frontiers count as unreachable, where a planner
    whose collided move was not on such a plan lets it back in and squeezes again (so the frontier baseline
    collided 310 times in one episode on aws_small_warehouse_005). Squeezed moves that collided elsewhere do
    not keep the plan out of this door (a mission-wide stop ended mine:seed=2 in its first tunnel), unless
    SQUEEZE_MISSES_ALLOWED of them collided with no squeezed plan flown to its end between them."""
    known = np.full((40, 40), FREE, dtype=np.uint8)
    known[:, 30:] = UNKNOWN
    known[:, 20] = OCCUPIED
    known[8:10, 20] = FREE  # the door, y = 1.6-2.0 m
    known_map, start = KnownMap(known, (0.0, 0.0), RES), np.array([2.0, 2.0])
    planner = FrontierPlanner(RADIUS)
    plan, _ = planner.plan(known_map, start)
    points, _ = swept_points(start, plan.moves)
    assert planner.squeezed and distance_to_occupied(known, points).min() < RADIUS
    into_door, action = move_across(start, plan.moves, 3.5)
    planner.collided(into_door, action)
    assert planner.plan(known_map, start) == (None, NO_REACHABLE_FRONTIER)
    unsqueezed = FrontierPlanner(RADIUS)
    unsqueezed.collided(into_door, action)
    assert unsqueezed.plan(known_map, start)[0] is not None and unsqueezed.squeezed
    elsewhere = FrontierPlanner(RADIUS)
    for misses in (planners.SQUEEZE_MISSES_ALLOWED - 1, planners.SQUEEZE_MISSES_ALLOWED):
        for miss in range(misses):  # squeezed plans' moves collide far from the door
            plan, _ = elsewhere.plan(known_map, start)
            assert plan is not None and plan.squeezed, (misses, miss)
            elsewhere.collided((1.0, 4.0 + miss), action)
        if misses < planners.SQUEEZE_MISSES_ALLOWED:
            plan, _ = elsewhere.plan(known_map, start)
            elsewhere.arrived(known_map, plan, plan.goal)  # one flown to its end: the count starts again
    assert elsewhere.plan(known_map, start) == (None, NO_REACHABLE_FRONTIER)  # that many in a row: no more


def move_across(start, moves, x: float) -> tuple[np.ndarray, int]:
    """(where it starts, its action) of the move of a plan that crosses `x` going right."""
    position = np.asarray(start, dtype=float)
    for move in moves:
        end = position + ACTION_DIRECTIONS[move.action] * move.length
        if position[0] <= x < end[0]:
            return position, move.action
        position = end
    raise AssertionError(f"no move of the plan crosses x = {x} m")


def hall_with_two_bays() -> KnownMap:
    """34 m x 10 m, known but for two bays of 2 m x 2 m at its top wall (x 3-5 m and 27-29 m)."""
    grid = np.full((50, 170), FREE, dtype=np.uint8)
    grid[[0, -1], :], grid[:, [0, -1]] = OCCUPIED, OCCUPIED
    for x0 in (3.0, 27.0):
        grid[40:49, int(x0 / RES):int((x0 + 2.0) / RES)] = UNKNOWN
    return KnownMap(grid, (0.0, 0.0), RES)


def test_the_best_position_trades_discoveries_against_the_way_there():
    """A hall of 34 m x 10 m, known but for two unknown bays on its far wall: the robot at x = 2 m, a past
    position 2.5 m away that discovered 60 voxels and one 26 m away that discovered 100. The near one is worth
    about 60 / 1.35 against 100 / 3.6 and is chosen; with the thesis' rule (most discoveries, whatever the way) the
    far one."""
    known = hall_with_two_bays()
    history = [(2.0, 5.0, 0), (4.0, 6.5, 60), (28.0, 6.5, 100), (2.0, 5.0, 0)]
    near = BestPositionPlanner(RADIUS).plan(known, np.array([2.0, 5.0]), history)[0]
    assert near.kind == "best-position" and np.allclose(near.goal, (4.0, 6.5))
    far = BestPositionPlanner(RADIUS, gain_halved_m=np.inf).plan(known, np.array([2.0, 5.0]), history)[0]
    assert np.hypot(*(far.goal - (28.0, 6.5))) <= 0.5  # a node of the coarse lattice (1 m) beyond the window
    planner = BestPositionPlanner(RADIUS)
    planner.plan(known, np.array([2.0, 5.0]), history)
    again = planner.plan(known, np.array([2.0, 5.0]), history)[0]  # a position is flown to once
    assert np.hypot(*(again.goal - (28.0, 6.5))) <= 0.5


def test_after_a_fruitless_best_position_the_next_plan_goes_to_the_nearest_frontier():
    """The hall again: flown to the near best position, the local agent discovers nothing for 10 steps, so the
    next plan is the nearest frontier's, not the far best position; a mission's check in between (no history)
    does not use up that verdict, and one discovery after arriving keeps the best positions."""
    known, here = hall_with_two_bays(), np.array([4.0, 6.5])
    for discoveries, frontier_plan in ((0, True), (3, False)):
        planner = BestPositionPlanner(RADIUS)
        history = [(2.0, 5.0, 0), (4.0, 6.5, 60), (28.0, 6.5, 100), (2.0, 5.0, 0)]
        first = planner.plan(known, np.array([2.0, 5.0]), history)[0]
        history += [(*first.goal, 0)] * len(first.moves)  # flown, discovering nothing on the way
        history += [(*here, 0)] * 9 + [(*here, discoveries)]  # the local agent's turn
        assert planner.plan(known, here)[0] is not None  # the mission's check
        plan = planner.plan(known, here, history)[0]
        assert plan.frontier == frontier_plan
        assert frontier_plan or np.hypot(*(plan.goal - (28.0, 6.5))) <= 0.5


def test_the_frontier_baseline_explores_a_rooms_world_to_95_percent():
    agent = FrontierAgent(FrontierPlanner(RADIUS))
    mission, result, _ = run_mission(make_world("rooms:seed=7"), agent, config=MissionConfig(max_steps=3000),
                                     spawn=None)
    assert result.coverage[-1] >= 0.95
    assert result.planner_calls == agent.planner_calls > 10  # its own plans count as the mission's
    assert result.end_reason != STEP_BUDGET
    assert np.all(np.diff(result.coverage) >= 0)


def test_a_budget_ends_a_mission_and_says_so():
    _, result, _ = run_mission(make_world("rooms:seed=7"), RandomAgent(seed=1),
                               config=MissionConfig(max_steps=40), spawn=None)
    assert result.end_reason == STEP_BUDGET and result.steps == 40
    _, result, _ = run_mission(make_world("rooms:seed=7"), RandomAgent(seed=1),
                               config=MissionConfig(max_steps=400, max_distance_m=5.0), spawn=None)
    assert result.end_reason == "distance_budget" and 5.0 <= result.distance_m < 5.6


def test_missions_are_deterministic():
    runs = [run_mission(make_world("rooms:seed=7"), RandomAgent(seed=3), BestPositionPlanner(RADIUS),
                        MissionConfig(max_steps=200), spawn=None)[1] for _ in range(2)]
    assert runs[0].coverage == runs[1].coverage and runs[0].path == runs[1].path


@pytest.mark.parametrize("setting", ["max_steps", "stuck_steps", "check_every"])
def test_mission_settings_are_checked(setting):
    with pytest.raises(ValueError, match=setting):
        MissionConfig(**{setting: 0})


def flown(output, x: float, y: float, new_voxels: int = 1):
    import dataclasses
    return dataclasses.replace(output, pose=(x, y, 0.0), new_voxels=new_voxels, collision=False)


def test_a_move_flown_by_a_robots_controller_ends_at_its_goal_or_when_it_stops_short():
    output = SimulatedMapper().reset(seed=0, world=closed_world(), spawn=(2.1, 3.1))
    arriving = FlownMove((2.0, 3.0), 2, 0.5, tolerance=0.05, settle=3)  # right, towards x = 2.5
    assert arriving.report(flown(output, 2.2, 3.0)) is None
    assert arriving.report(flown(output, 2.4, 3.0)) is None
    done = arriving.report(flown(output, 2.47, 3.0, new_voxels=5))
    assert done is not None and not done.collision and done.new_voxels == 7
    stopping = FlownMove((2.0, 3.0), 0, 0.5, tolerance=0.05, settle=3)  # up, towards y = 3.5
    answers = [stopping.report(flown(output, 2.0, y)) for y in (3.1, 3.2, 3.2, 3.2, 3.2)]
    assert answers[:4] == [None] * 4  # three answers without progress end it
    assert answers[4] is not None and answers[4].collision and answers[4].pose[:2] == (2.0, 3.2)


def explored_states():
    """(known map, origin, robot position) after 40, 80 and 120 random moves on a rooms world, the maze and a
    primitives world: frontiers at every distance within the window."""
    from mav_explore_missions.evaluation import SHARED_MAPS
    states = []
    for spec in ("rooms:seed=3", f"map:{SHARED_MAPS / 'turtlebot4_maze' / 'maze.yaml'}", "primitives:seed=4"):
        mapper, agent = SimulatedMapper(), RandomAgent(seed=2)
        agent.observe(mapper.reset(seed=1, world=make_world(spec)), None)
        for step in range(1, 121):
            move = agent.act(None, None)
            output = mapper.step(move.action, move.length)
            agent.observe(output, move)
            if step % 40 == 0:
                grid, origin = mapper.known_map()
                states.append((grid.copy(), origin, np.array(output.pose[:2])))
    return states


def whole_lattice_plan(known, origin, position):
    """The nearest frontier on the whole lattice: the search before the window and the coarse lattice."""
    from mav_explore_planning.frontiers import near_mask, nodes_near
    lattice = MoveLattice(known, origin, RES, position, RADIUS)
    node = lattice.search(nodes_near(near_mask(frontier_mask(known), RES), lattice, origin, RES))
    return None if node is None else (lattice.moves_to(node), lattice.position(node), lattice.steps[node])


def test_plans_within_the_window_are_the_whole_lattices():
    compared = 0
    for known, origin, position in explored_states():
        reference = whole_lattice_plan(known, origin, position)
        assert reference is not None
        moves, goal, steps = reference
        if steps * 0.1 > 10.0:  # lattice.HALF_WINDOW_M
            continue
        plan, _ = FrontierPlanner(RADIUS).plan(KnownMap(known, origin, RES), position)
        assert plan.moves == moves and np.allclose(plan.goal, goal)
        compared += 1
    assert compared >= 6


def test_a_far_frontier_is_reached_on_the_coarse_lattice_safely():
    """An explored 60 m x 20 m primitives world with unknown only along its right edge, the robot at its left
    (the planning bench's map): the plan flies 1 m coarse steps in 0.5 m moves, keeps the clearance of the
    fine lattice's rule, and is not much longer than the whole lattice's."""
    world = make_world("primitives:seed=3,width=60,height=20,max_objects=15")
    known = np.where(world.occupied, OCCUPIED, FREE).astype(np.uint8)
    known[:, -10:] = UNKNOWN
    mapper = SimulatedMapper()
    mapper.set_world(world)
    r, c = min(mapper.truth.spawn_cells, key=lambda cell: cell[1])
    start = np.array([(c + 0.5) * RES, (r + 0.5) * RES]) + world.origin
    plan, _ = FrontierPlanner(RADIUS).plan(KnownMap(known, world.origin, RES), start)
    moves, goal, steps = whole_lattice_plan(known, world.origin, start)
    assert steps * 0.1 > 40.0 and {m.length for m in plan.moves} == {0.5}
    points, end = swept_points(start, plan.moves)
    assert np.allclose(end, plan.goal) and plan.goal[0] >= world.origin[0] + 60.0 - 2.0 - 1.0 - 1e-6
    assert distance_to_occupied(known, points).min() >= RADIUS - RES / 4 - 1e-6
    assert sum(m.length for m in plan.moves) <= 1.3 * steps * 0.1


def test_a_collided_move_keeps_out_the_moves_beside_and_along_it():
    """Retried 0.1 m aside or a step further on, a narrow passage that collided collided again (willow-full)."""
    known = np.full((30, 30), FREE, dtype=np.uint8)
    known[[0, -1], :] = known[:, [0, -1]] = OCCUPIED
    planner, start, goal = FrontierPlanner(RADIUS), np.array([3.0, 3.0]), (3.0, 5.0)
    planner.collided(start, 0)  # up
    plan = planner.plan_to(KnownMap(known, (0.0, 0.0), RES), start, goal, "test")
    position = start
    for move in plan.moves:
        if move.action == 0:  # no move up starts within 0.2 m beside the collided one or along its 0.5 m
            assert not (abs(position[0] - 3.0) <= 0.2 + 1e-9 and 3.0 - 1e-9 <= position[1] < 3.5 - 1e-9)
        position = position + ACTION_DIRECTIONS[move.action] * move.length
    assert np.hypot(*(position - goal)) <= 0.05 + 1e-9
