"""The learner's graph as separate processes: env_node actors -> transitions -> trainer_node -> weights ->
policy_server_node -> actions. Actors paced by the trainer's progress (nothing lost, the updates per transition of
train_freq), weights swapped under concurrent requests, malformed requests answered with an error, unusable
checkpoints and weights refused, a mapper driven by the policy server alone, clean exits."""
from __future__ import annotations

import array
import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import wait_until

from mav_explore_rl.checkpoints import load_policy, weights_bytes
from mav_explore_rl.checkpoints import policy_checkpoint
from mav_explore_rl.env_config import EnvConfig
from mav_explore_rl.learner_config import LearnerConfig
from mav_explore_rl.policy_server import PolicyServer
from mav_explore_rl.replay import ReplayBuffer
from mav_explore_rl.stream_trainer import StreamTrainer
from mav_explore_rl.checkpoints import PolicyError
from mav_explore_rl.transitions import SendWindow, Stream, TransitionBatcher, TransitionFeeder

# 128 x 128 pooled by 8 is 16 x 16: the small torso, so that four processes train fast on 2 cores.
SMALL = LearnerConfig(hidden=16, pool=8, buffer_size=1000, learning_starts=50, batch_size=8, train_freq=4,
                      target_update=200)
SMALL_ARGS = ["-p", "hidden:=16", "-p", "pool:=8", "-p", "buffer_size:=1000", "-p", "learning_starts:=50", "-p",
              "batch_size:=8", "-p", "target_update:=200"]
RULES = EnvConfig()  # env_node's, which policy_server_node and trainer_node take by default
CHANNELS = 4 * RULES.frame_channels  # of a stacked observation
OBSERVATION_SIZE = CHANNELS * 128 * 128
TIMEOUT_S = 120.0


def learner_of(seed: int, config: LearnerConfig = SMALL):
    return StreamTrainer(config, (RULES.frame_channels, 128, 128), frames=4, actors=1, seed=seed,
                         trail_steps=RULES.trail_steps).learner


def weights_message(learner, version: int):
    from mav_explore_msgs.msg import PolicyWeights
    msg = PolicyWeights(version=version, format=PolicyWeights.FORMAT_DQN, steps=0)
    msg.data = array.array("B", weights_bytes(learner, trail_steps=RULES.trail_steps))
    return msg


def observation_request(observation: np.ndarray, last_action: int = -1, collision: bool = False, actor: int = 0,
                        explore: bool = False):
    from mav_explore_msgs.srv import GetAction
    request = GetAction.Request(actor_id=actor, last_action=last_action, collision=collision, explore=explore)
    request.observation = array.array("B", observation.astype(np.uint8).tobytes())
    return request


def submap_request(esdf: np.ndarray, occupancy: np.ndarray, last_action: int, actor: int, max_distance=2.0):
    from mav_explore_msgs.srv import GetAction
    request = GetAction.Request(actor_id=actor, last_action=last_action)
    submap = request.submap
    submap.width, submap.height = esdf.shape[1], esdf.shape[0]
    submap.resolution, submap.max_distance = 0.2, max_distance
    submap.esdf = array.array("f", esdf.astype(np.float32).tobytes())
    submap.occupancy = array.array("B", occupancy.astype(np.uint8).tobytes())
    return request


class ActionClients:
    """Clients of get_action in the test process; `ask` sends requests at once and waits for every answer.

    A server answers a new client into the void until its reply writer has matched that client, although the
    service is ready: each client first sends an empty request (answered with an error) until one is answered."""

    RESEND_S = 2.0

    def __init__(self, ros, count: int = 1):
        from mav_explore_msgs.srv import GetAction
        self.ros = ros
        self.clients = [ros.create_client(GetAction, "get_action") for _ in range(count)]
        wait_until(lambda: all(c.service_is_ready() for c in self.clients), 30, "service 'get_action'", spin_node=ros)
        for client in self.clients:
            deadline = time.monotonic() + 30
            while True:
                future, resend = client.call_async(GetAction.Request()), time.monotonic() + self.RESEND_S
                wait_until(lambda: future.done() or time.monotonic() > resend, 30, "a first answer", spin_node=ros)
                if future.done():
                    break
                client.remove_pending_request(future)
                assert time.monotonic() < deadline, "get_action never answered"

    def ask(self, requests: list, what: str = "get_action answers", resend: bool = False) -> list:
        """The answers; with `resend` (idempotent requests only: an observation, not a submap that joins a frame
        stack), a request unanswered for RESEND_S is sent again, as a reply can be lost on a loaded machine."""
        clients = [self.clients[k % len(self.clients)] for k in range(len(requests))]
        futures = [client.call_async(r) for client, r in zip(clients, requests)]
        deadline = time.monotonic() + 30
        while resend and not all(f.done() for f in futures) and time.monotonic() < deadline:
            again = time.monotonic() + self.RESEND_S
            wait_until(lambda: all(f.done() for f in futures) or time.monotonic() > again, 30, what,
                       spin_node=self.ros)
            for k, future in enumerate(futures):
                if not future.done():
                    clients[k].remove_pending_request(future)
                    futures[k] = clients[k].call_async(requests[k])
        wait_until(lambda: all(f.done() for f in futures), 30, what, spin_node=self.ros)
        return [f.result() for f in futures]

    def close(self) -> None:
        for client in self.clients:
            self.ros.destroy_client(client)


