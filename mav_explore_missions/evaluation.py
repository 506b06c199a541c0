"""Evaluation of exploration agents: whole missions on seeded worlds and real maps, in-process on the simulated
mapper, summarised as `mav-explore evaluate` writes them (see mav_explore_cli/evaluate.py for the JSON schema).
"""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from mav_explore_mapper import raycast
from mav_explore_mapper.cells import OCCUPIED, UNKNOWN
from mav_explore_mapper.commands import ACTION_DIRECTIONS, move_length
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.known_map import KnownMap
from mav_explore_mapper.simulation import SimulatedMapper
from mav_explore_mapper.worlds import World, make_world
from mav_explore_missions.agents import make_agent
from mav_explore_missions.mission import DISTANCE_BUDGET, STEP_BUDGET, Mission, MissionConfig, SimulatedIO
from mav_explore_planning.lattice import SAMPLE_EVERY_M, Move, clearance_field
from mav_explore_planning.planners import make_planner, planning_clearance

# The shared maps lie beside the repository; commands run from the repository root (as the Makefile does).
SHARED_MAPS = (Path.cwd().parent / "shared" / "maps").resolve()
SUITE_SEED_BASE = 2**41  # generated suite worlds: never trained on (training < 2**31, evaluation 2**40 + k)
# A mission that ends (but at a budget) while a patch of the ground truth's observable space this large is still
# unobserved ended too early. Complete missions leave smaller patches (grazing views of corners and of cells
# seen through gaps: up to 3 m^2 on the TurtleBot 4 maze); a missed room or corridor is larger.
PREMATURE_M2 = 4.0


def default_suite(maps: Path = SHARED_MAPS) -> list[str]:
    """Seeded primitives and rooms worlds, then every map_server YAML under `maps`."""
    generated = [f"{kind}:seed={SUITE_SEED_BASE + k}" for kind in ("primitives", "rooms") for k in range(2)]
    return generated + [f"map:{path}" for path in sorted(Path(maps).glob("*/*.yaml"))]


def load_worlds(specs: list[str], resolution: float) -> dict[str, World]:
    """Every world of the specs, built before any episode runs: a spec that cannot be loaded fails first."""
    return {spec: make_world(spec, resolution) for spec in specs}


def warm_up() -> None:
    """A few steps of a frontier mission on a small rooms world: numba compiles the mapper's and the planners'
    kernels into its cache (make setup runs this), so that a node's first start is not 10-30 s of compiling
    (explore_node's start_on_launch gave up on a mapper still compiling on a fresh clone)."""
    run_episode(make_world("rooms:seed=0,width=12,height=8"), "frontier", "frontier", 0, MissionConfig(max_steps=5))


def premature_end(end_reason: str, largest_unobserved_m2: float) -> bool:
    """Whether a mission gave up with reachable, observable space left: any ending but a budget's (complete,
    only blacklisted frontiers, an agent that stopped) that leaves an unobserved patch of PREMATURE_M2 or more."""
    return end_reason not in (STEP_BUDGET, DISTANCE_BUDGET) and largest_unobserved_m2 >= PREMATURE_M2


def steps_to(coverage: list[float], level: float) -> int | None:
    reached = np.nonzero(np.asarray(coverage) >= level)[0]
    return int(reached[0]) if reached.size else None


LOCAL, PLANNER = "local", "planner"  # who chose a move: the local agent, or a global plan (any kind, home too)


def runs_of(flags: list[bool]) -> list[tuple[int, int]]:
    """(first step, last step) of every run of steps in a row whose flag is set (steps from 1)."""
    runs: list[tuple[int, int]] = []
    for step, flag in enumerate(flags, start=1):
        if flag and runs and runs[-1][1] == step - 1:
            runs[-1] = (runs[-1][0], step)
        elif flag:
            runs.append((step, step))
    return runs


