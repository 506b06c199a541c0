"""The peers' learners on the same task: Stable-Baselines3's DQN, PPO and A2C (`mav-explore train --algo ...`).

Same environment, same rules, same input and torso, same evaluation: the SB3 policies see what our network sees
(the window max-pooled by 4 with its full-resolution centre beside it, networks.network_input, as a wrapper of
the observation), through our lean torso as their features extractor, so the comparison is between learning
algorithms. SB3's learners cannot take an action mask (the shield's, or no_reverse's move back): their blocked
moves reach the mapper and cost the collision reward, which our learner never pays for a move the known map
shows blocked, and they may always fly back. They are evaluated
by `evaluation.run_episodes` on the same unseen episodes and write evaluations.json in the same schema as
`mav-explore train`. SB3 is an optional dependency (requirements/python.txt installs it with `make setup`).
"""
from __future__ import annotations

import dataclasses
import json
import time
from functools import partial
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tqdm import tqdm

from mav_explore_rl import evaluation, reports
from mav_explore_rl.env import MavExploreEnv
from mav_explore_rl.env_config import env_rules, saved_env_changes
from mav_explore_rl.networks import network_input, torso

ALGOS = ("sb3-dqn", "sb3-ppo", "sb3-a2c")
POOL = 4


def pooled_view(observation: np.ndarray) -> np.ndarray:
    """(8, 128, 128) stack -> (16, 32, 32): what our network's torso sees."""
    with torch.no_grad():
        return network_input(torch.from_numpy(observation[None]), POOL, True)[0].numpy()


class PooledView(gym.ObservationWrapper):
    def __init__(self, env: gym.Env):
        super().__init__(env)
        channels, size, _ = env.observation_space.shape
        self.observation_space = gym.spaces.Box(0, 255, (2 * channels, size // POOL, size // POOL), dtype=np.uint8)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return pooled_view(observation)


def _extractor_class():
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    class TorsoExtractor(BaseFeaturesExtractor):
        """Our lean torso (networks.torso) as an SB3 features extractor."""

        def __init__(self, observation_space: gym.spaces.Box):
            channels, size, _ = observation_space.shape
            net = torso(channels, size)
            with torch.no_grad():
                features = net(torch.zeros(1, channels, size, size)).shape[1]
            super().__init__(observation_space, features)
            self.net = net

        def forward(self, observations: torch.Tensor) -> torch.Tensor:
            return self.net(observations)
    return TorsoExtractor


def _progress_callback(bar):
    """An SB3 callback that moves a tqdm bar to the learner's step count (SB3's own bar needs rich)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Progress(BaseCallback):
        def _on_step(self) -> bool:
            bar.update(self.num_timesteps - bar.n)
            return True
    return Progress()


def _make_env(world: str, run) -> gym.Env:
    return PooledView(MavExploreEnv(world=world, config=run.env_config, denoiser=None))


def make_model(algo: str, run, env):
    """The SB3 learner with its defaults, except where our runs' scale needs otherwise (said in each case)."""
    from stable_baselines3 import A2C, DQN, PPO
    policy_kwargs = {"features_extractor_class": _extractor_class(), "net_arch": [128]}
    common = {"policy_kwargs": policy_kwargs, "seed": run.seed, "device": run.device if run.device != "auto" else
              "auto", "verbose": 0}
    if algo == "sb3-dqn":
        # Our default preset's replay size, learning rate, updates and target period at this run length
        # (SB3's 1 M buffer of 32 KB observations would not fit in memory).
        return DQN("CnnPolicy", env, buffer_size=min(200_000, run.steps), learning_rate=1e-4,
                   learning_starts=5_000, train_freq=4, target_update_interval=2_000, exploration_fraction=0.1,
                   optimize_memory_usage=False, **common)
    if algo == "sb3-ppo":
        return PPO("CnnPolicy", env, n_steps=256, batch_size=64, **common)
    if algo == "sb3-a2c":
        return A2C("CnnPolicy", env, **common)
    raise ValueError(f"unknown algorithm '{algo}' (one of {', '.join(ALGOS)})")


def load_peer(folder: Path):
    """(the SB3 model of a `--algo sb3-*` run folder, the EnvConfig it was trained under)."""
    from stable_baselines3 import A2C, DQN, PPO
    about = json.loads((Path(folder) / "peer.json").read_text())
    classes = {"sb3-dqn": DQN, "sb3-ppo": PPO, "sb3-a2c": A2C}
    rules = env_rules(about["rules"], saved_env_changes(about["rules"], about))
    return classes[about["algo"]].load(Path(folder) / "model.zip", device="cpu"), rules


def sb3_factory(model):
    """The SB3 policy, deterministic, on the pooled view (evaluation.run_episodes' factory)."""
    def factory():
        def act(observation, info, env) -> int:
            action, _ = model.predict(pooled_view(observation), deterministic=True)
            return int(action)
        return act
    return factory


def train_peer(algo: str, run, out: Path) -> dict:
    """Train `algo` for run.steps environment steps on run.envs environments, then evaluate it like our
    learner (run.eval_worlds x run.eval_spawns unseen worlds per kind); model.zip and evaluations.json in
    `out`."""
    from stable_baselines3.common.vec_env import DummyVecEnv
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    env = DummyVecEnv([partial(_make_env, run.world, run) for _ in range(run.envs)])
    env.seed(run.seed)
    model = make_model(algo, run, env)
    started = time.monotonic()
    with tqdm(total=run.steps, unit="step", disable=not run.progress, dynamic_ncols=True, desc=algo) as bar:
        model.learn(total_timesteps=run.steps, callback=_progress_callback(bar))
    elapsed = time.monotonic() - started
    env.close()
    model.save(out / "model.zip")
    (out / "peer.json").write_text(json.dumps({"algo": algo, "rules": run.rules, "env_changes": run.env_changes,
                                                  "env_config": dataclasses.asdict(run.env_config),
                                                  "world": run.world}))
    episodes = evaluation.eval_episodes(evaluation.kinds_of(run.world), run.eval_worlds, run.eval_spawns)
    results = evaluation.run_episodes(sb3_factory(model), episodes, run.env_config) if episodes else []
    evaluations = []
    if results:
        summary = reports.summarise(results)
        evaluations.append({"step": int(model.num_timesteps), "mean_final_coverage": summary["all"]["mean"],
                            "summary": summary, "final_coverage": [round(r["final_coverage"], 4) for r in results]})
    (out / "evaluations.json").write_text(json.dumps(evaluations, indent=1))
    return {"algo": algo, "steps": int(model.num_timesteps), "wall_s": round(elapsed, 1),
            "env_steps_per_s": round(model.num_timesteps / elapsed, 1), "out": str(out)}
