"""`mav-explore train`: in-process DQN training on N local environments, with a progress bar (steps/s, episode
return, coverage, loss, ETA), TensorBoard logs (<out>/tensorboard), a greedy evaluation every --eval-every steps
on seeded worlds never trained on (<out>/evaluations.json, <out>/eval_coverage.png), and checkpoints written
atomically (<out>/checkpoint.pt: weights, optimiser, step counters, RNG states and config; <out>/model.pt: the
policy alone, for policy_server_node and `mav-explore evaluate`).

--resume DIR continues a run with its step counter and schedules. The replay buffer itself is not checkpointed
(it is refilled for learning_starts steps after a resume) unless --save-replay. The checkpoint and model are
written before the final evaluation. Ctrl-C (SIGINT) or SIGTERM at any point writes a final checkpoint and exits
with code 130 (0: a finished run). A run folder that already holds a run is refused unless --resume continues
it or --overwrite replaces it; a mistake in the options is refused before anything is written (exit code 2).
"""
from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from tqdm import tqdm

from mav_explore_cli.threads import add_threads_option, use_threads
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.worlds import WorldSpecError
from mav_explore_rl import evaluation, reports
from mav_explore_rl.checkpoints import load_checkpoint
from mav_explore_rl.env_config import check_world, parse_env_change
from mav_explore_rl.peers import train_peer
from mav_explore_rl.training import RunConfig, Trainer, load_learner_config, preset_path, saved_run_config
from mav_explore_ros.settings import add_options, given_settings, settings_of

# What a run writes into its folder (training.Trainer; learning-curve's picture by default): --overwrite removes
# these, and only in a folder that holds one of the RUN_MARKERS (pictures alone do not make a folder a run's).
RUN_OUTPUTS = ("checkpoint.pt", "model.pt", "best_model.pt", "model.zip", "evaluations.json", "eval_coverage.png",
               "learning_curve.png", "tensorboard")