def _longest_idle_run(idle: list[bool], chooser: list[str]) -> dict:
    """The longest run of steps in a row without discoveries (the first of the longest): its first step (from
    1, 0 when there is none), length, and how many of its steps each source chose."""
    first, last = max(runs_of(idle), key=lambda run: run[1] - run[0], default=(0, -1))
    local = chooser[first - 1:last].count(LOCAL) if first else 0
    return {"first_step": first, "steps": last - first + 1, LOCAL: local, PLANNER: last - first + 1 - local}


def step_decomposition(sources: list[str], new_voxels: list[int], path: list, cell_m: float) -> dict:
    """Where a mission's steps went, per source (the local agent's choices, `local`; the global planner's,
    `planner`): `steps`; `idle`, steps that discovered no voxel; `revisits`, steps that ended on a cell of the
    path before them (cells of `cell_m`, the move length, counted from the start, which is visited; a move
    refused by a collision ends where it began, so it is a revisit); `handover_wait`, the local idle steps in a
    row right before each global plan, added up (the steps the handover rule waited); `plans`, the runs of
    planner steps (a plan made again after a collision on the way included), and `barren_plans` those after which
    the local agent flew and discovered nothing before the next plan or the end. And the time between
    discoveries: the start
    (its first scan) is one, each step with new voxels another; `gap_median` / `gap_max` are the steps from each
    to the next (null with no second discovery), `longest_idle_run` the longest run of steps without any, also
    at the end of the mission. `sources` and `new_voxels` are per step, `path` per position (the start first)."""
    assert len(sources) == len(new_voxels) == len(path) - 1, "one source and one count per step, a pose more"
    start = np.asarray(path[0], dtype=np.float64)
    cells = [tuple(np.rint((np.asarray(p) - start) / cell_m).astype(int)) for p in path]
    visited, counts = {cells[0]}, {LOCAL: dict.fromkeys(("steps", "idle", "revisits"), 0)}
    counts[PLANNER] = dict(counts[LOCAL])
    idle = [voxels == 0 for voxels in new_voxels]
    chooser = [LOCAL if source == LOCAL else PLANNER for source in sources]
    waiting = handover_wait = plans = barren_plans = 0  # waiting: local idle steps in a row
    found_since_plan = None  # whether the local agent discovered anything since the last plan (None: no plan yet)
    for step, (who, quiet, cell) in enumerate(zip(chooser, idle, cells[1:])):
        counts[who]["steps"] += 1
        counts[who]["idle"] += quiet
        counts[who]["revisits"] += cell in visited
        visited.add(cell)
        if who == PLANNER and (step == 0 or chooser[step - 1] == LOCAL):  # a plan begins
            handover_wait += waiting
            plans += 1
            barren_plans += found_since_plan is False
            found_since_plan = False
        elif who == LOCAL and not quiet and found_since_plan is not None:
            found_since_plan = True
        waiting = waiting + 1 if who == LOCAL and quiet else 0
    barren_plans += found_since_plan is False and chooser[-1] == LOCAL
    discoveries = [0] + [step for step, quiet in enumerate(idle, start=1) if not quiet]
    gaps = np.diff(discoveries)
    return {**counts, "handover_wait": handover_wait, "plans": plans, "barren_plans": barren_plans,
            "discoveries": len(discoveries),
            "gap_median": float(np.median(gaps)) if gaps.size else None,
            "gap_max": int(gaps.max()) if gaps.size else None,
            "longest_idle_run": _longest_idle_run(idle, chooser)}


def steps_summary(decompositions: list[dict]) -> dict:
    """Episodes' step decompositions added up: each source's steps, idle steps and revisits summed and as shares
    of all steps, the median of the episodes' median gaps, the longest gap and the longest idle run (the first
    episode's of the longest; its first step is in that episode)."""
    total = max(sum(d[who]["steps"] for d in decompositions for who in (LOCAL, PLANNER)), 1)
    out = {}
    for who in (LOCAL, PLANNER):
        for key in ("steps", "idle", "revisits"):
            count = sum(d[who][key] for d in decompositions)
            out[f"{who}_{key}"] = count
            out[f"{who}_{key}_share"] = round(count / total, 4)
    out["handover_wait"] = sum(d["handover_wait"] for d in decompositions)
    out["handover_wait_share"] = round(out["handover_wait"] / total, 4)
    out["plans"] = sum(d["plans"] for d in decompositions)
    out["barren_plans"] = sum(d["barren_plans"] for d in decompositions)
    medians = [d["gap_median"] for d in decompositions if d["gap_median"] is not None]
    maxima = [d["gap_max"] for d in decompositions if d["gap_max"] is not None]
    out["gap_median"] = float(np.median(medians)) if medians else None
    out["gap_max"] = max(maxima) if maxima else None
    out["longest_idle_run"] = max((d["longest_idle_run"] for d in decompositions), key=lambda run: run["steps"],
                                  default={"first_step": 0, "steps": 0, LOCAL: 0, PLANNER: 0})
    return out