@pytest.fixture
def owned(ros):
    """Publishers and subscriptions that a test makes on the session's probe node, destroyed after it (a
    transient-local weights publisher left behind would hand its weights to the next test's server)."""
    from rclpy.publisher import Publisher
    entities = []
    yield entities
    for entity in reversed(entities):
        if isinstance(entity, Publisher):
            ros.destroy_publisher(entity)
        else:
            ros.destroy_subscription(entity)


def rosout_watcher(ros, owned, node_name: str):
    """The texts of `node_name`'s log messages as they arrive on /rosout."""
    from rcl_interfaces.msg import Log
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    texts: list[str] = []
    owned.append(ros.create_subscription(Log, "/rosout", lambda m: texts.append(m.msg) if m.name == node_name else None,
                                         QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                                                    durability=DurabilityPolicy.TRANSIENT_LOCAL)))
    return texts


def weights_publisher(ros, owned):
    from mav_explore_msgs.msg import PolicyWeights

    from mav_explore_rl.interface import WEIGHTS_QOS
    owned.append(ros.create_publisher(PolicyWeights, "policy_weights", WEIGHTS_QOS))
    return owned[-1]


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def progress_message(trainer_id: int, taken: dict[int, Stream]):
    from mav_explore_msgs.msg import TrainerProgress
    return TrainerProgress(trainer_id=trainer_id, actor_ids=list(taken),
                           incarnations=[s.incarnation for s in taken.values()],
                           next_sequences=[s.next_sequence for s in taken.values()])


def steps_in(batch) -> int:
    return int(np.count_nonzero(np.frombuffer(batch.actions, np.int8) != -1))


# ----------------------------------------------------------------------------------- the rate limit, without ROS
def test_a_send_window_waits_beyond_its_limit_and_takes_a_restarted_trainer_as_it_finds_it():
    window = SendWindow(actor_id=3, incarnation=40, max_ahead=2)
    assert window.must_wait()  # no trainer heard yet
    window.on_progress(trainer_id=1, streams={})
    for sent in range(1, 4):
        assert not window.must_wait()
        window.on_sent()
        assert window.ahead() == sent
    assert window.must_wait()  # 3 ahead, limit 2
    window.on_progress(1, {3: Stream(40, 1), 7: Stream(40, 50)})  # another actor's progress is not this one's
    assert window.ahead() == 2 and not window.must_wait()
    window.on_sent()
    assert window.must_wait()
    window.on_progress(2, {})  # a restarted trainer: what was sent before is not its to take
    assert window.ahead() == 0 and not window.must_wait()
    window.on_progress(2, {3: Stream(40, 4)})
    assert window.ahead() == 0


def test_a_send_window_takes_no_progress_of_an_earlier_run_of_its_actor_id():
    """A restarted actor counts its batches from 0 again, while the trainer still reports the earlier run's 20."""
    window = SendWindow(actor_id=3, incarnation=41, max_ahead=2)
    window.on_progress(1, {3: Stream(incarnation=40, next_sequence=20)})
    for _ in range(3):
        window.on_sent()
    assert window.ahead() == 3 and window.must_wait()
    window.on_progress(1, {3: Stream(incarnation=41, next_sequence=2)})
    assert window.ahead() == 1 and not window.must_wait()


def one_start(incarnation: int = 0):
    batcher = TransitionBatcher((2, 8, 8), batch_size=1, incarnation=incarnation)
    batcher.start_episode(np.zeros((2, 8, 8), np.uint8))
    return batcher.take()


def test_the_feeder_says_how_far_each_stream_is_taken_and_counts_lost_batches_per_actor():
    feeder = TransitionFeeder(ReplayBuffer(100, frame_shape=(2, 8, 8), frames=4, actors=2))
    for actor, sequence in ((5, 0), (5, 1), (9, 10), (5, 4), (9, 11)):
        feeder.feed(actor, sequence, one_start())
    assert feeder.streams() == {5: Stream(0, 5, lost_batches=2), 9: Stream(0, 12)}  # actor 9 first taken at 10
    assert feeder.lost_batches == 2
    with pytest.raises(PolicyError, match="batch 3 of actor 5 refused: batches up to 4 of its run were taken"):
        feeder.feed(5, 3, one_start())


