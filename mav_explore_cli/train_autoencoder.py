"""`mav-explore train-autoencoder`: train the denoising auto-encoder on noisy / noise-free submap pairs from the
simulator, report the wall IoU of threshold-only versus auto-encoder on held-out submaps, write the checkpoint
(with its config and metrics), a picture of examples and the training curve."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np


def add_parser(commands) -> None:
    from mav_explore_rl.autoencoder import TrainingConfig
    parser = commands.add_parser("train-autoencoder", help="train the denoising auto-encoder", description=__doc__)
    for field in dataclasses.fields(TrainingConfig):
        parser.add_argument(f"--{field.name.replace('_', '-')}", type=type(field.default), default=field.default)
    parser.add_argument("--output", type=Path, default=Path("models/autoencoder.pt"),
                        help="checkpoint path (the shipped one is mav_explore_rl/models/autoencoder.pt)")
    parser.add_argument("--pictures", type=Path, default=Path("autoencoder_output"))
    parser.add_argument("--reevaluate", type=Path, metavar="CHECKPOINT",
                        help="do not train: measure this checkpoint again on --held-out submaps, store the verdict")
    parser.set_defaults(run=run)


def run(args) -> int:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mav_explore_rl.autoencoder import TrainingConfig, example_frames, reevaluate, train
    config = TrainingConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(TrainingConfig)})
    result = reevaluate(args.reevaluate, config.held_out) if args.reevaluate else train(config, args.output)
    examples = result.pop("examples")
    args.pictures.mkdir(parents=True, exist_ok=True)
    rows = example_frames(examples, 2.0)
    fig, axes = plt.subplots(len(rows), 3, figsize=(9, 3 * len(rows)))
    for r, row in enumerate(rows):
        for c, (image, title) in enumerate(zip(row, ("noisy, threshold only", "auto-encoder", "noise-free"))):
            axes[r, c].imshow(image, origin="lower", cmap="gray_r", interpolation="nearest")
            axes[r, c].set_title(title)
            axes[r, c].axis("off")
    fig.tight_layout()
    fig.savefig(args.pictures / "autoencoder_examples.png", dpi=100)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(np.arange(1, len(result["train_loss"]) + 1), result["train_loss"], marker="o")
    ax.set(xlabel="epoch", ylabel="training loss", title="Denoising auto-encoder", yscale="log")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.pictures / "autoencoder_training.png", dpi=100)
    plt.close(fig)
    print(json.dumps(result, indent=2))
    return 0
