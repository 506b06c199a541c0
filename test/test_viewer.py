"""viewer_node as the Foxglove app meets it: a WebSocket client speaking the Foxglove protocol (subprotocol
foxglove.sdk.v1) sees the graph's topics advertised as `cdr` channels with the recorder's `ros2msg` schemas,
subscribes, and decodes the bytes it gets with mcap-ros2-support's decoder (not ROS's own); a client that goes
away mid-stream costs the node nothing; new topics are picked up; it listens on loopback; it exits on SIGTERM."""
from __future__ import annotations

import json
import re
import signal
import struct
import time

import pytest
from conftest import REPO, wait_until

from mav_explore_bag.definitions import DELIMITER, UnknownMessageType, complete_definition, import_message_type
from mav_explore_bag.viewer_node import FoxgloveServer, forwardable
from mav_explore_mapper.client import MapperClient

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01  # the binary opcode of a message: uint32 subscription id, uint64 receive time, payload
TIMEOUT_S = 30.0


class FoxgloveClient:
    """The protocol as the app speaks it: channels from advertise/unadvertise, subscriptions by id, messages
    decoded with the advertised schema."""

    def __init__(self, port: int):
        from websockets.sync.client import connect
        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=TIMEOUT_S)
        self.channels: dict[str, dict] = {}  # topic -> advertised channel
        self.server_info = None
        self._subscribed: dict[int, str] = {}  # subscription id -> topic
        self.messages: dict[str, list] = {}  # topic -> decoded messages (payloads, for those in `undecoded`)
        self.undecoded: set[str] = set()
        self.statuses: list[dict] = []

    def receive(self, timeout: float = 0.05) -> bool:
        """Take one frame if one comes within `timeout`; False if none did."""
        try:
            frame = self.ws.recv(timeout=timeout)
        except TimeoutError:
            return False
        if isinstance(frame, bytes):
            assert frame[0] == MESSAGE_DATA, f"unexpected binary opcode {frame[0]}"
            subscription, _receive_time = struct.unpack_from("<IQ", frame, 1)
            topic = self._subscribed[subscription]
            payload = frame[13:]
            self.messages.setdefault(topic, []).append(
                payload if topic in self.undecoded else self._decode(self.channels[topic], payload))
            return True
        message = json.loads(frame)
        if message["op"] == "serverInfo":
            self.server_info = message
        elif message["op"] == "advertise":
            self.channels.update({c["topic"]: c for c in message["channels"]})
        elif message["op"] == "unadvertise":
            gone = set(message["channelIds"])
            self.channels = {t: c for t, c in self.channels.items() if c["id"] not in gone}
        elif message["op"] == "status":
            self.statuses.append(message)
            refused = re.fullmatch(r"Unknown channel ID: (\d+)", message["message"])
            if refused:
                # foxglove-sdk 0.30.3 sends a new channel's advertisement before it records the channel as
                # advertised to this client (ConnectedClient::advertise_channels), so a subscription sent the
                # instant the advertisement arrives can be refused; the app's answer is to ask again.
                self.subscribe(*(t for t, c in self.channels.items() if c["id"] == int(refused.group(1))))
        return True

    @staticmethod
    def _decode(channel: dict, payload: bytes):
        from mcap.records import Schema
        from mcap_ros2.decoder import DecoderFactory
        schema = Schema(id=channel["id"], name=channel["schemaName"], encoding=channel["schemaEncoding"],
                        data=channel["schema"].encode())
        return DecoderFactory().decoder_for(channel["encoding"], schema)(payload)

    def wait(self, condition, what: str, timeout: float = TIMEOUT_S, between=lambda: None):
        """Take frames until `condition()`; `between()` runs when no frame came (to drive the graph)."""
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}; channels: "
                                     f"{sorted(self.channels)}, statuses: {self.statuses}, messages: "
                                     f"{ {t: len(m) for t, m in self.messages.items()} }")
            if not self.receive():
                between()

    def subscribe(self, *topics: str, decode: bool = True) -> None:
        """`decode=False` keeps the payloads as they came: mcap-ros2-support's parser refuses the names rosidl gives
        an action's types ('Explore_FeedbackMessage': no underscore allowed), which the app's parser takes."""
        if not topics:
            return
        if not decode:
            self.undecoded.update(topics)
        subscriptions = []
        for topic in topics:
            subscription = len(self._subscribed) + 1
            self._subscribed[subscription] = topic
            subscriptions.append({"id": subscription, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def __enter__(self) -> "FoxgloveClient":
        self.ws.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.ws.__exit__(*exc)


def viewer_port(process) -> int:
    """The port a viewer started with port:=0 says it serves on."""
    def logged():
        found = re.search(r"on ws://127\.0\.0\.1:(\d+)", process.output())
        return int(found.group(1)) if found else None
    deadline = time.monotonic() + TIMEOUT_S
    while (port := logged()) is None:
        assert process.proc.poll() is None, f"viewer_node exited:\n{process.output()}"
        assert time.monotonic() < deadline, f"viewer_node never said its port:\n{process.output()}"
        time.sleep(0.05)
    return port


def start_viewer(start_node, *params: str):
    process = start_node("viewer_node", ["-p", "port:=0", "-p", "discovery_period:=0.1", *params])
    return process, viewer_port(process)


def forwarding(ros, topic: str) -> bool:
    """Whether viewer_node holds a ROS subscription on `topic` (it does only while a client watches it)."""
    return any(info.node_name == "viewer_node" for info in ros.get_subscriptions_info_by_topic(topic))


def wait_forwarding(client: FoxgloveClient, ros, viewer, *topics: str) -> None:
    """Wait until viewer_node holds a ROS subscription on every one of `topics`, taking the client's frames
    meanwhile (a subscription the server refused is asked again only when its status is read)."""
    import rclpy

    def spin():
        assert viewer.proc.poll() is None, f"viewer_node exited:\n{viewer.output()}"
        rclpy.spin_once(ros, timeout_sec=0.05)
    client.wait(lambda: all(forwarding(ros, t) for t in topics), f"viewer_node subscribing to {topics}", between=spin)


@pytest.fixture
def mapper(start_node, ros):
    start_node("mapper_node", ["-p", "world:=rooms:seed=2", "-p", "map_period:=0.2"])
    client = MapperClient(ros, timeout=TIMEOUT_S)
    client.wait_ready()
    client.reset(seed=1)
    yield client
    client.close()


def test_forwardable_serves_published_topics_of_one_type_within_the_list():
    graph = [("/map", ["nav_msgs/msg/OccupancyGrid"], 1), ("/action", ["mav_explore_msgs/msg/ActionCommand"], 0),
             ("/mixed", ["std_msgs/msg/Bool", "std_msgs/msg/UInt32"], 2),
             ("/pose", ["geometry_msgs/msg/PoseStamped"], 1)]
    assert forwardable(graph, set()) == {"/map": "nav_msgs/msg/OccupancyGrid",
                                         "/pose": "geometry_msgs/msg/PoseStamped"}
    assert forwardable(graph, {"/pose", "/action"}) == {"/pose": "geometry_msgs/msg/PoseStamped"}


def test_the_server_core_advertises_and_withdraws_channels_without_ros():
    server = FoxgloveServer("127.0.0.1", 0)
    try:
        opened, closed, refused = server.update({"/pose": "geometry_msgs/msg/PoseStamped",
                                                 "/odd": "no_such_pkg/msg/Thing"})
        assert opened == ["/pose"] and closed == [] and "no_such_pkg" in refused["/odd"]
        with FoxgloveClient(server.port) as client:
            client.wait(lambda: "/pose" in client.channels, "/pose advertised")
            assert client.server_info["op"] == "serverInfo"
            assert client.ws.subprotocol == SUBPROTOCOL
            client.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 99, "channelId": 999}]}))
            client.wait(lambda: client.statuses, "the refusal of an unknown channel")
            # The words the client's retry looks for (a changed wording would silently end the retries).
            assert client.statuses[0]["message"] == "Unknown channel ID: 999", client.statuses
            client.subscribe("/pose")
            wait_until_watched = time.monotonic() + TIMEOUT_S
            while server.watched() != {"/pose"}:
                assert time.monotonic() < wait_until_watched, "the subscription never reached the server"
                client.receive()
            from geometry_msgs.msg import PoseStamped
            from rclpy.serialization import serialize_message
            sent = PoseStamped()
            sent.header.frame_id = "map"
            sent.pose.position.x = 1.5
            server.forward("/pose", serialize_message(sent), 123)
            client.wait(lambda: client.messages.get("/pose"), "the /pose message")
            received = client.messages["/pose"][0]
            assert received.header.frame_id == "map" and received.pose.position.x == 1.5
            assert server.update({}) == ([], ["/pose"], {})
            client.wait(lambda: "/pose" not in client.channels, "/pose withdrawn")
    finally:
        server.stop()


