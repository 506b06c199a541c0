"""The policy server, torch-free until it is given a policy: greedy actions from the newest weights it accepted,
on stacked observations or on raw submaps (preprocessed as the environment does, with a frame stack per actor),
or, for an actor that asks to explore, the action of the noisy layers under that actor's own noise (Ape-X's
per-actor exploration with noisy nets). policy_server_node serves it over ROS; a mission's DQN agent asks it
in-process."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from mav_explore_mapper.cells import FREE, OCCUPIED, UNKNOWN
from mav_explore_planning.shield import without_reverse
from mav_explore_rl.action_masks import ACTIONS, allowed_actions
from mav_explore_rl.checkpoints import LoadedPolicy, PolicyError
from mav_explore_rl.preprocessing import DEFAULT_WALL_THRESHOLD, ObservationStack, frame_channels
from mav_explore_rl.transitions import EPISODE_START


@dataclass(frozen=True)
class Answer:
    action: int = 0
    q_values: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, dtype=np.float32))
    version: int = 0
    error: str = ""


class PolicyServer:
    """Greedy actions from the newest accepted weights, or exploring ones under each actor's own noise stream
    (seeded from `noise_seed` and the actor id, so a run's actors repeat their noise). Inputs are
    (channels * frames, size, size) stacks: given whole, or built here from raw submaps with an observation stack
    per actor (thesis preprocessing, normalised with the submap's own truncation; with `trail_steps`, the actor's
    path drawn from the submaps' origins).
    Every weight swap replaces one reference to a fully built LoadedPolicy."""

    def __init__(self, frames: int = 4, size: int = 128, wall_threshold: float = DEFAULT_WALL_THRESHOLD,
                 trail_steps: int = 0, noise_seed: int = 0):
        self.frames, self.size, self.wall_threshold, self.trail_steps = frames, size, wall_threshold, trail_steps
        self.noise_seed = noise_seed
        self.policy: LoadedPolicy | None = None
        self._stacks: dict[int, ObservationStack] = {}
        self._noise = {}  # actor id -> torch.Generator of its noisy-layer noise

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
                           allowed=None, actor: int = 0, explore: bool = False) -> Answer:
        """`observation`: the flat uint8 values of a stacked observation, C order; `allowed`, `actor`, `explore`:
        see act."""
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
        return self.act(observation.reshape(channels, size, size), last_action, collision, allowed, actor, explore)

    def act_on_submap(self, actor: int, esdf: np.ndarray, occupancy: np.ndarray, width: int, height: int,
                      max_distance: float, last_action: int, collision: bool, allowed=None,
                      origin: tuple[float, float] | None = None, resolution: float = 0.0,
                      explore: bool = False) -> Answer:
        """A raw submap joins `actor`'s frame stack (refilled when last_action is -1: an episode's start);
        `allowed`, `explore`: see act; `origin`, `resolution`: see observe."""
        try:
            observation = self.observe(actor, esdf, occupancy, width, height, max_distance, last_action, collision,
                                       origin, resolution)
        except PolicyError as exc:
            return self.answer_error(exc)
        return self.act(observation, last_action, collision, allowed, actor, explore)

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

    def _noise_of(self, actor: int):
        """`actor`'s noise stream, made at its first exploring request."""
        if actor not in self._noise:
            import torch  # why: torch only once a policy is served (module docstring)
            seed = int(np.random.SeedSequence([self.noise_seed, actor]).generate_state(1)[0])
            self._noise[actor] = torch.Generator().manual_seed(seed)
        return self._noise[actor]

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

    def act(self, observation: np.ndarray, last_action: int, collision: bool, allowed=None, actor: int = 0,
            explore: bool = False) -> Answer:
        """The best action on a checked (channels * frames, size, size) stack among the `allowed` moves ((4,) bool,
        the shield's; all when None); the refused move is never chosen, nor the move back for a policy trained
        without it (unless it is the only one). Greedy (the noisy layers' mean weights) unless `explore`: then
        under `actor`'s next noise sample, as `mav-explore train` acts (the same as greedy without noisy layers)."""
        policy = self.policy  # one model for the whole request, whatever is swapped in meanwhile
        if policy is None:
            return Answer(error="no policy yet: waiting for weights from trainer_node (or give 'checkpoint')")
        learner = policy.learner
        if explore:
            learner.online.reset_noise(self._noise_of(actor))
        q = learner.q_values(observation[None], [last_action], [collision], greedy=not explore)[0]
        mask = allowed_actions([last_action], [collision], None if allowed is None else [allowed],
                               learner.config.mask_refused)[0]
        if policy.no_reverse and last_action >= 0 and not collision:
            mask = without_reverse(mask, last_action)
        return Answer(int(np.where(mask, q, -np.inf).argmax()), q.astype(np.float32), policy.version)
