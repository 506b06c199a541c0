"""`mav-explore bench`: speed figures as JSON, with the machine they were measured on.

Each benchmark is a function returning its keys; `--only` picks some by name. Nothing here is asserted in tests.
"""
from __future__ import annotations

import contextlib
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode
from tqdm import tqdm

from mav_explore_bag.reader import BagReader
from mav_explore_cli.bench_planning import planning  # decisions and plans against map size
from mav_explore_cli.bench_ros_learning import policy_ros, ros_training  # the learner's ROS graph
from mav_explore_cli.processes import mapper_session
from mav_explore_mapper.simulation import SimulatedMapper
from mav_explore_mapper.worlds import make_world
import mav_explore_rl  # noqa: F401  (registers MavExplore-v0 with Gymnasium)
from mav_explore_rl.checkpoints import DEFAULT_MODEL, load_policy
from mav_explore_rl.denoiser import DEFAULT_CHECKPOINT
from mav_explore_rl.env import MavExploreEnv
from mav_explore_rl.env_config import EnvConfig
from mav_explore_rl.learner import UPDATE_PHASES, DQNLearner
from mav_explore_rl.replay import ReplayBuffer
from mav_explore_rl.training import RunConfig, Trainer, load_learner_config, preset_path, replay_trail


def _time_core_steps(spec: str, steps: int, seed: int = 0, label: str = "") -> np.ndarray:
    mapper = SimulatedMapper()
    mapper.reset(seed, make_world(spec))
    actions = np.random.default_rng(seed).integers(0, 4, size=steps + 200)
    for a in actions[:200]:  # compile and warm caches
        mapper.step(int(a))
    times = np.empty(steps)
    for i in tqdm(range(steps), desc=label or spec, unit="step", leave=False):
        start = time.perf_counter_ns()
        mapper.step(int(actions[200 + i]))
        times[i] = time.perf_counter_ns() - start
    return times / 1e6


ROUNDS = 3  # this machine's neighbours make single runs vary by tens of percent: report the median round