def test_a_foxglove_client_sees_the_graph_with_its_schemas_and_decodes_real_messages(start_node, ros, mapper):
    viewer, port = start_viewer(start_node)
    with FoxgloveClient(port) as client:
        mission = ("/step_result", "/map", "/pose", "/esdf_submap", "/collision", "/new_voxels")
        client.wait(lambda: set(mission) <= set(client.channels), "the mapper's topics advertised")
        for topic in mission:
            channel = client.channels[topic]
            assert channel["encoding"] == "cdr" and channel["schemaEncoding"] == "ros2msg"
            assert channel["schema"] == complete_definition(channel["schemaName"]), topic
        assert client.channels["/step_result"]["schemaName"] == "mav_explore_msgs/msg/StepResult"
        client.subscribe("/step_result", "/map")
        wait_forwarding(client, ros, viewer, "/step_result")
        answers = {}

        def step():
            result = mapper.step(2)
            answers[result.step_id] = result

        client.wait(lambda: client.messages.get("/step_result") and client.messages.get("/map"),
                    "a step result and the map", between=step)
        for seen in client.messages["/step_result"]:
            answer = answers[seen.step_id]
            assert (seen.episode_id, seen.new_voxels, seen.known_voxels) == (answer.episode_id, answer.new_voxels,
                                                                             answer.known_voxels)
            assert seen.coverage == pytest.approx(answer.coverage)
            assert seen.submap.width == 128 and len(seen.submap.esdf) == 128 * 128
        grid = client.messages["/map"][-1]
        assert grid.header.frame_id == "map" and grid.info.width > 0
        assert len(grid.data) == grid.info.width * grid.info.height


