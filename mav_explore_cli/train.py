"""`mav-explore train`: in-process DQN training on N local environments, with a progress bar (steps/s, episode
return, coverage, loss, ETA), TensorBoard logs (<out>/tensorboard), a greedy evaluation every --eval-every steps
on seeded worlds never trained on (<out>/evaluations.json, <out>/eval_coverage.png), and checkpoints written
atomically (<out>/checkpoint.pt: weights, optimiser, step counters, RNG states and config; <out>/model.pt: the
policy alone, for policy_server_node and `mav-explore evaluate`).

--resume DIR continues a run with its step counter and schedules. The replay buffer itself is not checkpointed
(it is refilled for learning_starts steps after a resume) unless --save-replay. Ctrl-C (SIGINT) or SIGTERM writes
a final checkpoint and exits cleanly.
"""
from __future__ import annotations

import json
from pathlib import Path


def add_parser(commands) -> None:
    parser = commands.add_parser("train", help="train the DQN in-process", description=__doc__)
    parser.add_argument("--preset", choices=("default", "thesis"), default="default",
                        help="config/trainer_<preset>.yaml (thesis: its Table 3.1)")
    parser.add_argument("--config", type=Path, help="a trainer YAML of your own instead of the preset")
    parser.add_argument("--steps", type=int, default=500_000, help="environment steps in all (over every env)")
    parser.add_argument("--envs", type=int, default=2, help="environments stepped together (one batched decision)")
    parser.add_argument("--vector", choices=("sync", "async"), default="sync",
                        help="step the environments in this process (fastest on 2 cores) or one process each")
    parser.add_argument("--observation", choices=("thesis", "extended"), help="overrides the preset's")
    parser.add_argument("--buffer-size", type=int, help="overrides the preset's replay capacity")
    parser.add_argument("--world", default="primitives", help="training worlds: a kind (primitives, rooms, mixed) "
                        "draws a new one every 10,000 steps")
    parser.add_argument("--eval-every", type=int, default=25_000)
    parser.add_argument("--checkpoint-every", type=int, default=25_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/dqn"))
    parser.add_argument("--resume", type=Path, metavar="DIR", help="continue the run in DIR (its settings win)")
    parser.add_argument("--device", choices=("cpu", "cuda", "auto"), default="cpu")
    parser.add_argument("--save-replay", action="store_true", help="also checkpoint the replay buffer (large)")
    parser.set_defaults(run=run)
    curve = commands.add_parser("learning-curve", help="plot the greedy evaluations of training runs",
                                description="Coverage at the episode budget against environment steps, one line "
                                            "per run (its evaluations.json), and the random policy's level on the "
                                            "same evaluation worlds.")
    curve.add_argument("runs", type=Path, nargs="+", help="run folders of mav-explore train")
    curve.add_argument("--out", type=Path, default=Path("docs/img/learning_curve.png"))
    curve.set_defaults(run=learning_curve)


def learning_curve(args) -> int:
    import numpy as np

    from mav_explore_cli import plots
    from mav_explore_rl.training import EVAL_SEED_BASE, evaluate, random_policy
    runs, worlds = {}, None
    for folder in args.runs:
        evaluations = json.loads((folder / "evaluations.json").read_text())
        if not evaluations:
            print(f"learning-curve: '{folder}' has no evaluation yet")
            return 1
        runs[folder.name] = evaluations
        worlds = worlds or tuple(evaluations[0]["worlds"])
    random_levels = [r["final_coverage"] for r in evaluate(random_policy(), worlds, seed=EVAL_SEED_BASE)]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    plots.learning_curve_plot({name: ([e["step"] for e in ev], [e["mean_final_coverage"] for e in ev])
                               for name, ev in runs.items()}, float(np.mean(random_levels)), args.out,
                              title=f"Greedy coverage at the episode budget on {len(worlds)} unseen worlds")
    print(json.dumps({"random_mean_final_coverage": round(float(np.mean(random_levels)), 4),
                      "runs": {name: ev[-1] for name, ev in runs.items()}, "picture": str(args.out)}, indent=2))
    return 0


def run(args) -> int:
    from mav_explore_rl.training import RunConfig, Trainer, load_learner_config, preset_path
    try:
        learner_config = load_learner_config(args.config or preset_path(args.preset),
                                             observation=args.observation, buffer_size=args.buffer_size,
                                             total_steps=args.steps)
        run_config = RunConfig(steps=args.steps, envs=args.envs, world=args.world, eval_every=args.eval_every,
                               checkpoint_every=args.checkpoint_every, seed=args.seed, device=args.device,
                               vector=args.vector, save_replay=args.save_replay)
        trainer = Trainer(learner_config, run_config, args.resume or args.out, resume=args.resume)
    except (ValueError, MemoryError) as exc:
        print(f"mav-explore train: {exc}")
        return 2
    print(json.dumps(trainer.run(), indent=2))
    return 0