def _median_round(measure) -> np.ndarray:
    rounds = [measure(k) for k in range(ROUNDS)]
    return sorted(rounds, key=lambda ms: ms.mean())[ROUNDS // 2]


def mapper_core(steps: int) -> dict:
    """Core step (sensor + integration + ESDF + submap) on the thesis' default 100 m x 40 m world."""
    ms = _median_round(lambda k: _time_core_steps("primitives:seed=1", steps, label=f"mapper core {k + 1}"))
    return {"mapper_steps_per_s": round(1000.0 / ms.mean(), 1),
            "mapper_step_ms_mean": round(float(ms.mean()), 4),
            "mapper_step_ms_p99": round(float(np.percentile(ms, 99)), 4)}


def mapper_scaling(steps: int) -> dict:
    """Step time on a 400 m x 400 m world over a 50 m x 50 m one, same object density as the default world."""
    density = 100 / (100.0 * 40.0)
    small = _median_round(lambda k: _time_core_steps(
        f"primitives:seed=2,width=50,height=50,max_objects={round(density * 2500)}", steps, label="50 m x 50 m"))
    large = _median_round(lambda k: _time_core_steps(
        f"primitives:seed=2,width=400,height=400,max_objects={round(density * 160000)}", steps,
        label="400 m x 400 m"))
    return {"mapper_step_ms_small_50m": round(float(small.mean()), 4),
            "mapper_step_ms_large_400m": round(float(large.mean()), 4),
            "mapper_step_ms_ratio_large_vs_small": round(float(large.mean() / small.mean()), 3)}


def ros_lockstep(steps: int) -> dict:
    """action -> step_result round trips to a mapper_node in another process."""
    with mapper_session("mav_explore_bench", Path("/tmp"), ["-p", "world:=primitives:seed=1"]) as (_, client):
        client.reset(seed=1)
        actions = np.random.default_rng(1).integers(0, 4, size=steps + 100)
        for a in actions[:100]:
            client.step(int(a))
        times = np.empty(steps)
        for i in tqdm(range(steps), desc="ROS lockstep", unit="step", leave=False):
            start = time.perf_counter_ns()
            client.step(int(actions[100 + i]))
            times[i] = time.perf_counter_ns() - start
    ms = times / 1e6
    return {"ros_env_steps_per_s": round(1000.0 / ms.mean(), 1),
            "ros_env_step_ms_p50": round(float(np.percentile(ms, 50)), 3),
            "ros_env_step_ms_p99": round(float(np.percentile(ms, 99)), 3)}


def _env_steps_per_s(env, steps: int, label: str) -> float:
    env.reset(seed=0)
    actions = np.random.default_rng(0).integers(0, 4, size=steps + 200)
    for a in actions[:200]:
        if any(env.step(int(a))[2:4]):
            env.reset()
    start = time.perf_counter()
    for a in tqdm(actions[200:], desc=label, unit="step", leave=False):
        if any(env.step(int(a))[2:4]):
            env.reset()
    return steps / (time.perf_counter() - start)


# The default rules less one rule each: what a rule costs is the step rate it gives back (DESIGN.md, Speed rules).
RULES_LEFT_OUT = {"no_shaping": {"frontier_shaping": 0.0}, "no_trail": {"trail_steps": 0},
                  "no_shield": {"shield": False}, "no_revisit": {"no_revisit_steps": 0}}


def env_local(steps: int) -> dict:
    """One in-process environment with its preprocessing: threshold only, and with the shipped auto-encoder;
    threshold only less each rule in turn."""
    results = {}
    runs = [("env_local_steps_per_s", None, steps, {}),
            ("env_local_ae_steps_per_s", str(DEFAULT_CHECKPOINT), steps // 5, {})]
    runs += [(f"env_local_steps_per_s_{name}", None, steps, changes) for name, changes in RULES_LEFT_OUT.items()]
    for key, denoiser, count, changes in runs:
        env = MavExploreEnv(denoiser=denoiser, **changes)
        rate = statistics.median(_env_steps_per_s(env, count, f"{key} {k + 1}") for k in range(ROUNDS))
        results[key] = round(rate, 1)
    return results


def env_vector(steps: int) -> dict:
    """Gymnasium's AsyncVectorEnv (threshold only): total steps/s of two worker processes over one."""
    rates = {}
    for workers in (1, 2):
        vec = gym.make_vec("MavExplore-v0", num_envs=workers, vectorization_mode="async", denoiser=None)
        vec.reset(seed=0)
        rng = np.random.default_rng(0)
        for _ in range(100):
            vec.step(rng.integers(0, 4, size=workers))

        def rate(k: int) -> float:
            start = time.perf_counter()
            for _ in tqdm(range(steps), desc=f"vector x{workers} {k + 1}", unit="step", leave=False):
                vec.step(rng.integers(0, 4, size=workers))  # autoreset: finished episodes restart themselves
            return steps * workers / (time.perf_counter() - start)
        rates[workers] = statistics.median(rate(k) for k in range(ROUNDS))
        vec.close()
    return {"env_vector_steps_per_s_1": round(rates[1], 1), "env_vector_steps_per_s_2": round(rates[2], 1),
            "env_vector_scaling_2": round(rates[2] / rates[1], 3)}


MISSION_TOPICS = ("step_result", "esdf_submap", "new_voxels", "collision", "pose")


def recorder(steps: int) -> dict:
    """recorder_node taking the mapper's mission topics while the mapper runs lockstep at full speed."""
    folder = Path(tempfile.mkdtemp(prefix="mav_explore_bench_"))
    topics = [f"/{t}" for t in MISSION_TOPICS]
    recorder_args = ["-p", f"output:={folder / 'bag'}", "-p", f"topics:=[{', '.join(topics)}]",
                     "-p", "discovery_period:=0.1"]
    with mapper_session("mav_explore_bench", folder, ["-p", "world:=primitives:seed=1"], recorder_args,
                        tuple(topics)) as (_, client):
        client.reset(seed=1)
        actions = np.random.default_rng(1).integers(0, 4, size=steps)
        start = time.perf_counter()
        for a in tqdm(actions, desc="recorder under lockstep", unit="step", leave=False):
            client.step(int(a))
        elapsed = time.perf_counter() - start
    counts = {t.name: t.count for t in BagReader(folder / "bag").topics().values()}
    size = sum(f.stat().st_size for f in (folder / "bag").glob("*.mcap"))
    recorded_bytes = sum(len(m.data) for m in BagReader(folder / "bag").messages())
    lost = sum(max(0, steps + 1 - counts.get(f"/{t}", 0)) for t in MISSION_TOPICS)
    return {"recorder_msgs_per_s": round(sum(counts.values()) / elapsed, 1),
            "recorder_mb_per_s": round(recorded_bytes / elapsed / 1e6, 2),
            "recorder_messages_lost": int(lost),
            "recorder_file_mb": round(size / 1e6, 2),
            "recorder_lockstep_steps_per_s": round(steps / elapsed, 1)}


# Torch's threads for the learner and training benchmarks: mav-explore train's default (--threads), so that the
# figures are the ones a run gets; two threads made an update tens of times slower with anything else running.
LEARNER_THREADS = 1


@contextlib.contextmanager
def torch_threads(count: int):
    """torch's intra-op threads set to `count` inside, restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _update_phases_ms(dqn: DQNLearner, batch, count: int) -> dict:
    """The median ms of each phase of an update (learner.UPDATE_PHASES) over `count` updates."""
    times = {phase: np.empty(count) for phase in UPDATE_PHASES}
    for i in range(count):
        phases: dict = {}
        dqn.update(batch, phases)
        for phase in UPDATE_PHASES:
            times[phase][i] = phases[phase]
    return {f"learner_{phase}_ms": round(float(np.median(ms)), 2) for phase, ms in times.items()}


def matmul_gflop_per_s(size: int = 512, count: int = 20) -> float:
    """What this CPU computes on torch's current threads: a float32 size x size matrix product, median of
    `count`."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    seconds = np.empty(count)
    for i in range(count):
        start = time.perf_counter()
        torch.mm(a, b)
        seconds[i] = time.perf_counter() - start
    return 2 * size**3 / float(np.median(seconds)) / 1e9


def learner(steps: int) -> dict:
    """The DQN of the default preset on the default rules' frames (their path trail included), on one torch thread
    (mav-explore train's): a batch-1 greedy decision on a whole stack, a batch-32 update (and on two threads) with
    its phases, one update as training pays it (sampling and priorities with it), its arithmetic against a matrix
    product's, PER sampling as training samples, bytes per stored transition."""
    with torch_threads(LEARNER_THREADS):
        return _learner(steps)


def _learner(steps: int) -> dict:
    rng = np.random.default_rng(0)
    rules, config = EnvConfig(), load_learner_config(preset_path("default"))
    frame_shape = (rules.frame_channels, 128, 128)
    replay = ReplayBuffer(20_000, frame_shape=frame_shape, frames=rules.frames, n_step=config.n_step, actors=1,
                          **replay_trail(rules))
    frames = (rng.random((64,) + frame_shape) < 0.3).astype(np.uint8) * 255
    # a random walk of 0.4 m steps (two cells) for the trails the replay redraws
    corners = np.cumsum(rng.choice([-0.4, 0.4], size=(5_001, 2)) * (rng.random((5_001, 1)) < 0.5), axis=0)
    replay.start_episode(0, frames[0], corner=corners[0])
    for i in range(5_000):
        replay.add(0, i % 4, 0.1, frames[i % 64], False, i % 500 == 499, i % 4, False, next_corner=corners[i + 1])
        if i % 500 == 499:
            replay.start_episode(0, frames[(i + 1) % 64], corner=corners[i + 1])
    sample_ms = np.empty(steps)
    for i in range(steps):
        start = time.perf_counter_ns()
        batch = replay.sample(32, rng, beta=0.5, pool=config.pool, centre=config.centre)
        sample_ms[i] = (time.perf_counter_ns() - start) / 1e6
    dqn = DQNLearner(config, channels=rules.frames * rules.frame_channels)
    whole = replay.sample(32, rng, beta=0.5).observations  # what a server is given: whole windows
    decide_ms, update_ms = np.empty(steps), np.empty(max(10, steps // 10))
    for i in range(steps):
        start = time.perf_counter_ns()
        dqn.act(whole[i % 32][None], [0], [False], greedy=True)
        decide_ms[i] = (time.perf_counter_ns() - start) / 1e6
    for i in range(len(update_ms)):
        start = time.perf_counter_ns()
        dqn.update(batch)
        update_ms[i] = (time.perf_counter_ns() - start) / 1e6
    step_ms, priority_ms = np.empty(len(update_ms)), np.empty(len(update_ms))
    for i in range(len(step_ms)):  # as DQNLearner.learn: sample, update, priorities
        start = time.perf_counter_ns()
        sampled = replay.sample(32, rng, beta=0.5, pool=config.pool, centre=config.centre)
        result = dqn.update(sampled)
        updated = time.perf_counter_ns()
        replay.update_priorities(sampled.indices, result["td_errors"])
        end = time.perf_counter_ns()
        step_ms[i], priority_ms[i] = (end - start) / 1e6, (end - updated) / 1e6
    with torch_threads(2):  # what a second thread gives, on this machine as it is loaded now
        two_threads_ms = np.empty(max(5, len(update_ms) // 3))
        for i in range(len(two_threads_ms)):
            start = time.perf_counter_ns()
            dqn.update(batch)
            two_threads_ms[i] = (time.perf_counter_ns() - start) / 1e6
    with FlopCounterMode(display=False) as flops:
        dqn.update(batch)
    update_gflop = flops.get_total_flops() / 1e9
    stored = ReplayBuffer.bytes_needed(1_000_000, frame_shape, rules.frames, config.n_step,
                                       trail_steps=replay.trail_steps)
    return {"policy_ms_p50": round(float(np.percentile(decide_ms, 50)), 3),
            "policy_ms_p99": round(float(np.percentile(decide_ms, 99)), 3),
            "update_ms_batch32": round(float(np.median(update_ms)), 2),
            **_update_phases_ms(dqn, batch, len(update_ms)),
            "learner_priority_ms": round(float(np.median(priority_ms)), 3),
            "learner_step_ms": round(float(np.median(step_ms)), 2),
            "learner_update_gflop": round(update_gflop, 3),
            "learner_update_gflop_per_s": round(update_gflop / (float(np.median(update_ms)) / 1000.0), 1),
            "matmul_gflop_per_s": round(matmul_gflop_per_s(), 1),
            "learner_threads": LEARNER_THREADS,
            "update_ms_batch32_2_threads": round(float(np.median(two_threads_ms)), 2),
            "replay_sample_ms": round(float(np.median(sample_ms)), 3),
            "replay_bytes_per_transition": round(stored / 1e6, 1)}


# A neighbour as a mission's decisions are: batch-1 greedy decisions of the shipped model on one torch thread,
# back to back, until stopped or `seconds` have passed.
BUSY_NEIGHBOUR = """
import sys, time, numpy as np, torch
from mav_explore_rl.checkpoints import DEFAULT_MODEL, load_policy
torch.set_num_threads(1)
policy = load_policy(DEFAULT_MODEL)
frame = np.zeros((1,) + policy.shape + policy.shape[-1:], dtype=np.uint8)
print("busy", flush=True)
end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < end:
    policy.learner.act(frame, [0], [False], greedy=True)
"""
NEIGHBOURS, NEIGHBOUR_LIMIT_S = 2, 300.0


def decisions_beside_torch(steps: int) -> dict:
    """The shipped model's batch-1 greedy decision with two other torch processes busy beside it (three missions
    at once): on one torch thread, the default of every decision path, and on torch's default threads."""
    policy = load_policy(DEFAULT_MODEL)
    shape = (16, 1) + policy.shape + policy.shape[-1:]  # 16 observations of one stack each
    frames = (np.random.default_rng(0).random(shape) < 0.3).astype(np.uint8) * 255
    default_threads = torch.get_num_threads()
    neighbours = [subprocess.Popen([sys.executable, "-c", BUSY_NEIGHBOUR, str(NEIGHBOUR_LIMIT_S)],
                                   stdout=subprocess.PIPE, text=True) for _ in range(NEIGHBOURS)]
    try:
        for neighbour in neighbours:  # each says when it is busy (torch imported, the network built)
            if neighbour.stdout.readline().strip() != "busy":
                raise RuntimeError(f"bench: a busy neighbour (pid {neighbour.pid}) ended before it was busy")
        results = {}
        # torch's default threads make a decision tens of times slower here: fewer of those tell the same
        for threads, count in ((1, steps), (default_threads, max(10, steps // 5))):
            ms = np.empty(count)
            with torch_threads(threads):
                for i in tqdm(range(count + 20), desc=f"decisions beside torch, {threads} thread(s)", leave=False):
                    start = time.perf_counter_ns()
                    policy.learner.act(frames[i % 16], [0], [False], greedy=True)
                    if i >= 20:  # the first ones warm torch's caches
                        ms[i - 20] = (time.perf_counter_ns() - start) / 1e6
            results[threads] = ms
    finally:
        for neighbour in neighbours:
            neighbour.terminate()
            neighbour.wait(timeout=10)
    return {"decision_ms_p50_beside_two_torch_processes": round(float(np.percentile(results[1], 50)), 3),
            "decision_ms_p99_beside_two_torch_processes": round(float(np.percentile(results[1], 99)), 3),
            f"decision_ms_p50_beside_two_torch_processes_{default_threads}_threads":
                round(float(np.percentile(results[default_threads], 50)), 3)}


def training(steps: int) -> dict:
    """`mav-explore train --preset thesis` (train frequency 10, batch 32), learning included, 2 environments, with
    the chosen input (the two views) and the default rules (the shield); on mav-explore train's one torch thread,
    the environments in process (the default) and in worker processes (`--vector async`)."""
    with torch_threads(LEARNER_THREADS):
        in_process, workers = _training(steps, "sync"), _training(steps, "async")
    return {"train_env_steps_per_s": in_process[0], "train_updates_per_s": in_process[1],
            "train_env_steps_per_s_async": workers[0]}


def _training(steps: int, vector: str) -> tuple[float, float]:
    """Environment steps/s and updates/s of `steps` steps learning throughout, after a warm-up that fills the
    replay to learning_starts."""
    config = load_learner_config(preset_path("thesis"), buffer_size=max(10_000, steps), learning_starts=1_000,
                                 total_steps=steps + 1_000, centre=True)
    folder = Path(tempfile.mkdtemp(prefix="mav_explore_bench_train_"))
    warm = Trainer(config, RunConfig(steps=1_000, envs=2, eval_every=0, eval_worlds=0, checkpoint_every=0,
                                     progress=False, vector=vector), folder)
    warm.run()  # the replay holds learning_starts steps: what follows is learning throughout
    timed = Trainer(config, RunConfig(steps=1_000 + steps, envs=2, eval_every=0, eval_worlds=0, checkpoint_every=0,
                                      progress=False, vector=vector), folder, resume=folder)
    timed.replay = warm.replay
    updates = timed.learner.updates
    summary = timed.run()
    return summary["env_steps_per_s"], round((timed.learner.updates - updates) / summary["wall_s"], 1)


BENCHMARKS = {"mapper_core": (mapper_core, 5000), "mapper_scaling": (mapper_scaling, 3000),
              "ros_lockstep": (ros_lockstep, 3000), "env_local": (env_local, 5000),
              "env_vector": (env_vector, 2000), "recorder": (recorder, 3000), "learner": (learner, 300),
              "training": (training, 4000), "policy_ros": (policy_ros, 1000), "ros_training": (ros_training, 2000),
              "planning": (planning, 100),
              "decisions_beside_torch": (decisions_beside_torch, 500)}


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "system": platform.system()}


def add_parser(commands) -> None:
    parser = commands.add_parser("bench", help="measure speed, print JSON", description=__doc__)
    parser.add_argument("--only", nargs="*", choices=sorted(BENCHMARKS), help="run only these benchmarks")
    parser.add_argument("--scale", type=float, default=1.0, help="multiply every benchmark's step count")
    parser.add_argument("--output", type=Path, help="also write the JSON to this file")
    parser.set_defaults(run=run)


def run(args) -> int:
    results: dict = {"machine": machine()}
    for name in args.only or BENCHMARKS:
        function, steps = BENCHMARKS[name]
        print(f"bench: {name} ({function.__doc__.strip().splitlines()[0]})", file=sys.stderr)
        results.update(function(max(10, int(steps * args.scale))))
    text = json.dumps(results, indent=2)
    print(text)
    if args.output:
        args.output.write_text(text + "\n")
    return 0
