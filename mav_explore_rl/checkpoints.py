"""The checkpoint format, in one place: what training writes and what policy servers read.

- A run folder (`mav-explore train`, trainer_node's `output`) holds CHECKPOINT_FILE, the learner and the run, to
  resume (`load_checkpoint` reads it), and MODEL_FILE, the policy; every file is written atomically (`save`).
- A policy (format FORMAT, `policy_checkpoint`): the online network, its config and input shape, and the rules it
  was trained under that a mission applies too.
- Weights travel as bytes (no shared file system between nodes): `weights_bytes` is torch.save of the policy
  into a buffer; `load_policy` reads them back (with torch's weights-only loader, since the bytes come from the
  network) and refuses, naming the cause, bytes that are not such a checkpoint or whose tensors do not fit the
  network their own config describes.

torch is imported where a network is saved or loaded: what only names the format, the shipped model or
PolicyError (an actor that only batches transitions, a mission of the frontier agent) never loads it.
"""
from __future__ import annotations

import codecs
import dataclasses
import io
import os
import pickle
from dataclasses import dataclass
from pathlib import Path

from mav_explore_rl.learner_config import saved_learner_config
from mav_explore_rl.preprocessing import frame_channels

FORMAT = "mav_explore_dqn/1"  # a policy checkpoint's (policy_checkpoint)
TORCH_ARCHIVE = b"PK\x03\x04"  # torch.save writes a zip archive: every model starts so
DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / "dqn.pt"  # the shipped policy (see README)
CHECKPOINT_FILE, MODEL_FILE, BEST_MODEL_FILE = "checkpoint.pt", "model.pt", "best_model.pt"  # of a run folder


class PolicyError(ValueError):
    """Weights or a request that cannot be used; the message says why."""


def write_atomically(path: Path, write) -> None:
    """write(temporary path), then rename over `path`: a reader never sees half a file."""
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    write(temporary)
    os.replace(temporary, path)


def save(path: Path, state) -> None:
    """torch.save of `state` to `path`, atomically."""
    import torch  # why: torch only where a network is saved or loaded (module docstring)
    write_atomically(path, lambda temporary: torch.save(state, temporary))


def load_checkpoint(folder: Path) -> dict:
    """The checkpoint.pt of a run folder; ValueError saying why it cannot be used (missing, not a checkpoint)."""
    path = Path(folder) / CHECKPOINT_FILE
    if not path.is_file():
        raise ValueError(f"'{folder}' holds no {CHECKPOINT_FILE}: it is not a run folder of mav-explore train")
    import torch  # why: torch only where a network is saved or loaded (module docstring)
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch raises many kinds (pickle, zip, EOF) for a file it did not write
        raise ValueError(f"'{path}' is not a checkpoint that mav-explore train wrote ({type(exc).__name__})") from exc
    if not isinstance(state, dict) or not {"learner", "run"} <= set(state):
        raise ValueError(f"'{path}' is not a checkpoint that mav-explore train wrote (no learner and run state)")
    return state


def policy_checkpoint(learner, no_reverse: bool = False, trail_steps: int = 0,
                      no_revisit_steps: int = 0) -> dict:
    """A DQNLearner's policy as a policy server needs it: the online network, its config and input shape (a few
    MB), whether it was trained with the move back masked (EnvConfig.no_reverse) and with the moves back to its
    last poses masked (EnvConfig.no_revisit_steps), so that a mission masks them too, and the poses of its path
    trail (EnvConfig.trail_steps), so that a server draws the same frames."""
    return {"format": FORMAT, "config": dataclasses.asdict(learner.config), "shape": learner.shape,
            "online": learner.online.state_dict(), "steps": learner.steps, "no_reverse": bool(no_reverse),
            "trail_steps": int(trail_steps), "no_revisit_steps": int(no_revisit_steps)}


def weights_bytes(learner, no_reverse: bool = False, trail_steps: int = 0, no_revisit_steps: int = 0) -> bytes:
    """The learner's policy checkpoint (policy_checkpoint) as bytes."""
    import torch  # why: torch only where a network is saved or loaded (module docstring)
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
    import torch  # why: torch only where a network is saved or loaded (module docstring)

    from mav_explore_rl.learner import DQNLearner  # why: the network is torch's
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
        learner = DQNLearner(saved_learner_config(state["config"]), *state["shape"])
        learner.online.load_state_dict(state["online"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise PolicyError(f"policy checkpoint {where} does not fit its own network: {exc}") from exc
    learner.online.eval()
    return LoadedPolicy(learner, int(version), int(state.get("steps", 0)), bool(state.get("no_reverse", False)),
                        int(state.get("trail_steps", 0)), int(state.get("no_revisit_steps", 0)))