def test_the_feeder_starts_a_restarted_actors_stream_anew():
    """The new run's batch 0 is neither a duplicate nor a loss; its episode chain is not the earlier run's."""
    rng = np.random.default_rng(6)
    feeder = TransitionFeeder(ReplayBuffer(100, frame_shape=(2, 8, 8), frames=4, actors=1))
    frame = lambda: (rng.integers(0, 2, (2, 8, 8)) * 255).astype(np.uint8)  # noqa: E731
    first = TransitionBatcher((2, 8, 8), batch_size=3, incarnation=40)
    first.start_episode(frame())
    first.add(1, 0.5, frame(), False, False, False)
    for sequence in range(3):
        feeder.feed(5, sequence, first.take() if sequence == 0 else one_start(40))
    restarted = TransitionBatcher((2, 8, 8), batch_size=3, incarnation=41)
    restarted.add(2, 0.5, frame(), False, False, False)  # a record whose episode start is not in this run
    restarted.start_episode(frame())
    restarted.add(3, 0.5, frame(), False, False, False)
    assert feeder.feed(5, 0, restarted.take()) == 1 and feeder.dropped == 1
    assert feeder.streams() == {5: Stream(41, 1)} and feeder.lost_batches == 0


def test_frames_cross_the_wire_without_their_trail_and_the_trainers_replay_samples_the_env_observations():
    """env_node's batches of a seeded flight (the default rules: a 100-pose trail) through the serialized
    TransitionBatch into the trainer's feeder: each record carries two channels and its window corner, under
    4,200 bytes on the wire (6,152 with the trail as a third channel), and the replay, which redraws the trail,
    samples the stacks the environment observed byte for byte. A batch with the trail as a third channel is
    refused, saying why."""
    from mav_explore_msgs.msg import TransitionBatch
    from rclpy.serialization import deserialize_message, serialize_message

    from mav_explore_rl.env import MavExploreEnv
    from mav_explore_rl.env_node import batch_message
    from mav_explore_rl.trainer_node import batch_records
    from mav_explore_rl.training import replay_trail
    env = MavExploreEnv(world="rooms", config=RULES, denoiser=None)
    channels = RULES.frame_channels
    replay = ReplayBuffer(60, frame_shape=(channels, 128, 128), frames=RULES.frames, actors=1, **replay_trail(RULES))
    feeder = TransitionFeeder(replay)
    batcher = TransitionBatcher((channels, 128, 128), batch_size=16, trail=True)
    rng = np.random.default_rng(8)
    observation, info = env.reset(seed=4)
    batcher.start_episode(observation[-channels:], corner=info["submap_origin"])
    observed, wire_bytes, records, sequence = [observation], 0, 0, 0
    for step in range(200):
        action = int(rng.integers(4))
        observation, reward, terminated, truncated, info = env.step(action)
        batcher.add(action, reward, observation[-channels:], terminated, truncated, info["collision"],
                    corner=info["submap_origin"])
        observed.append(observation)
        if terminated or truncated or step % 90 == 89:
            observation, info = env.reset()
            batcher.start_episode(observation[-channels:], corner=info["submap_origin"])
            observed.append(observation)
        if batcher.ready():
            wire = serialize_message(batch_message(0, sequence, 0, batcher.take()))
            batch = deserialize_message(wire, TransitionBatch)
            wire_bytes, records = wire_bytes + len(wire), records + len(batch.actions)
            feeder.feed(0, sequence, batch_records(batch))
            sequence += 1
    env.close()
    assert wire_bytes / records < 4_200, f"{wire_bytes / records:.0f} bytes a record on the wire"
    sampled = replay.sample(48, np.random.default_rng(9))
    observed = np.stack(observed)
    assert observed[sampled.indices][:, 2::3].any(), "no trail in the sampled frames: nothing compared"
    np.testing.assert_array_equal(sampled.observations, observed[sampled.indices])
    np.testing.assert_array_equal(sampled.next_observations, observed[sampled.indices + 1])
    whole = TransitionBatcher((channels, 128, 128), batch_size=1)  # an actor that sends the trail as a channel
    whole.start_episode(observation[-channels:])
    with pytest.raises(PolicyError, match=r"frames are \(3, 128, 128\) without window corners; this trainer takes "
                                          r"\(2, 128, 128\) and a corner per frame \(it redraws the 100-pose"):
        feeder.feed(0, sequence, whole.take())


# --------------------------------------------------------------------------------------------------- the graph
PACED_ACTOR_ARGS = ["-p", "send_transitions:=true", "-p", "transition_batch:=4", "-p", "max_batches_ahead:=2",
                    "-p", "world:=rooms:seed=2"]


