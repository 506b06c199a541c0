"""`mav-explore results`: the current results tables, made from the summary JSON committed in docs/results/.

`mav-explore results` prints the README's table; `--full` the tables of docs/results/results.md. A test compares
both with what is committed, so a table cannot drift from the JSON it came from. Intervals are 95 % percentile
bootstraps of the episodes' final coverage (pure Python, seeded: the same JSON always prints the same table).
"""
from __future__ import annotations

import json
import math
import random
import statistics
from pathlib import Path

# The repository's docs/results: from the working directory (the repository root, as every command of the README
# runs), else beside the sources (a checkout imported in place).
RESULTS = next((folder for folder in (Path("docs") / "results",
                                      Path(__file__).resolve().parent.parent / "docs" / "results")
                if folder.is_dir()), Path("docs") / "results")

# The suite's evaluations, in the order of the table: (file, agent, planner and its handover). The missions' default
# first (the frontier planner after 3 idle steps), the best-position planner after 10 (the default before it).
SUITE = (("suite_dqn_frontier.json", "dqn (shipped model)", "frontier, after 3 idle steps"),
         ("suite_dqn_best-position.json", "dqn (shipped model)", "best-position, after 10 idle steps"),
         ("suite_dqn_none.json", "dqn (shipped model)", "none"),
         ("suite_frontier_none.json", "frontier (baseline)", "none"),
         ("suite_random_frontier.json", "random", "frontier, after 3 idle steps"),
         ("suite_random_best-position.json", "random", "best-position, after 10 idle steps"))
PLANNER_SHORT = {"frontier": " + f", "best-position": " + bp", "none": ""}
RESAMPLES = 10_000


def add_parser(commands) -> None:
    parser = commands.add_parser("results", help="the current results tables (markdown), from docs/results/",
                                 description=__doc__)
    parser.add_argument("--full", action="store_true", help="every table of docs/results/results.md")
    parser.add_argument("--folder", type=Path, default=RESULTS, help="the summary JSON's folder (default: docs/results)")
    parser.add_argument("--kinds", type=Path, nargs="+", metavar="JSON",
                        help="instead: evaluations of the same episodes (`mav-explore evaluate` JSON, the frontier "
                             "baseline's first) kind by kind, each against the first")
    parser.set_defaults(run=run)


def run(args) -> int:
    if args.kinds:
        try:
            print(kinds_table(args.kinds), end="")
        except (OSError, ValueError, KeyError, TypeError) as exc:
            print(f"mav-explore results --kinds: {type(exc).__name__}: {exc}")
            return 2
        return 0
    try:
        print(full_tables(args.folder) if args.full else readme_table(args.folder), end="")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        print(f"mav-explore results: '{args.folder}' does not hold the results' summaries "
              f"({type(exc).__name__}: {exc})")
        return 2
    return 0


def interval(values: list[float], seed: int = 0) -> tuple[float, float, float]:
    """(mean, low, high): the mean and its 95 % percentile-bootstrap interval."""
    if len(values) < 2:
        mean = statistics.fmean(values) if values else float("nan")
        return mean, mean, mean
    rng = random.Random(seed)
    n = len(values)
    means = sorted(statistics.fmean(rng.choices(values, k=n)) for _ in range(RESAMPLES))
    return statistics.fmean(values), means[int(0.025 * RESAMPLES)], means[int(0.975 * RESAMPLES) - 1]


def _load(folder: Path, name: str) -> dict:
    return json.loads((Path(folder) / name).read_text())


def _suite_rows(folder: Path):
    for name, agent, planner in SUITE:
        result = _load(folder, name)
        episodes = result["episodes"]
        mean, low, high = interval([e["final_coverage"] for e in episodes])
        reached = [e["steps_to_90"] for e in episodes if e["steps_to_90"] is not None]
        steps = sum(e["steps"] for e in episodes)
        collisions = sum(e["collisions"] for e in episodes)
        premature = sum(bool(e.get("premature_end")) for e in episodes)
        yield (agent, planner, f"{mean:.3f} [{low:.3f}, {high:.3f}]", f"{len(reached)}/{len(episodes)}",
               f"{statistics.median(reached):g}" if reached else "–", f"{100.0 * collisions / steps:.2f}",
               str(premature))


