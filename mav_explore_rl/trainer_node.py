"""trainer_node: the DQN learner fed over ROS. Actors (env_node with send_transitions:=true) publish
TransitionBatch on `transitions`; the learner trains at its configured ratio of updates to environment steps and
publishes its policy as PolicyWeights on `policy_weights` (reliable, transient local: a policy server that starts
late gets the latest) at start and every `publish_every` updates. Checkpoints go to `output` as `mav-explore
train` writes them (checkpoint.pt, model.pt).

It paces its actors instead of losing their batches: after every batch it publishes TrainerProgress on
`trainer_progress` (how far it has taken each actor's stream, its steps, updates, skipped transitions and lost
batches), and an actor more than its `max_batches_ahead` ahead waits for it. Batches waiting to be taken queue
in the subscription (TRANSITIONS_QOS depth): keep actors x (max_batches_ahead + 1) within it.

Its learner settings are the LearnerConfig fields, their defaults the network `mav-explore train` trains; a preset
gives its changes: `trainer_node --ros-args --params-file config/trainer_thesis.yaml`.
"""
from __future__ import annotations

import array
import sys
import time
from pathlib import Path

import numpy as np
from mav_explore_msgs.msg import PolicyWeights, TrainerProgress, TransitionBatch
from rclpy.node import Node
from std_msgs.msg import Header

from mav_explore_mapper.config import MapperConfig
from mav_explore_rl.checkpoints import PolicyError
from mav_explore_rl.env_config import EnvConfig
from mav_explore_rl.interface import PROGRESS_QOS, PROGRESS_TOPIC, TRANSITIONS_QOS, TRANSITIONS_TOPIC, WEIGHTS_QOS, \
    WEIGHTS_TOPIC
from mav_explore_rl.learner_config import LearnerConfig
from mav_explore_rl.preprocessing import frame_channels
from mav_explore_rl.transitions import Records
from mav_explore_ros.runtime import StartupError, declare, declare_settings, spin_node

def batch_records(msg: TransitionBatch):
    corners = np.frombuffer(msg.corners, dtype=np.float64)
    return Records(np.frombuffer(msg.frames, dtype=np.uint8), np.frombuffer(msg.actions, dtype=np.int8),
                   np.frombuffer(msg.rewards, dtype=np.float32), np.frombuffer(msg.endings, dtype=np.uint8),
                   np.array(msg.collisions, dtype=bool),
                   (int(msg.frame_channels), int(msg.frame_height), int(msg.frame_width)),
                   np.frombuffer(msg.allowed, dtype=np.uint8) if len(msg.allowed) else None,  # none sent: all
                   int(msg.incarnation),
                   # (x, y) rows; an odd count is kept as it came, for the feeder to refuse
                   (corners.reshape(-1, 2) if corners.size % 2 == 0 else corners) if corners.size else None)


