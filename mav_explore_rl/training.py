"""In-process training: N local MavExplore-v0 environments (a Gymnasium vector environment), the packed replay
memory and the learner; periodic greedy evaluation on seeded worlds never trained on; checkpoints written
atomically; TensorBoard logs. `mav-explore train` is a thin command line over `train`.

Training worlds are generated with seeds below 2**31 (the environment draws them); evaluation worlds use seeds
from EVAL_SEED_BASE on, so they are never trained on. Evaluation runs the same episode rules and step budget as
training (the regime the policy is trained for).
"""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import yaml
from tqdm import tqdm

from mav_explore_rl.env import EnvConfig, MavExploreEnv
from mav_explore_rl.learner import DQNLearner, LearnerConfig
from mav_explore_rl.replay import ReplayBuffer

EVAL_SEED_BASE = 2**40
PRESETS = ("default", "thesis")
CONFIG_DIR = Path(__file__).resolve().parents[1] / "config"


def preset_path(name: str) -> Path:
    """config/trainer_<name>.yaml of this checkout, or the installed copy under share/mav_explore/config."""
    local = CONFIG_DIR / f"trainer_{name}.yaml"
    if local.is_file():
        return local
    from ament_index_python.packages import get_package_share_directory
    return Path(get_package_share_directory("mav_explore")) / "config" / f"trainer_{name}.yaml"


def load_learner_config(path: Path, **overrides) -> LearnerConfig:
    """A LearnerConfig from a trainer YAML (node_name: ros__parameters: ...); unknown keys are refused by name."""
    try:
        document = yaml.safe_load(Path(path).read_text())
        (parameters,) = [entry["ros__parameters"] for entry in document.values()]
    except (OSError, yaml.YAMLError, AttributeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"cannot read trainer settings from '{path}': {exc}") from exc
    known = {f.name for f in dataclasses.fields(LearnerConfig)}
    unknown = sorted(set(parameters) - known)
    if unknown:
        raise ValueError(f"'{path}': unknown trainer settings {unknown}")
    return LearnerConfig(**{**parameters, **{k: v for k, v in overrides.items() if v is not None}})


def default_eval_worlds(world: str) -> tuple[str, ...]:
    kinds = ("primitives", "rooms") if world.split(":")[0] == "mixed" else (world.split(":")[0],)
    return tuple(f"{kind}:seed={EVAL_SEED_BASE + k}" for kind in kinds for k in range(3))


@dataclass(frozen=True)
class RunConfig:
    steps: int = 500_000
    envs: int = 2
    world: str = "primitives"
    eval_worlds: tuple[str, ...] = field(default_factory=tuple)  # empty: default_eval_worlds(world)
    eval_every: int = 25_000
    checkpoint_every: int = 25_000
    seed: int = 0
    device: str = "cpu"
    vector: str = "sync"  # environments stepped in this process, or "async": one worker process each
    save_replay: bool = False
    progress: bool = True


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def newest_frames(observations: np.ndarray) -> np.ndarray:
    """(N, 2, H, W): the newest frame of each stacked observation (the last two channels)."""
    return observations[:, -2:]


def _make_env(world: str) -> MavExploreEnv:
    return MavExploreEnv(world=world, denoiser=None)


def write_atomically(path: Path, save) -> None:
    """save(temporary path), then rename over `path`: a reader never sees half a file."""
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    save(temporary)
    os.replace(temporary, path)


def policy_checkpoint(learner: DQNLearner) -> dict:
    """What a policy server needs: the online network, its config and input shape (a few MB)."""
    return {"format": "mav_explore_dqn/1", "config": dataclasses.asdict(learner.config), "shape": learner.shape,
            "online": learner.online.state_dict(), "steps": learner.steps}


def evaluate(act, worlds: tuple[str, ...], env_config: EnvConfig | None = None, seed: int = 0) -> list[dict]:
    """One greedy episode per world with `act(observation, info) -> action`; coverage after every step."""
    results = []
    for k, world in enumerate(worlds):
        env = MavExploreEnv(world=world, config=env_config, denoiser=None)
        observation, info = env.reset(seed=seed + k)
        coverage, done = [info["coverage"]], False
        while not done:
            observation, _, terminated, truncated, info = env.step(act(observation, info))
            coverage.append(info["coverage"])
            done = terminated or truncated
        env.close()
        results.append({"world": world, "coverage": coverage, "final_coverage": coverage[-1]})
    return results