class PlayedTrainer:
    """The test plays trainer_node towards env_node actors: it publishes their progress itself and checks every
    batch against it (no run may send beyond the sequence its latest progress allows)."""

    def __init__(self, ros, owned):
        from mav_explore_msgs.msg import TrainerProgress, TransitionBatch

        from mav_explore_rl.interface import PROGRESS_QOS, TRANSITIONS_QOS
        self.allowed: dict[int, int] = {}  # per run (incarnation): the highest sequence it may send
        self.runs: dict[int, list[int]] = {}  # per run, in order of arrival: the sequences received
        self.transitions = ros.create_subscription(TransitionBatch, "transitions", self._on_batch, TRANSITIONS_QOS)
        owned.append(self.transitions)
        owned.append(ros.create_publisher(TrainerProgress, "trainer_progress", PROGRESS_QOS))
        self.progress = owned[-1]

    def _on_batch(self, msg) -> None:
        allowed = self.allowed.get(msg.incarnation, 2)  # max_batches_ahead:=2 of a run not taken from yet
        assert msg.sequence <= allowed, f"batch {msg.sequence} sent, the progress allowed up to {allowed}"
        self.runs.setdefault(msg.incarnation, []).append(msg.sequence)

    def publish(self, trainer_id: int, taken: dict[int, Stream]) -> None:
        for stream in taken.values():
            self.allowed[stream.incarnation] = stream.next_sequence + 2
        self.progress.publish(progress_message(trainer_id, taken))


def test_an_actor_waits_for_the_trainer_and_never_runs_more_than_its_limit_ahead(start_node, ros, owned):
    """env_node sends nothing before it hears from a trainer, then at most max_batches_ahead + 1 batches beyond
    what the trainer says it has taken (here the test plays the trainer), says that it waits and for how long,
    and takes a restarted trainer as it finds it."""
    trainer = PlayedTrainer(ros, owned)
    log = rosout_watcher(ros, owned, "env_node")
    start_node("mapper_node", ["-p", "world:=rooms:seed=2"])
    actor = start_node("env_node", PACED_ACTOR_ARGS)
    wait_until(lambda: any("waiting for trainer_node" in text for text in log)
               and trainer.transitions.get_publisher_count() >= 1, TIMEOUT_S, "env_node waiting, its publisher "
               "matched", spin_node=ros, process=actor)
    batches = lambda: [sequence for run in trainer.runs.values() for sequence in run]  # noqa: E731
    for trainer_id, taken, last in ((1, {}, 2), (1, {0: 3}, 5), (2, {}, 8)):
        if trainer_id == 2:  # a restarted trainer: the 6 batches sent before are not its to take
            trainer.allowed[next(iter(trainer.runs))] = last
        trainer.publish(trainer_id, {actor: Stream(*trainer.runs, sequence) for actor, sequence in taken.items()})
        wait_until(lambda: len(batches()) == last + 1, TIMEOUT_S, f"batches up to {last}", spin_node=ros,
                   process=actor)
        if last == 2:
            wait_until(lambda: any("3 batches ahead of trainer_node (limit 2): waiting" in text for text in log),
                       TIMEOUT_S, "env_node saying it waits", spin_node=ros, process=actor)
    assert len(trainer.runs) == 1 and batches() == list(range(9))
    assert any(re.fullmatch(r"waited \d+\.\d+ s for trainer_node \(1 waits, .*", text) for text in log), log


def test_a_restarted_actor_is_paced_from_its_own_run_not_from_the_earlier_ones(start_node, ros, owned):
    """An env_node killed and started again counts its batches from 0, while the trainer's latest progress still
    says how far it took the earlier run of that actor id (12 batches): the new run is held to its own
    max_batches_ahead + 1 batches beyond what the trainer took of it, not let run 12 batches unpaced."""
    trainer = PlayedTrainer(ros, owned)
    start_node("mapper_node", ["-p", "world:=rooms:seed=2"])
    actor = start_node("env_node", PACED_ACTOR_ARGS)
    wait_until(lambda: trainer.transitions.get_publisher_count() >= 1, TIMEOUT_S, "env_node's publisher matched",
               spin_node=ros, process=actor)
    trainer.publish(1, {})
    taken = 0
    while taken < 12:  # the trainer takes each batch of the first run as it comes
        wait_until(lambda: trainer.runs and len(next(iter(trainer.runs.values()))) > taken, TIMEOUT_S,
                   f"batch {taken} of the first run", spin_node=ros, process=actor)
        (first, sequences), = trainer.runs.items()
        taken = len(sequences)
        trainer.publish(1, {0: Stream(first, taken)})
    actor.proc.send_signal(signal.SIGKILL)
    actor.proc.wait(timeout=10)
    actor = start_node("env_node", PACED_ACTOR_ARGS)
    waiting = lambda: "3 batches ahead of trainer_node (limit 2): waiting" in actor.output()  # noqa: E731
    second = lambda: trainer.runs.get(next((run for run in trainer.runs if run != first), None), [])  # noqa: E731
    wait_until(lambda: waiting() and len(second()) == 3, TIMEOUT_S, "the restarted actor's 3 batches, then it "
               "waiting", spin_node=ros, process=actor)
    (restarted,) = set(trainer.runs) - {first}
    trainer.publish(1, {0: Stream(restarted, 3)})
    wait_until(lambda: len(second()) == 6, TIMEOUT_S, "batches 3 to 5 of the restarted actor", spin_node=ros,
               process=actor)
    assert second() == list(range(6)), trainer.runs


