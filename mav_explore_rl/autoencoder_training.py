"""Training the denoising auto-encoder (`mav_explore_rl.denoiser`): from a noisy masked ESDF and its mask to one
smoothed channel, trained against the noise-free ESDF of the same flight.

Training pairs come from two mappers that fly the same actions in the same world, one with the sensor's noise
and one without: collisions are checked against the true world, so both follow the same path and only the noise
differs. Both sides of a pair are `preprocessing.denoiser_input`, what the observation gives the denoiser, and
walls are `preprocessing.wall_cells`, what the observation thresholds. The quality measure is the IoU of the
walls with those of the noise-free map, on cells known to both.

A training run writes the checkpoint and its JSON sidecar (the metadata `default_denoiser()` decides from), each
atomically (a temporary file renamed over the target), the checkpoint first: a run cut off between the two leaves
a sidecar whose SHA-256 no longer matches, which `default_denoiser()` refuses.
"""
from __future__ import annotations

import dataclasses
import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.simulation import SimulatedMapper
from mav_explore_mapper.worlds import make_world
from mav_explore_rl.denoiser import (DenoisingAutoencoder, Denoiser, autoencoder_wins, file_sha256, load_checkpoint,
                                     sidecar_path)
from mav_explore_rl.preprocessing import DEFAULT_WALL_THRESHOLD, denoiser_input, wall_cells

SURFACE_LEVEL = 0.5  # normalised ESDF of an obstacle's surface (ESDF 0): the loss weighs cells below it
WALL_WEIGHT = 20.0
HELD_OUT_SEED_OFFSET = 10**6  # held-out pairs are sampled with seed + this: worlds training never saw


@dataclass(frozen=True)
class TrainingConfig:
    samples: int = 5000
    held_out: int = 1500  # 15 worlds: fewer let the verdict depend on which worlds were drawn
    epochs: int = 12
    batch_size: int = 32
    learning_rate: float = 2e-3
    width: int = 16
    steps_per_sample: int = 4  # mapper steps between two sampled submaps
    seed: int = 0


