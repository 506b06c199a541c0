"""The learner's settings, torch-free: what trainer_node declares as parameters, presets list and checkpoints
save (learner.py reads them). The defaults are the network `mav-explore train` trains (its default preset,
config/trainer_default.yaml, changes nothing); a preset (config/trainer_thesis.yaml, docs/experiments/*.yaml)
lists only what it changes."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from mav_explore_ros.settings import check_settings, setting

OBSERVATIONS = ("thesis", "extended")
MOST_STEPS = 10**12  # no run comes near it: the steps and sizes are bounded only to stay within a ROS integer

# Settings whose default changed after models were saved, with the value a saved config that lacks them trained
# with: `centre` came after the first models, which saw the pooled window only.
DEFAULTS_BEFORE = {"centre": False}


@dataclass(frozen=True)
class LearnerConfig:
    gamma: float = setting(0.99, "discount factor", 0.0, 1.0)
    learning_rate: float = setting(1e-4, "Adam learning rate", 0.0, 1.0)
    learning_rate_final_fraction: float = setting(
        1.0, "share of learning_rate it falls to, linearly, over total_steps (1: constant)", 0.0, 1.0)
    batch_size: int = setting(32, "transitions per update", 1, 65_536)
    buffer_size: int = setting(200_000, "replay capacity in transitions (~6 KB each, bit-packed frames)", 1,
                               MOST_STEPS)
    learning_starts: int = setting(5_000, "environment steps before the first update", 0, MOST_STEPS)
    train_freq: int = setting(4, "environment steps (over all actors) per update", 1, MOST_STEPS)
    target_update: int = setting(2_000, "environment steps between target network syncs", 1, MOST_STEPS)
    total_steps: int = setting(500_000, "steps the epsilon, beta and learning-rate schedules are spread over", 1,
                               MOST_STEPS)
    exploration_fraction: float = setting(0.1, "share of total_steps over which epsilon falls (epsilon-greedy "
                                               "only)", 0.0, 1.0)
    exploration_initial_eps: float = setting(1.0, "epsilon at the start (epsilon-greedy only)", 0.0, 1.0)
    exploration_final_eps: float = setting(0.02, "epsilon at the end (epsilon-greedy only)", 0.0, 1.0)
    double: bool = setting(True, "double Q-learning")
    dueling: bool = setting(True, "dueling value/advantage heads")
    noisy: bool = setting(True, "noisy linear layers explore (then epsilon is 0)")
    sigma0: float = setting(0.5, "initial noise scale of the noisy layers", 0.0, 10.0)
    prioritized: bool = setting(True, "prioritized replay")
    alpha: float = setting(0.6, "priority exponent of the prioritized replay", 0.0, 1.0)
    beta0: float = setting(0.4, "importance-weight exponent at the start, annealed linearly to 1 over total_steps",
                           0.0, 1.0)
    n_step: int = setting(3, "steps of the n-step returns", 1, 1_000)
    atoms: int = setting(1, "atoms of the value distribution (1: one Q-value per action; 51: C51)", 1, 1_001)
    v_min: float = setting(-50.0, "C51 support minimum", -1e6, 1e6)
    v_max: float = setting(50.0, "C51 support maximum", -1e6, 1e6)
    max_grad_norm: float = setting(10.0, "gradient norm clip", 0.0, 1e6)
    observation: str = setting("thesis", "'thesis' (images) or 'extended' (the head also sees the last action and "
                                         "the collision flag)", choices=OBSERVATIONS)
    mask_refused: bool = setting(True, "never choose a move just refused")
    pool: int = setting(4, "max-pooling of the window before the torso (4: the 128 x 128 window as 32 x 32 cells "
                           "of 0.8 m; networks.py has the costs)", 1, 128)
    centre: bool = setting(True, "also the window's centre at full resolution beside the pooled window "
                                 "(networks.py)")
    hidden: int = setting(128, "units of the hidden layers of the heads", 1, 65_536)
    demo_margin: float = setting(0.8, "DQfD's expert margin", 0.0, 1e6)
    demo_weight: float = setting(1.0, "DQfD's lambda_2: the large-margin loss's weight on demonstrations", 0.0, 1e6)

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
        check_settings(self, "trainer setting")
        if self.centre and self.pool == 1:
            raise ValueError("trainer setting 'centre' needs pool > 1: the centre view is the full resolution beside "
                             "the pooled window (centre: false for an unpooled window)")
        if self.atoms > 1 and not self.v_min < self.v_max:
            raise ValueError(f"trainer settings v_min {self.v_min} must be below v_max {self.v_max}")

    def replace(self, **changes) -> "LearnerConfig":
        return dataclasses.replace(self, **changes)


def saved_learner_config(saved: dict) -> LearnerConfig:
    """The LearnerConfig a checkpoint's saved `config` trained with: a setting it lacks takes the default it had
    then (DEFAULTS_BEFORE), not today's."""
    return LearnerConfig(**{**DEFAULTS_BEFORE, **saved})
