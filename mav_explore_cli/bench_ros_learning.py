"""Benchmarks of the learner's ROS graph (for `mav-explore bench`): get_action round trips to a policy_server_node
in another process, and training with the graph (trainer_node, policy_server_node, and 1, 2 or 4 actors of a
mapper_node and an env_node each), transitions and weights over ROS, against the same learner fed in this process
with nothing to wait for. All use real-size networks (LearnerConfig() defaults)."""
from __future__ import annotations

import array
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from tqdm import tqdm

from mav_explore_cli.processes import NodeProcess
from mav_explore_rl.checkpoints import weights_bytes
from mav_explore_rl.env_config import EnvConfig
from mav_explore_rl.interface import PROGRESS_QOS, PROGRESS_TOPIC, TRANSITIONS_QOS, TRANSITIONS_TOPIC, WEIGHTS_QOS, \
    WEIGHTS_TOPIC
from mav_explore_rl.learner import DQNLearner
from mav_explore_rl.learner_config import LearnerConfig
from mav_explore_rl.stream_trainer import StreamTrainer
from mav_explore_rl.transitions import EPISODE_START, TransitionBatcher

TIMEOUT_S = 120.0
RESEND_S = 2.0


@contextmanager
def _probe(name: str):
    import rclpy
    from rclpy.node import Node
    rclpy.init()
    node = Node(name)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _spin_until(node, condition, what: str, processes=(), timeout: float = TIMEOUT_S):
    import rclpy
    deadline = time.monotonic() + timeout
    while not condition():
        for process in processes:
            if process.proc.poll() is not None:
                raise RuntimeError(f"{process.name} exited ({process.proc.returncode}):\n{process.output()}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out after {timeout} s waiting for {what}")
        rclpy.spin_once(node, timeout_sec=0.05)


def _call(node, client, request, processes=()):
    """One answered call; a request unanswered for RESEND_S is sent again (a reply to a client whose match the
    server has not seen yet is lost)."""
    while True:
        future, resend = client.call_async(request), time.monotonic() + RESEND_S
        _spin_until(node, lambda: future.done() or time.monotonic() > resend, "get_action", processes)
        if future.done():
            return future.result()
        client.remove_pending_request(future)


def policy_ros(steps: int) -> dict:
    """get_action round trips (stacked observation in, action out) from this process to a policy_server_node
    serving a LearnerConfig() network, whose weights it received over ROS."""
    from mav_explore_msgs.msg import PolicyWeights
    from mav_explore_msgs.srv import GetAction

    server = NodeProcess.ros2_run("policy_server_node", ["-p", "checkpoint:=none"],
                                  Path(tempfile.mkdtemp(prefix="mav_explore_bench_")))
    try:
        with _probe("mav_explore_bench_policy") as node:
            publisher = node.create_publisher(PolicyWeights, WEIGHTS_TOPIC, WEIGHTS_QOS)
            weights = PolicyWeights(version=1, format=PolicyWeights.FORMAT_DQN)
            rules = EnvConfig()  # the server's defaults: env_node's rules
            channels = rules.frames * rules.frame_channels
            weights.data = array.array("B", weights_bytes(DQNLearner(LearnerConfig(), channels),
                                                          trail_steps=rules.trail_steps))
            publisher.publish(weights)
            client = node.create_client(GetAction, "get_action")
            _spin_until(node, client.service_is_ready, "service 'get_action'", [server])
            rng = np.random.default_rng(0)
            requests = []
            for k in range(16):
                request = GetAction.Request(actor_id=0, last_action=k % 4, collision=False)
                observation = ((rng.random((channels, 128, 128)) < 0.3) * 255).astype(np.uint8)
                request.observation = array.array("B", observation.tobytes())
                requests.append(request)
            while _call(node, client, requests[0], [server]).policy_version != 1:
                pass  # the weights are on their way
            for request in requests:
                _call(node, client, request, [server])  # warm up
            times = np.empty(steps)
            for i in tqdm(range(steps), desc="get_action over ROS", unit="call", leave=False):
                start = time.perf_counter_ns()
                answer = _call(node, client, requests[i % len(requests)], [server])
                times[i] = time.perf_counter_ns() - start
                if answer.error:
                    raise RuntimeError(f"get_action: {answer.error}")
    finally:
        server.stop(timeout=10.0)
    ms = times / 1e6
    return {"policy_ros_ms_p50": round(float(np.percentile(ms, 50)), 3),
            "policy_ros_ms_p99": round(float(np.percentile(ms, 99)), 3)}