# Exit code of a run ended by Ctrl-C (SIGINT) or SIGTERM, its checkpoint written: 128 + SIGINT, as shells report
# a command that Ctrl-C ended, so a script can tell it from a finished run (0) and from a refused start (2).
INTERRUPTED_EXIT_CODE = 130
RUN_MARKERS = ("checkpoint.pt", "model.pt", "model.zip", "evaluations.json", "tensorboard")


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Every option's default in --help (the settings' options say theirs already), and the description's
    paragraphs as they are written."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "(default:" in text or action.default is argparse.SUPPRESS or not action.option_strings:
            return text
        return text + " (default: %(default)s)"


def whole_number(low: int):
    """An argparse type: an int >= low, refused naming the option (argparse adds its name)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not a whole number") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value
    return parse


def refuse_below_range(parser: argparse.ArgumentParser, config_class) -> None:
    """The options of `config_class`'s settings with a lower bound refuse a value below it as argparse refuses
    any bad value: exit code 2 and a message naming the option ("argument --envs: must be >= 1, got 0")."""
    settings = settings_of(config_class)
    for action in parser._actions:
        spec = settings.get(action.dest)
        if spec is not None and spec.metadata["low"] is not None and type(spec.default) is int:
            action.type = whole_number(spec.metadata["low"])


def env_change(text: str):
    """argparse type of --env: (field, typed value), or argparse's error naming the fields."""
    try:
        return parse_env_change(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_parser(commands) -> None:
    parser = commands.add_parser("train", help="train the DQN in-process", description=__doc__,
                                 formatter_class=_HelpFormatter)
    parser.add_argument("--algo", choices=("dqn", "sb3-dqn", "sb3-ppo", "sb3-a2c"), default="dqn",
                        help="our Rainbow-style DQN, or a Stable-Baselines3 learner on the same environment, input "
                             "and evaluation (mav_explore_rl/peers.py; the preset's settings are ours only)")
    parser.add_argument("--preset", choices=("default", "thesis"), default="default",
                        help="config/trainer_<preset>.yaml (thesis: its Table 3.1)")
    parser.add_argument("--config", type=Path, help="a trainer YAML of your own instead of the preset")
    add_options(parser, RunConfig, skip=("rules", "progress"))
    add_threads_option(parser, "for the learner's decisions and updates (the environments step in between)")
    refuse_below_range(parser, RunConfig)
    parser.add_argument("--rules", choices=settings_of(RunConfig)["rules"].metadata["choices"],
                        help="the environment's reward and endings (default: the preset's name)")
    parser.add_argument("--observation", choices=("thesis", "extended"), help="overrides the preset's")
    parser.add_argument("--buffer-size", type=whole_number(1), help="overrides the preset's replay capacity")
    parser.add_argument("--env", action="append", default=[], metavar="FIELD=VALUE", type=env_change,
                        help="change one setting of the rules (an EnvConfig field: shield=false, "
                             "world_change_steps=10000, limits_terminate=true, ...; repeatable), for ablations")
    parser.add_argument("--out", type=Path, default=Path("runs/dqn"),
                        help="the run folder (refused if it holds a run, unless --overwrite)")
    again = parser.add_mutually_exclusive_group()
    again.add_argument("--resume", type=Path, metavar="DIR", help="continue the run in DIR (its settings win)")
    again.add_argument("--overwrite", action="store_true",
                       help="replace the run in --out (its checkpoints, model, evaluations and TensorBoard logs)")
    parser.set_defaults(run=run)
    curve = commands.add_parser("learning-curve", help="plot the greedy evaluations of training runs",
                                description="Coverage at the episode budget against environment steps, one line "
                                            "per run (its evaluations.json), and the random policy's level on the "
                                            "same evaluation worlds.")
    curve.add_argument("runs", type=Path, nargs="+", help="run folders of mav-explore train")
    curve.add_argument("--out", type=Path, help="the picture (default: learning_curve.png in the first run folder)")
    curve.set_defaults(run=learning_curve)


def learning_curve(args) -> int:
    """Each run's greedy evaluations (mean and 95 % interval) against environment steps, and random's and the
    frontier teacher's levels on the same evaluation episodes, under the first run's rules."""
    runs = {}
    for folder in args.runs:
        path = folder / "evaluations.json"
        if not path.is_file():
            print(f"learning-curve: '{folder}' is not a run folder (no evaluations.json)")
            return 2
        evaluations = json.loads(path.read_text())
        if not evaluations:
            print(f"learning-curve: '{folder}' has no evaluation yet")
            return 1
        runs[folder.name] = evaluations
    try:
        first = saved_run_config(load_checkpoint(args.runs[0])["run"])
    except ValueError as exc:
        print(f"learning-curve: {exc}")
        return 2
    episodes = evaluation.eval_episodes(evaluation.kinds_of(first.world), first.eval_worlds or 20, first.eval_spawns)
    levels = {}
    print(f"learning-curve: scoring random and the frontier teacher on the {len(episodes)} episodes of "
          f"'{args.runs[0]}' (the references of the picture)", flush=True)
    for label, factory in (("random", evaluation.random_factory()), ("frontier teacher", evaluation.frontier_factory())):
        with tqdm(total=len(episodes), unit="episode", dynamic_ncols=True, desc=label) as bar:
            summary = reports.summarise(evaluation.run_episodes(factory, episodes, first.env_config,
                                                                progress=bar.update))
        levels[f"{label} ({summary['all']['mean']:.3f})"] = summary["all"]["mean"]
    # The runs' own evaluations say on how many episodes they were scored: a run evaluated under other settings
    # (or before its settings were saved) is not titled with the first run's count.
    counts = sorted({len(ev[-1]["final_coverage"]) for ev in runs.values() if "final_coverage" in ev[-1]})
    flown = f"{len(episodes)} unseen episodes" if counts in ([], [len(episodes)]) else \
        f"{' or '.join(map(str, counts))} unseen episodes (random and the teacher on {len(episodes)})"

    def band(entries):
        blocks = [e.get("summary", {}).get("all", {"low": e["mean_final_coverage"],
                                                    "high": e["mean_final_coverage"]}) for e in entries]
        return ([e["step"] for e in entries], [e["mean_final_coverage"] for e in entries],
                [b["low"] for b in blocks], [b["high"] for b in blocks])
    out = args.out or args.runs[0] / "learning_curve.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    reports.learning_curve_bands({name: band(ev) for name, ev in runs.items()}, levels, out,
                                 title=f"Greedy coverage at the episode's end on {flown}")
    print(json.dumps({"levels": levels, "runs": {name: ev[-1].get("summary", ev[-1]) for name, ev in runs.items()},
                      "picture": str(out)}, indent=2))
    return 0


def check_run_folder(out: Path, overwrite: bool) -> None:
    """ValueError unless `out` is new or empty, or holds a run and --overwrite replaces it."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out '{out}' is a file, not a run folder")
    if not out.exists() or not any(out.iterdir()):
        return
    if not any((out / name).exists() for name in RUN_MARKERS):
        raise ValueError(f"--out '{out}' holds files but no run (none of {', '.join(RUN_MARKERS)}): it is left "
                         "as it is; give --out a new or empty folder")
    if not overwrite:
        raise ValueError(f"'{out}' already holds a training run: continue it with --resume {out}, replace it with "
                         "--overwrite, or give --out a new folder")


def clear_run(out: Path) -> None:
    """Remove what a run wrote into `out` (its temporary files included), so that a new run starts clean."""
    for name in RUN_OUTPUTS:
        path = out / name
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
    for temporary in out.glob(".*.tmp"):  # of writes that a killed run left unfinished
        temporary.unlink()


def run(args) -> int:
    """Everything is checked (options, settings, worlds, the run folder) and built before a file is written."""
    try:
        use_threads(args.threads, "mav-explore train")  # before the networks are built
        learner_config = load_learner_config(args.config or preset_path(args.preset),
                                             observation=args.observation, buffer_size=args.buffer_size,
                                             total_steps=args.steps)
        run_config = RunConfig(**{**given_settings(args, RunConfig), "rules": args.rules or args.preset},
                               env_changes=dict(args.env))
        if args.resume is not None and not args.resume.is_dir():
            raise ValueError(f"--resume '{args.resume}' " + ("is a file, not a run folder" if args.resume.exists()
                                                             else "does not exist"))
        if args.resume is None:
            try:
                check_world(args.world, MapperConfig().resolution)
            except WorldSpecError as exc:
                raise ValueError(f"--world '{args.world}': {exc}") from exc
            check_run_folder(args.out, args.overwrite)
        if args.algo != "dqn":
            if args.resume is not None or args.demo_steps or args.validation_worlds:
                raise ValueError(f"--algo {args.algo} takes none of --resume, --demo-steps and --validation-worlds")
            if args.overwrite:
                clear_run(args.out)
            print(json.dumps(train_peer(args.algo, run_config, args.out), indent=2))
            return 0
        trainer = Trainer(learner_config, run_config, args.resume or args.out, resume=args.resume)
        if args.resume is not None and trainer.learner.steps >= trainer.run_config.steps:
            raise ValueError(f"the run in '{args.resume}' is already at {trainer.learner.steps:,} steps, --steps "
                             f"asks for {args.steps:,} in all: nothing to train, the run is left as it is (give "
                             "--steps above its step count to continue it)")
    except (ValueError, MemoryError) as exc:
        print(f"mav-explore train: {exc}")
        return 2
    if args.overwrite:
        clear_run(trainer.out)
    note = trainer.learning_note()
    if note is not None:
        print(f"mav-explore train: {note}", flush=True)
    summary = trainer.run()
    print(json.dumps(summary, indent=2))
    return INTERRUPTED_EXIT_CODE if summary["interrupted"] else 0