class TrainerNode(Node):
    def __init__(self) -> None:
        super().__init__("trainer_node")
        settings = declare_settings(self, LearnerConfig)
        output = declare(self, "output", "", "folder for checkpoint.pt and model.pt ('': none written)")
        self.publish_every = declare(self, "publish_every", 100, "updates between weight publications", 1, 10**9)
        self.checkpoint_every = declare(self, "checkpoint_every", 25_000,
                                        "environment steps between checkpoints (0: only at exit)", 0, 10**12)
        actors = declare(self, "actors", 8, "most actors (env_nodes) whose transitions are taken", 1, 1024)
        # what the actors' observations are made of: the environment's and the mapper's settings
        (frames,) = declare_settings(self, EnvConfig, only=("frames",)).values()
        mapper = declare_settings(self, MapperConfig, only=("submap_size", "resolution"))  # the trails' cells
        seed = declare(self, "seed", 0, "seed of the network and the replay sampling", 0, 2**31 - 1)
        threads = declare(self, "torch_threads", 1, "threads torch may use for updates", 1, 256)
        device = declare(self, "device", "cpu", "torch device of the updates: cpu, or cuda on a GPU learner host")
        # env_node's rules, which its models say they were trained under and missions serve them with
        rules = declare_settings(self, EnvConfig, only=("no_reverse", "trail_steps", "no_revisit_steps"))
        trail_steps = rules["trail_steps"]
        try:
            config = LearnerConfig(**settings)
        except ValueError as exc:
            raise StartupError(str(exc)) from exc
        # why: torch loads here, under the node's own signal handling, not at import (see main)
        import torch

        from mav_explore_rl.stream_trainer import StreamTrainer  # why: torch (the line above)
        if device not in ("cpu", "cuda") or (device == "cuda" and not torch.cuda.is_available()):
            raise StartupError(f"parameter 'device' must be cpu, or cuda where torch sees a GPU; got '{device}' "
                               f"(cuda available: {torch.cuda.is_available()})")
        torch.set_num_threads(threads)
        try:
            size = mapper["submap_size"]
            self.trainer = StreamTrainer(config, (frame_channels(trail_steps), size, size), frames, actors,
                                         self.publish_every, seed, rules["no_reverse"], trail_steps,
                                         rules["no_revisit_steps"], device, mapper["resolution"])
        except ValueError as exc:
            raise StartupError(f"trainer settings refused: {exc}") from exc
        self.output = Path(output) if output else None
        self.weights_pub = self.create_publisher(PolicyWeights, WEIGHTS_TOPIC, WEIGHTS_QOS)
        self.progress_pub = self.create_publisher(TrainerProgress, PROGRESS_TOPIC, PROGRESS_QOS)
        self.trainer_id = time.time_ns()  # tells its actors that a restarted trainer is another one
        self.create_subscription(TransitionBatch, TRANSITIONS_TOPIC, self._on_batch, TRANSITIONS_QOS)
        self._publish_weights()  # the untrained network: actors can ask a policy server at once
        self._publish_progress()  # actors send once they hear from a trainer

    def _on_batch(self, msg: TransitionBatch) -> None:
        trainer = self.trainer
        before = trainer.learner.steps
        lost = trainer.feeder.lost_batches
        try:
            due = trainer.ingest(int(msg.actor_id), int(msg.sequence), batch_records(msg))
        except PolicyError as exc:
            self.get_logger().error(str(exc), throttle_duration_sec=5.0)
            return
        self._publish_progress()
        if trainer.feeder.lost_batches != lost:
            per_actor = ", ".join(f"actor {actor}: {stream.lost_batches}"
                                  for actor, stream in trainer.feeder.streams().items() if stream.lost_batches)
            self.get_logger().warning(
                f"{trainer.feeder.lost_batches} batches lost so far ({per_actor} in their current runs), "
                f"{trainer.feeder.dropped} transitions skipped (an actor with max_batches_ahead:=-1, or more actors "
                "than the subscription's depth holds)", throttle_duration_sec=5.0)
        if due:
            self._publish_weights()
        every = self.checkpoint_every
        if self.output is not None and every and before // every != trainer.learner.steps // every:
            trainer.checkpoint(self.output)

    def _publish_progress(self) -> None:
        feeder, learner = self.trainer.feeder, self.trainer.learner
        streams = feeder.streams()
        self.progress_pub.publish(TrainerProgress(
            header=Header(stamp=self.get_clock().now().to_msg()), trainer_id=self.trainer_id,
            actor_ids=list(streams), incarnations=[s.incarnation for s in streams.values()],
            next_sequences=[s.next_sequence for s in streams.values()],
            actor_lost_batches=[s.lost_batches for s in streams.values()], steps=learner.steps,
            updates=learner.updates, skipped=feeder.dropped, lost_batches=feeder.lost_batches))

    def _publish_weights(self) -> None:
        trainer = self.trainer
        version, data = trainer.weights()
        msg = PolicyWeights(header=Header(stamp=self.get_clock().now().to_msg()), version=version,
                            format=PolicyWeights.FORMAT_DQN, steps=trainer.learner.steps)
        msg.data = array.array("B", data)  # a typed array is taken as it is; bytes would be checked one by one
        self.weights_pub.publish(msg)
        loss = f", loss {np.mean(trainer.losses):.4f}" if trainer.losses else ""
        self.get_logger().info(f"weights version {version}: {trainer.learner.steps} steps, "
                               f"{trainer.learner.updates} updates{loss}")

    def destroy_node(self) -> None:
        if self.output is not None:
            self.trainer.checkpoint(self.output)
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    # A signal only asks it to stop: an update is never cut in half (the checkpoint written at exit would hold a
    # half-made step), and a signal while torch loads ends the start at once instead of shutting the context
    # down under the learner being built.
    return spin_node(TrainerNode, args, own_signals=True)


if __name__ == "__main__":
    sys.exit(main())
