"""Transitions on the wire, torch-free: what actors send the trainer, and how the trainer paces them.

- Transitions travel in batches of records (TransitionBatch): `TransitionBatcher` collects an actor's episodes
  with bit-packed frames; `TransitionFeeder` writes received batches into a ReplayBuffer, one replay actor per
  sender, and skips to the sender's next episode when a batch was lost (its chain of frames is broken).
- A frame's path trail does not travel: it is a function of the poses, so a record carries the frame's window
  corner instead and the trainer's replay redraws the trail at sample time, as it stores it (4,096 bytes of
  frame and 16 of corner a record instead of 6,144).
- Actors are paced, not dropped: the trainer says how far it has taken each actor's stream
  (`TransitionFeeder.streams`), and an actor's `SendWindow` makes it wait while it is more than `max_ahead`
  batches ahead of that (a sample-to-insert rate limiter, as Reverb's), so that the graph learns with the updates
  per environment step of `train_freq`, as `mav-explore train` does.
- A stream is one run of an actor (its `incarnation`, the actor's start time): a restarted actor counts its
  batches from 0 again, so the trainer starts its stream anew and the actor reads only its own run's progress.
"""
from __future__ import annotations

import dataclasses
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
    incarnation: int = 0  # the sending actor's run: records continue the chain of the batch before only within one
    corners: np.ndarray | None = None  # (N, 2) float64: each frame's window corner, its trail left out (None: kept)

    def __len__(self) -> int:
        return len(self.actions)

    def steps(self) -> int:
        return int(np.count_nonzero(self.actions != EPISODE_START))


class TransitionBatcher:
    """An actor's side: collects records and hands out a batch when `batch_size` are waiting or an episode ends.
    With `trail`, a frame's last channel is its path trail: it is left out, and each frame's window corner is
    sent instead (the trainer redraws the trail from the corners)."""

    def __init__(self, frame_shape: tuple[int, int, int], batch_size: int, incarnation: int = 0,
                 trail: bool = False):
        self.frame_shape, self.batch_size, self.incarnation, self.trail = \
            tuple(frame_shape), batch_size, incarnation, trail
        self.sent_shape = (self.frame_shape[0] - 1,) + self.frame_shape[1:] if trail else self.frame_shape
        self._clear()

    def _clear(self) -> None:
        self._frames, self._actions, self._rewards, self._endings, self._collisions, self._allowed, \
            self._corners = [], [], [], [], [], [], []

    def start_episode(self, frame: np.ndarray, allowed: int = ALL_MOVES, corner=None) -> None:
        """`allowed`: the frame's allowed moves as 4 bits (shield.mask_bits); `corner`: its window's corner (x, y)
        in metres (the environment's info["submap_origin"]), needed with a trail."""
        self._record(frame, EPISODE_START, 0.0, RUNNING, False, allowed, corner)

    def add(self, action: int, reward: float, frame: np.ndarray, terminated: bool, truncated: bool,
            collision: bool, allowed: int = ALL_MOVES, corner=None) -> None:
        self._record(frame, action, reward, TERMINATED if terminated else TRUNCATED if truncated else RUNNING,
                     collision, allowed, corner)

    def _record(self, frame, action, reward, ending, collision, allowed, corner) -> None:
        frame = np.asarray(frame)
        if frame.shape != self.frame_shape:
            raise ValueError(f"a frame is {self.frame_shape}, got {frame.shape}")
        if self.trail:
            if corner is None:
                raise ValueError("frames with a trail are sent without it: every frame's window corner is needed")
            frame = frame[:-1]
            self._corners.append(corner)
        self._frames.append(frame)
        self._actions.append(action)
        self._rewards.append(reward)
        self._endings.append(ending)
        self._collisions.append(collision)
        self._allowed.append(allowed)

    def ready(self) -> bool:
        return len(self._actions) >= self.batch_size or (bool(self._endings) and self._endings[-1] != RUNNING)

    def take(self) -> Records:
        frames = np.stack(self._frames) if self._frames else np.zeros((0,) + self.sent_shape, dtype=np.uint8)
        corners = np.array(self._corners, dtype=np.float64).reshape(-1, 2) if self.trail else None
        records = Records(pack_frames(frames), np.array(self._actions, dtype=np.int8),
                          np.array(self._rewards, dtype=np.float32), np.array(self._endings, dtype=np.uint8),
                          np.array(self._collisions, dtype=bool), self.sent_shape,
                          np.array(self._allowed, dtype=np.uint8), self.incarnation, corners)
        self._clear()
        return records


@dataclass
class Stream:
    """How far the trainer has taken one actor's current run: the batch it expects next (every one before it taken
    or lost) and the batches missing from the run's sequence since the first taken."""
    incarnation: int
    next_sequence: int
    lost_batches: int = 0


