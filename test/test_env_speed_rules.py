"""The environment step's speed work changes no behaviour: a seeded episode under the default rules, on the
`mixed` worlds the presets were tuned on, gives the observations, rewards, endings and infos pinned here; the
shaping's search, which decides the frontiers it meets lazily, measures the distance to planning.frontiers'
own frontiers."""
from __future__ import annotations

from collections import deque
import hashlib

import numpy as np

from mav_explore_mapper.cells import FREE
from mav_explore_planning.frontiers import REACH_M, frontier_mask, near_mask
from mav_explore_rl.env import MavExploreEnv
from mav_explore_rl.shaping import frontier_distance

# The digest of 400 seeded steps (resets included) under the default rules, recorded before the step was sped up
# and recorded again when the infos gained `submap_origin` (for the replay's trails): without that key the episode
# still gives the first digest, e43831f4b03e7ddb694f0e8d31d17c036c17e021e927a3da8aedcbeb92949dff.
PINNED_DIGEST = "909ba30c69e7ae11caf439ceea3baf0ed895be0d4b5085fd76e95039fa8714cf"


def _episode_digest(steps: int = 400) -> str:
    env = MavExploreEnv(world="mixed", denoiser=None)
    digest = hashlib.sha256()

    def record(observation, info, *outcome):
        digest.update(observation.tobytes())
        digest.update(repr(outcome).encode())
        digest.update(repr({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in info.items()}).encode())

    record(*env.reset(seed=7))
    actions = np.random.default_rng(7).integers(0, 4, size=steps)
    for action in actions:
        observation, reward, terminated, truncated, info = env.step(int(action))
        record(observation, info, round(float(reward), 12), terminated, truncated)
        if terminated or truncated:
            record(*env.reset())
    env.close()
    return digest.hexdigest()


def test_a_seeded_episode_under_the_default_rules_is_unchanged():
    assert _episode_digest() == PINNED_DIGEST


def _distance_to_the_frontiers(output, clearance: float) -> float:
    """The shaping's d (shaping's docstring) the plain way: every passable voxel's steps from the robot's, the
    fewest to a voxel of near_mask(frontier_mask), capped at half the window."""
    goal = near_mask(frontier_mask(output.occupancy), output.resolution, REACH_M)
    passable = (output.occupancy == FREE) & (output.esdf >= clearance)
    col, row = (int((output.pose[k] - output.submap_origin[k]) // output.resolution) for k in (0, 1))
    depth = {(row, col): 0}
    queue = deque([(row, col)])
    while queue:
        r, c = queue.popleft()
        for cell in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if cell not in depth and 0 <= min(cell) and max(cell) < len(goal) and passable[cell]:
                depth[cell] = depth[r, c] + 1
                queue.append(cell)
    limit = len(goal) // 2
    return min([steps for cell, steps in depth.items() if goal[cell]] + [limit]) * output.resolution


def test_the_shaping_measures_the_distance_to_the_planners_frontiers():
    env = MavExploreEnv(world="any", denoiser=None, frontier_shaping=0.0)
    env.reset(seed=3)
    compared = 0
    for step, action in enumerate(np.random.default_rng(3).integers(0, 4, size=240)):
        *_, terminated, truncated, _ = env.step(int(action))
        if step % 4 == 0:
            output = env._last_output
            assert frontier_distance(output, 0.3) == _distance_to_the_frontiers(output, 0.3)
            compared += 1
        if terminated or truncated:
            env.reset()
    env.close()
    assert compared == 60