# ------------------------------------------------------------------------------------------------------------ data
def sample_pairs(count: int, seed: int, steps_per_sample: int, noisy: MapperConfig | None = None,
                 desc: str = "sampling") -> tuple[np.ndarray, np.ndarray]:
    """`count` pairs of (noisy input (2, H, W), clean target (2, H, W)) float32 arrays.

    Both are `denoiser_input` (masked normalised ESDF, known mask), of the noisy map and of the noise-free map.
    Worlds alternate between primitives and rooms; a new world every 100 samples.
    """
    noisy = noisy or MapperConfig()
    clean = noisy.replace(range_noise_std=0.0, dropout_prob=0.0, spurious_prob=0.0)
    rng = np.random.default_rng(seed)
    size = noisy.submap_size
    inputs = np.zeros((count, 2, size, size), dtype=np.float32)
    targets = np.zeros((count, 2, size, size), dtype=np.float32)
    noisy_mapper, clean_mapper = SimulatedMapper(noisy), SimulatedMapper(clean)
    for i in tqdm(range(count), desc=desc, unit="submap"):
        if i % 100 == 0:
            kind = ("primitives", "rooms")[(i // 100) % 2]
            world = make_world(f"{kind}:seed={int(rng.integers(10**6))}", noisy.resolution)
            episode_seed = int(rng.integers(2**31 - 1))
            a, b = noisy_mapper.reset(episode_seed, world), clean_mapper.reset(episode_seed, world)
        for action in rng.integers(0, 4, size=steps_per_sample):
            a, b = noisy_mapper.step(int(action)), clean_mapper.step(int(action))
        inputs[i, 0], inputs[i, 1] = denoiser_input(a.esdf, a.occupancy, a.max_distance)
        targets[i, 0], targets[i, 1] = denoiser_input(b.esdf, b.occupancy, b.max_distance)
    return inputs, targets


def held_out_pairs(config: TrainingConfig, count: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The held-out pairs of a training run: from worlds its training pairs never came from."""
    return sample_pairs(config.held_out if count is None else count, config.seed + HELD_OUT_SEED_OFFSET,
                        config.steps_per_sample, desc="held-out submaps")


# --------------------------------------------------------------------------------------------------------- measures
def walls(normalised: np.ndarray, known: np.ndarray, threshold: float = DEFAULT_WALL_THRESHOLD) -> np.ndarray:
    return wall_cells(normalised, known, threshold)


def wall_iou(predicted: np.ndarray, normalised_inputs: np.ndarray, targets: np.ndarray) -> float:
    """IoU of walls from `predicted` (normalised ESDF per sample) with the clean walls, on cells known to both."""
    both = (normalised_inputs[:, 1] > 0.5) & (targets[:, 1] > 0.5)
    ours = walls(predicted, both)
    truth = walls(targets[:, 0], both)
    union = (ours | truth).sum()
    return float((ours & truth).sum() / union) if union else 1.0


def loss_weight(inputs: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """(N, 1, H, W): cells known to both maps count (elsewhere the input says nothing or the target is not
    defined), and cells inside an obstacle in either map WALL_WEIGHT times: they are about 2 % of the known cells."""
    near_wall = ((inputs[:, 0:1] < SURFACE_LEVEL) | (targets[:, 0:1] < SURFACE_LEVEL)).float()
    return inputs[:, 1:2] * targets[:, 1:2] * (1.0 + (WALL_WEIGHT - 1.0) * near_wall)


def _cell_error(prediction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    def colour(v: torch.Tensor) -> torch.Tensor:
        return torch.clamp(4.0 * (v - 0.25), 0.0, 1.0)
    return (prediction - target) ** 2 + (colour(prediction) - colour(target)) ** 2


def denoising_loss(prediction: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Squared error of the normalised ESDF plus squared error after the colour map (scaled to [0, 1]).

    The colour map is steep (slope 4) in the band from d/2 inside an obstacle to its surface and flat elsewhere,
    so the second term asks for accuracy exactly where the wall threshold decides; the first keeps the rest of
    the field sensible. Only cells known to both maps count.
    """
    return (weight * _cell_error(prediction, target)).sum() / weight.sum().clamp(min=1.0)


def _predict(model: nn.Module, inputs: np.ndarray, targets: np.ndarray,
             batch_size: int = 64) -> tuple[np.ndarray, float, float]:
    """The model's output (N, H, W), and the denoising loss over all pairs of the model and of threshold-only
    (the input as it is)."""
    model.eval()
    out, sums = [], np.zeros(3)
    with torch.no_grad():
        for start in range(0, len(inputs), batch_size):
            x = torch.from_numpy(inputs[start:start + batch_size])
            y = torch.from_numpy(targets[start:start + batch_size])
            prediction, weight = model(x), loss_weight(x, y)
            sums += [float((weight * _cell_error(prediction, y[:, 0:1])).sum()),
                     float((weight * _cell_error(x[:, 0:1], y[:, 0:1])).sum()), float(weight.sum())]
            out.append(prediction[:, 0].numpy())
    total = max(sums[2], 1.0)
    return np.concatenate(out), float(sums[0] / total), float(sums[1] / total)


def held_out_loss(model: nn.Module, inputs: np.ndarray, targets: np.ndarray) -> float:
    """The denoising loss of `model` over the pairs (inputs, targets), as training measures it."""
    return _predict(model, inputs, targets)[1]


def evaluate(model: nn.Module, config: TrainingConfig) -> tuple[dict, dict]:
    """Wall IoU and loss of threshold-only and of the model on held-out submaps from worlds that training never
    saw; returns the metrics and a few examples for a picture."""
    inputs, targets = held_out_pairs(config)
    denoised, loss, identity_loss = _predict(model, inputs, targets)
    threshold_only = wall_iou(inputs[:, 0], inputs, targets)
    with_model = wall_iou(denoised, inputs, targets)
    metrics = {"wall_iou_threshold_only": round(threshold_only, 4), "wall_iou_autoencoder": round(with_model, 4),
               "held_out_loss_threshold_only": round(identity_loss, 6), "held_out_loss_autoencoder": round(loss, 6),
               "held_out_submaps": config.held_out}
    metrics["autoencoder_wins"] = autoencoder_wins(metrics)  # of the rounded IoUs, as the sidecar states them
    return metrics, {"noisy": inputs[:4], "denoised": denoised[:4], "clean": targets[:4]}


# --------------------------------------------------------------------------------------------------------- training
def train(config: TrainingConfig, output: Path) -> dict:
    """Sample, train, measure on held-out submaps from other worlds, write the checkpoint and its sidecar;
    returns the metrics."""
    torch.manual_seed(config.seed)
    inputs, targets = sample_pairs(config.samples, config.seed, config.steps_per_sample, desc="training submaps")
    model = DenoisingAutoencoder(config.width)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    x, y = torch.from_numpy(inputs), torch.from_numpy(targets)
    weight = loss_weight(x, y)
    history = []
    generator = torch.Generator().manual_seed(config.seed)
    for epoch in range(config.epochs):
        model.train()
        order = torch.randperm(len(x), generator=generator)
        total = 0.0
        batches = range(0, len(x), config.batch_size)
        for start in tqdm(batches, desc=f"epoch {epoch + 1}/{config.epochs}", unit="batch", leave=False):
            idx = order[start:start + config.batch_size]
            loss = denoising_loss(model(x[idx]), y[idx, 0:1], weight[idx])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += loss.item() * len(idx)
        history.append(total / len(x))
    metrics, examples = evaluate(model, config)
    metrics.update(train_loss=[round(v, 6) for v in history], training_submaps=config.samples)
    save_checkpoint({"state_dict": model.state_dict(), "training": dataclasses.asdict(config),
                     "mapper": dataclasses.asdict(MapperConfig()), "wall_threshold": DEFAULT_WALL_THRESHOLD,
                     "metrics": metrics}, output)
    return {**metrics, "checkpoint": str(output), "examples": examples}


def reevaluate(path: Path, held_out: int) -> dict:
    """Measure a checkpoint again on `held_out` held-out submaps and store the new verdict in it and its sidecar."""
    checkpoint = load_checkpoint(path)
    config = dataclasses.replace(TrainingConfig(**checkpoint["training"]), held_out=held_out)
    metrics, examples = evaluate(Denoiser(path).model, config)
    checkpoint["metrics"].update(metrics)
    checkpoint["training"] = dataclasses.asdict(config)
    save_checkpoint(checkpoint, path)
    return {**checkpoint["metrics"], "checkpoint": str(path), "examples": examples}


# -------------------------------------------------------------------------------------------------------- writing
def _replace_atomically(path: Path, write: Callable[[Path], None]) -> None:
    """`write` a temporary file next to `path`, flush it to disk and rename it over `path`: a reader sees the old
    file or the new one, never a part."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        write(temporary)
        with open(temporary, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)


SIDECAR_KEYS = ("training", "mapper", "wall_threshold", "metrics")  # all of a checkpoint but its weights


def sidecar(checkpoint: dict, path: Path) -> dict:
    """The JSON metadata of `checkpoint`, written at `path`: its file name and SHA-256, and SIDECAR_KEYS."""
    return {"checkpoint": path.name, "checkpoint_sha256": file_sha256(path),
            **{key: checkpoint[key] for key in SIDECAR_KEYS if key in checkpoint}}


def write_sidecar(path: Path, checkpoint: dict | None = None) -> Path:
    """Write the sidecar of the checkpoint at `path` (read from there unless given) atomically; returns its path."""
    checkpoint = load_checkpoint(path) if checkpoint is None else checkpoint
    text = json.dumps(sidecar(checkpoint, path), indent=2, allow_nan=False) + "\n"
    target = sidecar_path(path)
    _replace_atomically(target, lambda temporary: temporary.write_text(text))
    return target


def save_checkpoint(checkpoint: dict, path: Path) -> None:
    """The checkpoint, then its sidecar, each atomically."""
    path = Path(path)
    _replace_atomically(path, lambda temporary: torch.save(checkpoint, temporary))
    write_sidecar(path, checkpoint)


def example_frames(examples: dict) -> list[list[np.ndarray]]:
    """Wall frames of noisy / denoised / clean examples, for a picture."""
    rows = []
    for noisy, denoised, clean in zip(examples["noisy"], examples["denoised"], examples["clean"]):
        known = noisy[1] > 0.5
        rows.append([walls(noisy[0], known), walls(denoised, known), walls(clean[0], clean[1] > 0.5)])
    return rows


def write_pictures(result: dict, examples: dict, directory: Path) -> None:
    """autoencoder_examples.png (walls: noisy, auto-encoder, noise-free) and, after training,
    autoencoder_training.png (the loss per epoch)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory.mkdir(parents=True, exist_ok=True)
    rows = example_frames(examples)
    fig, axes = plt.subplots(len(rows), 3, figsize=(9, 3 * len(rows)), squeeze=False)
    for r, row in enumerate(rows):
        for c, (image, title) in enumerate(zip(row, ("noisy, threshold only", "auto-encoder", "noise-free"))):
            axes[r, c].imshow(image, origin="lower", cmap="gray_r", interpolation="nearest")
            axes[r, c].set_title(title)
            axes[r, c].axis("off")
    fig.tight_layout()
    fig.savefig(directory / "autoencoder_examples.png", dpi=100)
    plt.close(fig)
    if result.get("train_loss"):
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.plot(np.arange(1, len(result["train_loss"]) + 1), result["train_loss"], marker="o")
        ax.set(xlabel="epoch", ylabel="training loss", title="Denoising auto-encoder", yscale="log")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(directory / "autoencoder_training.png", dpi=100)
        plt.close(fig)