def _table(header: tuple, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def suite_table(folder: Path = RESULTS) -> str:
    return _table(("local agent", "global planner", "mean final coverage [95 %]", "episodes to 90 %",
                   "median steps to 90 %", "collisions / 100 steps", "premature ends"), _suite_rows(folder))


def training_table(folder: Path = RESULTS) -> str:
    policies = _load(folder, "training.json")["policies"]
    def cell(entry):
        return f"{entry['mean']:.3f} [{entry['low']:.3f}, {entry['high']:.3f}]"
    rows = [(name, cell(p["all"]), cell(p["primitives"]), cell(p["rooms"]),
             f"{p['all']['collisions_per_100_steps']:.2f}") for name, p in policies.items()]
    return _table(("policy", "all 80 episodes", "primitives (40)", "rooms (40)", "collisions / 100 steps"), rows)


def readme_table(folder: Path = RESULTS) -> str:
    """The README's results: the mission suite."""
    return suite_table(folder)


def per_world_table(folder: Path = RESULTS) -> str:
    episodes = {}
    for name, agent, planner in SUITE:
        for e in _load(folder, name)["episodes"]:
            episodes.setdefault(e["world"], {}).setdefault((agent, planner), []).append(e)
    columns = [(agent, planner) for _, agent, planner in SUITE]
    header = ("world",) + tuple(f"{a.split(' ')[0]}{PLANNER_SHORT[p.split(',')[0]]}" for a, p in columns)
    rows = []
    for world, by_agent in episodes.items():
        cells = []
        for column in columns:
            runs = sorted(by_agent.get(column, []), key=lambda e: e["seed"])
            cells.append(" / ".join(f"{e['final_coverage']:.2f} ({_steps(e['steps_to_90'])})" for e in runs))
        rows.append((_world_name(world),) + tuple(cells))
    return _table(header, rows)


def _steps(steps) -> str:
    return "–" if steps is None else str(steps)


def _world_name(spec: str) -> str:
    if spec.startswith("map:"):
        return "/".join(Path(spec[4:]).with_suffix("").parts[-2:])
    return spec.replace("seed=2199023255552", "seed=2^41").replace("seed=2199023255553", "seed=2^41+1")


def targets_table(folder: Path = RESULTS) -> str:
    p = _load(folder, "suite_per_world.json")
    rows = [("worlds taken to 90 % from both spawns", f"{p['reaching_90']} of {p['worlds']}"),
            ("worlds where it beats random + frontier (ties: within 0.005)",
             f"{p['beating_random']}, {p['ties_with_random']} ties "
             f"({p['ties_won_by_steps_to_90']} won on the steps to 90 %)"),
            ("median steps to 90 % against the frontier baseline's (episodes both reach)",
             f"{p['median_steps_to_90_ratio']:.2f}× ({p['episodes_both_reach_90']} episodes)"),
            ("no later than the frontier baseline", f"{p['episodes_no_later_than_baseline']} episodes, "
                                                   f"{p['worlds_no_later_than_baseline']} worlds from both spawns")]
    return _table(("dqn + frontier, world by world", "now"), rows)


def held_out_table(folder: Path = RESULTS) -> str:
    """The frontier baseline on held-out generated worlds (planners_heldout_frontier_none.json), kind by kind."""
    episodes = _load(folder, "planners_heldout_frontier_none.json")["episodes"]
    rows = []
    for kind in dict.fromkeys(e["kind"] for e in episodes):
        of_kind = [e for e in episodes if e["kind"] == kind]
        mean, low, high = interval([e["final_coverage"] for e in of_kind])
        reached = sum(e["steps_to_90"] is not None for e in of_kind)
        collisions = 100.0 * sum(e["collisions"] for e in of_kind) / sum(e["steps"] for e in of_kind)
        rows.append((kind, str(len(of_kind)), f"{mean:.3f} [{low:.3f}, {high:.3f}]", f"{reached}/{len(of_kind)}",
                     f"{collisions:.2f}", str(sum(bool(e["premature_end"]) for e in of_kind))))
    return _table(("world kind", "episodes", "mean final coverage [95 %]", "episodes to 90 %",
                   "collisions / 100 steps", "premature ends"), rows)


def full_tables(folder: Path = RESULTS) -> str:
    return ("## Missions on the default suite\n\n" + suite_table(folder)
            + "\n## World by world (dqn + frontier against random + frontier and the baseline, 3-step handover)\n\n"
            + targets_table(folder)
            + "\n## Final coverage per world (steps to 90 % in brackets; spawn 0 / spawn 1; f = frontier, bp = "
              "best-position)\n\n"
            + per_world_table(folder)
            + "\n## The frontier baseline on held-out generated worlds (20 worlds of six kinds, 2 spawns, 3,000 steps)\n\n"
            + held_out_table(folder)
            + "\n## Training score of the shipped model (training rules, unseen worlds)\n\n" + training_table(folder))


def kinds_table(paths: list[Path]) -> str:
    """Evaluations of the same episodes, kind by kind, each against the first (the baseline): mean final coverage
    with its interval per world kind and over all, episodes to 90 %, the median over episode pairs of the steps to
    90 % against the baseline's (pairs both reach), worlds whose median steps to 90 % over the spawns is no later
    than the baseline's (never reaching it counts as infinitely late), collisions and premature ends."""
    runs = [(Path(path).stem, json.loads(Path(path).read_text())["episodes"]) for path in paths]
    baseline = {(e["world"], e["seed"]): e for e in runs[0][1]}
    kinds = sorted({e["world"].split(":")[0] for e in runs[0][1]})

    def late(steps):
        return math.inf if steps is None else steps
    rows = []
    for name, episodes in runs:
        if sorted((e["world"], e["seed"]) for e in episodes) != sorted(baseline):
            raise ValueError(f"{name} was not flown on the baseline's episodes")
        cells = []
        for kind in kinds + [None]:
            of_kind = [e["final_coverage"] for e in episodes if kind is None or e["world"].split(":")[0] == kind]
            cells.append("{:.3f} [{:.3f}, {:.3f}]".format(*interval(of_kind)))
        ratios = [e["steps_to_90"] / baseline[(e["world"], e["seed"])]["steps_to_90"] for e in episodes
                  if e["steps_to_90"] is not None and baseline[(e["world"], e["seed"])]["steps_to_90"] is not None]
        worlds = {}
        for e in episodes:
            worlds.setdefault(e["world"], []).append((late(e["steps_to_90"]),
                                                      late(baseline[(e["world"], e["seed"])]["steps_to_90"])))
        no_later = sum(statistics.median(a for a, _ in pairs) <= statistics.median(b for _, b in pairs)
                       for pairs in worlds.values())
        reached = sum(e["steps_to_90"] is not None for e in episodes)
        collisions = 100.0 * sum(e["collisions"] for e in episodes) / sum(e["steps"] for e in episodes)
        rows.append((name, *cells, f"{reached}/{len(episodes)}",
                     f"{statistics.median(ratios):.2f}× ({len(ratios)})" if ratios else "–",
                     f"{no_later}/{len(worlds)}", f"{collisions:.2f}",
                     str(sum(bool(e["premature_end"]) for e in episodes))))
    return _table(("evaluation", *kinds, "all", "episodes to 90 %", "median steps to 90 % / baseline's (pairs)",
                   "worlds no later", "collisions / 100 steps", "premature ends"), rows)
