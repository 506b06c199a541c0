"""Evaluation that can tell: policies scored on the same many unseen episodes, split by world kind, with 95 %
intervals.

An episode is a world never trained on (generated with a seed from EVAL_SEED_BASE on; training worlds draw
seeds below 2**31) and a spawn seed; each world is flown from `spawns` spawns. Every policy runs the training
rules of its run (EnvConfig: the step budget and endings the policy was trained for), so a learning curve
measures what training optimises; missions (`mav-explore evaluate`) measure the mission regime. One episode per
world is noise (measured: per-episode SD 0.118 of final coverage; the same model scored 0.094-0.153 on six
worlds with other spawns), hence many worlds, several spawns and an interval with every mean.

Results are summarised with their intervals by reports.summarise.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mav_explore_rl.env import MavExploreEnv
from mav_explore_rl.env_config import MIXTURES, EnvConfig
from mav_explore_rl.teacher import FrontierTeacher

EVAL_SEED_BASE = 2**40
VALIDATION_SEED_BASE = 2**42  # worlds that choose a run's best policy (training.Trainer), never the test's
EVAL_KINDS = MIXTURES["mixed"]


@dataclass(frozen=True)
class Episode:
    world: str
    spawn: int

    @property
    def kind(self) -> str:
        return self.world.split(":")[0]


def eval_episodes(kinds=EVAL_KINDS, worlds: int = 20, spawns: int = 2,
                  base: int = EVAL_SEED_BASE) -> tuple[Episode, ...]:
    """`worlds` unseen worlds of each kind, each from `spawns` spawns (world and spawn seeds from `base` on)."""
    return tuple(Episode(f"{kind}:seed={base + w}", base + s)
                 for kind in kinds for w in range(worlds) for s in range(spawns))


def kinds_of(world: str) -> tuple[str, ...]:
    """The kinds a training world spec draws from: evaluation uses unseen worlds of the same kinds."""
    kind = world.split(":")[0]
    return MIXTURES.get(kind, (kind,))


def run_episodes(policy_factory, episodes, env_config: EnvConfig | None = None, progress=None) -> list[dict]:
    """Each episode flown by a fresh `policy_factory()` -> act(observation, info, env) -> action; per episode
    its coverage after every step, final coverage, steps, collisions and how it ended."""
    results = []
    env = MavExploreEnv(world=episodes[0].world if episodes else "primitives", config=env_config, denoiser=None)
    try:
        for episode in episodes:
            act = policy_factory()
            observation, info = env.reset(seed=episode.spawn, options={"world": episode.world})
            coverage, collisions, done, terminated = [info["coverage"]], 0, False, False
            while not done:
                observation, _, terminated, truncated, info = env.step(act(observation, info, env))
                coverage.append(info["coverage"])
                collisions += bool(info["collision"])
                done = terminated or truncated
            results.append({"world": episode.world, "spawn": episode.spawn, "kind": episode.kind,
                            "coverage": coverage, "final_coverage": coverage[-1], "steps": len(coverage) - 1,
                            "collisions": collisions, "ended": "terminated" if terminated else "truncated"})
            if progress is not None:
                progress()
    finally:
        env.close()
    return results


def every_kind(results: list[dict], count: int) -> list[dict]:
    """Up to `count` results taken in turn from each world kind (in the order they were flown), so a sample of a
    mixed evaluation shows every kind, not only the first kind's episodes."""
    by_kind: dict[str, list[dict]] = {}
    for result in results:
        by_kind.setdefault(result["kind"], []).append(result)
    turns = [kind[i] for i in range(max(map(len, by_kind.values()), default=0)) for kind in by_kind.values()
             if i < len(kind)]
    return turns[:count]


def random_factory(seed: int = 0):
    """Uniformly random moves among the allowed ones (never the move just refused; under no_reverse, not the move
    back), a new stream per episode."""
    rng = np.random.default_rng(seed)

    def factory():
        def act(observation, info, env) -> int:
            return int(rng.choice(np.nonzero(info["allowed"])[0]))
        return act
    return factory


def greedy_factory(learner):
    """The learner's greedy policy among the allowed moves."""
    def factory():
        def act(observation, info, env) -> int:
            return int(learner.act(observation[None], [info["last_action"]], [info["collision"]], greedy=True,
                                   allowed=info["allowed"][None])[0])
        return act
    return factory


def frontier_factory():
    """The frontier baseline on the environment's 0.5 m moves (mav_explore_rl.teacher)."""
    def factory():
        teacher = FrontierTeacher()
        return lambda observation, info, env: teacher.act(env, info)
    return factory
