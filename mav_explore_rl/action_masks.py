"""The moves a policy may choose, torch-free, where the learner acts and bootstraps and where the policy server
answers: the allowed moves (the shield's) less the move the mapper just refused."""
from __future__ import annotations

import numpy as np

from mav_explore_mapper.commands import ACTION_NAMES

ACTIONS = len(ACTION_NAMES)


def refused_actions(last_actions: np.ndarray, collisions: np.ndarray) -> np.ndarray:
    """The action each state must not repeat (its last one, when that collided), or -1."""
    return np.where(np.asarray(collisions, dtype=bool), np.asarray(last_actions), -1)


def allowed_actions(last_actions, collisions, allowed=None, mask_refused: bool = True) -> np.ndarray:
    """(B, 4) bool: the moves each state may choose: `allowed` (all, when None), less the refused move; a state
    left with none gets all but the refused one back (the true world decides)."""
    last_actions = np.asarray(last_actions)
    mask = np.ones((len(last_actions), ACTIONS), dtype=bool) if allowed is None else np.array(allowed, dtype=bool)
    refused = refused_actions(last_actions, collisions) if mask_refused else np.full(len(mask), -1)
    rows = np.nonzero(refused >= 0)[0]
    mask[rows, refused[rows]] = False
    empty = ~mask.any(axis=1)
    mask[empty] = True
    mask[empty & (refused >= 0), refused[empty & (refused >= 0)]] = False
    return mask
