"""Replay memory: the sum tree against brute force, n-step returns and frame stacks against what the environment
returned (its own FrameStack), the memory refusal, prioritisation and saving.

Frames encode (actor, episode, step) in their bits, so a sampled observation tells which frame each of its stack
positions holds, and the reference below knows what every observation, return and successor should be."""
from __future__ import annotations

import io
import math
import tracemalloc

import numpy as np
import pytest

from mav_explore_rl import replay
from mav_explore_rl.preprocessing import FrameStack
from mav_explore_rl.replay import ReplayBuffer, ReplayMemoryError, SumTree

FRAME_SHAPE = (2, 6, 8)   # 48 bits per channel: room for a frame's identity, and fast
CODE_BITS = np.arange(48, dtype=np.int64)


def encode(actor: int, episode: int, step: int) -> np.ndarray:
    """A binary frame naming itself: channel 0 the code's bits, channel 1 their complement."""
    bits = (np.int64(frame_code(actor, episode, step)) >> CODE_BITS) & 1
    frame = np.empty(FRAME_SHAPE, dtype=np.uint8)
    frame[0] = (bits * 255).reshape(FRAME_SHAPE[1:])
    frame[1] = ((1 - bits) * 255).reshape(FRAME_SHAPE[1:])
    return frame


def frame_code(actor: int, episode: int, step: int) -> int:
    return (actor * 1000 + episode) * 1000 + step


def decode(frame: np.ndarray) -> int:
    assert np.array_equal(frame[1], 255 - frame[0]), "a frame's channels were mixed up"
    return int(((frame[0].ravel() == 255).astype(np.int64) << CODE_BITS).sum())


def stack_codes(observation: np.ndarray) -> list[int]:
    return [decode(observation[position:position + 2]) for position in range(0, len(observation), 2)]


