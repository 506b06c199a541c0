"""The learner's settings, torch-free: what trainer_node declares as parameters, presets list and checkpoints
save (learner.py reads them; config/trainer_node.yaml and the training presets give values)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

OBSERVATIONS = ("thesis", "extended")


@dataclass(frozen=True)
class LearnerConfig:
    gamma: float = 0.99
    learning_rate: float = 1e-4
    learning_rate_final_fraction: float = 1.0  # the rate falls linearly to this share of it over total_steps
    batch_size: int = 32
    buffer_size: int = 200_000
    learning_starts: int = 5_000  # environment steps before the first update
    train_freq: int = 4  # environment steps (over all actors) per update
    target_update: int = 2_000  # environment steps between target syncs
    total_steps: int = 500_000  # what the schedules (epsilon, beta, learning rate) are spread over
    exploration_fraction: float = 0.1  # of total_steps, epsilon falls linearly (epsilon-greedy only)
    exploration_initial_eps: float = 1.0
    exploration_final_eps: float = 0.02
    double: bool = True
    dueling: bool = True
    noisy: bool = True  # noisy nets explore: epsilon is 0 then
    sigma0: float = 0.5
    prioritized: bool = True
    alpha: float = 0.6
    beta0: float = 0.4  # importance-weight exponent, annealed linearly to 1 over total_steps
    n_step: int = 3
    atoms: int = 1  # 1: one Q-value per action; 51: C51
    v_min: float = -50.0
    v_max: float = 50.0
    max_grad_norm: float = 10.0
    observation: str = "thesis"  # or "extended": the head also sees the last action and the collision flag
    mask_refused: bool = True
    pool: int = 4  # the 128 x 128 window seen as 32 x 32 cells of 0.8 m (see networks.py for the costs)
    centre: bool = False  # also the window's centre at full resolution (networks.py); the default preset's
    hidden: int = 128
    demo_margin: float = 0.8  # DQfD's expert margin
    demo_weight: float = 1.0  # DQfD's lambda_2: the large-margin loss's weight on demonstrations

    def __post_init__(self) -> None:
        positive = ("learning_rate", "batch_size", "buffer_size", "train_freq", "target_update", "total_steps",
                    "n_step", "atoms", "pool", "hidden")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"trainer setting '{name}' must be > 0, got {getattr(self, name)!r}")
        for name in ("gamma", "exploration_fraction", "exploration_initial_eps", "exploration_final_eps", "alpha",
                     "beta0", "learning_rate_final_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"trainer setting '{name}' must be within [0, 1], got {getattr(self, name)!r}")
        if self.observation not in OBSERVATIONS:
            raise ValueError(f"trainer setting 'observation' must be one of {OBSERVATIONS}, got {self.observation!r}")
        if self.atoms > 1 and not self.v_min < self.v_max:
            raise ValueError(f"trainer settings v_min {self.v_min} must be below v_max {self.v_max}")

    def replace(self, **changes) -> "LearnerConfig":
        return dataclasses.replace(self, **changes)
