"""recorder_node: records serialized messages of a list of topics, or of every topic of the graph (new ones,
namespaced robots' included, picked up as they appear), into a rosbag2-compatible MCAP bag.

On SIGINT or SIGTERM it finishes the open file (summary and index) and metadata.yaml before exiting. A write
that fails (a full disk) stops the recording with an error; the bag keeps everything written before.
"""
from __future__ import annotations

import sys
import time
from functools import partial
from pathlib import Path

from rclpy.node import Node
from rclpy.parameter import Parameter

from mav_explore_bag.definitions import UnknownMessageType, import_message_type
from mav_explore_bag.interface import RECORDER_NODE
from mav_explore_bag.qos import profiles_to_yaml, subscription_profile
from mav_explore_bag.writer import COMPRESSION, BagWriteError, BagWriter
from mav_explore_ros.runtime import StartupError, declare, spin_node


def default_output() -> str:
    return str(Path("bags") / time.strftime("mav_explore_%Y_%m_%d-%H_%M_%S"))


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__(RECORDER_NODE)
        output = declare(self, "output", "", "bag folder (default: a new time-stamped folder under bags/)")
        topics = declare(self, "topics", Parameter.Type.STRING_ARRAY, "topics to record; empty: every topic")
        max_bytes = declare(self, "max_bag_size", 0, "start a new file past this many bytes (0: never)", 0, 2**62)
        max_seconds = declare(self, "max_bag_duration", 0.0, "start a new file after this many seconds (0: never)",
                              0.0, 1e9)
        chunk_size = declare(self, "chunk_size", 1 << 20, "MCAP chunk size in bytes (a crash loses at most one)",
                             1024, 1 << 30)
        compression = declare(self, "compression", "lz4", f"chunk compression: {', '.join(COMPRESSION)}")
        period = declare(self, "discovery_period", 0.5, "seconds between looks for new topics", 0.01, 60.0)
        self.waiting = declare(self, "wait_for_topics", False, "with 'topics': subscribe once every one of them "
                               "has a publisher, and keep nothing until every one has delivered a message")
        try:
            self.writer = BagWriter(Path(output or default_output()), max_bytes, max_seconds, chunk_size,
                                    compression)
        except (ValueError, OSError) as exc:
            raise StartupError(f"parameter 'output' / 'compression': {exc}") from exc
        self.wanted = {self.resolve_topic_name(t) for t in (topics or [])}
        # Topics that have not delivered yet; while any is left, nothing is kept. A publisher matches a new
        # reader only some time after the reader sees it, so subscribing at once is not enough to start whole.
        self._silent = set(self.wanted) if self.waiting else set()
        self._recorded: dict[str, object] = {}
        self._skipped: set[str] = set()
        self.failed = False
        self.received = 0
        self.create_timer(period, self.discover)
        self.discover()
        what = ", ".join(sorted(self.wanted)) if self.wanted else "every topic"
        self.get_logger().info(f"recording {what} into '{self.writer.folder}'")

    def discover(self) -> None:
        if self.failed:
            return
        if self.waiting and self.wanted:
            missing = sorted(t for t in self.wanted if not self.get_publishers_info_by_topic(t))
            if missing:
                self.get_logger().info(f"waiting for {', '.join(missing)}", throttle_duration_sec=5.0)
                return
            self.waiting = False
            self.get_logger().info("every topic has a publisher: recording starts once each has delivered")
        for name, types in self.get_topic_names_and_types():
            if name in self._recorded or name in self._skipped or (self.wanted and name not in self.wanted):
                continue
            offered = [info.qos_profile for info in self.get_publishers_info_by_topic(name)]
            if not offered:
                continue  # no publisher yet, so no QoS to match: look again later
            try:
                message_type = import_message_type(types[0])
                self.writer.add_topic(name, types[0], profiles_to_yaml(offered))
            except UnknownMessageType as exc:
                self._skipped.add(name)
                self.get_logger().warning(f"not recording '{name}': {exc}")
                continue
            self._recorded[name] = self.create_subscription(
                message_type, name, partial(self._on_message, name), subscription_profile(offered), raw=True)

    def activity(self) -> int:
        """Messages taken so far: while it grows after a signal, the recorder keeps draining."""
        return self.received

    def _on_message(self, topic: str, data: bytes) -> None:
        self.received += 1
        if self.failed:
            return
        if self._silent:
            self._silent.discard(topic)
            if self._silent:
                return
            self.get_logger().info("every topic has delivered: recording")
        try:
            self.writer.write(topic, data, self.get_clock().now().nanoseconds)
        except BagWriteError as exc:
            self.failed = True
            self.get_logger().error(f"{exc}: recording stopped; the bag keeps what was written before")
            for subscription in self._recorded.values():
                self.destroy_subscription(subscription)
            self._finish()

    def _finish(self) -> None:
        try:
            self.writer.close()
        except BagWriteError as exc:
            self.get_logger().error(str(exc))
        counts = {t.name: t.count for t in self.writer.topics.values()}
        self.get_logger().info(f"bag '{self.writer.folder}': {sum(counts.values())} messages on "
                               f"{len(counts)} topics")

    def destroy_node(self) -> None:
        self._finish()
        super().destroy_node()


# After a signal, messages already on their way are still written until none came for this long.
DRAIN_S = 0.5  # on a loaded machine deliveries stall for a few hundred ms; the 1 s cap still bounds the exit


def main(args: list[str] | None = None) -> int:
    return spin_node(RecorderNode, args, drain_s=DRAIN_S)


if __name__ == "__main__":
    sys.exit(main())