def world_kind(spec: str) -> str:
    """'office:seed=3' -> 'office'; every map is of kind 'map'."""
    return spec.partition(":")[0]


def largest_unobserved_m2(mapper: SimulatedMapper) -> float:
    """The largest 8-connected patch of voxels that the ground truth counts as observable from where the robot
    can go (so reachable to look at) and that the robot's map still has unknown, in square metres."""
    unobserved = ((mapper.truth.region & raycast.OBSERVABLE) > 0) & (mapper.map.known_map() == UNKNOWN)
    count, _, stats, _ = cv2.connectedComponentsWithStats(unobserved.astype(np.uint8), connectivity=8)
    largest = int(stats[1:, cv2.CC_STAT_AREA].max()) if count > 1 else 0
    return largest * mapper.config.resolution ** 2


# Why a move collided, by the first of the planners' clearance rules that let it through (see lattice.py), as the
# known map before the move showed it.
COLLISION_RULES = ("escape_near_the_robot",       # less than the robot's radius: only the escape rule allows that
                   "radius_without_margin",       # the radius, but not the mapper's collision margin
                   "half_voxel_allowance",        # radius and margin to the obstacles' cell centres, not their edges
                   "isolated_voxel_flown_through",  # an occupied voxel without occupied neighbours counted as free
                   "unknown_voxel",               # an unknown voxel (never an obstacle for the planners)
                   "not_on_the_known_map")        # every rule kept: the known map was wrong where it flew


def collision_rule(known: np.ndarray, resolution: float, start, move, config: MapperConfig) -> str:
    """The COLLISION_RULES entry of a move that collided. `known`: the known map around the move, `start` the
    robot's position in its frame (metres from its corner)."""
    a = np.asarray(start, dtype=np.float64)
    b = a + ACTION_DIRECTIONS[move.action] * move.length
    samples = max(2, int(np.ceil(move.length / SAMPLE_EVERY_M)) + 1)

    def clearance(obstacle=None) -> float:
        field, _, cell = clearance_field(known, resolution, obstacle=obstacle)
        return raycast.path_clearance(field, cell, a[0], a[1], b[0], b[1], samples)
    radius, margin = planning_clearance(config), config.collision_margin
    planned = clearance()
    for rule, needed in zip(COLLISION_RULES, (radius, radius + margin, radius + margin + resolution / 4)):
        if planned < needed:
            return rule
    comfortable = radius + margin + resolution / 4
    if clearance(known == OCCUPIED) < comfortable:
        return COLLISION_RULES[3]
    if clearance((known == OCCUPIED) | (known == UNKNOWN)) < comfortable:
        return COLLISION_RULES[4]
    return COLLISION_RULES[5]


class AuditedIO(SimulatedIO):
    """The simulated mapper as a mission's mapper, with the rule that let each collided move through counted
    (collision_rule, on the known map within AUDIT_M of the robot before the move)."""
    AUDIT_M = 4.0

    def __init__(self, mapper: SimulatedMapper):
        super().__init__(mapper)
        self.collisions_by_rule = dict.fromkeys(COLLISION_RULES, 0)

    def step(self, action: int, magnitude: float):
        res = self.mapper.config.resolution
        known, origin = self.mapper.known_map()
        here = np.asarray(self.mapper.pose[:2]) - origin
        reach = int(np.ceil(self.AUDIT_M / res))
        corner = np.maximum((here / res).astype(int) - reach, 0)
        window = known[corner[1]:corner[1] + 2 * reach, corner[0]:corner[0] + 2 * reach].copy()
        output = super().step(action, magnitude)
        if output.collision:
            move = Move(int(action), move_length(self.mapper.config, action, magnitude))
            self.collisions_by_rule[collision_rule(window, res, here - corner * res, move, self.mapper.config)] += 1
        return output


