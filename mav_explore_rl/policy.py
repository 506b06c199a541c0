"""The learner's node graph without ROS: what actors, trainer and policy server exchange, and what each does with it.

- Weights travel as bytes (no shared file system between nodes): `weights_bytes` is torch.save of
  training.policy_checkpoint into a buffer; `load_policy` reads them back (with torch's weights-only loader, since
  the bytes come from the network) and refuses, naming the cause, bytes that are not such a checkpoint or whose
  tensors do not fit the network their own config describes.
- Transitions travel in batches of records (TransitionBatch): `TransitionBatcher` collects an actor's episodes
  with bit-packed frames; `TransitionFeeder` writes received batches into a ReplayBuffer, one replay actor per
  sender, and skips to the sender's next episode when a batch was lost (its chain of frames is broken).
- Actors are paced, not dropped: the trainer says how far it has taken each actor's stream
  (`TransitionFeeder.next_sequences`), and an actor's `SendWindow` makes it wait while it is more than
  `max_ahead` batches ahead of that (a sample-to-insert rate limiter, as Reverb's), so that the graph learns with
  the updates per environment step of `train_freq`, as `mav-explore train` does.
- `StreamTrainer` is training.Trainer's learning step fed by such batches instead of vector environments: the
  same ratio of updates to environment steps (train_freq), target syncs and checkpoint files.
- `PolicyServer` answers greedy actions from the newest weights it accepted, on stacked observations or on raw
  submaps (preprocessed as the environment does, with a frame stack per actor); `Driver` turns a mapper's step
  results into its next commands.

torch is imported where a network is needed: an actor that only batches transitions never loads it.
"""
from __future__ import annotations

import codecs
import dataclasses
import io
import math
import pickle
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mav_explore_mapper.cells import FREE, OCCUPIED, UNKNOWN
from mav_explore_mapper.commands import ACTION_NAMES
from mav_explore_rl.preprocessing import DEFAULT_WALL_THRESHOLD, ObservationStack, frame_channels
from mav_explore_rl.replay import ALL_MOVES, ReplayBuffer
from mav_explore_rl.shield import without_reverse

FORMAT = "mav_explore_dqn/1"  # what training.policy_checkpoint writes
TORCH_ARCHIVE = b"PK\x03\x04"  # torch.save writes a zip archive: every model starts so
DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / "dqn.pt"  # the shipped policy (see README)
RUNNING, TERMINATED, TRUNCATED = 0, 1, 2  # TransitionBatch endings
EPISODE_START = -1  # the action of a record that is an episode's first frame
ACTIONS = len(ACTION_NAMES)


class PolicyError(ValueError):
    """Weights or a request that cannot be used; the message says why."""


# ------------------------------------------------------------------------------------------------------ weights
def weights_bytes(learner, no_reverse: bool = False, trail_steps: int = 0, no_revisit_steps: int = 0) -> bytes:
    """The learner's policy checkpoint (training.policy_checkpoint) as bytes."""
    import torch

    from mav_explore_rl.training import policy_checkpoint
    buffer = io.BytesIO()
    torch.save(policy_checkpoint(learner, no_reverse, trail_steps, no_revisit_steps), buffer)
    return buffer.getvalue()


@dataclass(frozen=True)
class LoadedPolicy:
    """A network ready to answer, and the version it was published under. Never changed once built: a swap
    replaces the whole object, so a request that took one sees one model from start to end."""
    learner: object  # DQNLearner, its online network in evaluation mode
    version: int
    steps: int
    no_reverse: bool = False  # trained with the move back masked (EnvConfig.no_reverse): served so too
    trail_steps: int = 0  # its frames show the robot's path in its last poses (EnvConfig.trail_steps)
    no_revisit_steps: int = 0  # trained with the moves back to its last poses masked: missions mask them too

    @property
    def frames(self) -> int:
        return self.shape[0] // frame_channels(self.trail_steps)

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.learner.shape)

    def tensor_shapes(self) -> dict[str, tuple[int, ...]]:
        return {name: tuple(t.shape) for name, t in self.learner.online.state_dict().items()}


