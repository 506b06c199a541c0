"""The replay redraws the path trail from the window corners: sampled stacks are the environment's observations
byte for byte, a transition whose trail lost a frame is never sampled, and a transition takes under 5,000 bytes."""
from __future__ import annotations

import io
import tracemalloc

import numpy as np
import pytest
import torch

from mav_explore_rl.env import MavExploreEnv
from mav_explore_rl.env_config import EnvConfig
from mav_explore_rl.networks import network_input
from mav_explore_rl.replay import ReplayBuffer
from mav_explore_rl.training import replay_trail


def observed_episodes(rules: EnvConfig, capacity: int, steps: int) -> tuple[ReplayBuffer, np.ndarray]:
    """A seeded random flight of the environment into a replay of `capacity` (wrapped several times), and the
    stacked observation the environment returned for each frame serial the replay gave out."""
    env = MavExploreEnv(world="rooms", config=rules, denoiser=None)
    channels = rules.frame_channels
    replay = ReplayBuffer(capacity, frame_shape=(channels, 128, 128), frames=rules.frames, n_step=1,
                          **replay_trail(rules))
    rng = np.random.default_rng(0)
    observation, info = env.reset(seed=3)
    replay.start_episode(0, observation[-channels:], corner=info["submap_origin"])
    by_serial = [observation]
    for step in range(steps):
        action = int(rng.integers(4))
        observation, reward, terminated, truncated, info = env.step(action)
        replay.add(0, action, reward, observation[-channels:], terminated, truncated, action, info["collision"],
                   next_corner=info["submap_origin"])
        by_serial.append(observation)
        if terminated or truncated or step % 150 == 149:   # short episodes too: their trails repeat the first pose
            observation, info = env.reset()
            replay.start_episode(0, observation[-channels:], corner=info["submap_origin"])
            by_serial.append(observation)
    env.close()
    return replay, np.stack(by_serial)


@pytest.fixture(scope="module")
def default_replay() -> tuple[ReplayBuffer, np.ndarray]:
    return observed_episodes(EnvConfig(), capacity=40, steps=400)


@pytest.mark.parametrize("pool, centre", [(1, False), (4, True), (2, False)])
def test_sampled_stacks_are_the_observations_the_environment_made(default_replay, pool, centre):
    replay, by_serial = default_replay
    assert replay.trail_steps == 100 and replay._written > 2 * replay.slots   # the ring came round
    batch = replay.sample(64, np.random.default_rng(pool), pool=pool, centre=centre)

    def expected(serials):
        return network_input(torch.from_numpy(by_serial[serials]), pool, centre).numpy()

    assert by_serial[batch.indices][:, 2::3].any(), "no trail in the sampled frames: nothing compared"
    np.testing.assert_array_equal(batch.observations, expected(batch.indices))
    np.testing.assert_array_equal(batch.next_observations, expected(batch.indices + 1))   # one actor, n = 1


def test_a_transition_whose_trail_lost_a_frame_is_never_sampled():
    frames, trail, capacity = 2, 5, 4
    replay = ReplayBuffer(capacity, frame_shape=(3, 8, 8), frames=frames, trail_steps=trail, resolution=0.5)
    frame = np.zeros((3, 8, 8), dtype=np.uint8)
    replay.start_episode(0, frame, corner=(0.0, 0.0))
    for step in range(1, 60):   # one long episode
        replay.add(0, 0, 0.0, frame, False, False, 0, False, next_corner=(0.5 * step, 0.0))
        written = step + 1
        serials = np.arange(written)
        # a transition from s needs its successor and the frames from s - (frames - 1) - (trail - 1) on (from
        # the episode's first, serial 0, near its start)
        needed_kept = np.maximum(serials - (frames - 1) - (trail - 1), 0) >= written - replay.slots
        expected = needed_kept & (serials < written - 1)
        replay.update_priorities(serials, np.ones(written))   # TD errors of stale samples must not revive them
        np.testing.assert_array_equal(replay.priorities(serials) > 0, expected, err_msg=f"after {written} frames")
    assert len(replay) == np.count_nonzero(expected) >= capacity


def test_a_transition_of_the_default_rules_takes_under_5000_bytes_and_bytes_needed_is_allocated():
    rules = EnvConfig()
    shape = (rules.frame_channels, 128, 128)
    trail = replay_trail(rules)
    assert ReplayBuffer.bytes_needed(1_000_000, shape, rules.frames, 3, 1, rules.trail_steps) <= 5_000 * 1_000_000
    tracemalloc.start()
    try:
        replay = ReplayBuffer(2_000, frame_shape=shape, frames=rules.frames, n_step=3, actors=4, **trail)
        allocated, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    needed = ReplayBuffer.bytes_needed(2_000, shape, rules.frames, 3, 4, rules.trail_steps)
    assert needed <= allocated < needed + 100_000
    assert replay.slots >= 2_000


def test_a_replay_with_trails_is_saved_and_loaded_and_one_that_stored_trails_is_refused(default_replay):
    replay, _ = default_replay
    saved = io.BytesIO()
    np.savez(saved, **replay.state_dict())
    saved.seek(0)
    state = dict(np.load(saved))
    restored = ReplayBuffer(replay.capacity, frame_shape=replay.frame_shape, frames=replay.frames, n_step=1,
                            trail_steps=replay.trail_steps, resolution=replay.resolution)
    restored.load_state_dict(state)
    a, b = (buffer.sample(16, np.random.default_rng(5), pool=4, centre=True) for buffer in (replay, restored))
    for name in vars(a):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    before_trails = {name: value for name, value in state.items()
                     if name not in ("corners", "config_trail_steps", "config_resolution")}
    with pytest.raises(ValueError, match="stores the path trail in its frames"):
        restored.load_state_dict(before_trails)