def run_episode(world: World, agent_name: str, planner_name: str, seed: int, mission: MissionConfig,
                policy=None, mapper_config: MapperConfig | None = None) -> tuple[dict, list, KnownMap]:
    """(the episode's entry of the evaluation JSON, the robot's path, the known map at the end) of one mission
    from a seeded spawn."""
    config = mapper_config or MapperConfig()
    needed = planning_clearance(config)
    mapper = SimulatedMapper(config)
    first = mapper.reset(seed=seed, world=world)
    agent = make_agent(agent_name, needed, policy, seed)
    run = Mission(AuditedIO(mapper), agent, make_planner(planner_name, needed), mission, first, needed)
    result = run.run()
    entry = {"world": world.spec, "seed": seed, "coverage": [round(float(c), 5) for c in result.coverage],
             "final_coverage": round(float(result.coverage[-1]), 5), "steps_to_90": steps_to(result.coverage, 0.9),
             "distance_m": round(result.distance_m, 2), "collisions": result.collisions,
             "collisions_by_rule": run.io.collisions_by_rule,
             "planner_calls": result.planner_calls,
             "decision_ms_p50": round(float(np.median(result.decision_ms)), 3) if result.decision_ms else None,
             # the frontier agent plans now and then and follows its plan in between: its mean tells its cost
             "decision_ms_mean": round(float(np.mean(result.decision_ms)), 3) if result.decision_ms else None,
             "steps": result.steps, "end_reason": result.end_reason,
             "planned_segments": [list(segment) for segment in result.planned_segments()]}
    new_voxels = [voxels for _, _, voxels in run.history]
    entry["idle_runs"] = [list(span) for span in runs_of([voxels == 0 for voxels in new_voxels])]
    entry["step_sources"] = step_decomposition(result.sources, new_voxels, result.path, config.step_size)
    # the same up to the step that reached 90 %: the steps that made steps_to_90 (null when never reached)
    until = entry["steps_to_90"]
    entry["step_sources_to_90"] = None if until is None else step_decomposition(
        result.sources[:until], new_voxels[:until], result.path[:until + 1], config.step_size)
    entry["largest_unobserved_m2"] = round(largest_unobserved_m2(mapper), 2)
    entry["premature_end"] = premature_end(result.end_reason, entry["largest_unobserved_m2"])
    return entry, result.path, run.io.known_map()


def summary(episodes: list[dict]) -> dict:
    steps_to_90 = [e["steps_to_90"] for e in episodes if e["steps_to_90"] is not None]
    steps = sum(e["steps"] for e in episodes)
    decisions = [e["decision_ms_p50"] for e in episodes if e["decision_ms_p50"] is not None]
    return {"mean_final_coverage": round(float(np.mean([e["final_coverage"] for e in episodes])), 4),
            "median_steps_to_90": float(np.median(steps_to_90)) if steps_to_90 else None,
            "reached_90": f"{len(steps_to_90)}/{len(episodes)}",
            "collisions_per_100_steps": round(100.0 * sum(e["collisions"] for e in episodes) / max(steps, 1), 3),
            "collisions_by_rule": {rule: sum(e["collisions_by_rule"][rule] for e in episodes)
                                   for rule in COLLISION_RULES},
            "premature_ends": sum(e["premature_end"] for e in episodes),
            "decision_ms_p50": round(float(np.median(decisions)), 3) if decisions else None,
            "step_sources": steps_summary([e["step_sources"] for e in episodes]),
            "step_sources_to_90": steps_summary([e["step_sources_to_90"] for e in episodes
                                                 if e["step_sources_to_90"] is not None])}