def _unreadable(data: bytes, exc: Exception) -> str:
    """Why bytes torch could not load are not a model, in a user's words (torch's own message is about its zip
    reader, or advises loading without weights_only, which is wrong for a file that is simply not a model)."""
    if not data:
        return "is not a model: it is empty"
    if not data.startswith(TORCH_ARCHIVE):
        try:
            head = codecs.getincrementaldecoder("utf-8")().decode(data[:512])  # a character cut short still counts
        except UnicodeDecodeError:
            head = None
        text = head is not None and all(c.isprintable() or c.isspace() for c in head)
        what = "a text file" if text else f"not a file torch.save wrote (it starts with {data[:8]!r})"
        return f"is not a model: it is {what}, and a model is the zip archive torch.save writes"
    if isinstance(exc, pickle.UnpicklingError):  # weights_only refused what the archive holds
        return "is not a model: it is a torch file holding more than tensors and plain values"
    return f"is damaged (cut short or modified?): {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"


def load_policy(source: bytes | str | Path, version: int = 0) -> LoadedPolicy:
    """A policy from checkpoint bytes or a checkpoint file (its path, str or Path); PolicyError naming the cause
    when it is missing, not a model (text, random bytes, a training checkpoint), damaged, of another format, or
    has tensors that do not fit the network its config describes."""
    import torch

    from mav_explore_rl.learner import DQNLearner, LearnerConfig
    if isinstance(source, str):
        source = Path(source)
    where = f"'{source}'" if isinstance(source, Path) else "the weights"
    try:
        data = source.read_bytes() if isinstance(source, Path) else source  # a model is a few MB
    except FileNotFoundError as exc:
        raise PolicyError(f"policy checkpoint {where} does not exist") from exc
    except OSError as exc:
        raise PolicyError(f"policy checkpoint {where} cannot be read: {exc.strerror}") from exc
    try:
        state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds (pickle, zip, EOF, unsupported types) for bad bytes
        raise PolicyError(f"policy checkpoint {where} {_unreadable(data, exc)}") from exc
    if isinstance(state, dict) and {"learner", "run"} <= set(state):
        raise PolicyError(f"policy checkpoint {where} is a training checkpoint (checkpoint.pt of mav-explore "
                          "train), not a model: give the model.pt beside it")
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise PolicyError(f"policy checkpoint {where} is not of format '{FORMAT}' (found {found!r})")
    try:
        learner = DQNLearner(LearnerConfig(**state["config"]), *state["shape"])
        learner.online.load_state_dict(state["online"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise PolicyError(f"policy checkpoint {where} does not fit its own network: {exc}") from exc
    learner.online.eval()
    return LoadedPolicy(learner, int(version), int(state.get("steps", 0)), bool(state.get("no_reverse", False)),
                        int(state.get("trail_steps", 0)), int(state.get("no_revisit_steps", 0)))


# -------------------------------------------------------------------------------------------------- transitions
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


class StreamTrainer:
    """A DQNLearner and its replay fed by transition batches: updates at the configured ratio (one per
    `train_freq` environment steps after `learning_starts`), target syncs every `target_update` steps, and new
    weights due every `publish_every` updates."""

    def __init__(self, config, frame_shape: tuple[int, int, int] = (2, 128, 128), frames: int = 4, actors: int = 8,
                 publish_every: int = 100, seed: int = 0, no_reverse: bool = False, trail_steps: int = 0,
                 no_revisit_steps: int = 0):
        """`no_reverse`, `trail_steps`, `no_revisit_steps`: the actors' rules (EnvConfig's); the models say so, to
        be served so."""
        from mav_explore_rl.learner import DQNLearner
        self.config, self.publish_every, self.no_reverse = config, publish_every, no_reverse
        self.trail_steps, self.no_revisit_steps = trail_steps, no_revisit_steps
        if frame_shape[0] != frame_channels(trail_steps):
            raise ValueError(f"frames of {frame_shape[0]} channels, but a trail of {trail_steps} poses makes "
                             f"{frame_channels(trail_steps)}")
        self.learner = DQNLearner(config, channels=frames * frame_shape[0], size=frame_shape[1], seed=seed)
        self.replay = ReplayBuffer(config.buffer_size, frame_shape=frame_shape, frames=frames, n_step=config.n_step,
                                   gamma=config.gamma, prioritized=config.prioritized, alpha=config.alpha,
                                   beta0=config.beta0, actors=actors)
        self.feeder = TransitionFeeder(self.replay)
        self.losses: deque[float] = deque(maxlen=100)  # the latest, for progress logs
        self.version = 0  # of the weights last handed out

    def ingest(self, actor_id: int, sequence: int, records: Records) -> bool:
        """Store a batch and learn what it is owed; whether new weights are due."""
        before = self.learner.steps
        self.learner.steps += self.feeder.feed(actor_id, sequence, records)
        updates_before = self.learner.updates
        self.losses.extend(self.learner.learn(self.replay, before))
        return self.learner.updates // self.publish_every != updates_before // self.publish_every

    def weights(self) -> tuple[int, bytes]:
        """(the next version, the policy checkpoint as bytes)."""
        self.version += 1
        return self.version, weights_bytes(self.learner, self.no_reverse, self.trail_steps, self.no_revisit_steps)

    def checkpoint(self, out: Path) -> None:
        """checkpoint.pt (the learner, to resume) and model.pt (the policy), as `mav-explore train` writes them."""
        import torch

        from mav_explore_rl.training import policy_checkpoint, write_atomically
        out.mkdir(parents=True, exist_ok=True)
        state = {"learner": self.learner.state_dict(), "version": self.version}
        write_atomically(out / "checkpoint.pt", lambda p: torch.save(state, p))
        policy = policy_checkpoint(self.learner, self.no_reverse, self.trail_steps, self.no_revisit_steps)
        write_atomically(out / "model.pt", lambda p: torch.save(policy, p))


# ------------------------------------------------------------------------------------------------------ serving
@dataclass(frozen=True)
class Answer:
    action: int = 0
    q_values: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, dtype=np.float32))
    version: int = 0
    error: str = ""


