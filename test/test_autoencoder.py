"""The denoising auto-encoder: training pairs, the identity start, checkpoints, and the shipped model."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from mav_explore_rl.autoencoder import (DEFAULT_CHECKPOINT, DenoisingAutoencoder, Denoiser, TrainingConfig,
                                        default_denoiser, sample_pairs, train, wall_iou)
from mav_explore_rl.env import MavExploreEnv


@pytest.fixture(scope="module")
def pairs():
    return sample_pairs(24, seed=3, steps_per_sample=4, desc="test pairs")


def test_pairs_are_noisy_input_and_noise_free_target_of_one_flight(pairs):
    inputs, targets = pairs
    assert inputs.shape == targets.shape == (24, 2, 128, 128) and inputs.dtype == np.float32
    assert set(np.unique(inputs[:, 1])) <= {0.0, 1.0} and set(np.unique(targets[:, 1])) <= {0.0, 1.0}
    assert (inputs[:, 0][inputs[:, 1] == 0] == 0).all(), "the input ESDF is masked"
    both = (inputs[:, 1] > 0) & (targets[:, 1] > 0)
    assert both.sum() > 0.8 * targets[:, 1].sum(), "the same path must see mostly the same cells"
    assert 0.5 < wall_iou(inputs[:, 0], inputs, targets) < 1.0, "the noise must change some walls"
    assert wall_iou(targets[:, 0], targets, targets) == 1.0


def test_an_untrained_auto_encoder_is_the_identity(pairs):
    inputs, _ = pairs
    with torch.no_grad():
        out = DenoisingAutoencoder()(torch.from_numpy(inputs[:4]))[:, 0].numpy()
    np.testing.assert_allclose(out, inputs[:4, 0], atol=1e-6)


def test_training_writes_a_checkpoint_that_loads_and_denoises(tmp_path):
    path = tmp_path / "ae.pt"
    result = train(TrainingConfig(samples=48, held_out=16, epochs=2, batch_size=16), path)
    assert {"wall_iou_threshold_only", "wall_iou_autoencoder", "autoencoder_wins"} <= set(result)
    assert len(result["train_loss"]) == 2 and result["train_loss"][1] <= result["train_loss"][0] * 1.5
    denoiser = Denoiser(path)
    masked = np.random.default_rng(0).random((128, 128)).astype(np.float32)
    smoothed = denoiser(masked, masked > 0.1)
    assert smoothed.shape == (128, 128) and 0.0 <= smoothed.min() and smoothed.max() <= 1.0
    env = MavExploreEnv(world="rooms:seed=1", denoiser=str(path))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (8, 128, 128)


def test_a_bad_checkpoint_is_refused_clearly(tmp_path):
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(DEFAULT_CHECKPOINT.read_bytes()[:1000])
    for path in (truncated, tmp_path / "missing.pt"):
        with pytest.raises(ValueError, match="cannot load auto-encoder checkpoint"):
            Denoiser(path)


def test_the_shipped_auto_encoder_removes_isolated_specks_and_keeps_walls():
    from mav_explore_mapper.esdf import signed_distance
    from mav_explore_rl.autoencoder import walls
    from mav_explore_rl.preprocessing import normalise_esdf
    occupied = np.zeros((128, 128), dtype=bool)
    occupied[40, 20:100] = True  # a wall
    occupied[80, 60] = True  # one cell: what a spurious return leaves
    known = np.zeros((128, 128), dtype=bool)
    known[30:100, 10:110] = True
    normalised = normalise_esdf(signed_distance(occupied, 0.2, 2.0), 2.0)
    smoothed = Denoiser(DEFAULT_CHECKPOINT)(np.where(known, normalised, 0.0).astype(np.float32), known)
    assert walls(normalised, known)[80, 60] and not walls(smoothed, known)[80, 60]
    assert walls(smoothed, known)[40, 20:100].all()


def test_the_shipped_auto_encoder_is_the_default_exactly_when_it_won():
    metrics = Denoiser(DEFAULT_CHECKPOINT).metrics
    assert metrics["training_submaps"] == 5000 and metrics["held_out_submaps"] >= 1500
    won = metrics["wall_iou_autoencoder"] > metrics["wall_iou_threshold_only"]
    assert metrics["autoencoder_wins"] == won
    assert isinstance(default_denoiser(), Denoiser) == won
    assert isinstance(MavExploreEnv(world="rooms:seed=1").denoiser, Denoiser) == won