def random_policy(seed: int = 0):
    """Uniformly random moves that never repeat a move the mapper just refused."""
    rng = np.random.default_rng(seed)

    def act(observation, info) -> int:
        refused = info["last_action"] if info["collision"] else -1
        return int(rng.choice([a for a in range(4) if a != refused]))
    return act


def greedy_policy(learner: DQNLearner):
    def act(observation, info) -> int:
        return int(learner.act(observation[None], [info["last_action"]], [info["collision"]], greedy=True)[0])
    return act


class Trainer:
    """The training state: learner, replay, vector environments, counters; `run()` trains until the step
    budget or Ctrl-C, checkpointing on the way."""

    def __init__(self, learner_config: LearnerConfig, run: RunConfig, out: Path, resume: Path | None = None):
        self.out = Path(out)
        state = None
        if resume is not None:
            path = Path(resume) / "checkpoint.pt"
            try:
                state = torch.load(path, map_location="cpu", weights_only=False)
            except (OSError, RuntimeError, EOFError) as exc:
                raise ValueError(f"cannot resume from '{path}': {exc}") from exc
            learner_config = LearnerConfig(**state["learner"]["config"])
            run = dataclasses.replace(RunConfig(**{**state["run"], "eval_worlds": tuple(state["run"]["eval_worlds"])}),
                                      steps=run.steps, progress=run.progress, device=run.device,
                                      vector=run.vector)
        self.run_config = run if run.eval_worlds else dataclasses.replace(run, eval_worlds=default_eval_worlds(run.world))
        self.config = learner_config
        device = "cuda" if run.device == "auto" and torch.cuda.is_available() else \
            ("cpu" if run.device == "auto" else run.device)
        self.learner = DQNLearner(learner_config, device=device, seed=run.seed)
        self.replay = ReplayBuffer(learner_config.buffer_size, frames=4, n_step=learner_config.n_step,
                                   gamma=learner_config.gamma, prioritized=learner_config.prioritized,
                                   alpha=learner_config.alpha, beta0=learner_config.beta0, actors=run.envs)
        self.episodes, self.evaluations = 0, []
        self.episode_returns, self.episode_coverage, self.losses = [], [], []
        if state is not None:
            self.learner.load_state_dict(state["learner"])
            self.episodes, self.evaluations = state["episodes"], state["evaluations"]
            if "replay" in state:
                self.replay.load_state_dict(state["replay"])
        self.out.mkdir(parents=True, exist_ok=True)  # once all is built: a start that fails leaves no folder
        self._writer = None

    # --------------------------------------------------------------------------------------------- outputs
    def writer(self):
        if self._writer is None:
            from torch.utils.tensorboard import SummaryWriter
            self._writer = SummaryWriter(str(self.out / "tensorboard"))
        return self._writer

    def checkpoint(self) -> None:
        state = {"learner": self.learner.state_dict(), "run": dataclasses.asdict(self.run_config),
                 "episodes": self.episodes, "evaluations": self.evaluations}
        if self.run_config.save_replay:
            state["replay"] = self.replay.state_dict()
        write_atomically(self.out / "checkpoint.pt", lambda p: torch.save(state, p))
        write_atomically(self.out / "model.pt", lambda p: torch.save(policy_checkpoint(self.learner), p))
        write_atomically(self.out / "evaluations.json",
                         lambda p: p.write_text(json.dumps(self.evaluations, indent=1)))

    def evaluate(self) -> dict:
        results = evaluate(greedy_policy(self.learner), self.run_config.eval_worlds, seed=EVAL_SEED_BASE)
        entry = {"step": self.learner.steps, "mean_final_coverage": float(np.mean([r["final_coverage"]
                                                                                  for r in results])),
                 "worlds": {r["world"]: r["final_coverage"] for r in results}}
        self.evaluations.append(entry)
        self.writer().add_scalar("eval/mean_final_coverage", entry["mean_final_coverage"], self.learner.steps)
        from mav_explore_cli import plots
        plots.coverage_plot({r["world"]: np.array(r["coverage"]) for r in results}, self.out / "eval_coverage.png",
                            title=f"Greedy evaluation at {self.learner.steps:,} steps")
        return entry

    # ------------------------------------------------------------------------------------------- training
    def run(self) -> dict:
        run, learner = self.run_config, self.learner
        # In-process environments by default: with 2 cores the learner's two torch threads and the workers fight
        # for them (thesis preset, 2 environments: ~290 steps/s async against ~400 in process).
        vector_env = gym.vector.AsyncVectorEnv if run.vector == "async" else gym.vector.SyncVectorEnv
        envs = vector_env([partial(_make_env, run.world) for _ in range(run.envs)],
                          autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        observations, infos = envs.reset(seed=run.seed + learner.steps)
        for i, frame in enumerate(newest_frames(observations)):
            self.replay.start_episode(i, frame)
        returns = np.zeros(run.envs)
        bar = tqdm(total=run.steps, initial=min(learner.steps, run.steps), unit="step", disable=not run.progress,
                   dynamic_ncols=True, desc="training")
        started, start_steps = time.monotonic(), learner.steps
        interrupted = False
        # SIGINT and SIGTERM both end the run with a final checkpoint; a shell starts background jobs with SIGINT
        # ignored, so its handler is set explicitly.
        previous = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            while learner.steps < run.steps:
                actions = learner.act(observations, infos["last_action"], infos["collision"])
                observations, rewards, terminated, truncated, infos = envs.step(actions)
                returns += rewards
                before = learner.steps
                learner.steps += run.envs
                for i in range(run.envs):
                    done = bool(terminated[i] or truncated[i])
                    final = infos["final_obs"][i] if done else observations[i]
                    collided = bool(infos["final_info"]["collision"][i] if done else infos["collision"][i])
                    self.replay.add(i, int(actions[i]), float(rewards[i]), final[-2:], bool(terminated[i]),
                                    bool(truncated[i]), int(actions[i]), collided)
                    if done:
                        self.replay.start_episode(i, observations[i][-2:])
                        self._episode_done(float(returns[i]), float(infos["final_info"]["coverage"][i]))
                        returns[i] = 0.0
                self._learn(before)
                bar.update(min(learner.steps, run.steps) - bar.n)
                if self._crossed(before, run.eval_every):
                    entry = self.evaluate()
                    bar.write(f"step {learner.steps:,}: greedy evaluation coverage "
                              f"{entry['mean_final_coverage']:.3f}")
                if self._crossed(before, run.checkpoint_every):
                    self.checkpoint()
                if self.losses:
                    bar.set_postfix(ret=f"{np.mean(self.episode_returns[-20:] or [0]):.1f}",
                                    cov=f"{np.mean(self.episode_coverage[-20:] or [0]):.3f}",
                                    loss=f"{np.mean(self.losses[-100:]):.3f}", refresh=False)
        except KeyboardInterrupt:
            interrupted = True
            bar.write("interrupted: writing a checkpoint")
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            bar.close()
            envs.close()
        self.checkpoint()
        elapsed = time.monotonic() - started
        summary = {"steps": learner.steps, "updates": learner.updates, "episodes": self.episodes,
                   "wall_s": round(elapsed, 1), "env_steps_per_s": round((learner.steps - start_steps) / elapsed, 1),
                   "interrupted": interrupted, "out": str(self.out)}
        if self._writer is not None:
            self._writer.close()
        return summary

    def _crossed(self, before: int, every: int) -> bool:
        return every > 0 and before // every != self.learner.steps // every

    def _learn(self, before: int) -> None:
        updates_before = self.learner.updates
        for k, loss in enumerate(self.learner.learn(self.replay, before), start=updates_before + 1):
            self.losses.append(loss)
            if k % 100 == 0:
                self.writer().add_scalar("train/loss", loss, self.learner.steps)

    def _episode_done(self, episode_return: float, coverage: float) -> None:
        self.episodes += 1
        self.episode_returns.append(episode_return)
        self.episode_coverage.append(coverage)
        writer = self.writer()
        writer.add_scalar("episode/return", episode_return, self.learner.steps)
        writer.add_scalar("episode/coverage", coverage, self.learner.steps)
        writer.add_scalar("train/epsilon", self.learner.epsilon(), self.learner.steps)
