"""Replay memory of the DQN learner: prioritized experience replay with n-step returns over bit-packed frames.

Storage. An observation is a stack of the last `frames` frames, but consecutive observations share all but one
frame, so each frame is stored once, in a ring of frame slots, bit-packed with np.packbits (both channels are
0 or 255: a (2, 128, 128) frame takes 4,096 bytes instead of 32,768 and a stacked s and s' as uint8 would take
262,144). Frames are named by a serial number that counts every frame ever written; a frame lives in slot
serial % slots until the ring comes round to that slot again, so "is serial s still stored?" is one comparison
(s >= written - slots) and no slot needs a generation counter. Per slot we keep the frame's extras (the last
action and collision flag that came with it: they are part of the state), the link to the previous frame of
its episode (the first frame links to itself), the link to the next one, the serial of the oldest frame its
stack needs, and the transition that leaves it: action, reward and, once known, its n-step return, successor
and step count.

Path trails. With `trail_steps` (the frames' last channel is the robot's path trail, preprocessing.PathTrail)
the trail is not stored: it is a function of the poses, so a slot keeps the corner of its frame's window (the
`submap_origin` the trail is drawn from) instead, and the trail channel of every frame of a sampled stack is
redrawn from the corners of the `trail_steps` frames up to it in its episode (preprocessing.draw_packed_trails,
straight into packed bits), the very computation PathTrail does: the same bytes the environment put there. The
stored frame is the map channels alone, 4,096 bytes instead of 6,144. A first frame links to itself, so the
trail of an episode's early frames repeats its first corner, which draws the same cells as PathTrail's shorter
history. The learner graph's replay (stream_trainer) still stores the trail: the transitions on the wire carry
no corners yet.

Stacks are rebuilt at sample time by following the previous-frame links (a compiled walk over the batch: with
a trail it is a hundred links per stack). A first frame links to itself, so a stack of an episode shorter than
the stack repeats the first frame at its oldest positions, exactly as the environment's FrameStack fills it at a reset,
and a link never leaves its episode: no frame of the episode before, nor of another actor (vector environments
write interleaved into one ring, each actor's links running through its own frames only).

Which transitions may be sampled. A transition is sampleable when its n-step successor exists (n more frames,
or fewer when the episode ended first) and every frame that its stack and its successor's stack need is still
in the ring; the successor is newer than the transition, so that is the case while the oldest frame of the
transition's own stack is. "Needs" counts the frames the trails of its stack are drawn from: the stack's
oldest frame and the trail_steps - 1 before it in the episode, so a transition whose trail reaches into
overwritten slots (whose corners are another frame's now) is not sampled either. Unsampleable transitions
have priority 0 in the sum tree, and the tree is also what uniform replay samples from (priority 1 for every
sampleable transition), so one mechanism excludes them for both. When a write overwrites a frame, the
transitions whose stacks hold it (that frame and its next frames-1 successors, found through the next links,
and with a trail the trail_steps - 1 after those) get priority 0 at once; an n-step return is finalised when
its last step arrives or its episode ends. Indices handed out by `sample` are frame serials, so `update_priorities`
drops the ones whose slot has been written over since, instead of giving their TD error to a newer transition.

The ring has a few slots more than `capacity`: the frames whose transitions are still waiting for their n-step
successor and the oldest ones whose stacks (or trails) lost a frame, so that about `capacity` transitions stay
sampleable (less when episodes are short: an episode's last frame starts no transition).

Priorities (Schaul et al., 2016): p = (|TD error| + eps) ** alpha, new transitions at the largest priority
given so far (1 before the first update), P(i) = p_i / sum p, importance weights (N P(i)) ** -beta normalised
by the batch's largest, beta annealed from beta0 to 1 by the learner (`annealed_beta`). The sum tree is float64
and every update recomputes the changed paths from their children instead of adding deltas, so its sums do not
drift however many updates it sees.

Memory. `bytes_needed` counts exactly the arrays the buffer allocates; the constructor compares it with the
machine's MemAvailable before allocating anything and refuses a capacity that does not fit, saying how much it
needs and has, rather than letting the OOM killer find out hours into training (numpy's zero-filled arrays take
their pages only as the ring fills).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from mav_explore_rl.preprocessing import draw_packed_trails

MEMINFO = Path("/proc/meminfo")
ALL_MOVES = 0b1111

# Per-slot arrays besides the packed frame: (name, dtype). One table for allocating them and for bytes_needed.
_SLOT_FIELDS = (
    ("prev", np.int64),          # serial of the previous frame of the episode; a first frame's own serial
    ("next", np.int64),          # serial of the next frame of the episode, -1 until it is written
    ("oldest", np.int64),        # serial of the oldest frame this frame's stack needs
    ("last_action", np.int32),   # the extras that came with the frame (part of the state)
    ("collision", np.bool_),
    ("allowed", np.uint8),       # the moves the policy may choose in this state (4 bits, mav_explore_planning.shield)
    ("action", np.int32),        # the transition from this frame
    ("demonstration", np.bool_),  # the action was a teacher's (DQfD's large-margin loss applies)
    ("reward", np.float32),
    ("n_return", np.float32),    # r_t + gamma r_t+1 + ... over `steps` steps
    ("successor", np.int64),     # serial of s_t+steps
    ("steps", np.uint8),         # 0 while the n-step return is not known yet
    ("terminated", np.bool_),    # the episode terminated within `steps` (no bootstrap)
)


# The configuration of a replay saved before the settings were there (trails were stored in the frames then).
_BEFORE_TRAILS = {"trail_steps": 0, "resolution": 0.0}


def available_memory_bytes() -> int:
    """The machine's MemAvailable (what can be allocated without swapping), in bytes."""
    for line in MEMINFO.read_text().splitlines():
        if line.startswith("MemAvailable:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"no MemAvailable in {MEMINFO}")


class ReplayMemoryError(MemoryError):
    """The replay memory asked for does not fit the machine's available memory."""


class SumTree:
    """float64 binary sum tree over `capacity` leaves.

    Node 1 is the root, node i has children 2i and 2i + 1, leaf j is node `leaves + j` (`leaves` the capacity
    rounded up to a power of two; the padding leaves stay 0)."""

    _FEW = 256   # updates of up to this many leaves compute every level's parents at once

    def __init__(self, capacity: int):
        if capacity < 1:
            raise ValueError(f"a sum tree needs at least one leaf, got capacity {capacity}")
        self.capacity = capacity
        self._leaves = 1 << (capacity - 1).bit_length()
        self._depth = self._leaves.bit_length() - 1
        self._nodes = np.zeros(2 * self._leaves, dtype=np.float64)
        self._positive = 0

    @staticmethod
    def bytes_needed(capacity: int) -> int:
        return 2 * (1 << (capacity - 1).bit_length()) * np.dtype(np.float64).itemsize

    @property
    def total(self) -> float:
        return float(self._nodes[1])

    @property
    def positive(self) -> int:
        """How many leaves have a priority above 0 (can be sampled)."""
        return self._positive

    def _leaf_nodes(self, indices) -> np.ndarray:
        indices = np.asarray(indices, dtype=np.int64)
        if indices.size and (indices.min() < 0 or indices.max() >= self.capacity):
            raise IndexError(f"leaf indices must lie in [0, {self.capacity})")
        return indices + self._leaves

    def update(self, indices: np.ndarray, priorities: np.ndarray) -> None:
        """Set leaves `indices` to `priorities` (a scalar is given to all); with duplicate indices the last wins."""
        nodes = self._leaf_nodes(indices).ravel()
        if nodes.size == 0:
            return
        priorities = np.broadcast_to(np.asarray(priorities, dtype=np.float64), nodes.shape)
        if not np.all(np.isfinite(priorities) & (priorities >= 0)):
            raise ValueError("priorities must be finite and >= 0")
        # np.unique keeps the first of equal values: on the reversed arrays that is the last one given.
        nodes, last = np.unique(nodes[::-1], return_index=True)
        priorities = priorities[::-1][last]
        self._positive += int(np.count_nonzero(priorities > 0)) - int(np.count_nonzero(self._nodes[nodes] > 0))
        self._nodes[nodes] = priorities
        # Each level's changed parents recomputed from their two children: no delta accumulates any error.
        if nodes.size <= self._FEW:
            # All levels' parents at once, a parent shared by several leaves computed once for each (to the
            # same value): fewer numpy calls per level than finding the distinct ones, for a step's few leaves.
            parents = nodes >> np.arange(1, self._depth + 1)[:, np.newaxis]
            lefts = parents << 1
            for level in range(self._depth):
                self._nodes[parents[level]] = self._nodes[lefts[level]] + self._nodes[lefts[level] + 1]
            return
        for _ in range(self._depth):   # many leaves: the distinct parents (sorted, so duplicates adjoin)
            nodes = nodes >> 1
            nodes = nodes[np.concatenate(([True], nodes[1:] != nodes[:-1]))]
            self._nodes[nodes] = self._nodes[2 * nodes] + self._nodes[2 * nodes + 1]

    def get(self, indices) -> np.ndarray:
        return self._nodes[self._leaf_nodes(indices)]

    def find(self, values: np.ndarray) -> np.ndarray:
        """The leaf whose cumulative range [sum of the leaves before it, + its priority) holds each value.

        A prefix-sum descent, one level at a time for all values together. It goes right only into a subtree
        with a positive sum, so a value that rounding put at or beyond the total still ends on a positive leaf
        (the last one) instead of a zero one."""
        if self._nodes[1] <= 0:
            raise ValueError("the sum tree is empty (total priority 0)")
        values = np.array(values, dtype=np.float64)
        nodes = np.ones(values.shape, dtype=np.int64)
        for _ in range(self._depth):
            left = self._nodes[2 * nodes]
            right = (values >= left) & (self._nodes[2 * nodes + 1] > 0)
            values -= np.where(right, left, 0.0)
            nodes = 2 * nodes + right
        return nodes - self._leaves

    def sample(self, count: int, rng: np.random.Generator) -> np.ndarray:
        """Stratified sampling: one uniform value in each of `count` equal segments of [0, total)."""
        segment = self.total / count
        return self.find((np.arange(count) + rng.random(count)) * segment)


# The link walks, compiled: with a trail they are a hundred links long, which in Python took longer than the
# rest of a write, and than the rest of a sample.
@njit(cache=True)
def _later_slots(next_links, serial, count, slots):
    """The slots of the up to `count` frames after `serial` in its episode, following the next links."""
    found = np.empty(count, dtype=np.int64)
    n = 0
    for _ in range(count):
        serial = next_links[serial % slots]
        if serial < 0:
            break
        found[n] = serial % slots
        n += 1
    return found[:n]


@njit(cache=True)
def _oldest_needed(prev_links, serial, count, slots, first_stored):
    """The serial `count` frames before `serial` in its episode (its first, when it is shorter), or the first
    link that leads out of the ring (before `first_stored`): a stack that needs it can never be rebuilt."""
    oldest = serial
    for _ in range(count):
        earlier = prev_links[oldest % slots]
        if earlier == oldest:
            break
        oldest = earlier
        if oldest < first_stored:
            break
    return oldest


@njit(cache=True)
def _chains(prev_links, serials, length, slots):
    """(len(serials), length): each serial and the `length` - 1 frames before it in its episode, oldest first."""
    chain = np.empty((len(serials), length), dtype=np.int64)
    for b in range(len(serials)):
        serial = serials[b]
        for position in range(length - 1, -1, -1):
            chain[b, position] = serial
            serial = prev_links[serial % slots]
    return chain


@dataclass
class Batch:
    observations: np.ndarray        # (B, frames * C, H, W) uint8 0/255: s_t as the environment returned it
    last_actions: np.ndarray        # (B,) int64, extras of s_t
    collisions: np.ndarray          # (B,) bool
    allowed: np.ndarray             # (B, 4) bool: the moves allowed in s_t
    actions: np.ndarray             # (B,) int64
    returns: np.ndarray             # (B,) float32: r_t + gamma r_t+1 + ... over k steps, k = n or to the episode's end
    next_observations: np.ndarray   # s_t+k
    next_last_actions: np.ndarray
    next_collisions: np.ndarray
    next_allowed: np.ndarray
    demonstrations: np.ndarray      # (B,) bool: the action was a teacher's
    dones: np.ndarray               # (B,) bool: the episode terminated within the k steps (a truncation does not)
    discounts: np.ndarray           # (B,) float32: gamma ** k, 0 where done
    weights: np.ndarray             # (B,) float32 importance weights, largest 1; all 1 without prioritisation
    indices: np.ndarray             # (B,) int64: for update_priorities


@functools.cache
def _pooling_table(pool: int) -> np.ndarray:
    """(256, 8 // pool) uint8: for each byte of packed cells (np.packbits order, first cell in the top bit), the
    maximum of each group of `pool` cells, as 0 or 255."""
    groups = 8 // pool
    masks = np.array([((1 << pool) - 1) << (8 - pool * (g + 1)) for g in range(groups)], dtype=np.uint8)
    return np.where((np.arange(256, dtype=np.uint8)[:, None] & masks) != 0, 255, 0).astype(np.uint8)


class ReplayBuffer:
    """Prioritized (or uniform) n-step replay over `actors` interleaved episode streams; see the module docstring.

    Feed it per actor: `start_episode` with the reset's frame, then `add` after every step; after a step that
    terminated or truncated the episode, `start_episode` again before that actor's next `add`."""

    def __init__(self, capacity: int, frame_shape: tuple[int, ...] = (2, 128, 128), frames: int = 4,
                 n_step: int = 1, gamma: float = 0.99, prioritized: bool = True, alpha: float = 0.6,
                 beta0: float = 0.4, eps: float = 1e-6, actors: int = 1, trail_steps: int = 0,
                 resolution: float = 0.0):
        """`trail_steps` > 0: the frames' last channel is a path trail of that many poses, redrawn at sample time
        from the window corners given to `start_episode` and `add` (in metres, cells of `resolution` metres)."""
        if capacity < 1 or frames < 1 or actors < 1 or not 1 <= n_step <= np.iinfo(np.uint8).max:
            raise ValueError(f"capacity, frames and actors must be >= 1 and n_step in 1..255, got {capacity}, "
                             f"{frames}, {actors} and {n_step}")
        if not (0 <= gamma <= 1 and alpha >= 0 and 0 <= beta0 <= 1 and eps > 0):
            raise ValueError("need 0 <= gamma <= 1, alpha >= 0, 0 <= beta0 <= 1 and eps > 0 (eps keeps every "
                             "sampleable transition's priority above 0)")
        if trail_steps < 0 or (trail_steps and not (resolution > 0 and len(frame_shape) == 3 and frame_shape[0] >= 2
                                                     and frame_shape[1] == frame_shape[2]
                                                     and frame_shape[1] * frame_shape[2] % 8 == 0)):
            raise ValueError(f"a redrawn trail needs a resolution > 0 and square frames of whole bytes per channel, "
                             f"the trail last: got trail_steps {trail_steps}, resolution {resolution} and frames "
                             f"{tuple(frame_shape)}")
        needed = self.bytes_needed(capacity, frame_shape, frames, n_step, actors, trail_steps)
        available = available_memory_bytes()
        if needed > available:
            raise ReplayMemoryError(
                f"a replay memory of {capacity:,} transitions needs {needed:,} bytes ({needed / 2**30:.1f} GiB) "
                f"but only {available:,} bytes ({available / 2**30:.1f} GiB) are available (MemAvailable); "
                f"choose a capacity of at most about {capacity * available // needed:,}")
        self.capacity = capacity
        self.frame_shape = tuple(frame_shape)
        self.frames = frames
        self.n_step = n_step
        self.gamma = gamma
        self.prioritized = prioritized
        self.alpha = alpha
        self.beta0 = beta0
        self.eps = eps
        self.actors = actors
        self.trail_steps = trail_steps
        self.resolution = float(resolution) if trail_steps else 0.0
        self._history = self._earlier_frames(frames, trail_steps)
        self.slots = self._slots(capacity, frames, n_step, actors, trail_steps)
        self._frame_size = int(np.prod(frame_shape))
        self._packed = np.zeros((self.slots, self._packed_bytes(self._stored_shape(frame_shape, trail_steps))),
                                dtype=np.uint8)
        self._corners = np.zeros((self.slots, 2) if trail_steps else (0, 2), dtype=np.float64)
        self._fields = {name: np.zeros(self.slots, dtype=dtype) for name, dtype in _SLOT_FIELDS}
        self._tree = SumTree(self.slots)
        self._written = 0                                   # frames written so far: the next frame's serial
        self._max_priority = 1.0
        self._current = np.full(actors, -1, dtype=np.int64)  # each actor's newest frame; -1 outside an episode

    # ----------------------------------------------------------------------------------------------- sizing
    @staticmethod
    def _earlier_frames(frames: int, trail_steps: int) -> int:
        """How many frames before a stack's newest one in its episode the stack is rebuilt from (its trails'
        included)."""
        return frames - 1 + max(trail_steps - 1, 0)

    @staticmethod
    def _slots(capacity: int, frames: int, n_step: int, actors: int, trail_steps: int = 0) -> int:
        """`capacity` plus, per actor, the frames waiting for their n-step successor and those at the ring's
        tail whose stacks (or trails) lost a frame."""
        return capacity + actors * (n_step + 1 + ReplayBuffer._earlier_frames(frames, trail_steps))

    @staticmethod
    def _stored_shape(frame_shape: tuple[int, ...], trail_steps: int) -> tuple[int, ...]:
        """The part of a frame kept in the ring: all of it, or without the trail channel that is redrawn."""
        return (frame_shape[0] - 1,) + tuple(frame_shape[1:]) if trail_steps else tuple(frame_shape)

    @staticmethod
    def _packed_bytes(frame_shape: tuple[int, ...]) -> int:
        return (int(np.prod(frame_shape)) + 7) // 8

    @staticmethod
    def bytes_needed(capacity: int, frame_shape: tuple[int, ...] = (2, 128, 128), frames: int = 4,
                     n_step: int = 1, actors: int = 1, trail_steps: int = 0) -> int:
        """Bytes of the arrays a buffer of this capacity allocates (all of them, filled)."""
        slots = ReplayBuffer._slots(capacity, frames, n_step, actors, trail_steps)
        per_slot = (ReplayBuffer._packed_bytes(ReplayBuffer._stored_shape(frame_shape, trail_steps))
                    + sum(np.dtype(dtype).itemsize for _, dtype in _SLOT_FIELDS)
                    + (2 * np.dtype(np.float64).itemsize if trail_steps else 0))   # the window's corner
        return slots * per_slot + SumTree.bytes_needed(slots)

    def __len__(self) -> int:
        """Transitions that can be sampled now."""
        return self._tree.positive

    def annealed_beta(self, progress: float) -> float:
        """beta0 at the start of training (progress 0), rising linearly to 1 at its end (progress >= 1)."""
        return self.beta0 + (1.0 - self.beta0) * min(max(progress, 0.0), 1.0)

    # ------------------------------------------------------------------------------------------------ writing
    def _stored(self, serials):
        """Whether the frames `serials` (>= 0) are still in the ring."""
        return serials >= self._written - self.slots

    def _sampleable(self, serials: np.ndarray) -> np.ndarray:
        slots = serials % self.slots
        return ((serials >= 0) & (serials < self._written) & self._stored(serials) & (self._fields["steps"][slots] > 0)
                & self._stored(self._fields["oldest"][slots]))

    def _check_frame(self, frame: np.ndarray) -> np.ndarray:
        frame = np.asarray(frame)
        if frame.shape != self.frame_shape or frame.dtype != np.uint8:
            raise ValueError(f"a frame is {self.frame_shape} uint8, got {frame.shape} {frame.dtype}")
        if not np.all((frame == 0) | (frame == 255)):
            raise ValueError("frames are stored as bits: every value must be 0 or 255")
        return frame

    def _check_corner(self, corner) -> tuple[float, float] | None:
        if not self.trail_steps:
            return None
        if corner is None:
            raise ValueError("this replay redraws the path trail: every frame's window corner (submap_origin) is "
                             "needed")
        return corner

    def _write_frame(self, frame: np.ndarray, prev: int, last_action: int, collision: bool, allowed: int,
                     zeroed: list[int], corner) -> int:
        """Store a frame whose episode's previous frame is `prev` (-1: it starts an episode); its serial.

        Appends to `zeroed` the slots whose transitions must get priority 0: the new frame's own (its
        transition is not known yet) and those whose stacks held the frame it overwrites."""
        fields = self._fields
        serial = self._written
        slot = serial % self.slots
        if serial >= self.slots:
            zeroed.extend(_later_slots(fields["next"], serial - self.slots, self._history, self.slots))
        self._written += 1
        prev = serial if prev < 0 else prev
        self._packed[slot] = np.packbits(frame[:-1] if self.trail_steps else frame, axis=None)
        if self.trail_steps:
            self._corners[slot] = corner
        fields["prev"][slot] = prev
        fields["next"][slot] = -1
        fields["last_action"][slot] = last_action
        fields["collision"][slot] = collision
        fields["allowed"][slot] = allowed
        fields["demonstration"][slot] = False
        fields["steps"][slot] = 0
        if prev != serial and self._stored(prev):
            fields["next"][prev % self.slots] = serial
        fields["oldest"][slot] = _oldest_needed(fields["prev"], serial, self._history, self.slots,
                                                self._written - self.slots)
        zeroed.append(slot)
        return serial

    def _finalise(self, acted: int, successor: int, ended: bool, terminated: bool) -> list[int]:
        """Finalise the n-step returns that the step from frame `acted` to `successor` completes; their slots.

        Walking back from `acted` through its episode: the transition j steps back spans j + 1 steps to the
        successor. It is complete when that is n steps, or at any length when the episode ended; one that is
        complete already (n steps before an abandoned episode's newest frame) keeps its priority."""
        fields = self._fields
        chain = []
        serial = acted
        while len(chain) < self.n_step and self._stored(serial):
            chain.append(serial)
            earlier = int(fields["prev"][serial % self.slots])
            if earlier == serial:
                break
            serial = earlier
        finalised = []
        n_return = 0.0
        for back, serial in enumerate(chain):
            slot = serial % self.slots
            n_return = float(fields["reward"][slot]) + self.gamma * n_return
            if (ended or back == self.n_step - 1) and fields["steps"][slot] == 0:
                fields["n_return"][slot] = n_return
                fields["successor"][slot] = successor
                fields["steps"][slot] = back + 1
                fields["terminated"][slot] = ended and terminated
                finalised.append(slot)
        return finalised

    def _commit(self, zeroed: list[int], finalised: list[int]) -> None:
        """One tree update for a write: the zeroed slots, then (the last wins) the finalised transitions that
        are sampleable at the new-transition priority."""
        finalised = np.asarray(finalised, dtype=np.int64)
        serials = self._serials(finalised)
        priority = self._max_priority if self.prioritized else 1.0
        self._tree.update(np.concatenate((np.asarray(zeroed, dtype=np.int64), finalised)),
                          np.concatenate((np.zeros(len(zeroed)), np.where(self._sampleable(serials), priority, 0.0))))

    def _check_actor(self, actor: int) -> None:
        if not 0 <= actor < self.actors:
            raise IndexError(f"actor {actor} is not one of 0..{self.actors - 1}")

    def start_episode(self, actor: int, frame: np.ndarray, last_action: int = -1, collision: bool = False,
                      allowed: int = ALL_MOVES, corner: tuple[float, float] | None = None) -> None:
        """The first frame of `actor`'s new episode (with the extras of the reset's observation; `allowed`: the
        moves allowed in it as 4 bits, mav_explore_planning.shield.mask_bits; `corner`: its window's corner,
        needed with a trail).

        An episode of this actor still running is abandoned: it counts as truncated at its newest frame."""
        self._check_actor(actor)
        frame = self._check_frame(frame)
        corner = self._check_corner(corner)
        finalised = []
        current = int(self._current[actor])
        if current >= 0 and self._stored(current):
            acted = int(self._fields["prev"][current % self.slots])
            if acted != current:
                finalised = self._finalise(acted, current, ended=True, terminated=False)
        zeroed = []
        self._current[actor] = self._write_frame(frame, -1, last_action, collision, allowed, zeroed, corner)
        self._commit(zeroed, finalised)

    def add(self, actor: int, action: int, reward: float, next_frame: np.ndarray, terminated: bool,
            truncated: bool, next_last_action: int, next_collision: bool, next_allowed: int = ALL_MOVES,
            demonstration: bool = False, next_corner: tuple[float, float] | None = None) -> None:
        """`actor` took `action` from its newest frame and got `reward` and `next_frame` (with its extras and,
        with a trail, its window's corner); `demonstration`: the action was a teacher's."""
        self._check_actor(actor)
        next_frame = self._check_frame(next_frame)
        next_corner = self._check_corner(next_corner)
        acted = int(self._current[actor])
        if acted < 0:
            raise RuntimeError(f"actor {actor} has no episode running: call start_episode first")
        if self._stored(acted):   # else a long pause of this actor let the others overwrite its frame
            self._fields["action"][acted % self.slots] = action
            self._fields["reward"][acted % self.slots] = reward
            self._fields["demonstration"][acted % self.slots] = demonstration
        zeroed = []
        successor = self._write_frame(next_frame, acted, next_last_action, next_collision, next_allowed, zeroed,
                                      next_corner)
        ended = terminated or truncated
        finalised = self._finalise(acted, successor, ended, terminated)
        self._current[actor] = -1 if ended else successor
        self._commit(zeroed, finalised)

    # ------------------------------------------------------------------------------------------------ reading
    def _serials(self, slots: np.ndarray) -> np.ndarray:
        """The serial of the frame now in each slot (the newest one written there)."""
        newest = self._written - 1
        return newest - (newest - slots) % self.slots

    def _states(self, serials: np.ndarray, pool: int = 1, centre: bool = False) -> tuple[np.ndarray, ...]:
        """The stacked observations (oldest frame first), max-pooled by `pool` (with the full-resolution centre
        view beside them when `centre`: networks.network_input), and extras (last action, collision, allowed
        moves) of the states whose newest frames are `serials`, rebuilt by following the previous-frame links."""
        chain = _chains(self._fields["prev"], np.asarray(serials, dtype=np.int64), self._history + 1, self.slots)
        stack = chain[:, -self.frames:] % self.slots
        packed = self._packed[stack]
        if self.trail_steps:
            trails = np.zeros(packed.shape[:-1] + (self._packed_bytes(self.frame_shape[1:]),), dtype=np.uint8)
            draw_packed_trails(self._corners[chain % self.slots], self.trail_steps, self.resolution,
                               self.frame_shape[-1], trails)
            packed = np.concatenate((packed, trails), axis=-1)
        if pool == 1:
            frames = np.unpackbits(packed, axis=-1, count=self._frame_size)
            np.negative(frames, out=frames)   # 1 -> 255 in uint8: one pass, cheaper than multiplying
            shape = self.frame_shape
        else:
            frames, shape = self._pooled(packed, pool)
        observations = frames.reshape((len(serials), self.frames * shape[0]) + tuple(shape[1:]))
        if centre:
            observations = np.concatenate([observations, self._centre(packed, shape[-1])], axis=1)
        slots = serials % self.slots
        allowed = (self._fields["allowed"][slots, None] >> np.arange(4, dtype=np.uint8)) & 1 == 1
        return (observations, self._fields["last_action"][slots].astype(np.int64),
                self._fields["collision"][slots].copy(), allowed)

    def _centre(self, packed: np.ndarray, cells: int) -> np.ndarray:
        """The `cells` x `cells` centre of every frame at full resolution, unpacking only its bytes."""
        channels, height, width = self.frame_shape
        low = (width - cells) // 2
        if low % 8 or cells % 8:
            raise ValueError(f"a centre view of {cells} cells of a {width}-cell window is not whole bytes")
        rows = packed.reshape(packed.shape[:-1] + (channels, height, width // 8))
        window = rows[..., low:low + cells, low // 8:(low + cells) // 8]
        frames = np.unpackbits(window, axis=-1)
        np.negative(frames, out=frames)
        return frames.reshape((len(packed), -1, cells, cells))

    def _pooled(self, packed: np.ndarray, pool: int) -> tuple[np.ndarray, tuple[int, int, int]]:
        """k x k max-pooling without unpacking first: OR of k packed rows, then one table lookup turns each byte
        (8 cells of a row) into 8 / k pooled cells of 0 or 255. Seven times faster than unpacking and pooling
        the unpacked cells, which made up a third of a training update on the 2-core CPU."""
        channels, height, width = self.frame_shape
        if len(self.frame_shape) != 3 or width % 8 or 8 % pool or height % pool:
            raise ValueError(f"frames of shape {self.frame_shape} cannot be pooled by {pool} in packed form (pool "
                             f"must divide 8 and the height, and rows must be whole bytes)")
        rows = packed.reshape(packed.shape[:-1] + (channels, height // pool, pool, width // 8))
        ored = rows[..., 0, :]
        for i in range(1, pool):
            ored = ored | rows[..., i, :]
        # np.take, not table[ored]: fancy indexing a 2-D table is ten times slower here
        return np.take(_pooling_table(pool), ored, axis=0), (channels, height // pool, width // pool)

    def sample(self, batch_size: int, rng: np.random.Generator, beta: float = 1.0, pool: int = 1,
               centre: bool = False) -> Batch:
        """`batch_size` transitions, drawn with probability proportional to their priorities (uniformly
        without prioritisation), stratified over the total; observations max-pooled by `pool` and with the
        centre view (the network's input, networks.network_input, made here on the packed frames where it is
        cheapest)."""
        sampleable = len(self)
        if sampleable == 0:
            raise ValueError("no transition can be sampled yet")
        slots = self._tree.sample(batch_size, rng)
        fields = self._fields
        serials = self._serials(slots)
        observations, last_actions, collisions, allowed = self._states(serials, pool, centre)
        next_observations, next_last_actions, next_collisions, next_allowed = self._states(
            fields["successor"][slots], pool, centre)
        dones = fields["terminated"][slots].copy()
        discounts = np.where(dones, 0.0, self.gamma ** fields["steps"][slots].astype(np.float64))
        if self.prioritized:
            weights = (sampleable * self._tree.get(slots) / self._tree.total) ** -beta
            weights /= weights.max()
        else:
            weights = np.ones(batch_size)
        return Batch(observations, last_actions, collisions, allowed, fields["action"][slots].astype(np.int64),
                     fields["n_return"][slots].copy(), next_observations, next_last_actions, next_collisions,
                     next_allowed, fields["demonstration"][slots].copy(), dones, discounts.astype(np.float32),
                     weights.astype(np.float32), serials)

    def priorities(self, indices: np.ndarray) -> np.ndarray:
        """The sampling priorities of the transitions `indices` (0: not sampleable)."""
        indices = np.asarray(indices, dtype=np.int64)
        return np.where(self._sampleable(indices), self._tree.get(indices % self.slots), 0.0)

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        """Priorities (|td| + eps) ** alpha for sampled transitions; those overwritten or made unsampleable since
        they were sampled are left alone. Without prioritisation this changes nothing."""
        if not self.prioritized:
            return
        indices = np.asarray(indices, dtype=np.int64)
        td_errors = np.asarray(td_errors, dtype=np.float64)
        if not np.all(np.isfinite(td_errors)):
            raise ValueError("TD errors must be finite (a NaN would poison the sum tree)")
        keep = self._sampleable(indices)
        priorities = (np.abs(td_errors[keep]) + self.eps) ** self.alpha
        if priorities.size:
            self._tree.update(indices[keep] % self.slots, priorities)
            self._max_priority = max(self._max_priority, float(priorities.max()))

    # ------------------------------------------------------------------------------------------- persistence
    def _config(self) -> dict[str, float]:
        return {"capacity": self.capacity, "frames": self.frames, "n_step": self.n_step, "gamma": self.gamma,
                "prioritized": self.prioritized, "alpha": self.alpha, "eps": self.eps, "actors": self.actors,
                "frame_shape": self.frame_shape, "trail_steps": self.trail_steps, "resolution": self.resolution}

    def state_dict(self) -> dict[str, np.ndarray]:
        """Everything needed to restore the buffer, as numpy arrays (for np.savez). The frame and slot arrays are
        the buffer's own, not copies (a full buffer is gigabytes): save them before the buffer changes."""
        state = {f"config_{name}": np.array(value) for name, value in self._config().items()}
        state.update({f"slot_{name}": array for name, array in self._fields.items()})
        state.update(packed_frames=self._packed, corners=self._corners,
                     priorities=self._tree.get(np.arange(self.slots)),
                     written=np.array(self._written), max_priority=np.array(self._max_priority),
                     current=self._current.copy())
        return state

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Restore what `state_dict` gave, into a buffer constructed with the same configuration.

        A replay saved before trails were redrawn (its frames store the trail channel, no corners) is refused, not
        migrated: its frames do not say the window corners the trails would be redrawn from."""
        if "corners" not in state and self.trail_steps:
            raise ValueError("the saved replay memory stores the path trail in its frames (saved before the replay "
                             "redrew trails) and has no window corners to redraw them from: it cannot be loaded "
                             "into this one; resume from a checkpoint without its replay (saved without "
                             "--save-replay), which refills it")
        saved = {name: state.get(f"config_{name}", _BEFORE_TRAILS.get(name)) for name in self._config()}
        mismatched = [f"{name} {np.asarray(saved[name]).tolist()} (this buffer: {value})"
                      for name, value in self._config().items() if not np.array_equal(saved[name], np.array(value))]
        if mismatched:
            raise ValueError("the saved replay memory was made with another configuration: " + ", ".join(mismatched))
        for name, array in self._fields.items():
            array[...] = state[f"slot_{name}"]
        self._packed[...] = state["packed_frames"]
        self._corners[...] = state.get("corners", self._corners)
        self._tree.update(np.arange(self.slots), state["priorities"])
        self._written = int(state["written"])
        self._max_priority = float(state["max_priority"])
        self._current[...] = state["current"]