ACTOR_COUNTS = (1, 2, 4)
BATCHES_ALONE = 16  # transitions per synthetic batch fed to the learner alone, env_node's transition_batch


def ros_training(steps: int) -> dict:
    """The learner graph while it learns, with 1, 2 and 4 actors (`_graph_training`), and the learner alone
    (`_learner_alone`): `ros_train_learner_fraction_2` is the trainer's updates/s with 2 actors over the learner's
    alone; 1 means the learner, not the actors or the transport, is the bound."""
    results = {}
    for actors in ACTOR_COUNTS:
        results.update({f"{key}_{actors}": value for key, value in _graph_training(steps, actors).items()})
    results.update(_learner_alone(steps))
    results["ros_train_learner_fraction_2"] = round(
        results["ros_train_updates_per_s_2"] / results["ros_train_learner_alone_updates_per_s"], 3)
    return results


def _actor_arguments(actor: int) -> list[list[str]]:
    """mapper_node's and env_node's arguments for actor `actor` (1-based) in namespace actorN, as
    learn.launch.xml starts them: epsilon 0.1, the default rate limit max_batches_ahead 4."""
    namespace = ["-r", f"__ns:=/actor{actor}"]
    world = f"world:=primitives:seed={actor}"
    return [[*namespace, "-p", world],
            [*namespace, "-p", world, "-p", "policy:=server", "-p", "send_transitions:=true", "-p", "epsilon:=0.1",
             "-p", f"actor_id:={actor}", "-p", f"seed:={actor}", "-r", "get_action:=/get_action", "-r",
             f"transitions:=/{TRANSITIONS_TOPIC}", "-r", f"trainer_progress:=/{PROGRESS_TOPIC}"]]


def _graph_training(steps: int, actors: int) -> dict:
    """The graph while it learns: `actors` env_nodes (policy:=server) against a mapper_node each, trainer_node
    (LearnerConfig() defaults but learning from 500 steps on, weights every 100 updates), policy_server_node.
    `ros_train_env_steps_per_s` is what the actors produce (counted from the transitions on the wire),
    `ros_train_learned_steps_per_s` what the trainer takes in (from the step counts of its weights) over the same
    time, until it has taken in `steps` more after the warm-up; the actors wait for the trainer, so both should
    agree. From the trainer's TrainerProgress over the same span: `ros_train_updates_per_s`,
    `ros_train_updates_per_step` (1 / train_freq when nothing is lost), `ros_train_lost_batches` (with the
    transitions skipped for them)."""
    from mav_explore_msgs.msg import PolicyWeights, TrainerProgress, TransitionBatch

    folder = Path(tempfile.mkdtemp(prefix="mav_explore_bench_"))
    processes = []
    produced, learned = [], []  # (monotonic time, environment steps in the batch / trained so far)
    progress = []  # (monotonic time, TrainerProgress)
    try:
        with _probe("mav_explore_bench_training") as node:
            node.create_subscription(TransitionBatch, TRANSITIONS_TOPIC, lambda m: produced.append(
                (time.monotonic(), int(np.count_nonzero(np.frombuffer(m.actions, np.int8) != EPISODE_START)))),
                TRANSITIONS_QOS)
            node.create_subscription(PolicyWeights, WEIGHTS_TOPIC,
                                     lambda m: learned.append((time.monotonic(), int(m.steps))), WEIGHTS_QOS)
            node.create_subscription(TrainerProgress, PROGRESS_TOPIC,
                                     lambda m: progress.append((time.monotonic(), m)), PROGRESS_QOS)
            nodes = [("trainer_node", ["-p", "learning_starts:=500", "-p", "publish_every:=100", "-p",
                                       f"actors:={actors}"]),
                     ("policy_server_node", ["-p", "checkpoint:=none"])]
            for actor in range(1, actors + 1):
                nodes += zip(("mapper_node", "env_node"), _actor_arguments(actor))
            for name, arguments in nodes:
                processes.append(NodeProcess.ros2_run(name, arguments, folder))
            # Past learning_starts: from the first weights after the untrained ones, updates are included.
            _spin_until(node, lambda: len(learned) >= 2, "the trainer's first trained weights", processes, 600)
            origin = learned[-1]
            bar = tqdm(total=steps, desc=f"training over ROS, {actors} actors", unit="step", leave=False)

            def done() -> bool:
                bar.update(min(learned[-1][1] - origin[1], steps) - bar.n)
                return learned[-1][1] - origin[1] >= steps
            _spin_until(node, done, f"{steps} more steps trained", processes, 600)
            bar.close()
    finally:
        for process in reversed(processes):
            process.stop(timeout=10.0)
    end = learned[-1]
    seconds = end[0] - origin[0]
    actor_steps = sum(count for t, count in produced if origin[0] < t <= end[0])
    first = next(m for t, m in reversed(progress) if t <= origin[0])
    last = next(m for t, m in reversed(progress) if t <= end[0])
    return {"ros_train_env_steps_per_s": round(actor_steps / seconds, 1),
            "ros_train_learned_steps_per_s": round((end[1] - origin[1]) / seconds, 1),
            "ros_train_updates_per_s": round((last.updates - first.updates) / seconds, 2),
            "ros_train_lost_batches": int(last.lost_batches), "ros_train_skipped_steps": int(last.skipped),
            "ros_train_updates_per_step": round((last.updates - first.updates) / max(last.steps - first.steps, 1),
                                                4)}