def test_four_processes_learn_over_ros_lose_nothing_and_exit_cleanly(start_node, ros, owned, tmp_path):
    """Transitions reach the trainer, its weights the policy server, whose rising versions come back in the
    answers env_node gets (the versions its transition batches carry). The actor is paced by the trainer: no batch
    is lost and none skipped, every step sent is learned from, with train_freq's updates per step. All four exit
    with code 0 on SIGINT, the trainer leaving a checkpoint as `mav-explore train` does."""
    from mav_explore_msgs.msg import PolicyWeights, TrainerProgress, TransitionBatch

    from mav_explore_rl.interface import PROGRESS_QOS, TRANSITIONS_QOS, WEIGHTS_QOS
    batches, weights, progress = [], [], []
    transitions = ros.create_subscription(TransitionBatch, "transitions", batches.append, TRANSITIONS_QOS)
    owned.append(transitions)
    owned.append(ros.create_subscription(PolicyWeights, "policy_weights", weights.append, WEIGHTS_QOS))
    owned.append(ros.create_subscription(TrainerProgress, "trainer_progress", progress.append, PROGRESS_QOS))
    out = tmp_path / "trainer"
    mapper = start_node("mapper_node", ["-p", "world:=rooms:seed=2"])
    server = start_node("policy_server_node", ["-p", "checkpoint:=none"])
    actor = start_node("env_node", ["-p", "policy:=server", "-p", "send_transitions:=true", "-p",
                                    "transition_batch:=16", "-p", "world:=rooms:seed=2"])
    # The actor sends once it hears a trainer: the trainer comes after this test's subscription has matched the
    # actor's publisher, so that the test sees every batch (a CI run under load missed the first three).
    wait_until(lambda: transitions.get_publisher_count() >= 1, TIMEOUT_S, "env_node's transitions publisher",
               spin_node=ros, process=actor)
    trainer = start_node("trainer_node", [*SMALL_ARGS, "-p", "publish_every:=5", "-p", f"output:={out}"])
    processes = [mapper, trainer, server, actor]
    served = lambda: [b.policy_version for b in batches]  # noqa: E731
    learned = 2 * SMALL.learning_starts + 400  # steps: 100 updates past the start of learning
    wait_until(lambda: len(set(served()) - {0}) >= 3 and progress and progress[-1].steps >= learned, TIMEOUT_S,
               f"three policy versions in env_node's batches and {learned} steps learned", spin_node=ros,
               process=processes[3])
    assert served() == sorted(served()), "policy versions went back"
    assert weights and max(w.version for w in weights) >= max(served())
    clients = ActionClients(ros)
    answer = clients.ask([observation_request(np.zeros(OBSERVATION_SIZE))], resend=True)[0]
    clients.close()
    assert answer.error == "" and answer.policy_version >= max(served())
    actor = processes.pop()
    assert actor.stop(signal.SIGINT, timeout=3.0) <= 3.0 and actor.proc.returncode == 0, actor.output()
    assert {b.actor_id for b in batches} == {0} and [b.sequence for b in batches] == list(range(len(batches)))
    allowed = np.concatenate([np.frombuffer(b.allowed, dtype=np.uint8) for b in batches])
    assert len(allowed) == sum(len(b.actions) for b in batches) and ((allowed >= 1) & (allowed <= 15)).all()
    assert (allowed != 15).any(), "the shield's masks do not reach the trainer"
    wait_until(lambda: list(progress[-1].next_sequences) == [len(batches)], TIMEOUT_S, "every batch taken",
               spin_node=ros, process=processes[1])
    last = progress[-1]
    assert (last.lost_batches, last.skipped, list(last.actor_lost_batches)) == (0, 0, [0])
    assert last.steps == sum(steps_in(b) for b in batches), "steps sent and steps learned differ"
    first = next(p for p in progress if p.steps >= 2 * SMALL.learning_starts)
    ratio = (last.updates - first.updates) / (last.steps - first.steps)
    assert ratio == pytest.approx(1 / SMALL.train_freq, rel=0.05), "updates per transition"
    for process in reversed(processes):
        assert process.stop(signal.SIGINT, timeout=3.0) <= 3.0, f"{process.name}:\n{process.output()}"
        assert process.proc.returncode == 0, f"{process.name} exited {process.proc.returncode}:\n{process.output()}"
    assert load_policy(out / "model.pt").shape == (CHANNELS, 128)
    assert torch.load(out / "checkpoint.pt", weights_only=False)["learner"]["steps"] > SMALL.learning_starts