class PolicyServer:
    """Greedy actions from the newest accepted weights. Inputs are (channels * frames, size, size) stacks: given
    whole, or built here from raw submaps with an observation stack per actor (thesis preprocessing, normalised
    with the submap's own truncation; with `trail_steps`, the actor's path drawn from the submaps' origins).
    Every weight swap replaces one reference to a fully built LoadedPolicy."""

    def __init__(self, frames: int = 4, size: int = 128, wall_threshold: float = DEFAULT_WALL_THRESHOLD,
                 trail_steps: int = 0):
        self.frames, self.size, self.wall_threshold, self.trail_steps = frames, size, wall_threshold, trail_steps
        self.policy: LoadedPolicy | None = None
        self._stacks: dict[int, ObservationStack] = {}

    @classmethod
    def serving(cls, policy: LoadedPolicy) -> "PolicyServer":
        """A server made for `policy`'s input, serving it."""
        server = cls(policy.frames, policy.shape[1], trail_steps=policy.trail_steps)
        server.accept(policy)
        return server

    @property
    def shape(self) -> tuple[int, int]:
        return (frame_channels(self.trail_steps) * self.frames, self.size)

    def accept(self, policy: LoadedPolicy) -> None:
        """Serve `policy` from now on; PolicyError (the old one stays) when its input or its tensors differ from
        what this server serves."""
        if policy.trail_steps != self.trail_steps:
            raise PolicyError(f"weights that see a path trail of {policy.trail_steps} poses refused: this server "
                              f"draws {self.trail_steps} (its trail_steps)")
        if policy.shape != self.shape:
            raise PolicyError(f"weights for inputs of {policy.shape[0]} x {policy.shape[1]}^2 refused: this server "
                              f"takes {self.shape[0]} x {self.shape[1]}^2 (frames {self.frames}, size {self.size})")
        if self.policy is not None:
            old, new = self.policy.tensor_shapes(), policy.tensor_shapes()
            if old != new:
                differing = sorted(name for name in old.keys() | new.keys() if old.get(name) != new.get(name))
                raise PolicyError(f"weights version {policy.version} refused: tensors of another network "
                                  f"({', '.join(differing[:4])}{' ...' if len(differing) > 4 else ''}); still "
                                  f"serving version {self.policy.version}")
        self.policy = policy

    # ---------------------------------------------------------------------------------------------- requests
    def act_on_observation(self, observation: np.ndarray, last_action: int, collision: bool,
                           allowed=None) -> Answer:
        """`observation`: the flat uint8 values of a stacked observation, C order; `allowed`: see act."""
        try:
            self._check_extras(last_action, collision)
            observation = np.asarray(observation, dtype=np.uint8)
            channels, size = self.shape
            if observation.size != channels * size * size:
                raise PolicyError(f"observation has {observation.size} values, this server takes "
                                  f"{channels} x {size} x {size} = {channels * size * size}")
            if not np.all((observation == 0) | (observation == 255)):
                raise PolicyError("observation values must be 0 or 255")
        except PolicyError as exc:
            return self.answer_error(exc)
        return self.act(observation.reshape(channels, size, size), last_action, collision, allowed)

    def act_on_submap(self, actor: int, esdf: np.ndarray, occupancy: np.ndarray, width: int, height: int,
                      max_distance: float, last_action: int, collision: bool, allowed=None,
                      origin: tuple[float, float] | None = None, resolution: float = 0.0) -> Answer:
        """A raw submap joins `actor`'s frame stack (refilled when last_action is -1: an episode's start);
        `allowed`: see act; `origin`, `resolution`: see observe."""
        try:
            observation = self.observe(actor, esdf, occupancy, width, height, max_distance, last_action, collision,
                                       origin, resolution)
        except PolicyError as exc:
            return self.answer_error(exc)
        return self.act(observation, last_action, collision, allowed)

    def observe(self, actor: int, esdf: np.ndarray, occupancy: np.ndarray, width: int, height: int,
                max_distance: float, last_action: int, collision: bool, origin: tuple[float, float] | None = None,
                resolution: float = 0.0) -> np.ndarray:
        """`actor`'s stacked observation with this submap as its newest frame; PolicyError when malformed.
        `origin` (the corner of the submap's cell (0, 0), x and y) and `resolution`: needed with a path trail."""
        self._check_extras(last_action, collision)
        submap = self._submap(esdf, occupancy, width, height, max_distance, origin, resolution)
        if last_action == EPISODE_START:
            self._stacks[actor] = ObservationStack(self.frames, self.size, self.trail_steps, self.wall_threshold)
            return self._stacks[actor].reset(*submap)
        if actor not in self._stacks:
            raise PolicyError(f"unknown actor {actor}: send its episode's first submap (last_action -1) first")
        return self._stacks[actor].push(*submap)

    def forget(self, actor: int) -> None:
        self._stacks.pop(actor, None)

    def _check_extras(self, last_action: int, collision: bool) -> None:
        if not EPISODE_START <= last_action < ACTIONS:
            raise PolicyError(f"last_action {last_action} is not -1 (none) or a move 0..{ACTIONS - 1}")
        if collision and last_action == EPISODE_START:
            raise PolicyError("collision is set but last_action is -1: a refused move must be named")

    def _submap(self, esdf, occupancy, width: int, height: int, max_distance: float, origin, resolution) -> tuple:
        """ObservationStack.push's arguments, checked."""
        if (width, height) != (self.size, self.size):
            raise PolicyError(f"submap is {width} x {height} cells, this server takes {self.size} x {self.size}")
        esdf, occupancy = np.asarray(esdf, dtype=np.float32), np.asarray(occupancy, dtype=np.uint8)
        if esdf.size != width * height or occupancy.size != width * height:
            raise PolicyError(f"submap of {width} x {height} cells carries {esdf.size} ESDF and {occupancy.size} "
                              "occupancy values")
        if not (math.isfinite(max_distance) and max_distance > 0.0):
            raise PolicyError(f"submap max_distance is {max_distance}, not a positive number")
        if not np.all(np.isfinite(esdf)):
            raise PolicyError("submap ESDF holds NaN or infinite values")
        if not np.all((occupancy == UNKNOWN) | (occupancy == FREE) | (occupancy == OCCUPIED)):
            raise PolicyError("submap occupancy values must be UNKNOWN (0), FREE (1) or OCCUPIED (2)")
        if self.trail_steps:
            if origin is None or len(origin) != 2 or not all(math.isfinite(v) for v in origin):
                raise PolicyError(f"submap origin is {origin}: this policy sees its path, drawn from the submaps' "
                                  "origins (x and y of the corner of cell (0, 0)), which must be finite")
            if not (math.isfinite(resolution) and resolution > 0.0):
                raise PolicyError(f"submap resolution is {resolution}, not a positive number")
        return (esdf.reshape(height, width), occupancy.reshape(height, width), max_distance, origin, resolution)

    def answer_error(self, exc: PolicyError) -> Answer:
        return Answer(version=self.policy.version if self.policy else 0, error=str(exc))

    def act(self, observation: np.ndarray, last_action: int, collision: bool, allowed=None) -> Answer:
        """The greedy action on a checked (channels * frames, size, size) stack among the `allowed` moves ((4,) bool,
        the shield's; all when None); the refused move is never chosen, nor the move back for a policy trained
        without it (unless it is the only one)."""
        from mav_explore_rl.learner import allowed_actions
        policy = self.policy  # one model for the whole request, whatever is swapped in meanwhile
        if policy is None:
            return Answer(error="no policy yet: waiting for weights from trainer_node (or give 'checkpoint')")
        learner = policy.learner
        q = learner.q_values(observation[None], [last_action], [collision], greedy=True)[0]
        mask = allowed_actions([last_action], [collision], None if allowed is None else [allowed],
                               learner.config.mask_refused)[0]
        if policy.no_reverse and last_action >= 0 and not collision:
            mask = without_reverse(mask, last_action)
        return Answer(int(np.where(mask, q, -np.inf).argmax()), q.astype(np.float32), policy.version)


