"""Transitions on the wire, torch-free: what actors send the trainer, and how the trainer paces them.

- Transitions travel in batches of records (TransitionBatch): `TransitionBatcher` collects an actor's episodes
  with bit-packed frames; `TransitionFeeder` writes received batches into a ReplayBuffer, one replay actor per
  sender, and skips to the sender's next episode when a batch was lost (its chain of frames is broken).
- Actors are paced, not dropped: the trainer says how far it has taken each actor's stream
  (`TransitionFeeder.next_sequences`), and an actor's `SendWindow` makes it wait while it is more than
  `max_ahead` batches ahead of that (a sample-to-insert rate limiter, as Reverb's), so that the graph learns with
  the updates per environment step of `train_freq`, as `mav-explore train` does.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mav_explore_rl.action_masks import ACTIONS
from mav_explore_rl.checkpoints import PolicyError
from mav_explore_rl.replay import ALL_MOVES, ReplayBuffer

RUNNING, TERMINATED, TRUNCATED = 0, 1, 2  # TransitionBatch endings
EPISODE_START = -1  # the action of a record that is an episode's first frame


def pack_frames(frames: np.ndarray) -> np.ndarray:
    """(N, C, H, W) uint8 0/255 -> (N, ceil(C*H*W / 8)) bits, as ReplayBuffer stores them."""
    return np.packbits(frames.reshape(len(frames), int(np.prod(frames.shape[1:]))), axis=1)


def unpack_frames(packed: np.ndarray, count: int, frame_shape: tuple[int, ...]) -> np.ndarray:
    size = int(np.prod(frame_shape))
    bits = np.unpackbits(packed.reshape(count, (size + 7) // 8), axis=1, count=size)
    return (bits * np.uint8(255)).reshape((count,) + tuple(frame_shape))


@dataclass
class Records:
    """Consecutive records of one actor (see TransitionBatch.msg): frames packed, one row each."""
    frames: np.ndarray       # (N, packed bytes) uint8
    actions: np.ndarray      # (N,) int8, EPISODE_START for a first frame
    rewards: np.ndarray      # (N,) float32
    endings: np.ndarray      # (N,) uint8
    collisions: np.ndarray   # (N,) bool
    frame_shape: tuple[int, int, int]
    allowed: np.ndarray | None = None  # (N,) uint8: each frame's allowed moves as 4 bits (None: all)

    def __len__(self) -> int:
        return len(self.actions)

    def steps(self) -> int:
        return int(np.count_nonzero(self.actions != EPISODE_START))


class TransitionBatcher:
    """An actor's side: collects records and hands out a batch when `batch_size` are waiting or an episode ends."""

    def __init__(self, frame_shape: tuple[int, int, int], batch_size: int):
        self.frame_shape, self.batch_size = tuple(frame_shape), batch_size
        self._clear()

    def _clear(self) -> None:
        self._frames, self._actions, self._rewards, self._endings, self._collisions, self._allowed = \
            [], [], [], [], [], []

    def start_episode(self, frame: np.ndarray, allowed: int = ALL_MOVES) -> None:
        """`allowed`: the frame's allowed moves as 4 bits (shield.mask_bits)."""
        self._record(frame, EPISODE_START, 0.0, RUNNING, False, allowed)

    def add(self, action: int, reward: float, frame: np.ndarray, terminated: bool, truncated: bool,
            collision: bool, allowed: int = ALL_MOVES) -> None:
        self._record(frame, action, reward, TERMINATED if terminated else TRUNCATED if truncated else RUNNING,
                     collision, allowed)

    def _record(self, frame, action, reward, ending, collision, allowed) -> None:
        frame = np.asarray(frame)
        if frame.shape != self.frame_shape:
            raise ValueError(f"a frame is {self.frame_shape}, got {frame.shape}")
        self._frames.append(frame)
        self._actions.append(action)
        self._rewards.append(reward)
        self._endings.append(ending)
        self._collisions.append(collision)
        self._allowed.append(allowed)

    def ready(self) -> bool:
        return len(self._actions) >= self.batch_size or (bool(self._endings) and self._endings[-1] != RUNNING)

    def take(self) -> Records:
        frames = np.stack(self._frames) if self._frames else np.zeros((0,) + self.frame_shape, dtype=np.uint8)
        records = Records(pack_frames(frames), np.array(self._actions, dtype=np.int8),
                          np.array(self._rewards, dtype=np.float32), np.array(self._endings, dtype=np.uint8),
                          np.array(self._collisions, dtype=bool), self.frame_shape,
                          np.array(self._allowed, dtype=np.uint8))
        self._clear()
        return records


