"""`mav-explore evaluate`: whole exploration missions of one agent (with or without a global planner) on seeded
worlds and real maps, in-process on the simulated mapper, written as JSON:

  {"agent": "frontier", "global_planner": "none", "model": null, "max_steps": 3000,
   "episodes": [{"world", "seed", "coverage" (after every step, the start included, in [0, 1], never decreasing),
                 "final_coverage", "steps_to_90" (null if never), "distance_m", "collisions", "planner_calls",
                 "decision_ms_p50", "steps", "end_reason", "largest_unobserved_m2", "premature_end"}],
   "summary": {"mean_final_coverage", "median_steps_to_90", "reached_90", "collisions_per_100_steps",
               "premature_ends", "decision_ms_p50"}}

`premature_end`: the mission ended as complete (no_reachable_frontier) while the ground truth still had a patch
of at least 4 m^2 (`largest_unobserved_m2`) of unobserved space that is observable from where the robot can go:
a planner bug, never a finished exploration.

Coverage is the observed share of the free space observable from where the robot can go. `--plots DIR` draws
the coverage curves of every agent evaluated into DIR so far on the same axes (one PNG per world; the runs are
kept in DIR/curves.json) and a trajectory over the map per episode, labelled by agent, planner and model (the
model's folder and file), so runs of two models share one folder. `--suite default`: seeded primitives and
rooms worlds and every map in ../shared/maps. Every world is loaded before the first episode: a spec that
cannot be loaded fails at once, naming it.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
from tqdm import tqdm

from mav_explore_cli.threads import add_threads_option, use_threads
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.worlds import WorldSpecError
from mav_explore_missions import evaluation
from mav_explore_missions.mission import MissionConfig
from mav_explore_rl import reports
from mav_explore_rl.checkpoints import DEFAULT_MODEL, PolicyError, load_policy


def add_parser(commands) -> None:
    parser = commands.add_parser("evaluate", help="run exploration missions and measure coverage",
                                 description=__doc__)
    parser.add_argument("--agent", choices=("random", "frontier", "dqn"), required=True)
    parser.add_argument("--model", type=Path, help="the dqn agent's model.pt or the run folder of mav-explore train "
                        "holding it (default: the shipped model)")
    parser.add_argument("--global-planner", choices=("none", "best-position", "frontier"), default="none")
    add_threads_option(parser, "the dqn agent decides with")
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--worlds", nargs="+", metavar="SPEC", help="world specs: primitives:seed=7, map:PATH.yaml")
    where.add_argument("--suite", choices=("default",))
    parser.add_argument("--maps", type=Path, help="the folder of the suite's maps (default: ../shared/maps)")
    parser.add_argument("--episodes", type=int, default=1, help="episodes per world (spawn seeds seed, seed+1, ...)")
    parser.add_argument("--max-steps", type=int, default=MissionConfig.max_steps, help="step budget of a mission")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, required=True, help="where the results go")
    parser.add_argument("--plots", type=Path, metavar="DIR", help="coverage curves and trajectories (PNG)")
    parser.set_defaults(run=run)
    against = commands.add_parser(
        "per-world", help="an agent's missions world by world against random's and a baseline's",
        description="Three JSONs of mav-explore evaluate on the same episodes: the worlds the agent takes to 90 % "
                    "from every spawn, the worlds it beats random on (ties apart), its median steps to 90 % "
                    "against the baseline's on the episodes both reach, and where it is no later (JSON).")
    against.add_argument("agent", type=Path, help="the agent's evaluation JSON")
    against.add_argument("--random", type=Path, required=True, help="random's, on the same episodes")
    against.add_argument("--baseline", type=Path, required=True, help="the baseline's (the frontier agent)")
    against.add_argument("--json", type=Path, help="also write the comparison here")
    against.set_defaults(run=per_world)


def per_world(args) -> int:
    runs = []
    for path in (args.agent, args.random, args.baseline):
        try:
            runs.append(json.loads(path.read_text())["episodes"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            print(f"mav-explore per-world: '{path}' is not an evaluation of mav-explore evaluate "
                  f"({type(exc).__name__}: {exc})")
            return 2
    try:
        result = evaluation.per_world(*runs)
    except (ValueError, KeyError, TypeError) as exc:
        print(f"mav-explore per-world: {exc}")
        return 2
    text = json.dumps(result, indent=1)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    print(text)
    return 0


def label(agent: str, planner: str, model: str | None = None) -> str:
    """'dqn + best-position', with the model as its folder and file ('dqn (run_a/model.pt) + best-position')."""
    name = agent if model is None else f"{agent} ({Path(model).parent.name}/{Path(model).name})"
    return name if planner == "none" else f"{name} + {planner}"


def model_file(path: Path) -> Path:
    """A model.pt as it is; a run folder (as `compare` takes) as its model.pt. Raises PolicyError for a folder
    without one."""
    if not path.is_dir():
        return path
    if not (path / "model.pt").is_file():
        raise PolicyError(f"'{path}' is a folder without model.pt: give a model.pt or the run folder of "
                          f"mav-explore train that holds it")
    return path / "model.pt"


def run(args) -> int:
    if args.episodes < 1 or args.max_steps < 1:
        print("mav-explore evaluate: --episodes and --max-steps must be >= 1")
        return 2
    model = policy = None
    if args.agent == "dqn":
        use_threads(args.threads, "mav-explore evaluate")
        try:
            model = model_file(args.model or DEFAULT_MODEL)
            policy = load_policy(model)  # once: a model that cannot serve fails before any episode, naming it
        except PolicyError as exc:
            print(f"mav-explore evaluate: {exc}")
            return 2
    specs = args.worlds or evaluation.default_suite(args.maps or evaluation.SHARED_MAPS)
    config = MapperConfig()
    try:
        worlds = evaluation.load_worlds(specs, config.resolution)
    except (WorldSpecError, ValueError, OSError) as exc:
        print(f"mav-explore evaluate: {exc}")
        return 2
    mission = MissionConfig(max_steps=args.max_steps)
    episodes, paths = [], []
    runs = [(spec, args.seed + k) for spec in specs for k in range(args.episodes)]
    bar = tqdm(runs, unit="episode", desc=f"evaluate {label(args.agent, args.global_planner)}", dynamic_ncols=True)
    for spec, seed in bar:
        bar.set_postfix_str(spec if len(spec) < 40 else "..." + spec[-37:])
        entry, path, known = evaluation.run_episode(worlds[spec], args.agent, args.global_planner, seed, mission,
                                                    policy, config)
        episodes.append(entry)
        paths.append((path, known))
    result = {"agent": args.agent, "global_planner": args.global_planner, "model": str(model) if model else None,
              "max_steps": args.max_steps, "episodes": episodes, "summary": evaluation.summary(episodes)}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result) + "\n")
    if args.plots:
        draw(args.plots, result, worlds, paths)
    print(json.dumps({"agent": label(args.agent, args.global_planner), **result["summary"], "json": str(args.json)},
                     indent=2))
    return 0


def world_name(spec: str) -> str:
    """A short name: 'rooms:seed=3' as it is, a map by its folder and file ('nav2_bringup/warehouse')."""
    if spec.startswith("map:"):
        path = Path(spec[4:])
        return f"{path.parent.name}/{path.stem}"
    return spec


def _file(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_")


def draw(folder: Path, result: dict, worlds: dict, paths: list) -> None:
    """Coverage curves of every agent evaluated into `folder` so far (curves.json keeps them), and one
    trajectory per episode of this run over its final known map."""
    folder.mkdir(parents=True, exist_ok=True)
    store = folder / "curves.json"
    curves = json.loads(store.read_text()) if store.exists() else {}
    name = label(result["agent"], result["global_planner"], result["model"])
    for entry in result["episodes"]:
        curves.setdefault(world_name(entry["world"]), {})[f"{name} (seed {entry['seed']})"] = entry["coverage"]
    store.write_text(json.dumps(curves) + "\n")
    for world, lines in curves.items():
        reports.coverage_plot({k: np.array(v) for k, v in sorted(lines.items())},
                              folder / f"coverage_{_file(world)}.png", title=f"Coverage on {world}")
    for entry, (path, known) in zip(result["episodes"], paths):
        file = _file(f"{world_name(entry['world'])}_{name}_{entry['seed']}")
        reports.trajectory_plot(worlds[entry["world"]], known.grid, known.origin, known.resolution, np.array(path),
                                folder / f"trajectory_{file}.png", segments=entry["planned_segments"],
                                title=f"{name} on {world_name(entry['world'])}: coverage {entry['final_coverage']:.2f} "
                                      f"after {entry['steps']} steps ({entry['end_reason']})")
