"""replay_node: publishes a bag back onto its topics with the recorded timing (scaled by `rate`), optionally in
a loop, for a subset of topics and from an offset, with the recorded QoS (latched topics such as `map` stay
transient local). A damaged bag plays what can be read and reports the rest; a file that is not MCAP at all is
refused at start (exit code 2); topics of message types that are not installed here are listed and skipped.
It exits when the bag is done (unless it loops).

Command topics (every mav_explore_msgs/ActionCommand topic, and those listed in `commands`) are not played unless
they are asked for by name in `topics` or with `play_commands`: replayed into a running graph, a recorded command
would make a live mapper move again."""
from __future__ import annotations

import sys
import time

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter

from mav_explore_bag.definitions import UnknownMessageType, import_message_type
from mav_explore_bag.qos import profile_from_yaml
from mav_explore_bag.reader import MAGIC, BagReader
from mav_explore_ros.runtime import StartupError, declare, spin_node

COMMAND_TYPES = {"mav_explore_msgs/msg/ActionCommand"}


class ReplayNode(Node):
    def __init__(self) -> None:
        super().__init__("replay_node")
        bag = declare(self, "bag", "", "bag folder or .mcap file to play")
        self.rate = declare(self, "rate", 1.0, "playback speed factor", 0.01, 1000.0)
        self.loop = declare(self, "loop", False, "start again at the end")
        topics = declare(self, "topics", Parameter.Type.STRING_ARRAY, "topics to play; empty: all")
        self.start_offset = declare(self, "start_offset", 0.0, "seconds into the bag to start at", 0.0, 1e9)
        self.waiting = declare(self, "wait_for_subscribers", False,
                               "start only once every played topic has a subscriber (none is missed)")
        extra_commands = declare(self, "commands", Parameter.Type.STRING_ARRAY,
                                 "more topics that carry commands (ActionCommand topics always do)")
        play_commands = declare(self, "play_commands", False, "play command topics too")
        if not bag:
            raise StartupError("parameter 'bag' is required: the bag folder or .mcap file to play")
        try:
            self.reader = BagReader(bag)
        except FileNotFoundError as exc:
            raise StartupError(f"parameter 'bag': {exc}") from exc
        for file in self.reader.files:
            if file.is_file() and not _starts_with_magic(file):
                raise StartupError(f"parameter 'bag': '{file}' is not an MCAP file (it does not start with MCAP's "
                                   "magic bytes): give a bag folder or a .mcap file of recorder_node")
        wanted = set(topics or [])
        commands = set(extra_commands or [])
        self.publishers_by_topic = {}
        held_back = []
        for name, info in self.reader.topics().items():
            if wanted and name not in wanted:
                continue
            if (info.type in COMMAND_TYPES or name in commands) and not (play_commands or name in wanted):
                held_back.append(name)
                continue
            try:
                message_type = import_message_type(info.type)
            except UnknownMessageType as exc:
                self.get_logger().warning(f"not playing '{name}': {exc}")
                continue
            self.publishers_by_topic[name] = self.create_publisher(
                message_type, name, profile_from_yaml(info.offered_qos_profiles))
        self.played = 0
        self._start_pass()
        self.create_timer(0.001, self._play_due)
        if held_back:
            self.get_logger().info(f"not playing command topics {', '.join(sorted(held_back))} (name them in "
                                   "'topics' or set play_commands:=true to play them)")
        self.get_logger().info(f"playing {len(self.publishers_by_topic)} topics of '{bag}' at x{self.rate}")

    def _start_pass(self) -> None:
        self._messages = self.reader.messages(set(self.publishers_by_topic))
        self._next = next(self._messages, None)
        self._bag_start = self._next.log_time_ns if self._next else 0
        while self._next is not None and self._next.log_time_ns - self._bag_start < self.start_offset * 1e9:
            self._next = next(self._messages, None)
        self._wall_start = time.monotonic()
        self._offset_ns = self.start_offset * 1e9

    def _play_due(self) -> None:
        if self.waiting:
            if not all(p.get_subscription_count() for p in self.publishers_by_topic.values()):
                return
            self.waiting = False
            self._start_pass()
        elapsed_ns = (time.monotonic() - self._wall_start) * 1e9 * self.rate + self._offset_ns
        while self._next is not None and self._next.log_time_ns - self._bag_start <= elapsed_ns:
            self.publishers_by_topic[self._next.topic].publish(self._next.data)
            self.played += 1
            self._next = next(self._messages, None)
        if self._next is None:
            for problem in self.reader.problems:
                self.get_logger().warning(f"bag damaged: {problem}")
            if self.loop:
                self._start_pass()
                return
            for publisher in self.publishers_by_topic.values():
                publisher.wait_for_all_acked(Duration(seconds=2.0))  # reliable readers get the last ones too
            self.get_logger().info(f"replay finished: {self.played} messages published")
            self.context.try_shutdown()


def _starts_with_magic(file) -> bool:
    with open(file, "rb") as stream:
        return stream.read(len(MAGIC)) == MAGIC


def main(args: list[str] | None = None) -> int:
    return spin_node(ReplayNode, args)


if __name__ == "__main__":
    sys.exit(main())