class Environments:
    """Scripted vector environments feeding buffers, keeping what the environments returned as the reference:
    every frame's observation (the environment's own FrameStack), extras and serial (its write order), and every
    transition's action, reward and flags."""

    def __init__(self, actors: int, frames: int):
        self.stacks = [FrameStack(frames, FRAME_SHAPE) for _ in range(actors)]
        self.episode = [-1] * actors
        self.newest: list[int | None] = [None] * actors   # each actor's newest frame code, None between episodes
        self.frames = {}        # code -> (observation, last_action, collision, serial)
        self.transitions = {}   # code -> (action, reward, terminated, truncated, next code)
        self.abandoned = set()  # codes of the newest frames of episodes given up by a new start_episode
        self.written = 0

    def _record(self, code: int, observation: np.ndarray, last_action: int, collision: bool) -> None:
        self.frames[code] = (observation, last_action, collision, self.written)
        self.written += 1

    def start(self, actor: int, buffers) -> None:
        if self.newest[actor] is not None:
            self.abandoned.add(self.newest[actor])
        self.episode[actor] += 1
        frame = encode(actor, self.episode[actor], 0)
        code = frame_code(actor, self.episode[actor], 0)
        self._record(code, self.stacks[actor].reset(frame), -1, False)
        self.newest[actor] = code
        for buffer in buffers:
            buffer.start_episode(actor, frame)

    def step(self, actor: int, action: int, reward: float, terminated: bool, truncated: bool, collision: bool,
             buffers) -> None:
        code = self.newest[actor]
        step = code % 1000 + 1
        frame = encode(actor, self.episode[actor], step)
        next_code = frame_code(actor, self.episode[actor], step)
        self._record(next_code, self.stacks[actor].push(frame), action, collision)
        self.transitions[code] = (action, reward, terminated, truncated, next_code)
        self.newest[actor] = None if terminated or truncated else next_code
        for buffer in buffers:
            buffer.add(actor, action, reward, frame, terminated, truncated, action, collision)

    def random_steps(self, rng: np.random.Generator, count: int, buffers, actor_weights=None,
                     end_probability: float = 0.08, abandon_probability: float = 0.01) -> None:
        """`count` steps of randomly chosen actors (starting episodes where needed); dyadic rewards, so that
        n-step returns with gamma 0.5 are exact in float32."""
        actors = len(self.stacks)
        for _ in range(count):
            actor = int(rng.choice(actors, p=actor_weights))
            if self.newest[actor] is None or rng.random() < abandon_probability:
                self.start(actor, buffers)
            end = rng.random()
            self.step(actor, int(rng.integers(4)), float(rng.integers(-40, 40)) / 8, end < end_probability / 2,
                      end_probability / 2 <= end < end_probability, bool(rng.random() < 0.3), buffers)

    def expected(self, code: int, n_step: int, gamma: float):
        """(return, discount, done, successor code) of the transition from frame `code`, None while its n-step
        successor is not there yet."""
        n_return, steps, successor = 0.0, 0, code
        while steps < n_step:
            if successor not in self.transitions:
                return (n_return, gamma ** steps, False, successor) if successor in self.abandoned else None
            _, reward, terminated, truncated, successor = self.transitions[successor]
            n_return += gamma ** steps * reward
            steps += 1
            if terminated:
                return n_return, 0.0, True, successor
            if truncated:
                break
        return n_return, gamma ** steps, False, successor

    def sampleable(self, n_step: int, gamma: float, slots: int) -> set[int]:
        """Transitions whose n-step successor is known and whose frames (both stacks) are all among the last
        `slots` written."""
        stored_from = self.written - slots
        result = set()
        for code in self.transitions:
            if self.frames[code][3] < stored_from:
                continue
            expected = self.expected(code, n_step, gamma)
            if expected is None:
                continue
            needed = stack_codes(self.frames[code][0]) + stack_codes(self.frames[expected[3]][0])
            if min(self.frames[needed_code][3] for needed_code in needed) >= stored_from:
                result.add(code)
        return result

    def check(self, batch, n_step: int, gamma: float, slots: int) -> list[int]:
        """Every element of `batch` equals the reference; the codes of the transitions sampled."""
        sampleable = self.sampleable(n_step, gamma, slots)
        codes = []
        for i in range(len(batch.indices)):
            code = decode(batch.observations[i][-2:])
            assert code in sampleable, f"transition {code} should not be sampleable"
            observation, last_action, collision, _ = self.frames[code]
            positions = stack_codes(batch.observations[i])
            assert all(position // 1000 == code // 1000 for position in positions), \
                f"stack {positions} holds a frame of another episode or actor"
            np.testing.assert_array_equal(batch.observations[i], observation)
            assert (batch.last_actions[i], batch.collisions[i]) == (last_action, collision)
            n_return, discount, done, successor = self.expected(code, n_step, gamma)
            assert batch.actions[i] == self.transitions[code][0]
            assert batch.returns[i] == np.float32(n_return)
            assert batch.discounts[i] == np.float32(discount)
            assert batch.dones[i] == done
            next_observation, next_last_action, next_collision, _ = self.frames[successor]
            np.testing.assert_array_equal(batch.next_observations[i], next_observation)
            assert (batch.next_last_actions[i], batch.next_collisions[i]) == (next_last_action, next_collision)
            codes.append(code)
        return codes


def check_dtypes(batch) -> None:
    assert batch.observations.dtype == np.uint8 and batch.returns.dtype == np.float32
    assert batch.actions.dtype == batch.last_actions.dtype == batch.next_last_actions.dtype == np.int64
    assert batch.dones.dtype == batch.collisions.dtype == batch.next_collisions.dtype == np.bool_
    assert batch.discounts.dtype == batch.weights.dtype == np.float32


# ------------------------------------------------------------------------------------------------------ sum tree
def test_find_is_searchsorted_on_the_cumulative_sum():
    rng = np.random.default_rng(1)
    tree = SumTree(1000)
    priorities = rng.integers(0, 10, 1000).astype(np.float64)   # integers: the tree's sums are exact, many zeros
    tree.update(np.arange(1000), priorities)
    cumulative = np.cumsum(priorities)
    assert tree.total == cumulative[-1]
    boundaries = cumulative[:-1][cumulative[:-1] < cumulative[-1]]   # a value at a boundary belongs to the next
    values = np.concatenate((rng.uniform(0, tree.total, 5000), boundaries, [0.0]))
    np.testing.assert_array_equal(tree.find(values), np.searchsorted(cumulative, values, side="right"))


def test_find_never_ends_on_a_zero_leaf():
    tree = SumTree(5)   # 8 leaves, the last ones zero (padding)
    tree.update(np.arange(5), np.array([0.0, 0.3, 0.0, 0.7, 0.0]))
    # At or past the total (where rounding of the segment arithmetic can put a value): the last positive leaf.
    np.testing.assert_array_equal(tree.find([tree.total, np.nextafter(tree.total, 2.0), 0.29999999]), [3, 3, 1])


def test_stratified_sampling_follows_the_priorities():
    rng = np.random.default_rng(2)
    priorities = rng.random(37) * (rng.random(37) > 0.2)   # not a power of two, with zero leaves
    tree = SumTree(37)
    tree.update(np.arange(37), priorities)
    counts = np.bincount(np.concatenate([tree.sample(64, rng) for _ in range(500)]), minlength=37)
    assert counts[priorities == 0].sum() == 0
    expected = priorities / priorities.sum() * counts.sum()
    positive = priorities > 0
    chi_square = ((counts[positive] - expected[positive]) ** 2 / expected[positive]).sum()
    assert chi_square < 60, chi_square   # about 29 degrees of freedom; stratification only lowers it


def test_duplicate_indices_last_wins_and_length_counts_positive_leaves():
    tree = SumTree(10)
    tree.update(np.array([5, 5, 2, 5]), np.array([1.0, 2.0, 3.0, 4.0]))
    assert tree.get([5, 2]).tolist() == [4.0, 3.0] and tree.total == 7.0 and tree.positive == 2
    tree.update(np.array([2, 7]), 0.5)
    assert tree.total == 5.0 and tree.positive == 3
    tree.update(np.array([5]), np.array([0.0]))
    assert tree.positive == 2 and np.array_equal(tree.find([0.0, 0.6]), [2, 7])
    with pytest.raises(ValueError):
        tree.update(np.array([1]), np.array([np.nan]))


def test_no_float_drift_over_a_million_updates():
    rng = np.random.default_rng(3)
    capacity = 100_000
    tree = SumTree(capacity)
    for _ in range(1000):   # priorities over 12 orders of magnitude, as TD errors early and late in training
        tree.update(rng.integers(0, capacity, 1000), 10.0 ** rng.uniform(-6, 6, 1000))
    # All small at the end: a total kept by adding deltas would still carry the rounding of the large ones
    # (about 4e-8 relative here).
    tree.update(np.arange(capacity), 10.0 ** rng.uniform(-6, 0, capacity))
    exact = math.fsum(tree.get(np.arange(capacity)))
    assert abs(tree.total - exact) <= 1e-9 * exact


# ------------------------------------------------------------------------------------------------- n-step returns
def scripted_reward(actor: int, episode: int, step: int) -> float:
    return (1 + step + 10 * episode) / 8 * (-1) ** actor


def test_n_step_returns_across_episode_ends():
    n_step, gamma = 3, 0.5
    buffer = ReplayBuffer(1000, FRAME_SHAPE, frames=4, n_step=n_step, gamma=gamma, prioritized=False, actors=2)
    envs = Environments(actors=2, frames=4)
    # Per actor, its episodes (steps, how it ends): terminations and truncations, shorter and longer than n,
    # one episode abandoned by a new start, and one still running at the end.
    episodes = {0: [(5, "terminated"), (2, "truncated"), (1, "terminated"), (4, "abandoned"), (3, "truncated"),
                    (2, "running")],
                1: [(3, "terminated"), (7, "truncated"), (2, "terminated"), (1, "truncated"), (5, "running")]}
    events = {actor: [(episode, step, steps, end) for episode, (steps, end) in enumerate(script)
                      for step in range(-1, steps)] for actor, script in episodes.items()}   # step -1: the start
    rng = np.random.default_rng(4)
    while events[0] or events[1]:   # the two actors interleaved at random
        actor = int(rng.choice([a for a in events if events[a]]))
        episode, step, steps, end = events[actor].pop(0)
        if step < 0:
            envs.start(actor, [buffer])
        else:
            last = step == steps - 1
            envs.step(actor, step % 4, scripted_reward(actor, episode, step), last and end == "terminated",
                      last and end == "truncated", step % 3 == 0, [buffer])

    sampleable = envs.sampleable(n_step, gamma, buffer.slots)
    assert len(buffer) == len(sampleable)
    seen = set()
    for _ in range(20):
        batch = buffer.sample(64, rng)
        check_dtypes(batch)
        assert np.all(batch.weights == 1)
        seen.update(envs.check(batch, n_step, gamma, buffer.slots))
    assert seen == sampleable

    # A few by hand, in case the reference and the buffer share a misunderstanding. Actor 0's first episode
    # (rewards 1/8 .. 5/8 at steps 0..4) terminated after step 4, its second (11/8, 12/8) was truncated.
    assert envs.expected(frame_code(0, 0, 0), n_step, gamma) == (1 / 8 + 2 / 16 + 3 / 32, 0.125, False,
                                                                 frame_code(0, 0, 3))
    assert envs.expected(frame_code(0, 0, 3), n_step, gamma) == (4 / 8 + 5 / 16, 0.0, True, frame_code(0, 0, 5))
    assert envs.expected(frame_code(0, 1, 0), n_step, gamma) == (11 / 8 + 12 / 16, 0.25, False,
                                                                 frame_code(0, 1, 2))
    # The abandoned episode counts as truncated at its newest frame; the running one's last two steps wait.
    assert frame_code(0, 3, 4) in envs.abandoned
    assert envs.expected(frame_code(0, 3, 2), n_step, gamma) == (33 / 8 + 34 / 16, 0.25, False,
                                                                 frame_code(0, 3, 4))
    assert {frame_code(0, 3, 2), frame_code(0, 3, 3), frame_code(1, 4, 2)} <= sampleable
    assert frame_code(1, 4, 3) not in sampleable and frame_code(1, 4, 4) not in sampleable


# --------------------------------------------------------------------------------------------------- frame stacks
def test_frame_stacks_respect_episodes_while_the_ring_wraps():
    n_step, gamma = 2, 0.5
    buffer = ReplayBuffer(30, FRAME_SHAPE, frames=4, n_step=n_step, gamma=gamma, actors=3)
    envs = Environments(actors=3, frames=4)
    rng = np.random.default_rng(5)
    earlier_indices = None
    for checkpoint in range(120):
        # Actor 2 is slow: its frames get overwritten by the others while its episode still waits.
        envs.random_steps(rng, 25, [buffer], actor_weights=[0.48, 0.48, 0.04])
        if earlier_indices is not None:   # about half of their slots were written over since: those stay out
            buffer.update_priorities(earlier_indices, rng.random(len(earlier_indices)) * 5)
        assert len(buffer) == len(envs.sampleable(n_step, gamma, buffer.slots))
        batch = buffer.sample(64, rng, beta=0.5)
        envs.check(batch, n_step, gamma, buffer.slots)
        earlier_indices = batch.indices
    assert envs.written > 40 * buffer.slots   # wrapped round many times


# -------------------------------------------------------------------------------------------------------- memory
def test_a_capacity_that_does_not_fit_is_refused_before_allocating(monkeypatch):
    capacity = 10**9
    tracemalloc.start()
    try:
        with pytest.raises(MemoryError):
            ReplayBuffer(capacity)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 1_000_000

    needed = ReplayBuffer.bytes_needed(capacity)
    monkeypatch.setattr(replay, "available_memory_bytes", lambda: 123_456_789)
    with pytest.raises(ReplayMemoryError) as refused:
        ReplayBuffer(capacity)
    assert f"{needed:,}" in str(refused.value) and "123,456,789" in str(refused.value)

    small = ReplayBuffer.bytes_needed(100, FRAME_SHAPE, n_step=3, actors=2)
    monkeypatch.setattr(replay, "available_memory_bytes", lambda: small)
    ReplayBuffer(100, FRAME_SHAPE, n_step=3, actors=2)   # exactly fits
    monkeypatch.setattr(replay, "available_memory_bytes", lambda: small - 1)
    with pytest.raises(ReplayMemoryError):
        ReplayBuffer(100, FRAME_SHAPE, n_step=3, actors=2)


def test_available_memory_is_read_from_meminfo():
    kib = next(int(line.split()[1]) for line in open("/proc/meminfo") if line.startswith("MemAvailable:"))
    assert abs(replay.available_memory_bytes() - kib * 1024) < 0.2 * kib * 1024   # it moves between the reads


def test_bytes_needed_is_what_is_allocated_and_fits_the_budget():
    assert ReplayBuffer.bytes_needed(1_000_000) <= 5_000 * 1_000_000
    tracemalloc.start()
    try:
        buffer = ReplayBuffer(20_000, n_step=3, actors=4)
        allocated, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    needed = ReplayBuffer.bytes_needed(20_000, n_step=3, actors=4)
    assert needed <= allocated < needed + 100_000
    assert buffer.slots >= 20_000


def test_frames_must_be_binary_of_the_given_shape():
    buffer = ReplayBuffer(10, FRAME_SHAPE)
    with pytest.raises(ValueError):
        buffer.start_episode(0, np.full(FRAME_SHAPE, 128, dtype=np.uint8))
    with pytest.raises(ValueError):
        buffer.start_episode(0, np.zeros((2, 6, 6), dtype=np.uint8))
    with pytest.raises(RuntimeError):
        buffer.add(0, 1, 0.0, encode(0, 0, 1), False, False, 1, False)   # no episode started


# ------------------------------------------------------------------------------------------------ prioritisation
def filled(prioritized: bool, transitions: int = 8, **kwargs) -> tuple[ReplayBuffer, dict[int, int]]:
    """A buffer holding one running episode of `transitions` one-step transitions; and indices_by_code."""
    buffer = ReplayBuffer(100, FRAME_SHAPE, frames=1, prioritized=prioritized, **kwargs)
    envs = Environments(actors=1, frames=1)
    envs.start(0, [buffer])
    for step in range(transitions):
        envs.step(0, step % 4, 1.0, False, False, False, [buffer])
    return buffer, indices_by_code(buffer)


def indices_by_code(buffer: ReplayBuffer) -> dict[int, int]:
    """Frame code -> index of every sampleable transition (a stratified batch of 4 per transition meets all)."""
    batch = buffer.sample(4 * len(buffer), np.random.default_rng(0))
    index_of = {decode(obs[-2:]): int(index) for obs, index in zip(batch.observations, batch.indices)}
    assert len(index_of) == len(buffer)
    return index_of


def sample_counts(buffer: ReplayBuffer, index_of: dict[int, int], rng, batches: int = 400):
    """Sample frequencies by frame code (in index_of's order) and the last batch."""
    position = {index: i for i, index in enumerate(index_of.values())}
    counts = np.zeros(len(index_of))
    for _ in range(batches):
        batch = buffer.sample(50, rng)
        np.add.at(counts, [position[int(index)] for index in batch.indices], 1)
    return counts, batch


def test_new_transitions_get_the_largest_priority_so_far():
    alpha, eps = 0.6, 1e-6
    buffer, index_of = filled(True, transitions=5, alpha=alpha, eps=eps)
    indices = np.array(list(index_of.values()))
    assert np.all(buffer.priorities(indices) == 1.0)   # before any update
    buffer.update_priorities(indices[:2], np.array([3.0, -0.5]))
    buffer.update_priorities(indices[2:3], np.array([0.1]))   # a smaller one later does not lower the maximum
    np.testing.assert_allclose(buffer.priorities(indices[:3]), (np.array([3.0, 0.5, 0.1]) + eps) ** alpha)
    buffer.add(0, 1, 1.0, encode(0, 0, 6), False, False, 1, False)
    newest = indices_by_code(buffer)[frame_code(0, 0, 5)]
    assert len(buffer) == 6 and buffer.priorities([newest])[0] == pytest.approx((3.0 + eps) ** alpha)


def test_sampling_frequencies_and_importance_weights_follow_the_td_errors():
    alpha, eps, beta = 0.6, 1e-6, 0.4
    buffer, index_of = filled(True, alpha=alpha, eps=eps)
    td_errors = np.array([0.0, 0.5, -1.0, 2.0, 4.0, -8.0, 0.1, 3.0])
    indices = np.array(list(index_of.values()))
    buffer.update_priorities(indices, td_errors)
    priorities = (np.abs(td_errors) + eps) ** alpha
    probabilities = priorities / priorities.sum()
    rng = np.random.default_rng(6)
    counts, _ = sample_counts(buffer, index_of, rng)
    expected = probabilities * counts.sum()
    assert ((counts - expected) ** 2 / expected).sum() < 24.3   # 7 degrees of freedom, p = 0.001

    batch = buffer.sample(32, rng, beta=beta)
    by_index = dict(zip(indices.tolist(), probabilities))
    weights = (len(buffer) * np.array([by_index[int(i)] for i in batch.indices])) ** -beta
    np.testing.assert_allclose(batch.weights, weights / weights.max(), rtol=1e-6)
    assert batch.weights.max() == 1.0


def test_uniform_replay_ignores_td_errors():
    buffer, index_of = filled(False)
    indices = np.array(list(index_of.values()))
    buffer.update_priorities(indices, np.array([0.0, 0.5, -1.0, 2.0, 4.0, -8.0, 0.1, 3.0]))
    counts, batch = sample_counts(buffer, index_of, np.random.default_rng(7))
    expected = counts.sum() / len(counts)
    assert ((counts - expected) ** 2 / expected).sum() < 24.3
    assert np.all(batch.weights == 1)


def test_beta_is_annealed_to_one():
    buffer = ReplayBuffer(10, FRAME_SHAPE, beta0=0.4)
    assert [buffer.annealed_beta(p) for p in (-1.0, 0.0, 0.5, 1.0, 3.0)] == pytest.approx([0.4, 0.4, 0.7, 1, 1])


# -------------------------------------------------------------------------------------------------------- saving
def test_state_dict_round_trip_gives_identical_samples():
    settings = dict(capacity=40, frame_shape=FRAME_SHAPE, frames=3, n_step=2, gamma=0.5, actors=2)
    original = ReplayBuffer(**settings)
    envs = Environments(actors=2, frames=3)
    rng = np.random.default_rng(8)
    envs.random_steps(rng, 300, [original])   # wrapped, both actors mid-episode
    original.update_priorities(original.sample(32, rng).indices, rng.random(32) * 4)

    saved = io.BytesIO()
    np.savez(saved, **original.state_dict())
    saved.seek(0)
    restored = ReplayBuffer(**settings)
    restored.load_state_dict(dict(np.load(saved)))

    def same_samples():
        for seed in range(5):
            a = original.sample(16, np.random.default_rng(seed), beta=0.6)
            b = restored.sample(16, np.random.default_rng(seed), beta=0.6)
            for name in vars(a):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)

    same_samples()
    envs.random_steps(rng, 100, [original, restored])   # the running episodes go on where they were
    same_samples()
    with pytest.raises(ValueError, match="gamma"):
        ReplayBuffer(**{**settings, "gamma": 0.9}).load_state_dict(original.state_dict())
