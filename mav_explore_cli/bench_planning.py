"""Benchmarks of the exploration core (for `mav-explore bench`): the thesis' claim is a decision time that stays
constant as the explored map grows, where classic frontier planning grows with it. On explored maps of
50 m x 50 m, 100 m x 40 m and 400 m x 400 m (a primitives world of the default density, known everywhere but a
2 m unknown band along its right edge, the robot at its centre): the DQN's decision (submap, preprocessing,
greedy network), the frontier planner and the best-position planner (with 1,000 past positions), in ms, the
planners also in CPU ms of this process (`*_cpu_ms`)."""
from __future__ import annotations

import time

import numpy as np

from mav_explore_mapper.cells import FREE, OCCUPIED, UNKNOWN
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.known_map import KnownMap
from mav_explore_mapper.simulation import SimulatedMapper
from mav_explore_mapper.worlds import make_world
from mav_explore_planning.planners import BestPositionPlanner, FrontierPlanner
from mav_explore_rl.checkpoints import DEFAULT_MODEL, load_policy
from mav_explore_rl.policy_server import PolicyServer

SIZES = {"50x50": (50, 50), "100x40": (100, 40), "400x400": (400, 400)}
DENSITY = 100 / (100.0 * 40.0)  # objects per square metre of the default world


def _explored(width: int, height: int):
    """(world, known map, robot position near the centre)."""
    world = make_world(f"primitives:seed=3,width={width},height={height},"
                       f"max_objects={round(DENSITY * width * height)}")
    known = np.where(world.occupied, OCCUPIED, FREE).astype(np.uint8)
    known[:, -int(2.0 / world.resolution):] = UNKNOWN
    mapper = SimulatedMapper()
    mapper.set_world(world)
    cells = mapper.truth.spawn_cells
    centre = np.array(world.shape) / 2
    r, c = cells[np.argmin(np.hypot(*(cells - centre).T))]
    return world, mapper, known, np.array([(c + 0.5) * world.resolution, (r + 0.5) * world.resolution])


def _median_ms(function, repeats: int) -> tuple[float, float]:
    """(median wall-clock ms, median CPU ms of this process): on a machine shared with other jobs the CPU time
    is what the code costs, the wall clock what it waited too."""
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        function()
        wall.append((time.perf_counter() - start) * 1e3)
        cpu.append((time.process_time() - start_cpu) * 1e3)
    return round(float(np.median(wall)), 3), round(float(np.median(cpu)), 3)


def planning(steps: int) -> dict:
    """DQN decision and frontier / best-position planning time on 50 x 50, 100 x 40 and 400 x 400 m maps."""
    server = PolicyServer.serving(load_policy(DEFAULT_MODEL))
    clearance = MapperConfig().robot_radius
    out = {"dqn_decision_ms": {}, "frontier_planner_ms": {}, "best_position_planner_ms": {},
           "frontier_planner_cpu_ms": {}, "best_position_planner_cpu_ms": {}}
    for name, (width, height) in SIZES.items():
        world, mapper, known, position = _explored(width, height)
        output = mapper.reset(seed=0, spawn=tuple(position))

        here = np.array(output.pose[:2]) - mapper.map.origin  # the submap is cut around a grid position

        def decide(last_action: int = 0):
            """The whole decision: a submap preprocessed into the stack (its path trail full), then the action."""
            esdf, occupancy, origin = mapper.map.submap(here)
            server.act_on_submap(0, esdf, occupancy, esdf.shape[1], esdf.shape[0], output.max_distance, last_action,
                                 False, None, origin, output.resolution)
        decide(-1)
        for _ in range(server.trail_steps):
            decide()
        out["dqn_decision_ms"][name] = _median_ms(decide, max(20, steps))[0]
        known_map = KnownMap(known, world.origin, world.resolution)
        rng = np.random.default_rng(0)
        cells = mapper.truth.spawn_cells[rng.integers(len(mapper.truth.spawn_cells), size=1000)]
        history = [((c + 0.5) * world.resolution, (r + 0.5) * world.resolution, int(rng.integers(1, 500)))
                   for r, c in cells]
        repeats = max(3, steps // 20)
        out["frontier_planner_ms"][name], out["frontier_planner_cpu_ms"][name] = _median_ms(
            lambda: FrontierPlanner(clearance).plan(known_map, position), repeats)
        out["best_position_planner_ms"][name], out["best_position_planner_cpu_ms"][name] = _median_ms(
            lambda: BestPositionPlanner(clearance).plan(known_map, position, history), repeats)
    return out