def _learner_alone(steps: int) -> dict:
    """trainer_node's learner (StreamTrainer, trainer_node's defaults, learning from 500 steps on) fed synthetic
    batches of env_node's frames (the trail left out, window corners instead) in this process as fast as it takes
    them, on one torch thread (trainer_node's
    torch_threads): `ros_train_learner_alone_updates_per_s` over `steps` steps after the warm-up. And what
    priorities computed on arrival would add (`ros_train_arrival_priority_ms_per_step`: the three no-grad
    forward passes of a TD error, online on the stored state, online and target on its n-step successor, timed
    as three of the online network's on a sampled batch of 32, per transition), beside the update's share of a
    step (`ros_train_update_ms_per_step`: one update per train_freq steps)."""
    from mav_explore_cli.bench import torch_threads  # why: bench imports this module at its top
    rules = EnvConfig()
    config = LearnerConfig(learning_starts=500)
    frame_shape = (rules.frame_channels, 128, 128)
    with torch_threads(1):
        trainer = StreamTrainer(config, frame_shape, rules.frames, actors=1, seed=0, no_reverse=rules.no_reverse,
                                trail_steps=rules.trail_steps, no_revisit_steps=rules.no_revisit_steps)
        rng = np.random.default_rng(0)
        frames = (rng.random((64,) + frame_shape) < 0.3).astype(np.uint8) * 255
        batcher = TransitionBatcher(frame_shape, BATCHES_ALONE, trail=rules.trail_steps > 0)
        corner = np.zeros(2)  # a random walk of 0.4 m steps (two cells) for the trails the replay redraws
        batcher.start_episode(frames[0], corner=corner)
        sequence, step = 0, 0

        def feed_until(total: int) -> None:
            nonlocal sequence, step, corner
            while trainer.learner.steps < total:
                step += 1
                corner = corner + rng.choice([-0.4, 0.4], size=2) * (rng.random() < 0.5)
                batcher.add(step % 4, 0.1, frames[step % 64], False, step % 500 == 0, False, corner=corner)
                if step % 500 == 0:
                    batcher.start_episode(frames[step % 64], corner=corner)
                if batcher.ready():
                    trainer.ingest(0, sequence, batcher.take())
                    sequence += 1
        feed_until(config.learning_starts + BATCHES_ALONE)
        updates, start = trainer.learner.updates, time.perf_counter()
        feed_until(trainer.learner.steps + steps)
        seconds = time.perf_counter() - start
        updates_per_s = (trainer.learner.updates - updates) / seconds
        batch = trainer.replay.sample(config.batch_size, rng, beta=0.5, pool=config.pool, centre=config.centre)
        forward_ms = np.empty(20)
        for i in range(len(forward_ms)):
            start = time.perf_counter()
            for _ in range(3):
                trainer.learner.q_values(batch.observations, batch.last_actions, batch.collisions)
            forward_ms[i] = (time.perf_counter() - start) * 1000
    return {"ros_train_learner_alone_updates_per_s": round(updates_per_s, 2),
            "ros_train_update_ms_per_step": round(1000 / updates_per_s / config.train_freq, 2),
            "ros_train_arrival_priority_ms_per_step": round(float(np.median(forward_ms)) / config.batch_size, 3)}