def test_a_silent_actor_does_not_stall_the_learner_and_its_lost_batch_is_counted(start_node, ros, owned):
    """Two actors: env_node, and the test as actor 7, which sends its batches 0 and 2 (1 is withheld) and then
    falls silent, never reading the trainer's progress. The trainer learns on from env_node's steps at train_freq's
    ratio, counts actor 7's one lost batch and none of env_node's, says so, and exits cleanly."""
    from mav_explore_msgs.msg import TrainerProgress, TransitionBatch

    from mav_explore_rl.env_node import batch_message
    from mav_explore_rl.interface import PROGRESS_QOS, TRANSITIONS_QOS
    progress = []
    owned.append(ros.create_subscription(TrainerProgress, "trainer_progress", progress.append, PROGRESS_QOS))
    owned.append(ros.create_publisher(TransitionBatch, "transitions", TRANSITIONS_QOS))
    silent = owned[-1]
    trainer = start_node("trainer_node", SMALL_ARGS)
    wait_until(lambda: silent.get_subscription_count() >= 1 and progress, TIMEOUT_S, "trainer_node's subscription "
               "and progress", spin_node=ros, process=trainer)
    rng = np.random.default_rng(7)
    frame = lambda: (rng.integers(0, 2, (RULES.frame_channels, 128, 128)) * 255).astype(np.uint8)  # noqa: E731
    for sequence in (0, 1, 2):
        batcher = TransitionBatcher((RULES.frame_channels, 128, 128), batch_size=4, incarnation=1, trail=True)
        batcher.start_episode(frame(), corner=(0.0, 0.0))
        for action in range(3):
            batcher.add(action, 0.5, frame(), False, False, False, corner=(0.2 * action, 0.0))
        if sequence != 1:
            silent.publish(batch_message(7, sequence, 0, batcher.take()))
    wait_until(lambda: 7 in progress[-1].actor_ids and progress[-1].lost_batches == 1, TIMEOUT_S,
               "actor 7's batches taken, one lost", spin_node=ros, process=trainer)
    start_node("mapper_node", ["-p", "world:=rooms:seed=2"])
    actor = start_node("env_node", ["-p", "send_transitions:=true", "-p", "transition_batch:=16", "-p",
                                    "world:=rooms:seed=2"])
    learned = 2 * SMALL.learning_starts + 200
    wait_until(lambda: progress[-1].steps >= learned, TIMEOUT_S, f"{learned} steps learned", spin_node=ros,
               process=actor)
    last = progress[-1]
    lost = dict(zip(last.actor_ids, last.actor_lost_batches))
    assert lost == {7: 1, 0: 0} and last.lost_batches == 1, lost
    first = next(p for p in progress if p.steps >= 2 * SMALL.learning_starts)
    assert (last.updates - first.updates) / (last.steps - first.steps) == pytest.approx(1 / SMALL.train_freq,
                                                                                       rel=0.05)
    assert "1 batches lost so far (actor 7: 1 in their current runs)" in trainer.output(), trainer.output()[-3000:]
    for process in (actor, trainer):
        assert process.stop(signal.SIGINT, timeout=3.0) <= 3.0, f"{process.name}:\n{process.output()}"
        assert process.proc.returncode == 0, f"{process.name} exited {process.proc.returncode}:\n{process.output()}"


# ------------------------------------------------------------------------------------------------ the server
def test_every_answer_comes_from_one_consistent_model_during_hot_swaps(start_node, ros, owned):
    """Requests from three clients at once while new weights keep arriving: each answer's Q-values are exactly
    those of the version it names."""
    start_node("policy_server_node", ["-p", "checkpoint:=none"])
    publisher = weights_publisher(ros, owned)
    rng = np.random.default_rng(0)
    observation = (rng.integers(0, 2, (CHANNELS, 128, 128)) * 255).astype(np.uint8)
    expected = {}
    clients = ActionClients(ros, count=3)
    seen = set()
    for version in range(1, 6):
        learner = learner_of(seed=version)
        expected[version] = learner.q_values(observation[None], [-1], [False], greedy=True)[0]
        publisher.publish(weights_message(learner, version))
        while version not in seen:  # until the swap has happened: answers before it name older versions
            for answer in clients.ask([observation_request(observation) for _ in range(12)]):
                if version == 1 and answer.error.startswith("no policy yet"):
                    continue
                assert answer.error == "", answer.error
                assert answer.policy_version in expected, answer.policy_version
                np.testing.assert_allclose(answer.q_values, expected[answer.policy_version], rtol=1e-5, atol=1e-6)
                seen.add(answer.policy_version)
    assert seen == set(expected)
    clients.close()


