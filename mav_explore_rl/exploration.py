"""Per-actor exploration: Ape-X's ladder of ε-greedy rates (Horgan et al. 2018, "Distributed Prioritized
Experience Replay", section 4.1), so that many actors cover the range from nearly greedy to mostly random
instead of all exploring alike."""
from __future__ import annotations

LADDER_BASE = 0.4   # ε of the most exploring actor (index 0)
LADDER_ALPHA = 7.0  # spread: the least exploring actor gets LADDER_BASE ** (1 + LADDER_ALPHA) ≈ 0.00066


def ladder_epsilon(actor_index: int, actors: int) -> float:
    """ε_i = 0.4 ** (1 + 7 i / (N − 1)) for actor i of N (0-based); a lone actor gets 0.4, the ladder's top."""
    if actors < 1:
        raise ValueError(f"actors must be at least 1, got {actors}")
    if not 0 <= actor_index < actors:
        raise ValueError(f"actor_index must be in 0 .. {actors - 1} for {actors} actors, got {actor_index}")
    spread = actor_index / (actors - 1) if actors > 1 else 0.0
    return LADDER_BASE ** (1.0 + LADDER_ALPHA * spread)
