"""The thesis' convolutional denoising auto-encoder at run time: the network, loading a checkpoint, the
preprocessing's `Denoiser`, and `default_denoiser()`, which follows the verdict stored with the shipped model.

Every checkpoint `X.pt` written by training has a JSON sidecar `X.json` next to it with the checkpoint's
metadata (training and mapper config, wall threshold, metrics and the SHA-256 of the checkpoint). Deciding
whether the default is the auto-encoder reads only the sidecar: an environment that ends up threshold-only never
imports torch. torch is imported where a model is built or loaded, so this module itself does not import it.

Training and its data live in `mav_explore_rl.autoencoder_training`.
"""
from __future__ import annotations

import functools
import hashlib
import json
import math
import pickle
from pathlib import Path

import numpy as np

DEFAULT_CHECKPOINT = Path(__file__).with_name("models") / "autoencoder.pt"


def sidecar_path(checkpoint: Path | str) -> Path:
    """The JSON metadata next to a checkpoint: `autoencoder.pt` -> `autoencoder.json`."""
    return Path(checkpoint).with_suffix(".json")


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def read_metadata(checkpoint: Path | str = DEFAULT_CHECKPOINT) -> dict:
    """The sidecar of `checkpoint`, checked: a JSON object whose metrics hold both wall IoUs (finite numbers)
    and, where it stores the `autoencoder_wins` flag, a flag that agrees with them. ValueError naming the file
    where it is missing, unreadable or malformed; there is no fallback."""
    path = sidecar_path(checkpoint)
    try:
        metadata = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read auto-encoder metadata '{path}' (the sidecar of '{checkpoint}'): {exc}; "
                         "`mav-explore train-autoencoder` writes it with the checkpoint") from exc
    metrics = metadata.get("metrics") if isinstance(metadata, dict) else None
    if not isinstance(metrics, dict):
        raise ValueError(f"auto-encoder metadata '{path}' has no 'metrics' object")
    for key in ("wall_iou_threshold_only", "wall_iou_autoencoder"):
        value = metrics.get(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"auto-encoder metadata '{path}': metrics.{key} must be a finite number, got {value!r}")
    if "autoencoder_wins" in metrics and metrics["autoencoder_wins"] is not autoencoder_wins(metrics):
        raise ValueError(f"auto-encoder metadata '{path}': metrics.autoencoder_wins = {metrics['autoencoder_wins']!r} "
                         f"contradicts its wall IoUs ({metrics['wall_iou_autoencoder']} with the auto-encoder, "
                         f"{metrics['wall_iou_threshold_only']} threshold only)")
    return metadata


def autoencoder_wins(metrics: dict) -> bool:
    """The verdict: the auto-encoder's held-out wall IoU beats threshold-only's (a tie keeps threshold-only)."""
    return metrics["wall_iou_autoencoder"] > metrics["wall_iou_threshold_only"]


def default_denoiser(checkpoint: Path | str = DEFAULT_CHECKPOINT) -> Denoiser | None:
    """The auto-encoder of `checkpoint` (the shipped one by default) when its sidecar says it beat threshold-only,
    else None, decided from the sidecar without building the model: torch is imported only when the auto-encoder
    is used. ValueError naming the file where the sidecar is missing or unreadable, or does not describe the
    checkpoint (the checkpoint is missing or its SHA-256 is not the one stored)."""
    metadata = read_metadata(checkpoint)
    stored = metadata.get("checkpoint_sha256")
    try:
        actual = file_sha256(checkpoint)
    except OSError as exc:
        raise ValueError(f"cannot read auto-encoder checkpoint '{checkpoint}' that '{sidecar_path(checkpoint)}' "
                         f"describes: {exc}") from exc
    if stored != actual:
        raise ValueError(f"auto-encoder metadata '{sidecar_path(checkpoint)}' does not describe '{checkpoint}' "
                         f"(SHA-256 {stored} stored, {actual} found): training writes both together")
    return Denoiser(checkpoint) if autoencoder_wins(metadata["metrics"]) else None


@functools.cache
def _network_class() -> type:
    import torch
    from torch import nn

    class DenoisingAutoencoder(nn.Module):
        """Two strided convolutions down, two transposed up, and the input again before the last layer, so
        that fine wall detail survives while the bottleneck sees 4 m of context.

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
            self.head = nn.Sequential(nn.Conv2d(width + 2, width, 3, padding=1), nn.ReLU(),
                                      nn.Conv2d(width, 1, 1))
            nn.init.zeros_(self.head[-1].weight)
            nn.init.zeros_(self.head[-1].bias)

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            features = self.decoder(self.encoder(x))
            correction = 0.5 * torch.tanh(self.head(torch.cat([features, x], dim=1)))
            return torch.clamp(x[:, 0:1] + correction, 0.0, 1.0)

    DenoisingAutoencoder.__module__ = __name__
    DenoisingAutoencoder.__qualname__ = "DenoisingAutoencoder"
    return DenoisingAutoencoder


def __getattr__(name: str):
    """`DenoisingAutoencoder` (a torch module) is defined on first use, so that importing this module does not
    import torch."""
    if name == "DenoisingAutoencoder":
        return _network_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def load_checkpoint(path: Path | str) -> dict:
    """A checkpoint's dictionary (state_dict, training, mapper, wall_threshold, metrics); ValueError naming it
    where it cannot be read."""
    import torch
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, KeyError, RuntimeError, EOFError, pickle.UnpicklingError) as exc:
        raise ValueError(f"cannot load auto-encoder checkpoint '{path}': {exc}") from exc
    if not isinstance(checkpoint, dict):
        raise ValueError(f"cannot load auto-encoder checkpoint '{path}': not a checkpoint dictionary")
    return checkpoint


class Denoiser:
    """A trained auto-encoder as the preprocessing's denoiser: (masked normalised ESDF, mask) -> smoothed.

    Its input is `preprocessing.denoiser_input`, as in training."""

    def __init__(self, path: Path | str = DEFAULT_CHECKPOINT):
        import torch
        checkpoint = load_checkpoint(path)
        try:
            self.model = _network_class()(checkpoint["training"]["width"])
            self.model.load_state_dict(checkpoint["state_dict"])
            size = checkpoint["mapper"]["submap_size"]
        except (KeyError, TypeError, RuntimeError) as exc:
            raise ValueError(f"cannot load auto-encoder checkpoint '{path}': {exc}") from exc
        self.model.eval()
        self.metrics = checkpoint.get("metrics", {})
        self._torch = torch
        self._input = torch.zeros((1, 2, size, size))

    def __call__(self, masked: np.ndarray, mask: np.ndarray) -> np.ndarray:
        with self._torch.no_grad():
            self._input[0, 0] = self._torch.from_numpy(masked)
            self._input[0, 1] = self._torch.from_numpy(mask.astype(np.float32))
            return self.model(self._input)[0, 0].numpy()
