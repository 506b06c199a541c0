"""`mav-explore compare`: trained policies, the random policy and the frontier teacher scored on the same unseen
episodes under the training rules (mav_explore_rl.evaluation): per world kind, the mean final coverage with its
95 % interval, collisions per 100 steps, and each policy's ratio to random. Writes the JSON and a bar chart.

    mav-explore compare runs/new_s0 runs/demo_s0 --worlds 20 --spawns 2 --out runs/compare.json

A run folder gives its model.pt (ours) or model.zip (an --algo sb3-* run); a label is the folder's name, or
LABEL=FOLDER. Each policy is evaluated under its own run's rules unless --rules is given.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from tqdm import tqdm

from mav_explore_cli.threads import add_threads_option, use_threads
from mav_explore_cli.train import env_change
from mav_explore_rl import evaluation, reports
from mav_explore_rl.checkpoints import load_checkpoint, load_policy
from mav_explore_rl.env_config import ENV_PRESETS, GENERATED_KINDS, env_rules
from mav_explore_rl.peers import load_peer, sb3_factory
from mav_explore_rl.training import saved_run_config


def add_parser(commands) -> None:
    parser = commands.add_parser("compare", help="score trained policies against random and the frontier teacher",
                                 description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="*", help="run folders of mav-explore train (LABEL=FOLDER to name one)")
    parser.add_argument("--worlds", type=int, default=20, help="unseen worlds per kind (default: 20)")
    parser.add_argument("--spawns", type=int, default=2, help="spawns per world (default: 2)")
    parser.add_argument("--kinds", default="primitives,rooms",
                        help="world kinds, comma-separated: primitives, rooms, maze, forest (default: "
                             "primitives,rooms; maze and forest are kinds the presets never trained on)")
    parser.add_argument("--rules", choices=("default", "thesis"), default="default",
                        help="the rules random and the teacher are scored under, and every run whose folder does "
                             "not say (default: default)")
    parser.add_argument("--env", action="append", default=[], metavar="FIELD=VALUE", type=env_change,
                        help="a setting of --rules changed (as train --env), for random, the teacher and every "
                             "run scored under --rules")
    parser.add_argument("--same-rules", action="store_true",
                        help="score every run under --rules, not under its own (a thesis-rules model with the "
                             "shield, say)")
    parser.add_argument("--no-baselines", action="store_true", help="skip random and the frontier teacher")
    parser.add_argument("--out", type=Path, required=True, help="the JSON; the chart is written beside it (.png)")
    add_threads_option(parser, "the trained policies decide with")
    parser.set_defaults(run=run)


def _policy(folder: Path):
    """(factory, EnvConfig it was trained under or None when its folder does not say, the poses of the path trail
    its frames show) of a run folder."""
    if (folder / "model.zip").is_file():
        model, rules = load_peer(folder)
        return sb3_factory(model), rules, rules.trail_steps
    policy = load_policy(folder / "model.pt")
    rules = None
    if (folder / "checkpoint.pt").is_file():
        rules = saved_run_config(load_checkpoint(folder)["run"]).env_config
    return evaluation.greedy_factory(policy.learner), rules, policy.trail_steps


def rule_changes(rules) -> dict:
    """An EnvConfig as the preset it is, or the settings where it differs from every preset's nearest one."""
    changes = {name: {k: v for k, v in dataclasses.asdict(rules).items() if getattr(preset, k) != v}
               for name, preset in ENV_PRESETS.items()}
    name = min(changes, key=lambda n: len(changes[n]))
    return {"preset": name, "changes": changes[name]}


def run(args) -> int:
    if args.worlds < 1 or args.spawns < 1:
        print("mav-explore compare: --worlds and --spawns must be >= 1")
        return 2
    kinds = tuple(k for k in args.kinds.split(",") if k)
    unknown = sorted(set(kinds) - set(GENERATED_KINDS))
    if unknown:
        print(f"mav-explore compare: unknown world kinds {unknown} (one of {', '.join(GENERATED_KINDS)})")
        return 2
    use_threads(args.threads, "mav-explore compare")
    policies = {}
    try:
        shared_rules = env_rules(args.rules, dict(args.env))
        for entry in args.runs:
            label, _, folder = entry.rpartition("=") if "=" in entry else (Path(entry).name, "", entry)
            factory, rules, trail_steps = _policy(Path(folder))
            scored = shared_rules if args.same_rules or rules is None else rules
            # The trail is what the policy sees, not a rule of the world: its own under any rules.
            policies[label] = (factory, dataclasses.replace(scored, trail_steps=trail_steps))
    except (ValueError, OSError, KeyError) as exc:  # PolicyError is a ValueError
        print(f"mav-explore compare: {exc}")
        return 2
    if not args.no_baselines:
        policies = {"random": (evaluation.random_factory(), shared_rules),
                    "frontier teacher": (evaluation.frontier_factory(), shared_rules), **policies}
    episodes = evaluation.eval_episodes(kinds, args.worlds, args.spawns)
    report = {"episodes": len(episodes), "worlds_per_kind": args.worlds, "spawns": args.spawns, "policies": {}}
    bar = tqdm(total=len(episodes) * len(policies), unit="episode", desc="compare", dynamic_ncols=True)
    for label, (factory, rules) in policies.items():
        bar.set_postfix_str(label)
        results = evaluation.run_episodes(factory, episodes, rules, progress=bar.update)
        report["policies"][label] = {"rules": rule_changes(rules), "summary": reports.summarise(results),
                                     "final_coverage": [round(r["final_coverage"], 4) for r in results]}
    bar.close()
    if "random" in report["policies"]:
        random = report["policies"]["random"]["summary"]
        for entry in report["policies"].values():
            entry["ratio_to_random"] = {kind: round(block["mean"] / random[kind]["mean"], 2)
                                        for kind, block in entry["summary"].items() if random[kind]["mean"] > 0}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    picture = reports.interval_bars({label: entry["summary"] for label, entry in report["policies"].items()},
                                    args.out.with_suffix(".png"),
                                    title=f"Final coverage, {args.worlds} unseen worlds x {args.spawns} spawns per "
                                          "kind (95 % intervals)")
    print(json.dumps({label: entry["summary"] for label, entry in report["policies"].items()}, indent=1))
    print(f"compare: {args.out}, {picture}")
    return 0
