"""The learner of the ROS graph: training.Trainer's learning step fed by transition batches instead of vector
environments: the same ratio of updates to environment steps (train_freq), target syncs and checkpoint files."""
from __future__ import annotations

from collections import deque
from pathlib import Path

from mav_explore_mapper.config import MapperConfig
from mav_explore_rl.checkpoints import CHECKPOINT_FILE, MODEL_FILE, policy_checkpoint, save, weights_bytes
from mav_explore_rl.learner import DQNLearner
from mav_explore_rl.preprocessing import frame_channels
from mav_explore_rl.replay import ReplayBuffer
from mav_explore_rl.transitions import Records, TransitionFeeder


class StreamTrainer:
    """A DQNLearner and its replay fed by transition batches: updates at the configured ratio (one per
    `train_freq` environment steps after `learning_starts`), target syncs every `target_update` steps, and new
    weights due every `publish_every` updates."""

    def __init__(self, config, frame_shape: tuple[int, int, int] = (2, 128, 128), frames: int = 4, actors: int = 8,
                 publish_every: int = 100, seed: int = 0, no_reverse: bool = False, trail_steps: int = 0,
                 no_revisit_steps: int = 0, device: str = "cpu", resolution: float = MapperConfig().resolution):
        """`no_reverse`, `trail_steps`, `no_revisit_steps`: the actors' rules (EnvConfig's); the models say so, to
        be served so. With a trail, the replay redraws it from the frames' window corners, in cells of
        `resolution` metres (the actors' mapper's)."""
        self.config, self.publish_every, self.no_reverse = config, publish_every, no_reverse
        self.trail_steps, self.no_revisit_steps = trail_steps, no_revisit_steps
        if frame_shape[0] != frame_channels(trail_steps):
            raise ValueError(f"frames of {frame_shape[0]} channels, but a trail of {trail_steps} poses makes "
                             f"{frame_channels(trail_steps)}")
        self.learner = DQNLearner(config, channels=frames * frame_shape[0], size=frame_shape[1], device=device,
                                  seed=seed)
        self.replay = ReplayBuffer(config.buffer_size, frame_shape=frame_shape, frames=frames, n_step=config.n_step,
                                   gamma=config.gamma, prioritized=config.prioritized, alpha=config.alpha,
                                   beta0=config.beta0, actors=actors, trail_steps=trail_steps,
                                   resolution=resolution)
        self.feeder = TransitionFeeder(self.replay)
        self.losses: deque[float] = deque(maxlen=100)  # the latest, for progress logs
        self.version = 0  # of the weights last handed out

    def ingest(self, actor_id: int, sequence: int, records: Records) -> bool:
        """Store a batch and learn what it is owed; whether new weights are due."""
        before = self.learner.steps
        self.learner.steps += self.feeder.feed(actor_id, sequence, records)
        updates_before = self.learner.updates
        self.losses.extend(self.learner.learn(self.replay, before))
        return self.learner.updates // self.publish_every != updates_before // self.publish_every

    def weights(self) -> tuple[int, bytes]:
        """(the next version, the policy checkpoint as bytes)."""
        self.version += 1
        return self.version, weights_bytes(self.learner, self.no_reverse, self.trail_steps, self.no_revisit_steps)

    def checkpoint(self, out: Path) -> None:
        """CHECKPOINT_FILE (the learner, to resume) and MODEL_FILE (the policy), as `mav-explore train` writes
        them."""
        out.mkdir(parents=True, exist_ok=True)
        save(out / CHECKPOINT_FILE, {"learner": self.learner.state_dict(), "version": self.version})
        save(out / MODEL_FILE, policy_checkpoint(self.learner, self.no_reverse, self.trail_steps,
                                                 self.no_revisit_steps))