class Driver:
    """Drives a mapper from its step results: each result answers the command before it (or starts an episode:
    step id 0 or a new episode id) and yields the next command. A result that comes before any weights is kept
    and answered by `retry` once weights arrive."""

    ACTOR = -1  # the driver's frame stack, apart from any requesting actor's

    def __init__(self, server: PolicyServer):
        self.server = server
        self._episode: int | None = None
        self._last_action = EPISODE_START
        self._awaited: int | None = None  # step id of the command sent last
        self._unanswered: tuple | None = None  # (observation, last action, collision, step id) without weights

    def on_result(self, episode_id: int, step_id: int, esdf, occupancy, width: int, height: int,
                  max_distance: float, collision: bool, error: str, origin: tuple[float, float] | None = None,
                  resolution: float = 0.0) -> tuple[tuple[int, int] | None, Answer | None]:
        """((step id, action) of the next command, or None; the answer, or None for a result not meant for this
        driver: one that answers somebody else's command). `origin`, `resolution`: the submap's (observe)."""
        new_episode = episode_id != self._episode or step_id == 0
        if not new_episode and step_id != self._awaited:
            return None, None
        if error:
            return None, self.server.answer_error(PolicyError(f"the mapper refused command {step_id}: {error}"))
        if new_episode:
            self._episode, self._last_action = episode_id, EPISODE_START
        try:
            observation = self.server.observe(self.ACTOR, esdf, occupancy, width, height, max_distance,
                                              self._last_action, collision and not new_episode, origin, resolution)
        except PolicyError as exc:
            return None, self.server.answer_error(exc)
        self._unanswered = (observation, self._last_action, collision and not new_episode, step_id)
        return self.retry()

    def retry(self) -> tuple[tuple[int, int] | None, Answer | None]:
        """Answer the result kept for lack of weights, if any (see on_result)."""
        if self._unanswered is None:
            return None, None
        observation, last_action, collision, step_id = self._unanswered
        answer = self.server.act(observation, last_action, collision)
        if answer.error:
            return None, answer
        self._unanswered = None
        self._last_action, self._awaited = answer.action, step_id + 1
        return (step_id + 1, answer.action), answer
