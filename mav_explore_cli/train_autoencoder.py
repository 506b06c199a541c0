"""`mav-explore train-autoencoder`: train the denoising auto-encoder on noisy / noise-free submap pairs from the
simulator, report the wall IoU of threshold-only versus auto-encoder on held-out submaps, write the checkpoint
and its JSON sidecar (config and metrics, what `denoiser="default"` decides from), a picture of examples and the
training curve."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from mav_explore_cli.threads import add_threads_option, use_threads
from mav_explore_rl.autoencoder_training import TrainingConfig, reevaluate, train, write_pictures


def add_parser(commands) -> None:
    parser = commands.add_parser("train-autoencoder", help="train the denoising auto-encoder", description=__doc__)
    for field in dataclasses.fields(TrainingConfig):
        parser.add_argument(f"--{field.name.replace('_', '-')}", type=type(field.default), default=field.default)
    parser.add_argument("--output", type=Path, default=Path("models/autoencoder.pt"),
                        help="checkpoint path (the shipped one is mav_explore_rl/models/autoencoder.pt); the sidecar "
                             "goes next to it (.json)")
    add_threads_option(parser, "for the auto-encoder's updates")
    parser.add_argument("--pictures", type=Path, default=Path("autoencoder_output"))
    parser.add_argument("--reevaluate", type=Path, metavar="CHECKPOINT",
                        help="do not train: measure this checkpoint again on --held-out submaps, store the verdict "
                             "in it and its sidecar")
    parser.set_defaults(run=run)


def run(args) -> int:
    use_threads(args.threads, "mav-explore train-autoencoder")
    config = TrainingConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(TrainingConfig)})
    result = reevaluate(args.reevaluate, config.held_out) if args.reevaluate else train(config, args.output)
    examples = result.pop("examples")
    write_pictures(result, examples, args.pictures)
    print(json.dumps(result, indent=2))
    return 0