def defined_fields(schema: str) -> dict[str, list[str]]:
    """{type name ('' for the schema's own type): its field names, in order} of a `ros2msg` schema, every field type
    that is not primitive checked to have a definition of the name the field gives it (or that name with its
    'msg' namespace, as .msg files leave it out)."""
    sections = schema.split(DELIMITER + "\n")
    named = {"": sections[0]} | {s.split("\n", 1)[0][len("MSG: "):]: s.split("\n", 1)[1] for s in sections[1:]}
    fields = {}
    for name, text in named.items():
        fields[name] = []
        for line in text.splitlines():
            tokens = line.split("#", 1)[0].split()
            if len(tokens) < 2 or "=" in line.split("#", 1)[0]:
                continue  # a comment, a blank line or a constant
            fields[name].append(tokens[1])
            field_type = re.sub(r"(<=\d+)?(\[[^\]]*\])?$", "", tokens[0])
            if "/" in field_type:
                package, rest = field_type.split("/", 1)
                assert {field_type, f"{package}/msg/{rest}"} & set(named), f"{name}: no definition of {field_type}"
    return fields


def test_action_feedback_and_status_types_have_complete_schemas_from_the_action_file():
    """What an action server publishes (on <action>/_action/feedback and /status) is served like any topic: the
    type is found and its schema names every type it uses, with the fields the generated classes have."""
    from mav_explore_msgs.action import Explore
    for type_name in ("mav_explore_msgs/action/Explore_FeedbackMessage", "action_msgs/msg/GoalStatusArray"):
        fields = defined_fields(complete_definition(type_name))
        for name, names in fields.items():
            message_class = import_message_type(name or type_name)
            assert names == list(message_class.get_fields_and_field_types()), (type_name, name)
    assert import_message_type("mav_explore_msgs/action/Explore_FeedbackMessage") is Explore.Impl.FeedbackMessage
    assert import_message_type("mav_explore_msgs/action/Explore_Goal") is Explore.Goal
    fields = defined_fields(complete_definition("mav_explore_msgs/action/Explore_FeedbackMessage"))
    assert fields[""] == ["goal_id", "feedback"]
    assert fields["mav_explore_msgs/action/Explore_Feedback"] == list(Explore.Feedback.get_fields_and_field_types())
    with pytest.raises(UnknownMessageType, match="not one of an action's message types"):
        import_message_type("mav_explore_msgs/action/Explore_Nonsense")


