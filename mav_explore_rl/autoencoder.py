"""The thesis' convolutional denoising auto-encoder: from a noisy masked ESDF and its mask to one smoothed
channel, trained against the noise-free ESDF of the same flight.

Training pairs come from two mappers that fly the same actions in the same world, one with the sensor's noise
and one without: collisions are checked against the true world, so both follow the same path and only the noise
differs. The quality measure is the IoU of the thresholded walls with those of the noise-free map, on cells
known to both.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.cells import UNKNOWN
from mav_explore_mapper.simulation import SimulatedMapper
from mav_explore_mapper.worlds import make_world
from mav_explore_rl.preprocessing import DEFAULT_WALL_THRESHOLD, colour_map, normalise_esdf

DEFAULT_CHECKPOINT = Path(__file__).with_name("models") / "autoencoder.pt"
WALL_LEVEL = 0.5  # normalised ESDF of an obstacle's surface
WALL_WEIGHT = 20.0


class DenoisingAutoencoder(nn.Module):
    """Two strided convolutions down, two transposed up, and the input again before the last layer, so that
    fine wall detail survives while the bottleneck sees 4 m of context.

    It predicts a correction of its input ESDF; the last layer starts at zero, so an untrained model is the
    identity (threshold-only) and training can only move it from there."""

    def __init__(self, width: int = 16):
        super().__init__()
        self.encoder = nn.Sequential(
            nn.Conv2d(2, width, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(width, 2 * width, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(2 * width, 2 * width, 3, padding=1), nn.ReLU())
        self.decoder = nn.Sequential(
            nn.ConvTranspose2d(2 * width, width, 4, stride=2, padding=1), nn.ReLU(),
            nn.ConvTranspose2d(width, width, 4, stride=2, padding=1), nn.ReLU())
        self.head = nn.Sequential(nn.Conv2d(width + 2, width, 3, padding=1), nn.ReLU(), nn.Conv2d(width, 1, 1))
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        features = self.decoder(self.encoder(x))
        correction = 0.5 * torch.tanh(self.head(torch.cat([features, x], dim=1)))
        return torch.clamp(x[:, 0:1] + correction, 0.0, 1.0)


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


def sample_pairs(count: int, seed: int, steps_per_sample: int, noisy: MapperConfig | None = None,
                 desc: str = "sampling") -> tuple[np.ndarray, np.ndarray]:
    """`count` pairs of (noisy input (2, H, W), clean target (2, H, W)) float32 arrays.

    Input channels: masked normalised ESDF, known mask (noisy map); target channels: normalised ESDF, known
    mask (noise-free map). Worlds alternate between primitives and rooms; a new world every 100 samples.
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
        known = a.occupancy != UNKNOWN
        inputs[i, 0] = np.where(known, normalise_esdf(a.esdf, noisy.esdf_max_distance), 0.0)
        inputs[i, 1] = known
        targets[i, 0] = normalise_esdf(b.esdf, clean.esdf_max_distance)
        targets[i, 1] = b.occupancy != UNKNOWN
    return inputs, targets


def walls(normalised: np.ndarray, known: np.ndarray, threshold: float = DEFAULT_WALL_THRESHOLD) -> np.ndarray:
    return known & (colour_map(normalised) < threshold)


def wall_iou(predicted: np.ndarray, normalised_inputs: np.ndarray, targets: np.ndarray) -> float:
    """IoU of walls from `predicted` (normalised ESDF per sample) with the clean walls, on cells known to both."""
    both = (normalised_inputs[:, 1] > 0.5) & (targets[:, 1] > 0.5)
    ours = walls(predicted, both)
    truth = walls(targets[:, 0], both)
    union = (ours | truth).sum()
    return float((ours & truth).sum() / union) if union else 1.0


