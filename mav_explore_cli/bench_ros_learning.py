"""Benchmarks of the learner's ROS graph (for `mav-explore bench`): get_action round trips to a policy_server_node
in another process, and training with the four-node graph (mapper_node, env_node, trainer_node,
policy_server_node), transitions and weights over ROS. Both use real-size networks (LearnerConfig() defaults)."""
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
from mav_explore_rl.transitions import EPISODE_START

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


def ros_training(steps: int) -> dict:
    """The four-node graph while it learns: env_node (policy:=server, send_transitions:=true, epsilon 0.1, the
    default rate limit max_batches_ahead 4) against a mapper_node, trainer_node (LearnerConfig() defaults but
    learning from 500 steps on, weights every 100 updates), policy_server_node. `ros_train_env_steps_per_s` is
    what the actor produces (counted from the transitions on the wire), `ros_train_learned_steps_per_s` what the
    trainer takes in at its train_freq (from the step counts of its weights) over the same time, until it has
    taken in `steps` more after the warm-up; the actor waits for the trainer, so both should agree. From the
    trainer's last TrainerProgress: `ros_train_lost_batches` (with transitions skipped for them) and
    `ros_train_updates_per_step` over the same span (1 / train_freq when nothing is lost)."""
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
            for name, arguments in (("mapper_node", ["-p", "world:=primitives:seed=1"]),
                                    ("trainer_node", ["-p", "learning_starts:=500", "-p", "publish_every:=100"]),
                                    ("policy_server_node", ["-p", "checkpoint:=none"]),
                                    ("env_node", ["-p", "policy:=server", "-p", "send_transitions:=true", "-p",
                                                  "world:=primitives:seed=1", "-p", "epsilon:=0.1"])):
                processes.append(NodeProcess.ros2_run(name, arguments, folder))
            # Past learning_starts: from the first weights after the untrained ones, updates are included.
            _spin_until(node, lambda: len(learned) >= 2, "the trainer's first trained weights", processes, 600)
            origin = learned[-1]
            bar = tqdm(total=steps, desc="training over ROS", unit="step", leave=False)

            def done() -> bool:
                bar.update(min(learned[-1][1] - origin[1], steps) - bar.n)
                return learned[-1][1] - origin[1] >= steps
            _spin_until(node, done, f"{steps} more steps trained", processes, 600)
            bar.close()
    finally:
        for process in reversed(processes):
            process.stop(timeout=10.0)
    end = learned[-1]
    actor_steps = sum(count for t, count in produced if origin[0] < t <= end[0])
    first = next(m for t, m in reversed(progress) if t <= origin[0])
    last = next(m for t, m in reversed(progress) if t <= end[0])
    return {"ros_train_env_steps_per_s": round(actor_steps / (end[0] - origin[0]), 1),
            "ros_train_learned_steps_per_s": round((end[1] - origin[1]) / (end[0] - origin[0]), 1),
            "ros_train_lost_batches": int(last.lost_batches), "ros_train_skipped_steps": int(last.skipped),
            "ros_train_updates_per_step": round((last.updates - first.updates) / max(last.steps - first.steps, 1),
                                                4)}