def test_a_mission_s_action_feedback_and_status_reach_a_client(start_node, ros, mapper):
    from action_msgs.msg import GoalStatus
    from mav_explore_msgs.action import Explore
    from rclpy.action import ActionClient
    from rclpy.serialization import deserialize_message
    feedback_topic, status_topic = "/explore/_action/feedback", "/explore/_action/status"
    start_node("explore_node", ["-p", "agent:=frontier"])
    viewer, port = start_viewer(start_node)
    explore = ActionClient(ros, Explore, "explore")
    try:
        with FoxgloveClient(port) as client:
            client.wait(lambda: {feedback_topic, status_topic} <= set(client.channels), "the action's topics")
            for topic in (feedback_topic, status_topic):
                channel = client.channels[topic]
                assert channel["encoding"] == "cdr" and channel["schemaEncoding"] == "ros2msg"
                assert channel["schema"] == complete_definition(channel["schemaName"]), topic
            assert client.channels[feedback_topic]["schemaName"] == "mav_explore_msgs/action/Explore_FeedbackMessage"
            client.subscribe(feedback_topic, decode=False)
            client.subscribe(status_topic)
            wait_forwarding(client, ros, viewer, feedback_topic, status_topic)
            wait_until(explore.server_is_ready, TIMEOUT_S, "the explore action server", spin_node=ros)
            sent = explore.send_goal_async(Explore.Goal(max_steps=20, global_planner="frontier"))
            wait_until(sent.done, TIMEOUT_S, "the goal's answer", spin_node=ros)
            goal_id = list(sent.result().goal_id.uuid)

            def spin():
                import rclpy
                rclpy.spin_once(ros, timeout_sec=0.05)
            client.wait(lambda: client.messages.get(feedback_topic) and any(
                s.status == GoalStatus.STATUS_SUCCEEDED for m in client.messages.get(status_topic, [])
                for s in m.status_list), "the mission's feedback and its end in the status", between=spin)
            feedback = [deserialize_message(p, Explore.Impl.FeedbackMessage) for p in client.messages[feedback_topic]]
            assert all(list(f.goal_id.uuid) == goal_id for f in feedback)
            assert 1 <= feedback[-1].feedback.steps <= 20 and feedback[-1].feedback.state
            assert any(list(s.goal_info.goal_id.uuid) == goal_id for m in client.messages[status_topic]
                       for s in m.status_list)
        assert "not serving" not in viewer.output(), viewer.output()
    finally:
        explore.destroy()


def test_a_client_that_leaves_mid_stream_costs_the_node_nothing(start_node, ros, mapper):
    viewer, port = start_viewer(start_node)
    with FoxgloveClient(port) as leaving:
        leaving.wait(lambda: "/step_result" in leaving.channels, "/step_result advertised")
        leaving.subscribe("/step_result")
        leaving.wait(lambda: leaving.messages.get("/step_result"), "a first step result",
                     between=lambda: mapper.step(1))
        leaving.ws.socket.close()  # gone without a closing handshake, as a killed app or a dropped network is
    # The mapper goes on publishing into the dead connection; the node drops its subscription once no one
    # watches, and goes on serving the next client.
    for action in (0, 1, 2, 3):
        mapper.step(action)
    wait_until(lambda: not forwarding(ros, "/step_result"), TIMEOUT_S, "viewer_node unsubscribing", spin_node=ros,
               process=viewer)
    with FoxgloveClient(port) as staying:
        staying.wait(lambda: "/step_result" in staying.channels, "/step_result advertised again")
        staying.subscribe("/step_result")
        staying.wait(lambda: len(staying.messages.get("/step_result", [])) >= 3, "step results for the next client",
                     between=lambda: mapper.step(2))
        assert viewer.proc.poll() is None, viewer.output()
        assert "Traceback" not in viewer.output(), viewer.output()


