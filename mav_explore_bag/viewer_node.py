"""viewer_node: serves the running graph to the Foxglove app over the Foxglove WebSocket protocol, the way
foxglove_bridge does: every topic (or those listed in `topics`), new ones as they appear, advertised as a channel
with encoding `cdr` and the `ros2msg` schema the recorder writes into MCAP, and forwarded as the CDR bytes
received (never deserialized). A topic is subscribed on ROS only while a client subscribes to its channel, so
an idle viewer, or one whose client went away, costs the graph nothing. Bound to 127.0.0.1 unless `host` widens
it.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from functools import partial

import foxglove
from rclpy.node import Node
from rclpy.parameter import Parameter

from mav_explore_bag.definitions import UnknownMessageType, complete_definition, import_message_type
from mav_explore_bag.qos import subscription_profile
from mav_explore_ros.runtime import StartupError, declare, spin_node

MESSAGE_ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"
# What a ROS subscription keeps for a slow client: the SDK has its own per-client backlog, so a short queue here.
SUBSCRIPTION_DEPTH = 10


def forwardable(graph: list[tuple[str, list[str], int]], wanted: set[str]) -> dict[str, str]:
    """{topic: type} of the graph's topics to serve: those with a publisher (whose QoS a subscription can then
    match), of one type, and in `wanted` unless it is empty. `graph` lists (topic, types, publisher count)."""
    return {name: types[0] for name, types, publishers in graph
            if publishers and len(types) == 1 and (not wanted or name in wanted)}


@dataclass
class ServedTopic:
    type: str
    message_class: type
    channel: foxglove.Channel


class FoxgloveServer:
    """The WebSocket side, without ROS: one channel per served topic, opened and closed as topics come and go,
    and the raw bytes of a topic's messages logged on its channel."""

    def __init__(self, host: str, port: int, name: str = "mav_explore viewer_node"):
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        self.topics: dict[str, ServedTopic] = {}

    @property
    def port(self) -> int:
        return self.server.port

    def update(self, available: dict[str, str]) -> tuple[list[str], list[str], dict[str, str]]:
        """Serve exactly the topics of `available` ({topic: type}) whose definitions are installed. Returns the
        topics opened, those closed (gone, or retyped) and {topic: why} for those that cannot be served."""
        closed = [name for name, topic in self.topics.items() if available.get(name) != topic.type]
        for name in closed:
            self.topics.pop(name).channel.close()
        opened, refused = [], {}
        for name, type_name in available.items():
            if name in self.topics:
                continue
            try:
                message_class = import_message_type(type_name)
                schema = foxglove.Schema(name=type_name, encoding=SCHEMA_ENCODING,
                                         data=complete_definition(type_name).encode())
            except UnknownMessageType as exc:
                refused[name] = str(exc)
                continue
            channel = foxglove.Channel(name, schema=schema, message_encoding=MESSAGE_ENCODING, context=self.context)
            self.topics[name] = ServedTopic(type_name, message_class, channel)
            opened.append(name)
        return opened, closed, refused

    def watched(self) -> set[str]:
        """The served topics that some client subscribes to now."""
        return {name for name, topic in self.topics.items() if topic.channel.has_sinks()}

    def forward(self, topic: str, data: bytes, receive_time_ns: int) -> None:
        served = self.topics.get(topic)
        if served is not None:
            served.channel.log(data, log_time=receive_time_ns)

    def stop(self) -> None:
        for topic in self.topics.values():
            topic.channel.close()
        self.topics.clear()
        self.server.stop()


class ViewerNode(Node):
    def __init__(self) -> None:
        super().__init__("viewer_node")
        host = declare(self, "host", "127.0.0.1", "address to listen on (0.0.0.0: every interface)")
        port = declare(self, "port", 8765, "WebSocket port (0: any free port, logged)", 0, 65535)
        topics = declare(self, "topics", Parameter.Type.STRING_ARRAY, "topics to serve; empty: every topic")
        period = declare(self, "discovery_period", 0.5, "seconds between looks at the graph and the clients",
                         0.01, 60.0)
        self.wanted = {self.resolve_topic_name(t) for t in (topics or [])}
        try:
            self.server = FoxgloveServer(host, port)
        except (RuntimeError, ValueError, OSError) as exc:
            raise StartupError(f"parameter 'host' / 'port': cannot listen on {host}:{port}: {exc}") from exc
        self._skipped: set[str] = set()
        self._forwarding: dict[str, object] = {}
        self.create_timer(period, self.refresh)
        self.refresh()
        self.get_logger().info(f"serving {', '.join(sorted(self.wanted)) or 'every topic'} on "
                               f"ws://{host}:{self.server.port}")

    def refresh(self) -> None:
        """Follow the graph (channels for new topics, none for gone ones) and the clients (a ROS subscription
        for each topic a client watches, none for the others)."""
        graph = [(name, types, self.count_publishers(name)) for name, types in self.get_topic_names_and_types()]
        available = {n: t for n, t in forwardable(graph, self.wanted).items() if n not in self._skipped}
        opened, closed, refused = self.server.update(available)
        if opened or closed:
            self.get_logger().debug(f"channels opened: {opened}, closed: {closed}")
        for name, why in refused.items():  # said once: a refused topic is not offered again
            self._skipped.add(name)
            self.get_logger().warning(f"not serving '{name}': {why}")
        watched = self.server.watched()
        for name in [n for n in self._forwarding if n not in watched or n in closed]:
            self.destroy_subscription(self._forwarding.pop(name))
            self.get_logger().debug(f"stopped forwarding {name}")
        for name in watched - set(self._forwarding):
            self._subscribe(name)
            self.get_logger().debug(f"forwarding {name}")

    def _subscribe(self, name: str) -> None:
        offered = [info.qos_profile for info in self.get_publishers_info_by_topic(name)]
        self._forwarding[name] = self.create_subscription(
            self.server.topics[name].message_class, name, partial(self._on_message, name),
            subscription_profile(offered, SUBSCRIPTION_DEPTH), raw=True)

    def _on_message(self, topic: str, data: bytes) -> None:
        self.server.forward(topic, data, self.get_clock().now().nanoseconds)

    def destroy_node(self) -> None:
        self.server.stop()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return spin_node(ViewerNode, args)


if __name__ == "__main__":
    sys.exit(main())