def test_actors_that_explore_are_answered_under_their_own_seeded_noise_and_the_others_greedily(start_node, ros,
                                                                                                tmp_path):
    """Requests with `explore` from actors 1 and 2 on one observation: each gets its own noise stream's next
    sample, exactly the samples of a PolicyServer of the same noise_seed in this process; greedy requests get the
    mean weights' Q-values before and after."""
    checkpoint = tmp_path / "model.pt"
    torch.save(policy_checkpoint(learner_of(seed=1), trail_steps=RULES.trail_steps), checkpoint)
    start_node("policy_server_node", ["-p", f"checkpoint:={checkpoint}", "-p", "noise_seed:=5"])
    local = PolicyServer(4, 128, trail_steps=RULES.trail_steps, noise_seed=5)
    local.accept(load_policy(checkpoint))
    rng = np.random.default_rng(3)
    observation = (rng.integers(0, 2, OBSERVATION_SIZE) * 255).astype(np.uint8)
    greedy = local.act_on_observation(observation, -1, False).q_values
    clients = ActionClients(ros)
    for actor in (1, 2, 1, 1, 2):  # one at a time: each exploring request draws its actor's next sample
        (answer,) = clients.ask([observation_request(observation, actor=actor, explore=True)])
        assert answer.error == "", answer.error
        expected = local.act_on_observation(observation, -1, False, actor=actor, explore=True).q_values
        np.testing.assert_allclose(answer.q_values, expected, rtol=1e-5, atol=1e-6)
        assert not np.allclose(answer.q_values, greedy)
        (plain,) = clients.ask([observation_request(observation, actor=actor)], resend=True)
        np.testing.assert_allclose(plain.q_values, greedy, rtol=1e-5, atol=1e-6)
    clients.close()


def test_malformed_requests_are_answered_with_an_error_and_it_serves_on(start_node, ros, tmp_path):
    """Wrong sizes, NaN, an unknown actor, a bad last action: an error each, then a good answer. Between
    requests the server uses no measurable CPU."""
    checkpoint = tmp_path / "model.pt"
    learner = learner_of(seed=1)
    torch.save(policy_checkpoint(learner, trail_steps=RULES.trail_steps), checkpoint)
    server = start_node("policy_server_node", ["-p", f"checkpoint:={checkpoint}"])
    clients = ActionClients(ros)
    rng = np.random.default_rng(2)
    esdf = rng.uniform(-2, 2, (128, 128)).astype(np.float32)
    occupancy = rng.integers(0, 3, (128, 128)).astype(np.uint8)
    nan = esdf.copy()
    nan[3, 4] = np.nan
    lost = submap_request(esdf, occupancy, -1, actor=0)
    lost.submap.origin.x = float("nan")  # the path trail is drawn from the submaps' origins
    both = submap_request(esdf, occupancy, -1, actor=0)
    both.observation = array.array("B", bytes(OBSERVATION_SIZE))
    bad = {"observation has 100 values": observation_request(np.zeros(100)),
           "must be 0 or 255": observation_request(np.full(OBSERVATION_SIZE, 3)),
           "last_action 7 is not": observation_request(np.zeros(OBSERVATION_SIZE), last_action=7),
           "collision is set but last_action is -1": observation_request(np.zeros(OBSERVATION_SIZE), -1, True),
           "submap is 64 x 64 cells": submap_request(esdf[:64, :64], occupancy[:64, :64], -1, actor=0),
           "NaN": submap_request(nan, occupancy, -1, actor=0),
           "submap origin is (nan": lost,
           "unknown actor 9": submap_request(esdf, occupancy, 2, actor=9),
           "not both": both}
    answers = clients.ask(list(bad.values()))
    for (error, _), answer in zip(bad.items(), answers):
        assert error in answer.error, (error, answer.error)
    good = clients.ask([submap_request(esdf, occupancy, -1, actor=9), submap_request(esdf, occupancy, 1, actor=9)])
    assert [a.error for a in good] == ["", ""] and all(len(a.q_values) == 4 for a in good)
    assert server.proc.poll() is None

    # Idle: CPU time over the start of another node (a server refusing a missing checkpoint, which exits).
    cpu_before, started = cpu_seconds(server.pid), time.monotonic()
    other = start_node("policy_server_node", ["-p", f"checkpoint:={tmp_path / 'missing.pt'}"], wait=False)
    other.proc.wait(timeout=60)
    used, elapsed = cpu_seconds(server.pid) - cpu_before, time.monotonic() - started
    assert other.proc.returncode == 2 and "missing.pt" in other.output() and "does not exist" in other.output()
    assert used <= 0.05 * elapsed + 0.02, f"idle server used {used:.3f} s of CPU in {elapsed:.2f} s"
    clients.close()