def test_only_listed_topics_are_served_and_new_ones_picked_up_as_they_come_and_go(start_node, ros):
    from std_msgs.msg import String
    viewer, port = start_viewer(start_node, "-p", "topics:=[/late]")
    with FoxgloveClient(port) as client:
        client.wait(lambda: client.server_info, "the server info")
        other = ros.create_publisher(String, "/other", 10)
        late = ros.create_publisher(String, "/late", 10)
        client.wait(lambda: "/late" in client.channels, "/late advertised once it appeared")
        assert set(client.channels) == {"/late"}
        client.subscribe("/late")
        wait_forwarding(client, ros, viewer, "/late")
        client.wait(lambda: client.messages.get("/late"), "a /late message",
                    between=lambda: (late.publish(String(data="hello")), other.publish(String(data="not this"))))
        assert {m.data for m in client.messages["/late"]} == {"hello"}
        ros.destroy_publisher(late)
        client.wait(lambda: "/late" not in client.channels, "/late withdrawn once its publisher left")
        ros.destroy_publisher(other)


def listening_addresses(port: int) -> set[str]:
    """The local addresses of the TCP sockets listening on `port` (from /proc/net/tcp and tcp6)."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as lines:
            for line in list(lines)[1:]:
                local, _, state = line.split()[1:4]
                address, hex_port = local.split(":")
                if state == "0A" and int(hex_port, 16) == port:  # 0A: LISTEN
                    found.add(address)
    return found


def test_it_listens_on_loopback_only_and_exits_within_2_s_of_sigterm_while_serving(start_node, ros, mapper):
    viewer, port = start_viewer(start_node)
    assert listening_addresses(port) == {"0100007F"}  # 127.0.0.1, little-endian hex
    with FoxgloveClient(port) as client:
        client.wait(lambda: "/step_result" in client.channels, "/step_result advertised")
        client.subscribe("/step_result")
        client.wait(lambda: client.messages.get("/step_result"), "a step result", between=lambda: mapper.step(3))
        assert viewer.stop(signal.SIGTERM, timeout=2.0) <= 2.0, viewer.output()
        assert viewer.proc.returncode == 0, viewer.output()


def test_the_shipped_layout_shows_the_mission_s_topics_and_real_step_result_fields():
    """config/foxglove_layout.json (the app's layout export format) names only topics the graph publishes, plots
    only fields StepResult has, and places every panel it configures."""
    from mav_explore_msgs.msg import StepResult

    from mav_explore_mapper import interface
    from mav_explore_missions.interface import MARKERS_TOPIC, PATH_TOPIC
    layout = json.loads((REPO / "config" / "foxglove_layout.json").read_text())
    panels = layout["configById"]

    def placed(tree) -> set[str]:
        return {tree} if isinstance(tree, str) else placed(tree["first"]) | placed(tree["second"])

    assert placed(layout["layout"]) == set(panels)
    scene = panels["3D!map"]["topics"]
    assert set(scene) == {"/" + interface.MAP_TOPIC, "/" + interface.POSE_TOPIC, "/" + PATH_TOPIC,
                          "/" + MARKERS_TOPIC}
    assert panels["3D!map"]["followTf"] == interface.FRAME_ID
    assert panels["Image!observation"]["imageMode"]["imageTopic"] == "/observation"  # env_node's images
    plotted = [path["value"] for panel in panels.values() for path in panel.get("paths", [])]
    assert plotted and all(p.startswith("/" + interface.STEP_RESULT_TOPIC + ".") for p in plotted)
    fields = StepResult.get_fields_and_field_types()
    assert {p.split(".", 1)[1] for p in plotted} == {"coverage", "coverage_connected", "collision"} <= set(fields)


def test_a_port_already_taken_is_refused_at_start_up(start_node):
    import socket
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        viewer = start_node("viewer_node", ["-p", f"port:={taken.getsockname()[1]}"], wait=False)
        assert viewer.proc.wait(timeout=TIMEOUT_S) == 2, viewer.output()
    assert "parameter 'host' / 'port': cannot listen on 127.0.0.1:" in viewer.output()
    assert "Address already in use" in viewer.output()