class TransitionFeeder:
    """The trainer's side: received records into a ReplayBuffer. Each sender's actor id gets a replay actor of its
    own (up to the buffer's `actors`), so that interleaved senders keep separate episode chains."""

    def __init__(self, replay: ReplayBuffer):
        self.replay = replay
        self._slots: dict[int, int] = {}
        self._next_sequence: dict[int, int] = {}
        self._in_episode: dict[int, bool] = {}
        self.dropped = 0  # records skipped because their episode's start was lost
        self.lost_batches = 0  # missing from the senders' sequences, since the first taken of each

    def next_sequences(self) -> dict[int, int]:
        """{actor id: the sequence of its batch expected next}: how far each sender's stream is taken."""
        return dict(self._next_sequence)

    def feed(self, actor_id: int, sequence: int, records: Records) -> int:
        """Write one batch; the environment steps it added. PolicyError (nothing written) for a malformed batch
        or a sender beyond the buffer's actors."""
        self._check(records)
        if actor_id not in self._slots:
            if len(self._slots) >= self.replay.actors:
                raise PolicyError(f"transitions of actor {actor_id} refused: this trainer takes "
                                  f"{self.replay.actors} actors ({sorted(self._slots)})")
            self._slots[actor_id] = len(self._slots)
        slot = self._slots[actor_id]
        expected = self._next_sequence.get(actor_id, sequence)
        if expected != sequence:
            self._in_episode[actor_id] = False  # a batch was lost (or the sender restarted): the chain is broken
            self.lost_batches += max(sequence - expected, 0)
        self._next_sequence[actor_id] = sequence + 1
        frames = unpack_frames(records.frames, len(records), records.frame_shape)
        allowed = np.full(len(records), ALL_MOVES, dtype=np.uint8) if records.allowed is None else records.allowed
        added = 0
        for k in range(len(records)):
            action = int(records.actions[k])
            if action == EPISODE_START:
                self.replay.start_episode(slot, frames[k], allowed=int(allowed[k]))
                self._in_episode[actor_id] = True
                continue
            if not self._in_episode.get(actor_id, False):
                self.dropped += 1
                continue
            ending = int(records.endings[k])
            self.replay.add(slot, action, float(records.rewards[k]), frames[k], ending == TERMINATED,
                            ending == TRUNCATED, action, bool(records.collisions[k]), int(allowed[k]))
            self._in_episode[actor_id] = ending == RUNNING
            added += 1
        return added

    def _check(self, records: Records) -> None:
        n, shape = len(records), tuple(records.frame_shape)
        if shape != tuple(self.replay.frame_shape):
            raise PolicyError(f"transition frames are {shape}, this trainer stores {tuple(self.replay.frame_shape)}")
        lengths = {"rewards": len(records.rewards), "endings": len(records.endings),
                   "collisions": len(records.collisions)}
        if records.allowed is not None:
            lengths["allowed"] = len(records.allowed)
        if any(length != n for length in lengths.values()):
            raise PolicyError(f"a transition batch of {n} actions has {lengths}")
        if records.allowed is not None and not np.all((records.allowed >= 1) & (records.allowed <= ALL_MOVES)):
            raise PolicyError(f"transition allowed moves must be 4 bits with one set at least (1..{ALL_MOVES})")
        if records.frames.size != n * ((int(np.prod(shape)) + 7) // 8):
            raise PolicyError(f"a transition batch of {n} records carries {records.frames.size} frame bytes")
        if not np.all((records.actions >= EPISODE_START) & (records.actions < ACTIONS)):
            raise PolicyError("transition actions must be -1 (an episode's start) or 0..3")
        if not np.all(records.endings <= TRUNCATED) or not np.all(np.isfinite(records.rewards)):
            raise PolicyError("transition endings must be 0..2 and rewards finite")


class SendWindow:
    """An actor's side of the trainer's rate limit: it waits while it has sent more than `max_ahead` batches that
    the trainer it hears from has not taken, and before it hears from any. Batches sent before a trainer was first
    heard from are not counted against that one: a restarted trainer takes the stream as it finds it."""

    def __init__(self, actor_id: int, max_ahead: int):
        self.actor_id, self.max_ahead = actor_id, max_ahead
        self.sent = 0
        self.trainer_id: int | None = None
        self._taken = 0

    def on_sent(self) -> None:
        self.sent += 1

    def on_progress(self, trainer_id: int, next_sequences: dict[int, int]) -> None:
        if trainer_id != self.trainer_id:
            self.trainer_id, self._taken = trainer_id, self.sent
        self._taken = max(self._taken, next_sequences.get(self.actor_id, 0))

    def ahead(self) -> int:
        """Batches sent that the trainer has not taken yet."""
        return self.sent - self._taken

    def must_wait(self) -> bool:
        return self.trainer_id is None or self.ahead() > self.max_ahead