class TransitionFeeder:
    """The trainer's side: received records into a ReplayBuffer. Each sender's actor id gets a replay actor of its
    own (up to the buffer's `actors`), so that interleaved senders keep separate episode chains."""

    def __init__(self, replay: ReplayBuffer):
        self.replay = replay
        self._slots: dict[int, int] = {}
        self._streams: dict[int, Stream] = {}
        self._in_episode: dict[int, bool] = {}
        self.dropped = 0  # records skipped because their episode's start was lost
        self.lost_batches = 0  # missing from the senders' sequences, all runs of all actors

    def streams(self) -> dict[int, Stream]:
        """{actor id: its current run's stream}: how far each sender is taken, and what it lost."""
        return {actor: dataclasses.replace(stream) for actor, stream in self._streams.items()}

    def feed(self, actor_id: int, sequence: int, records: Records) -> int:
        """Write one batch; the environment steps it added. PolicyError (nothing written) for a malformed batch,
        a sender beyond the buffer's actors, or a batch of the current run at or before one already taken."""
        self._check(records)
        if actor_id not in self._slots:
            if len(self._slots) >= self.replay.actors:
                raise PolicyError(f"transitions of actor {actor_id} refused: this trainer takes "
                                  f"{self.replay.actors} actors ({sorted(self._slots)})")
            self._slots[actor_id] = len(self._slots)
        slot = self._slots[actor_id]
        stream = self._streams.get(actor_id)
        if stream is None or stream.incarnation != records.incarnation:
            # its first batch, or the first of a restarted actor: the stream starts where this run is found
            stream = self._streams[actor_id] = Stream(records.incarnation, sequence)
            self._in_episode[actor_id] = False
        if sequence < stream.next_sequence:
            raise PolicyError(f"batch {sequence} of actor {actor_id} refused: batches up to "
                              f"{stream.next_sequence - 1} of its run were taken")
        if sequence > stream.next_sequence:
            self._in_episode[actor_id] = False  # batches were lost: the chain is broken
            stream.lost_batches += sequence - stream.next_sequence
            self.lost_batches += sequence - stream.next_sequence
        stream.next_sequence = sequence + 1
        frames = unpack_frames(records.frames, len(records), records.frame_shape)
        if records.corners is not None:
            # the replay takes whole frames and keeps all but their trail channel, which it redraws: an empty one
            frames = np.concatenate([frames, np.zeros((len(records), 1) + frames.shape[2:], np.uint8)], axis=1)
        corners = [None] * len(records) if records.corners is None else records.corners
        allowed = np.full(len(records), ALL_MOVES, dtype=np.uint8) if records.allowed is None else records.allowed
        added = 0
        for k in range(len(records)):
            action = int(records.actions[k])
            if action == EPISODE_START:
                self.replay.start_episode(slot, frames[k], allowed=int(allowed[k]), corner=corners[k])
                self._in_episode[actor_id] = True
                continue
            if not self._in_episode.get(actor_id, False):
                self.dropped += 1
                continue
            ending = int(records.endings[k])
            self.replay.add(slot, action, float(records.rewards[k]), frames[k], ending == TERMINATED,
                            ending == TRUNCATED, action, bool(records.collisions[k]), int(allowed[k]),
                            next_corner=corners[k])
            self._in_episode[actor_id] = ending == RUNNING
            added += 1
        return added

    def _check(self, records: Records) -> None:
        n, shape, replay = len(records), tuple(records.frame_shape), self.replay
        if replay.trail_steps:
            wanted = (replay.frame_shape[0] - 1,) + tuple(replay.frame_shape[1:])
            if shape != wanted or records.corners is None:
                raise PolicyError(
                    f"transition frames are {shape}{' with' if records.corners is not None else ' without'} window "
                    f"corners; this trainer takes {wanted} and a corner per frame (it redraws the "
                    f"{replay.trail_steps}-pose path trail from them; an actor from before the trail left the wire "
                    "sends it as a third channel)")
            if records.corners.shape != (n, 2) or not np.all(np.isfinite(records.corners)):
                raise PolicyError(f"a transition batch of {n} records needs {n} finite corners (x, y), got "
                                  f"{records.corners.shape}")
        elif shape != tuple(replay.frame_shape) or records.corners is not None:
            corners = " with window corners" if records.corners is not None else ""
            raise PolicyError(f"transition frames are {shape}{corners}, this trainer stores "
                              f"{tuple(replay.frame_shape)} (no trail to redraw)")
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
    the trainer it hears from has not taken, and before it hears from any. Only the progress of its own run
    (`incarnation`) counts: a trainer still reporting an earlier run of this actor id has taken none of this one's.
    Batches sent before a trainer was first heard from are not counted against that one: a restarted trainer takes
    the stream as it finds it."""

    def __init__(self, actor_id: int, incarnation: int, max_ahead: int):
        self.actor_id, self.incarnation, self.max_ahead = actor_id, incarnation, max_ahead
        self.sent = 0
        self.trainer_id: int | None = None
        self._taken = 0

    def on_sent(self) -> None:
        self.sent += 1

    def on_progress(self, trainer_id: int, streams: dict[int, Stream]) -> None:
        if trainer_id != self.trainer_id:
            self.trainer_id, self._taken = trainer_id, self.sent
        stream = streams.get(self.actor_id)
        if stream is not None and stream.incarnation == self.incarnation:
            self._taken = max(self._taken, stream.next_sequence)

    def ahead(self) -> int:
        """Batches sent that the trainer has not taken yet."""
        return self.sent - self._taken

    def must_wait(self) -> bool:
        return self.trainer_id is None or self.ahead() > self.max_ahead