def summary_by_kind(episodes: list[dict]) -> dict[str, dict]:
    """summary() of the episodes of each world kind (world_kind), kinds in the order they first appear."""
    kinds: dict[str, list[dict]] = {}
    for e in episodes:
        kinds.setdefault(world_kind(e["world"]), []).append(e)
    return {kind: summary(group) for kind, group in kinds.items()}


TIE_COVERAGE = 0.005  # two worlds' mean final coverages this close are a tie (the small maps every agent completes)


def _by_world(episodes: list[dict]) -> dict[str, dict[int, dict]]:
    worlds: dict[str, dict[int, dict]] = {}
    for e in episodes:
        worlds.setdefault(e["world"], {})[e["seed"]] = e
    return worlds


def per_world(agent: list[dict], random: list[dict], baseline: list[dict]) -> dict:
    """An agent's missions world by world against random's and a baseline's on the same episodes (the episodes
    of three `mav-explore evaluate` JSONs): the worlds it takes to 90 % from every spawn, the worlds it beats
    random on (mean final coverage more than TIE_COVERAGE higher; a tie counted apart, and won when it reaches
    90 % from every spawn in fewer steps in all), its median steps to 90 % against the baseline's on the episodes
    both reach, and where it is no later than the baseline (episodes, and worlds from every spawn): it reaches
    90 %, in no more steps than the baseline or where the baseline never does. ValueError when the three did not
    fly the same episodes."""
    runs = [_by_world(agent), _by_world(random), _by_world(baseline)]
    episodes = [{(w, s) for w, seeds in run.items() for s in seeds} for run in runs]
    if not episodes[0] == episodes[1] == episodes[2]:
        raise ValueError("the three evaluations did not fly the same episodes (worlds and spawn seeds): give "
                         "them the same --suite or --worlds, --episodes and --seed")
    mine, theirs, base = runs

    def mean(seeds) -> float:
        return float(np.mean([e["final_coverage"] for e in seeds.values()]))

    def steps_to_90(seeds) -> float:
        steps = [e["steps_to_90"] for e in seeds.values()]
        return math.inf if None in steps else float(sum(steps))
    rows, both, no_later_episodes = [], [], 0
    for world, seeds in mine.items():
        coverage, random_coverage = mean(seeds), mean(theirs[world])
        difference = coverage - random_coverage
        tie = abs(difference) <= TIE_COVERAGE
        pairs = [(seeds[s]["steps_to_90"], base[world][s]["steps_to_90"]) for s in sorted(seeds)]
        both.extend((a, b) for a, b in pairs if a is not None and b is not None)
        no_later = [a is not None and (b is None or a <= b) for a, b in pairs]
        no_later_episodes += sum(no_later)
        rows.append({"world": world, "coverage": round(coverage, 4), "random": round(random_coverage, 4),
                     "baseline": round(mean(base[world]), 4),
                     "reaches_90": all(e["steps_to_90"] is not None for e in seeds.values()),
                     "beats_random": difference > TIE_COVERAGE, "tie": tie,
                     "tie_won": tie and steps_to_90(seeds) < steps_to_90(theirs[world]),
                     "steps_to_90": [a for a, _ in pairs], "baseline_steps_to_90": [b for _, b in pairs],
                     "no_later_than_baseline": all(no_later)})
    ratio = float(np.median([a for a, _ in both]) / np.median([b for _, b in both])) if both else None
    return {"worlds": len(rows),
            "reaching_90": sum(r["reaches_90"] for r in rows),
            "beating_random": sum(r["beats_random"] for r in rows),
            "ties_with_random": sum(r["tie"] for r in rows),
            "ties_won_by_steps_to_90": sum(r["tie_won"] for r in rows),
            "episodes_both_reach_90": len(both),
            "median_steps_to_90_ratio": None if ratio is None else round(ratio, 3),
            "episodes_no_later_than_baseline": no_later_episodes,
            "worlds_no_later_than_baseline": sum(r["no_later_than_baseline"] for r in rows),
            "per_world": rows}
