"""In-process training: N local MavExplore-v0 environments (a Gymnasium vector environment), the packed replay
memory and the learner; periodic greedy evaluation on many seeded worlds never trained on (mav_explore_rl.
evaluation: per world kind, with 95 % intervals), and a final one at the end of every run; checkpoints written
atomically; TensorBoard logs. `mav-explore train` is a thin command line over `Trainer`.

Training worlds are generated with seeds below 2**31 (the environment draws them); evaluation worlds use seeds
from EVAL_SEED_BASE on, so they are never trained on. Evaluation runs the same episode rules and step budget as
training (the regime the policy is trained for).

Choosing the best policy of a run (`validation_worlds`): a run's greedy coverage can fall late in training (rooms
worlds fell between 50 k and 75 k steps in several runs), but picking the best evaluation on the test episodes
would overstate it. So every evaluation also flies validation worlds of their own (seeds from
evaluation.VALIDATION_SEED_BASE on), and the policy with the best validation mean so far is kept as
best_model.pt; the test episodes only report what that choice is worth.

Demonstrations (`demo_steps`, DQfD): before its own first step the learner watches the frontier teacher
(mav_explore_rl.teacher) fly `demo_steps` steps in environments of the training kinds; those transitions enter
the prioritized replay flagged as demonstrations (their large-margin loss, learner.py), the learner pre-trains
on them for `demo_pretrain_updates` updates, and then trains on its own experience and the demonstrations
together. The teacher's steps are environment steps: they count toward the run's step budget, so a run with
demonstrations is compared with one without at equal environment steps.
"""
from __future__ import annotations

import copy
import dataclasses
import json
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

from mav_explore_mapper.config import MapperConfig
from mav_explore_planning.shield import mask_bits
from mav_explore_rl import evaluation, reports
from mav_explore_rl.checkpoints import BEST_MODEL_FILE, CHECKPOINT_FILE, MODEL_FILE, load_checkpoint, \
    policy_checkpoint, save, write_atomically
from mav_explore_rl.env import MavExploreEnv
from mav_explore_rl.env_config import ENV_PRESETS, EnvConfig, env_rules, saved_env_changes
from mav_explore_rl.learner import DQNLearner
from mav_explore_rl.learner_config import LearnerConfig, saved_learner_config
from mav_explore_rl.replay import ReplayBuffer
from mav_explore_rl.teacher import FrontierTeacher
from mav_explore_ros.settings import check_settings, setting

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


@dataclass(frozen=True)
class RunConfig:
    """How a run trains: each setting is declared here once; `mav-explore train` makes its options from these."""
    steps: int = setting(500_000, "environment steps in all (over every env)", low=1)
    envs: int = setting(2, "environments stepped together (one batched decision)", low=1)
    world: str = setting("primitives", "training worlds: a kind (primitives, rooms, maze, forest, office, flat, "
                         "warehouse, mine, cave) or a mixture (mixed: primitives or rooms; any: the first four; all: "
                         "every kind) draws a new one every episode (every 10,000 steps under --rules thesis); or "
                         "one world spec (rooms:seed=3, map:PATH.yaml)")
    rules: str = setting("default", "the environment's reward and endings (env_config.ENV_PRESETS)",
                         choices=tuple(ENV_PRESETS))
    eval_every: int = setting(25_000, "environment steps between greedy evaluations (0: none)", low=0)
    eval_worlds: int = setting(20, "unseen worlds per world kind in each evaluation (0: no evaluation at all)", low=0)
    eval_spawns: int = setting(2, "spawns per evaluation world", low=1)
    validation_worlds: int = setting(0, "validation worlds per kind, flown at every evaluation beside the test's: "
                                        "the policy best on them is kept as <out>/best_model.pt (0: none)", low=0)
    checkpoint_every: int = setting(25_000, "environment steps between checkpoints (0: at the end only)", low=0)
    seed: int = setting(0, "seed of the networks, the replay and the worlds")
    device: str = setting("cpu", "where the networks learn (auto: a GPU when there is one)",
                          choices=("cpu", "cuda", "auto"))
    # In-process environments by default: with 2 cores the learner's torch threads and the workers fight for them
    # (thesis preset, 2 environments: ~290 steps/s async against ~400 in process; on a loaded machine neither wins
    # every run: docs/experiments/learner-throughput.md; bench `train_env_steps_per_s_async`).
    vector: str = setting("sync", "step the environments in this process (fastest on 2 cores) or one process each",
                          choices=("sync", "async"))
    save_replay: bool = setting(False, "also checkpoint the replay buffer (large)")
    progress: bool = setting(True, "progress bars on the terminal")
    demo_steps: int = setting(0, "steps of the frontier teacher in the replay before the learner's own (DQfD; they "
                                 "count toward --steps)", low=0)
    demo_pretrain_updates: int = setting(2_000, "updates on the demonstrations alone before the learner acts", low=0)
    env_changes: dict = field(default_factory=dict)  # EnvConfig fields changed from the rules' preset (ablations)

    def __post_init__(self) -> None:
        check_settings(self, "run setting")
        if self.validation_worlds and not self.eval_worlds:
            raise ValueError("--validation-worlds chooses among evaluations: it needs --eval-worlds above 0")
        env_rules(self.rules, self.env_changes)  # refuses an unknown preset, field or value before anything runs

    @property
    def env_config(self) -> EnvConfig:
        return env_rules(self.rules, self.env_changes)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def _progress(*args, **options) -> tqdm:
    """A tqdm bar built with Ctrl-C and SIGTERM held back until it is whole: _interrupt raising inside tqdm's
    constructor left a half-built bar whose __del__ printed a traceback (a Ctrl-C at the final evaluation's start)."""
    held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        return tqdm(*args, **options)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, held)  # a signal that came meanwhile is handled here