@pytest.mark.parametrize("kind", ["corrupt", "wrong shapes"])
def test_an_unusable_checkpoint_file_exits_with_code_2_naming_it(start_node, tmp_path, kind):
    checkpoint = tmp_path / f"{kind.replace(' ', '_')}.pt"
    if kind == "corrupt":
        torch.save(policy_checkpoint(learner_of(seed=1), trail_steps=RULES.trail_steps), checkpoint)
        checkpoint.write_bytes(checkpoint.read_bytes()[:500])  # a truncated copy
    else:  # a network for 64 x 64 submaps, served on 128 x 128
        torch.save(policy_checkpoint(StreamTrainer(SMALL, (2, 64, 64), frames=4, actors=1).learner), checkpoint)
    process = start_node("policy_server_node", ["-p", f"checkpoint:={checkpoint}"], wait=False)
    process.proc.wait(timeout=60)
    assert process.proc.returncode == 2, process.output()
    assert str(checkpoint) in process.output() and "parameter 'checkpoint'" in process.output()


def test_weights_of_another_shape_are_refused_and_the_old_ones_served(start_node, ros, owned):
    start_node("policy_server_node", ["-p", "checkpoint:=none"])
    log = rosout_watcher(ros, owned, "policy_server_node")
    publisher = weights_publisher(ros, owned)
    publisher.publish(weights_message(learner_of(seed=1), 1))
    wait_until(lambda: any("serving weights version 1" in text for text in log), 30, "version 1 served",
               spin_node=ros)
    publisher.publish(weights_message(learner_of(seed=2, config=SMALL.replace(hidden=32)), 2))
    wait_until(lambda: any("weights version 2" in text and "refused" in text for text in log), 30,
               "version 2 refused", spin_node=ros)
    clients = ActionClients(ros)
    answer = clients.ask([observation_request(np.zeros(OBSERVATION_SIZE))])[0]
    assert (answer.error, answer.policy_version) == ("", 1)
    publisher.publish(weights_message(learner_of(seed=3), 3))
    wait_until(lambda: any("serving weights version 3" in text for text in log), 30, "version 3 served",
               spin_node=ros)
    assert clients.ask([observation_request(np.zeros(OBSERVATION_SIZE))])[0].policy_version == 3
    clients.close()


def test_the_policy_server_drives_a_mapper_without_env_node(start_node, ros, owned, tmp_path):
    """drive:=true: after a reset, the mapper's steps come from the policy server's commands alone."""
    from mav_explore_msgs.msg import StepResult

    from mav_explore_mapper.client import MapperClient
    from mav_explore_mapper.interface import LOCKSTEP_QOS
    checkpoint = tmp_path / "model.pt"
    torch.save(policy_checkpoint(learner_of(seed=4), trail_steps=RULES.trail_steps), checkpoint)
    start_node("mapper_node", ["-p", "world:=rooms:seed=3"])
    start_node("policy_server_node", ["-p", f"checkpoint:={checkpoint}", "-p", "drive:=true"])
    results = []
    owned.append(ros.create_subscription(StepResult, "step_result", results.append, LOCKSTEP_QOS))
    client = MapperClient(ros, timeout=30.0)
    client.wait_ready()
    def endpoints(topic: str, info) -> set[str]:
        return {i.node_name for i in info(topic)}
    wait_until(lambda: "policy_server_node" in endpoints("/step_result", ros.get_subscriptions_info_by_topic)
               and "policy_server_node" in endpoints("/action", ros.get_publishers_info_by_topic),
               30, "the policy server on step_result and action", spin_node=ros)
    # The graph shows the server subscribed before the mapper's writer may have matched it: a reset's answer
    # (volatile, like every lockstep message) can pass it by. Then nothing is driven, and the test resets again.
    deadline = time.monotonic() + 60
    while True:
        episode = client.reset(seed=3).initial.episode_id
        driven = lambda: [r for r in results if r.episode_id == episode and r.step_id > 0]  # noqa: E731
        resend = time.monotonic() + 5.0
        wait_until(lambda: driven() or time.monotonic() > resend, 60, "a first driven step", spin_node=ros)
        if driven():
            break
        assert time.monotonic() < deadline, "the policy server drove no step after a reset"
    wait_until(lambda: any(r.step_id >= 20 for r in driven()), 60, "20 steps driven by the policy server",
               spin_node=ros)
    assert all(r.error == "" for r in driven())
    client.close()
