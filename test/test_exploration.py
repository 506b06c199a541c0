"""Per-actor exploration: Ape-X's ε ladder (mav_explore_rl/exploration.py)."""
from __future__ import annotations

import pytest

from mav_explore_rl.exploration import ladder_epsilon


def test_the_ladder_runs_from_0_4_down_to_0_4_to_the_eighth_as_in_ape_x():
    epsilons = [ladder_epsilon(i, 8) for i in range(8)]
    assert epsilons[0] == pytest.approx(0.4)
    assert epsilons[-1] == pytest.approx(0.4 ** 8)
    assert epsilons[3] == pytest.approx(0.4 ** (1 + 7 * 3 / 7))
    assert all(a > b for a, b in zip(epsilons, epsilons[1:])), "each actor explores less than the one before"


def test_a_lone_actor_gets_the_top_of_the_ladder():
    assert ladder_epsilon(0, 1) == pytest.approx(0.4)


@pytest.mark.parametrize("actor_index, actors", [(4, 4), (-1, 4), (0, 0)])
def test_an_index_outside_the_actors_is_refused(actor_index, actors):
    with pytest.raises(ValueError, match="actor"):
        ladder_epsilon(actor_index, actors)
