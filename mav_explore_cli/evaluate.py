"""`mav-explore evaluate`: whole exploration missions of one agent (with or without a global planner) on seeded
worlds and real maps, in-process on the simulated mapper, written as JSON:

  {"agent": "frontier", "global_planner": "none", "model": null, "max_steps": 3000,
   "mission": {every MissionConfig setting the missions flew with: max_steps, stuck_steps, ...},
   "episodes": [{"world", "seed", "coverage" (after every step, the start included, in [0, 1], never decreasing),
                 "final_coverage", "steps_to_90" (null if never), "distance_m", "collisions", "planner_calls",
                 "decision_ms_p50", "steps", "end_reason", "largest_unobserved_m2", "premature_end",
                 "planned_segments", "idle_runs", "step_sources", "step_sources_to_90"}],
   "summary": {"mean_final_coverage", "median_steps_to_90", "reached_90", "collisions_per_100_steps",
               "premature_ends", "decision_ms_p50", "step_sources", "step_sources_to_90"},
   "by_kind": {"office": {the summary of the office worlds' episodes}, "map": {...}, ...}}

`step_sources`: where the steps went, per chooser (`local`: the local agent; `planner`: a global plan): its
`steps`, `idle` steps (no new voxels) and `revisits` (ending on a 0.5 m cell the path had been on), the
`discoveries`, the steps between one and the next (`gap_median`, `gap_max`) and the `longest_idle_run` (its
`first_step`, `steps`, and the steps of each chooser in it); `step_sources_to_90` the same up to the step that
reached 90 % (null if never). `handover_wait`: the local idle steps in a row right before each global plan
(what the handover rule waited); `plans`, the runs of planner steps, and `barren_plans`, those after which
the local agent found nothing before the next plan. The command prints them as two tables (the whole missions;
the steps up to 90 %), episode by episode and kind by kind.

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

import dataclasses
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
from mav_explore_ros.settings import add_options, settings_of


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
    add_options(parser, MissionConfig)  # --max-steps, --stuck-steps (the handover to the global planner), ...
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
    if args.episodes < 1:
        print("mav-explore evaluate: --episodes must be >= 1")
        return 2
    try:
        mission = MissionConfig(**{name: getattr(args, name) for name in settings_of(MissionConfig)})
    except ValueError as exc:
        print(f"mav-explore evaluate: {exc}")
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
    episodes, paths = [], []
    runs = [(spec, args.seed + k) for spec in specs for k in range(args.episodes)]
    bar = tqdm(runs, unit="episode", desc=f"evaluate {label(args.agent, args.global_planner)}", dynamic_ncols=True)
    for spec, seed in bar:
        bar.set_postfix_str(spec if len(spec) < 40 else "..." + spec[-37:])
        entry, path, known = evaluation.run_episode(worlds[spec], args.agent, args.global_planner, seed, mission,
                                                    policy, config)
        episodes.append(entry)
        # the World by the spec as given: its own spec can be shorter ('rooms:seed=0,width=12' is 'rooms:seed=0')
        paths.append((worlds[spec], path, known))
    result = {"agent": args.agent, "global_planner": args.global_planner, "model": str(model) if model else None,
              "max_steps": args.max_steps, "mission": dataclasses.asdict(mission), "episodes": episodes,
              "summary": evaluation.summary(episodes),
              "by_kind": evaluation.summary_by_kind(episodes)}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result) + "\n")
    if args.plots:
        draw(args.plots, result, paths)
    print(f"where the steps went, whole missions:\n{steps_table(result, 'step_sources')}")
    print(f"where the steps went, up to 90 % coverage:\n{steps_table(result, 'step_sources_to_90')}")
    printed = {key: value for key, value in result["summary"].items() if not key.startswith("step_sources")}
    print(json.dumps({"agent": label(args.agent, args.global_planner), **printed, "json": str(args.json)}, indent=2))
    return 0


STEPS_COLUMNS = ("coverage", "to 90", "steps", "local", "planner", "idle l/p", "wait", "plans/barren",
                 "revisits l/p", "gap med/max", "longest idle l/p")


def steps_table(result: dict, key: str) -> str:
    """Where the steps went (`key`: step_sources or step_sources_to_90 of the JSON), one row per episode and one
    per world kind that has them."""
    def row(name: str, coverage: float, to_90, s: dict) -> list[str]:
        run = s["longest_idle_run"]
        return [name, f"{coverage:.3f}", _number(to_90), str(s["local_steps"] + s["planner_steps"]),
                str(s["local_steps"]), str(s["planner_steps"]), f"{s['local_idle']}/{s['planner_idle']}",
                str(s["handover_wait"]), f"{s['plans']}/{s['barren_plans']}",
                f"{s['local_revisits']}/{s['planner_revisits']}",
                f"{_number(s['gap_median'])}/{_number(s['gap_max'])}",
                f"{run['steps']} ({run['local']}/{run['planner']})"]
    rows = [row(f"{world_name(e['world'])} #{e['seed']}", e["final_coverage"], e["steps_to_90"],
                evaluation.steps_summary([e[key]])) for e in result["episodes"] if e[key] is not None]
    rows += [row(f"{kind} (all)", summary["mean_final_coverage"], summary["median_steps_to_90"], summary[key])
             for kind, summary in result["by_kind"].items()
             if summary[key]["local_steps"] + summary[key]["planner_steps"]]
    header = ["episode", *STEPS_COLUMNS]
    widths = [max(len(r[k]) for r in rows + [header]) for k in range(len(header))]
    return "\n".join("  ".join(cell.ljust(width) for cell, width in zip(r, widths)).rstrip()
                     for r in [header] + rows)


def _flags(runs: list, steps: int) -> np.ndarray:
    """A flag per step, set on the steps of the runs ([first, last, ...], steps from 1)."""
    flags = np.zeros(steps, dtype=bool)
    for first, last, *_ in runs:
        flags[first - 1:last] = True
    return flags


def _number(value) -> str:
    return "-" if value is None else f"{value:g}"


def world_name(spec: str) -> str:
    """A short name: 'rooms:seed=3' as it is, a map by its folder and file ('nav2_bringup/warehouse')."""
    if spec.startswith("map:"):
        path = Path(spec[4:])
        return f"{path.parent.name}/{path.stem}"
    return spec


def _file(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_")


def draw(folder: Path, result: dict, paths: list) -> None:
    """Coverage curves of every agent evaluated into `folder` so far (curves.json keeps them), where this run's
    steps went (a timeline per episode), and one trajectory per episode of this run over its final known map."""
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
    episodes = {f"{world_name(e['world'])} #{e['seed']}": e for e in result["episodes"]}
    reports.steps_plot({n: (_flags(e["planned_segments"], e["steps"]), _flags(e["idle_runs"], e["steps"]))
                        for n, e in episodes.items()},
                       folder / f"steps_{_file(name)}.png", title=f"Where the steps of {name} went",
                       marks={n: e["steps_to_90"] for n, e in episodes.items()})
    for entry, (world, path, known) in zip(result["episodes"], paths):
        file = _file(f"{world_name(entry['world'])}_{name}_{entry['seed']}")
        reports.trajectory_plot(world, known.grid, known.origin, known.resolution, np.array(path),
                                folder / f"trajectory_{file}.png", segments=entry["planned_segments"],
                                title=f"{name} on {world_name(entry['world'])}: coverage {entry['final_coverage']:.2f} "
                                      f"after {entry['steps']} steps ({entry['end_reason']})")
