"""The denoising auto-encoder: training pairs, the identity start, training that learns, checkpoints and their
sidecars, the shipped model, and the default that follows the sidecar's verdict without importing torch."""
from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from mav_explore_mapper.cells import FREE, OCCUPIED, UNKNOWN
from mav_explore_rl.autoencoder_training import (TrainingConfig, held_out_loss, held_out_pairs, sample_pairs, train,
                                                 wall_iou)
from mav_explore_rl.denoiser import (DEFAULT_CHECKPOINT, DenoisingAutoencoder, Denoiser, autoencoder_wins,
                                     default_denoiser, load_checkpoint, read_metadata, sidecar_path)
from mav_explore_rl.env import MavExploreEnv
from mav_explore_rl.preprocessing import denoiser_input, wall_cells

REPO = Path(__file__).resolve().parents[1]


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


@pytest.fixture
def one_torch_thread():
    """Training on one thread: the same numbers whatever the machine's cores, and fast on a busy one (two
    threads on two loaded cores are several times slower)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_training_learns_and_writes_a_checkpoint_with_its_sidecar(tmp_path, one_torch_thread):
    config = TrainingConfig(samples=64, held_out=64, epochs=8, batch_size=8, learning_rate=5e-3, seed=0)
    path = tmp_path / "ae.pt"
    result = train(config, path)
    losses = result["train_loss"]
    assert len(losses) == config.epochs and losses[-1] < 0.9 * losses[0], f"the training loss must fall: {losses}"

    # On held-out pairs (worlds training never saw), the trained model beats an untrained one (the identity).
    inputs, targets = held_out_pairs(config)
    trained = held_out_loss(Denoiser(path).model, inputs, targets)
    untrained = held_out_loss(DenoisingAutoencoder(config.width), inputs, targets)
    assert trained < 0.9 * untrained, (trained, untrained)
    assert result["held_out_loss_autoencoder"] == pytest.approx(trained, abs=1e-6)
    assert result["held_out_loss_threshold_only"] == pytest.approx(untrained, abs=1e-6)

    # The sidecar came with the checkpoint, describes it, and nothing temporary is left.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ae.json", "ae.pt"]
    metadata = read_metadata(path)
    assert metadata["checkpoint_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert metadata["metrics"] == load_checkpoint(path)["metrics"]
    assert metadata["training"]["samples"] == 64 and metadata["wall_threshold"] == 230
    assert metadata["metrics"]["autoencoder_wins"] == autoencoder_wins(metadata["metrics"])
    assert (default_denoiser(path) is None) == (not autoencoder_wins(metadata["metrics"]))

    masked = np.random.default_rng(0).random((128, 128)).astype(np.float32)
    smoothed = Denoiser(path)(masked, masked > 0.1)
    assert smoothed.shape == (128, 128) and 0.0 <= smoothed.min() and smoothed.max() <= 1.0
    env = MavExploreEnv(world="rooms:seed=1", denoiser=str(path))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (12, 128, 128)


def test_a_bad_checkpoint_is_refused_clearly(tmp_path):
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(DEFAULT_CHECKPOINT.read_bytes()[:1000])
    for path in (truncated, tmp_path / "missing.pt"):
        with pytest.raises(ValueError, match="cannot load auto-encoder checkpoint"):
            Denoiser(path)


def test_the_shipped_auto_encoder_removes_isolated_specks_and_keeps_walls():
    from mav_explore_mapper.esdf import signed_distance
    occupied = np.zeros((128, 128), dtype=bool)
    occupied[40, 20:100] = True  # a wall
    occupied[80, 60] = True  # one cell: what a spurious return leaves
    occupancy = np.full((128, 128), UNKNOWN, dtype=np.uint8)
    occupancy[30:100, 10:110] = np.where(occupied[30:100, 10:110], OCCUPIED, FREE)
    masked, known = denoiser_input(signed_distance(occupied, 0.2, 2.0), occupancy, 2.0)
    smoothed = Denoiser(DEFAULT_CHECKPOINT)(masked, known)
    assert wall_cells(masked, known)[80, 60] and not wall_cells(smoothed, known)[80, 60]
    assert wall_cells(smoothed, known)[40, 20:100].all()


def test_the_shipped_sidecar_describes_the_shipped_checkpoint():
    metadata = read_metadata(DEFAULT_CHECKPOINT)
    checkpoint = load_checkpoint(DEFAULT_CHECKPOINT)
    assert metadata["checkpoint_sha256"] == hashlib.sha256(DEFAULT_CHECKPOINT.read_bytes()).hexdigest()
    for key in ("training", "mapper", "wall_threshold", "metrics"):
        assert metadata[key] == checkpoint[key], key
    assert metadata["metrics"]["training_submaps"] == 5000 and metadata["metrics"]["held_out_submaps"] >= 1500


def _checkpoint_with_sidecar(tmp_path: Path, name: str, **metrics) -> Path:
    """A copy of the shipped checkpoint at tmp_path/name.pt with a hand-written sidecar holding `metrics`."""
    path = tmp_path / f"{name}.pt"
    shutil.copyfile(DEFAULT_CHECKPOINT, path)
    sidecar_path(path).write_text(json.dumps({"checkpoint_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
                                              "metrics": metrics}))
    return path


def test_the_default_is_the_auto_encoder_exactly_when_the_sidecar_says_it_beat_threshold_only(tmp_path):
    winning = _checkpoint_with_sidecar(tmp_path, "winning", wall_iou_threshold_only=0.80, wall_iou_autoencoder=0.85,
                                       autoencoder_wins=True)
    losing = _checkpoint_with_sidecar(tmp_path, "losing", wall_iou_threshold_only=0.85, wall_iou_autoencoder=0.80,
                                      autoencoder_wins=False)
    tie = _checkpoint_with_sidecar(tmp_path, "tie", wall_iou_threshold_only=0.85, wall_iou_autoencoder=0.85)
    assert isinstance(default_denoiser(winning), Denoiser)
    assert default_denoiser(losing) is None
    assert default_denoiser(tie) is None, "a tie keeps threshold-only"


def test_a_missing_unreadable_or_stale_sidecar_is_a_clear_error(tmp_path):
    path = _checkpoint_with_sidecar(tmp_path, "ae", wall_iou_threshold_only=0.85, wall_iou_autoencoder=0.80)
    sidecar = sidecar_path(path)
    sidecar.unlink()
    with pytest.raises(ValueError, match=f"cannot read auto-encoder metadata '{sidecar}'"):
        default_denoiser(path)
    sidecar.write_text('{"metrics": {"wall_iou_thresh')
    with pytest.raises(ValueError, match=f"cannot read auto-encoder metadata '{sidecar}'"):
        default_denoiser(path)
    sidecar.write_text(json.dumps({"metrics": {"wall_iou_threshold_only": 0.85}}))
    with pytest.raises(ValueError, match="metrics.wall_iou_autoencoder must be a finite number"):
        default_denoiser(path)
    contradicting = {"wall_iou_threshold_only": 0.85, "wall_iou_autoencoder": 0.80, "autoencoder_wins": True}
    sidecar.write_text(json.dumps({"checkpoint_sha256": "0" * 64, "metrics": contradicting}))
    with pytest.raises(ValueError, match="autoencoder_wins = True contradicts its wall IoUs"):
        default_denoiser(path)
    contradicting["autoencoder_wins"] = False
    sidecar.write_text(json.dumps({"checkpoint_sha256": "0" * 64, "metrics": contradicting}))
    with pytest.raises(ValueError, match="does not describe"):
        default_denoiser(path)


def test_a_threshold_only_default_never_imports_torch():
    """A fresh interpreter: an environment with denoiser="default" resets and steps; torch is imported exactly
    when the shipped sidecar says the auto-encoder won."""
    wins = autoencoder_wins(read_metadata(DEFAULT_CHECKPOINT)["metrics"])
    code = textwrap.dedent("""
        import json, sys
        from mav_explore_rl.env import MavExploreEnv
        env = MavExploreEnv(world="rooms:seed=1", denoiser="default")
        env.reset(seed=0)
        env.step(0)
        print(json.dumps({"torch": "torch" in sys.modules, "denoiser": env.denoiser is not None}))
    """)
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert seen == {"torch": wins, "denoiser": wins}, f"shipped verdict {'wins' if wins else 'loses'}: {seen}"