def newest_frames(observations: np.ndarray, channels: int) -> np.ndarray:
    """(N, channels, H, W): the newest frame of each stacked observation (its last `channels` channels)."""
    return observations[:, -channels:]


def replay_trail(rules: EnvConfig) -> dict:
    """The replay's trail settings for frames of `rules`: it redraws their path trail from the window corners,
    but for a hand-over, whose planner's poses are in the trail and not in the replay: it stores the trail then."""
    if not rules.trail_steps or rules.handover_steps:
        return {}
    return {"trail_steps": rules.trail_steps, "resolution": MapperConfig().resolution}


def _make_env(world: str, config: EnvConfig) -> MavExploreEnv:
    return MavExploreEnv(world=world, config=config, denoiser=None)


def _make_worker_env(world: str, config: EnvConfig) -> MavExploreEnv:
    """_make_env in a `--vector async` worker, which ignores Ctrl-C: a terminal sends SIGINT to the whole group, and
    a worker that raised on it would hand its KeyboardInterrupt back to the run as a step's error. The run alone
    handles the signal and closes its workers. SIGTERM keeps its default: gymnasium ends stuck workers with it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    return _make_env(world, config)


def saved_run_config(saved: dict) -> RunConfig:
    """The RunConfig a checkpoint holds, with the environment rules it trained under (env_config.saved_env_changes);
    runs from before the rules were a setting trained under the thesis' rules, and their evaluation worlds (a
    list) are replaced by the current evaluation."""
    known = {f.name for f in dataclasses.fields(RunConfig)}
    kept = {k: v for k, v in saved.items() if k in known and not (k == "eval_worlds" and not isinstance(v, int))}
    kept = {"rules": "thesis", **kept}
    return RunConfig(**{**kept, "env_changes": saved_env_changes(kept["rules"], saved)})


class Trainer:
    """The training state: learner, replay, vector environments, counters; `run()` trains until the step
    budget or Ctrl-C, checkpointing on the way."""

    def __init__(self, learner_config: LearnerConfig, run: RunConfig, out: Path, resume: Path | None = None):
        self.out = Path(out)
        state = None
        if resume is not None:
            state = load_checkpoint(Path(resume))
            learner_config = saved_learner_config(state["learner"]["config"])
            run = dataclasses.replace(saved_run_config(state["run"]), steps=run.steps, progress=run.progress,
                                      device=run.device, vector=run.vector)
        self.run_config = run
        self.config = learner_config
        device = "cuda" if run.device == "auto" and torch.cuda.is_available() else \
            ("cpu" if run.device == "auto" else run.device)
        channels = run.env_config.frame_channels
        self.learner = DQNLearner(learner_config, channels=run.env_config.frames * channels, device=device,
                                  seed=run.seed)
        self.replay = ReplayBuffer(learner_config.buffer_size, frame_shape=(channels, 128, 128),
                                   frames=run.env_config.frames, n_step=learner_config.n_step,
                                   gamma=learner_config.gamma, prioritized=learner_config.prioritized,
                                   alpha=learner_config.alpha, beta0=learner_config.beta0,
                                   actors=run.envs + 1,  # the last actor stream: the teacher's demonstrations
                                   **replay_trail(run.env_config))
        self.episodes, self.evaluations = 0, []
        self.best_policy = None  # the policy of best() (validation worlds), written as best_model.pt at checkpoints
        self.episode_returns, self.episode_coverage, self.losses = [], [], []
        if state is not None:
            self.learner.load_state_dict(state["learner"])
            self.episodes, self.evaluations = state["episodes"], state["evaluations"]
            self.best_policy = state.get("best_policy")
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
        rules = self.run_config.env_config
        run = {**dataclasses.asdict(self.run_config), "env_config": dataclasses.asdict(rules)}
        state = {"learner": self.learner.state_dict(), "run": run,
                 "episodes": self.episodes, "evaluations": self.evaluations, "best_policy": self.best_policy}
        if self.run_config.save_replay:
            state["replay"] = self.replay.state_dict()
        save(self.out / CHECKPOINT_FILE, state)
        save(self.out / MODEL_FILE, self.policy())
        if self.best_policy is not None:  # written with the evaluations that chose it, so a resume agrees with it
            save(self.out / BEST_MODEL_FILE, self.best_policy)
        write_atomically(self.out / "evaluations.json",
                         lambda p: p.write_text(json.dumps(self.evaluations, indent=1)))

    def policy(self) -> dict:
        rules = self.run_config.env_config
        return policy_checkpoint(self.learner, rules.no_reverse, rules.trail_steps, rules.no_revisit_steps)

    def best(self) -> dict | None:
        """The evaluation with the best validation mean (the first of equals), or None without validation."""
        scored = [e for e in self.evaluations if "validation" in e]
        return max(scored, key=lambda e: e["validation"]["mean"]) if scored else None

    def learning_note(self) -> str | None:
        """What a user must know before a run that will not learn yet: a run that ends before learning starts, or
        a resume whose replay refills first (without --save-replay); None when learning goes on as planned."""
        run, c, learner = self.run_config, self.config, self.learner
        if run.demo_steps and learner.steps == 0 and run.demo_pretrain_updates:
            return None  # the demonstrations are learned from before the learner's first step
        starts = max(c.learning_starts, learner.steps + min(c.learning_starts, c.buffer_size) - len(self.replay))
        if starts >= run.steps:
            return (f"warning: learning starts at step {starts:,} (learning_starts {c.learning_starts:,}"
                    f"{', after the replay refills' if learner.steps else ''}) but --steps ends the run at "
                    f"{run.steps:,}: it will make no update, and its model, evaluation and plots are of the "
                    f"untrained network; give --steps above {starts:,}")
        if learner.steps and starts > learner.steps:
            return (f"the replay was not checkpointed (--save-replay): it refills first, and learning resumes at "
                    f"step {starts:,}")
        return None

    def evaluate(self, what: str = "evaluation") -> dict:
        """The greedy policy on the run's evaluation episodes (evaluation.eval_episodes), into evaluations.json
        and eval_coverage.png; with validation worlds, their score too, and the policy kept when it is the best.
        A progress bar counts the episodes (an evaluation can take minutes)."""
        run = self.run_config
        kinds = evaluation.kinds_of(run.world)
        episodes = evaluation.eval_episodes(kinds, run.eval_worlds, run.eval_spawns)
        validation = evaluation.eval_episodes(kinds, run.validation_worlds, run.eval_spawns,
                                              base=evaluation.VALIDATION_SEED_BASE)
        bar = _progress(total=len(episodes) + len(validation), unit="episode", disable=not run.progress,
                   dynamic_ncols=True, desc=f"{what} at step {self.learner.steps:,}")
        try:
            results = evaluation.run_episodes(evaluation.greedy_factory(self.learner), episodes, run.env_config,
                                              progress=bar.update)
            validated = evaluation.run_episodes(evaluation.greedy_factory(self.learner), validation,
                                                run.env_config, progress=bar.update) if validation else None
        finally:
            bar.close()
        summary = reports.summarise(results)
        entry = {"step": self.learner.steps, "mean_final_coverage": summary["all"]["mean"], "summary": summary,
                 "final_coverage": [round(r["final_coverage"], 4) for r in results]}
        if validated is not None:
            entry["validation"] = reports.summarise(validated)["all"]
            best = self.best()
            if best is None or entry["validation"]["mean"] > best["validation"]["mean"]:
                self.best_policy = copy.deepcopy(self.policy())
        self.evaluations.append(entry)
        for kind, block in summary.items():
            self.writer().add_scalar(f"eval/final_coverage_{kind}", block["mean"], self.learner.steps)
        shown = evaluation.every_kind(results, 8)
        reports.coverage_plot({f"{r['world']} spawn {r['spawn'] - evaluation.EVAL_SEED_BASE}": np.array(r["coverage"])
                               for r in shown}, self.out / "eval_coverage.png",
                              title=f"Greedy evaluation at {self.learner.steps:,} steps ({len(shown)} of "
                                    f"{len(results)}, every kind)")
        return entry

    def demonstrate(self) -> None:
        """The teacher's `demo_steps` steps into the replay (flagged), then `demo_pretrain_updates` updates on
        them alone (see the module docstring)."""
        run, actor = self.run_config, self.run_config.envs
        channels = run.env_config.frame_channels
        env = _make_env(run.world, run.env_config)
        rng = np.random.default_rng(run.seed + 7_919)
        bar = _progress(total=run.demo_steps, unit="step", disable=not run.progress, dynamic_ncols=True,
                   desc="demonstrations")
        steps, done = 0, True
        while steps < run.demo_steps:
            if done:
                observation, info = env.reset(seed=int(rng.integers(2**31 - 1)))
                teacher = FrontierTeacher()
                self.replay.start_episode(actor, observation[-channels:], allowed=mask_bits(info["allowed"]),
                                          corner=info["submap_origin"])
            action = teacher.act(env, info)
            observation, reward, terminated, truncated, info = env.step(action)
            done = terminated or truncated or steps + 1 == run.demo_steps
            self.replay.add(actor, action, float(reward), observation[-channels:], bool(terminated), done and not terminated,
                            int(info["last_action"]), bool(info["collision"]), mask_bits(info["allowed"]),
                            demonstration=True, next_corner=info["submap_origin"])
            steps += 1
            bar.update()
        env.close()
        bar.close()
        self.learner.steps += steps
        c = self.config
        sync_every = max(1, c.target_update // c.train_freq)  # updates between syncs, as in training
        for k in _progress(range(run.demo_pretrain_updates), disable=not run.progress, dynamic_ncols=True,
                      desc="pre-training on demonstrations"):
            batch = self.replay.sample(c.batch_size, self.learner.rng, beta=self.learner.beta(), pool=c.pool,
                                       centre=c.centre)
            result = self.learner.update(batch)
            self.replay.update_priorities(batch.indices, result["td_errors"])
            if k % sync_every == 0:
                self.learner.sync_target()
        self.learner.sync_target()

    # ------------------------------------------------------------------------------------------- training
    def run(self) -> dict:
        """Train to --steps, then write the checkpoint and model and evaluate the final policy. SIGINT or SIGTERM
        at any point (the demonstrations and the final evaluation included) ends the run with the checkpoint of its
        last step and `interrupted` in the summary, and never a traceback."""
        run, learner = self.run_config, self.learner
        started, start_steps = time.monotonic(), learner.steps
        interrupted, trained_at = False, None
        # Built before the handlers are set: `--vector async` workers are forked and must not inherit them (see
        # _make_worker_env).
        vector_env, make_env = ((gym.vector.AsyncVectorEnv, _make_worker_env) if run.vector == "async"
                                else (gym.vector.SyncVectorEnv, _make_env))
        envs = vector_env([partial(make_env, run.world, run.env_config) for _ in range(run.envs)],
                          autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        # A shell starts background jobs with SIGINT ignored, so its handler is set explicitly.
        previous = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            try:
                if run.demo_steps and learner.steps == 0:
                    self.demonstrate()
                self._train(envs)
            finally:
                envs.close()
            trained_at = time.monotonic()
            if run.eval_worlds and (not self.evaluations or self.evaluations[-1]["step"] != learner.steps):
                self.checkpoint()  # before the final evaluation, which can take minutes: Ctrl-C there loses nothing
                print(f"step {learner.steps:,}: checkpoint and model written to {self.out}; the final evaluation "
                      "follows (Ctrl-C keeps the run as it is)", flush=True)
                entry = self.evaluate("final evaluation")  # every finished run ends with one of its final policy
                print(f"step {learner.steps:,}: final greedy evaluation coverage {entry['mean_final_coverage']:.3f}",
                      flush=True)
            self.checkpoint()
        except KeyboardInterrupt:
            interrupted = True
            for sig in previous:  # a second Ctrl-C must not cut the checkpoint short
                signal.signal(sig, signal.SIG_IGN)
            print(f"interrupted: writing a checkpoint at step {learner.steps:,}", flush=True)
            self.checkpoint()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        elapsed = (trained_at or time.monotonic()) - started  # steps/s of training, not of the final evaluation
        summary = {"steps": learner.steps, "updates": learner.updates, "episodes": self.episodes,
                   "wall_s": round(elapsed, 1), "env_steps_per_s": round((learner.steps - start_steps) / elapsed, 1),
                   "interrupted": interrupted, "out": str(self.out)}
        best = self.best()
        if best is not None:
            summary["best"] = {"step": best["step"], "validation_mean": best["validation"]["mean"],
                               "test_mean": best["mean_final_coverage"], "model": str(self.out / "best_model.pt")}
        if self._writer is not None:
            self._writer.close()
        return summary

    def _train(self, envs) -> None:
        """The vector environments and the learner until --steps (a periodic evaluation and checkpoint on the
        way); a KeyboardInterrupt passes through, with the bar closed."""
        run, learner = self.run_config, self.learner
        bar = _progress(total=run.steps, initial=min(learner.steps, run.steps), unit="step", disable=not run.progress,
                   dynamic_ncols=True, desc="training")
        try:
            observations, infos = envs.reset(seed=run.seed + learner.steps)
            channels = run.env_config.frame_channels
            for i, frame in enumerate(newest_frames(observations, channels)):
                self.replay.start_episode(i, frame, allowed=mask_bits(infos["allowed"][i]),
                                          corner=infos["submap_origin"][i])
            returns = np.zeros(run.envs)
            while learner.steps < run.steps:
                actions = learner.act(observations, infos["last_action"], infos["collision"],
                                      allowed=infos["allowed"])
                observations, rewards, terminated, truncated, infos = envs.step(actions)
                returns += rewards
                before = learner.steps
                learner.steps += run.envs
                for i in range(run.envs):
                    done = bool(terminated[i] or truncated[i])
                    final = infos["final_obs"][i] if done else observations[i]
                    step_info = infos["final_info"] if done else infos
                    # The next state's last move: the policy's, or the global planner's after a hand-over.
                    self.replay.add(i, int(actions[i]), float(rewards[i]), final[-channels:], bool(terminated[i]),
                                    bool(truncated[i]), int(step_info["last_action"][i]),
                                    bool(step_info["collision"][i]), mask_bits(step_info["allowed"][i]),
                                    next_corner=step_info["submap_origin"][i])
                    if done:
                        self.replay.start_episode(i, observations[i][-channels:],
                                                  allowed=mask_bits(infos["allowed"][i]),
                                                  corner=infos["submap_origin"][i])
                        self._episode_done(float(returns[i]), float(infos["final_info"]["coverage"][i]))
                        returns[i] = 0.0
                self._learn(before)
                bar.update(min(learner.steps, run.steps) - bar.n)
                if run.eval_worlds and self._crossed(before, run.eval_every):
                    entry = self.evaluate()
                    bar.write(f"step {learner.steps:,}: greedy evaluation coverage "
                              f"{entry['mean_final_coverage']:.3f}")
                if self._crossed(before, run.checkpoint_every):
                    self.checkpoint()
                if self.losses:
                    bar.set_postfix(ret=f"{np.mean(self.episode_returns[-20:] or [0]):.1f}",
                                    cov=f"{np.mean(self.episode_coverage[-20:] or [0]):.3f}",
                                    loss=f"{np.mean(self.losses[-100:]):.3f}", refresh=False)
        finally:
            bar.close()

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