def denoising_loss(prediction: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Squared error of the normalised ESDF plus squared error after the colour map (scaled to [0, 1]).

    The colour map is steep (slope 4) in the band from d/2 inside an obstacle to its surface and flat elsewhere,
    so the second term asks for accuracy exactly where the wall threshold decides; the first keeps the rest of
    the field sensible. Only cells known to both maps count.
    """
    def colour(v: torch.Tensor) -> torch.Tensor:
        return torch.clamp(4.0 * (v - 0.25), 0.0, 1.0)
    error = (prediction - target) ** 2 + (colour(prediction) - colour(target)) ** 2
    return (weight * error).sum() / weight.sum().clamp(min=1.0)


def _predict(model: nn.Module, inputs: np.ndarray, batch_size: int = 64) -> np.ndarray:
    model.eval()
    out = []
    with torch.no_grad():
        for start in range(0, len(inputs), batch_size):
            out.append(model(torch.from_numpy(inputs[start:start + batch_size]))[:, 0].numpy())
    return np.concatenate(out)


def evaluate(model: nn.Module, config: TrainingConfig) -> tuple[dict, dict]:
    """Wall IoU of threshold-only and of the model on held-out submaps from worlds that training never saw;
    returns the metrics and a few examples for a picture."""
    inputs, targets = sample_pairs(config.held_out, config.seed + 10**6, config.steps_per_sample,
                                   desc="held-out submaps")
    denoised = _predict(model, inputs)
    threshold_only = wall_iou(inputs[:, 0], inputs, targets)
    with_model = wall_iou(denoised, inputs, targets)
    metrics = {"wall_iou_threshold_only": round(threshold_only, 4), "wall_iou_autoencoder": round(with_model, 4),
               "autoencoder_wins": with_model > threshold_only, "held_out_submaps": config.held_out}
    return metrics, {"noisy": inputs[:4], "denoised": denoised[:4], "clean": targets[:4]}


def train(config: TrainingConfig, output: Path) -> dict:
    """Sample, train, measure on held-out submaps from other worlds, write the checkpoint; returns the metrics."""
    torch.manual_seed(config.seed)
    inputs, targets = sample_pairs(config.samples, config.seed, config.steps_per_sample, desc="training submaps")
    model = DenoisingAutoencoder(config.width)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    x, y = torch.from_numpy(inputs), torch.from_numpy(targets)
    # The loss counts cells known to both maps (elsewhere the input says nothing or the target is not defined),
    # and cells that are a wall in either map WALL_WEIGHT times: they are about 2 % of the known cells.
    near_wall = ((x[:, 0:1] < WALL_LEVEL) | (y[:, 0:1] < WALL_LEVEL)).float()
    weight = x[:, 1:2] * y[:, 1:2] * (1.0 + (WALL_WEIGHT - 1.0) * near_wall)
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
    output.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": model.state_dict(), "training": dataclasses.asdict(config),
                "mapper": dataclasses.asdict(MapperConfig()), "wall_threshold": DEFAULT_WALL_THRESHOLD,
                "metrics": metrics}, output)
    return {**metrics, "checkpoint": str(output), "examples": examples}


def reevaluate(path: Path, held_out: int) -> dict:
    """Measure a checkpoint again on `held_out` held-out submaps and store the new verdict in it."""
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    config = dataclasses.replace(TrainingConfig(**checkpoint["training"]), held_out=held_out)
    metrics, examples = evaluate(Denoiser(path).model, config)
    checkpoint["metrics"].update(metrics)
    checkpoint["training"] = dataclasses.asdict(config)
    torch.save(checkpoint, path)
    return {**checkpoint["metrics"], "checkpoint": str(path), "examples": examples}


class Denoiser:
    """A trained auto-encoder as the preprocessing's denoiser: (masked normalised ESDF, mask) -> smoothed."""

    def __init__(self, path: Path = DEFAULT_CHECKPOINT):
        try:
            checkpoint = torch.load(path, map_location="cpu", weights_only=True)
            self.model = DenoisingAutoencoder(checkpoint["training"]["width"])
            self.model.load_state_dict(checkpoint["state_dict"])
        except (OSError, KeyError, RuntimeError, EOFError) as exc:
            raise ValueError(f"cannot load auto-encoder checkpoint '{path}': {exc}") from exc
        self.model.eval()
        self.metrics = checkpoint.get("metrics", {})
        self._input = torch.zeros((1, 2) + (checkpoint["mapper"]["submap_size"],) * 2)

    def __call__(self, masked: np.ndarray, mask: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            self._input[0, 0] = torch.from_numpy(masked)
            self._input[0, 1] = torch.from_numpy(mask.astype(np.float32))
            return self.model(self._input)[0, 0].numpy()


def default_denoiser() -> Denoiser | None:
    """The shipped auto-encoder when its checkpoint says it beat threshold-only, else None."""
    if not DEFAULT_CHECKPOINT.exists():
        return None
    denoiser = Denoiser(DEFAULT_CHECKPOINT)
    return denoiser if denoiser.metrics.get("autoencoder_wins") else None


def example_frames(examples: dict, max_distance: float) -> list[np.ndarray]:
    """Wall frames (known mask and walls) of noisy / denoised / clean examples, for a picture."""
    rows = []
    for noisy, denoised, clean in zip(examples["noisy"], examples["denoised"], examples["clean"]):
        known = noisy[1] > 0.5
        rows.append([walls(noisy[0], known), walls(denoised, known), walls(clean[0], clean[1] > 0.5)])
    return rows

