"""viewer_node: serves the running graph to the Foxglove app over the Foxglove WebSocket protocol, the way
foxglove_bridge does: every topic (or those listed in `topics`), new ones as they appear, advertised as a channel
with encoding `cdr` and the `ros2msg` schema the recorder writes into MCAP, and forwarded as the CDR bytes
received (never deserialized). A topic is subscribed on ROS only while a client subscribes to its channel, so
an idle viewer, or one whose client went away, costs the graph nothing. Bound to 127.0.0.1 unless `host` widens
it.

The SDK's server (foxglove-sdk 0.30) accepts only the subprotocols foxglove.sdk.v1 and foxglove.sdk.v1.1, and
refuses clients that offer only the older name of the same protocol, foxglove.websocket.v1 (Lichtblick, older
Foxglove Studio builds), with "HTTP 400: Missing expected sec-websocket-protocol header". So the port is served by
a small front that passes each connection to the SDK's server (on a loopback port of its own): a handshake that
offers only foxglove.websocket.v1 is passed on as foxglove.sdk.v1 (the same messages under a new name, as
Foxglove says) and answered with foxglove.websocket.v1; one that offers neither is refused with HTTP 400 naming
the subprotocols served, and logged with what it offered.
"""
from __future__ import annotations

import asyncio
import socket
import sys
import threading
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
SDK_SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.sdk.v1.1")  # what the SDK's server accepts
OLD_SUBPROTOCOL = "foxglove.websocket.v1"  # the same protocol's older name
SUBPROTOCOL_HEADER = b"sec-websocket-protocol"
MAX_HANDSHAKE = 65536  # bytes of request head read before a connection is refused
HANDSHAKE_S = 10.0


def _header_values(head: bytes, header: bytes) -> list[str]:
    """The comma-separated values of every `header` (lower case) line of a request (or response) head, in order."""
    values = []
    for line in head.split(b"\r\n")[1:]:
        name, sep, value = line.partition(b":")
        if sep and name.strip().lower() == header:
            values += [v.strip() for v in value.decode("latin-1").split(",") if v.strip()]
    return values


def _with_protocol(head: bytes, protocol: str) -> bytes:
    """`head` with its Sec-WebSocket-Protocol header(s) replaced by one naming `protocol`."""
    lines = head.split(b"\r\n")
    kept = [line for line in lines[:1]] + [line for line in lines[1:] if line and
                                            line.partition(b":")[0].strip().lower() != SUBPROTOCOL_HEADER]
    return b"\r\n".join(kept + [b"Sec-WebSocket-Protocol: " + protocol.encode(), b"", b""])


def refusal(offered: list[str]) -> bytes:
    body = (f"This is a Foxglove WebSocket server: offer the subprotocol {SDK_SUBPROTOCOLS[0]} (or "
            f"{OLD_SUBPROTOCOL}) in the Sec-WebSocket-Protocol header; offered: "
            f"{', '.join(offered) or 'none'}\n").encode()
    return (b"HTTP/1.1 400 Bad Request\r\nContent-Type: text/plain\r\nConnection: close\r\n"
            b"Content-Length: " + str(len(body)).encode() + b"\r\n\r\n" + body)


class SubprotocolFront:
    """Listens on (host, port) and passes each connection to `upstream` (a loopback port), byte for byte, after
    its handshake: one offering only foxglove.websocket.v1 is renamed on the way (request and answer), one
    offering no Foxglove subprotocol is refused (`warn` is told why). Runs its asyncio loop in a thread."""

    def __init__(self, host: str, port: int, upstream: int, warn=lambda text: None):
        self.upstream, self.warn = upstream, warn
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.socket = socket.socket(family, socket.SOCK_STREAM)
        try:
            self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.socket.bind((host, port))  # here, so that a taken port is an OSError naming it, at start-up
            self.socket.listen(64)
        except OSError:
            self.socket.close()
            raise
        self.port = self.socket.getsockname()[1]
        self.loop = asyncio.new_event_loop()
        self._connections: set[asyncio.Task] = set()
        started = threading.Event()
        self.thread = threading.Thread(target=self._run, args=(started,), name="foxglove-front", daemon=True)
        self.thread.start()
        started.wait()

    def _run(self, started: threading.Event) -> None:
        asyncio.set_event_loop(self.loop)

        async def serve():
            self.server = await asyncio.start_server(self._connection, sock=self.socket)
            started.set()
        self.loop.run_until_complete(serve())
        self.loop.run_forever()

    async def _connection(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._connections.add(asyncio.current_task())
        upstream_writer = None
        try:
            try:
                head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), HANDSHAKE_S)
            except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, asyncio.TimeoutError, OSError):
                return
            offered = _header_values(head, SUBPROTOCOL_HEADER)
            renamed = OLD_SUBPROTOCOL in offered and not any(p in offered for p in SDK_SUBPROTOCOLS)
            upgrade = "websocket" in [v.lower() for v in _header_values(head, b"upgrade")]
            if upgrade and not renamed and not any(p in offered for p in SDK_SUBPROTOCOLS):
                self.warn(f"a client offering the subprotocols {offered or '(none)'} was refused: this server "
                          f"speaks {SDK_SUBPROTOCOLS[0]} (or {OLD_SUBPROTOCOL})")
                writer.write(refusal(offered))
                await writer.drain()
                return
            upstream_reader, upstream_writer = await asyncio.open_connection("127.0.0.1", self.upstream)
            upstream_writer.write(_with_protocol(head, SDK_SUBPROTOCOLS[0]) if renamed else head)
            if renamed:
                answer = await asyncio.wait_for(upstream_reader.readuntil(b"\r\n\r\n"), HANDSHAKE_S)
                if SDK_SUBPROTOCOLS[0] in _header_values(answer, SUBPROTOCOL_HEADER):
                    answer = _with_protocol(answer, OLD_SUBPROTOCOL)
                writer.write(answer)
            await asyncio.gather(self._pipe(reader, upstream_writer), self._pipe(upstream_reader, writer))
        except (OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, asyncio.TimeoutError):
            pass
        finally:
            for w in (writer, upstream_writer):
                if w is not None:
                    w.close()
            self._connections.discard(asyncio.current_task())

    @staticmethod
    async def _pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while data := await reader.read(1 << 16):
                writer.write(data)
                await writer.drain()
        except OSError:
            pass
        finally:
            writer.close()  # the other direction ends too: its reader sees the end

    def stop(self) -> None:
        async def close():
            self.server.close()
            for task in list(self._connections):
                task.cancel()
            await asyncio.gather(*self._connections, return_exceptions=True)
        if self.thread.is_alive():
            asyncio.run_coroutine_threadsafe(close(), self.loop).result(timeout=2.0)
            self.loop.call_soon_threadsafe(self.loop.stop)
            self.thread.join(timeout=2.0)
        self.socket.close()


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

    def __init__(self, host: str, port: int, name: str = "mav_explore viewer_node", warn=lambda text: None):
        """Listens on (host, port) through a SubprotocolFront; `warn` is told of refused clients."""
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=name, host="127.0.0.1", port=0, context=self.context)
        try:
            self.front = SubprotocolFront(host, port, self.server.port, warn)
        except BaseException:
            self.server.stop()
            raise
        self.topics: dict[str, ServedTopic] = {}

    @property
    def port(self) -> int:
        return self.front.port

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
        self.front.stop()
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
            self.server = FoxgloveServer(host, port, warn=self.get_logger().warning)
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
