"""What a new user met (issue 28), each as the user met it, against real node processes: a reset sent again while
the mapper builds its world, `ros topic hz` on a topic gone quiet, a viewer client that offers only
foxglove.websocket.v1, `bag export` of a bag whose first episodes were only reset, mission.launch.xml with the
frontier agent, Ctrl-C of a mapper under traffic, and the hidden names of `ros topic list` / `service list`."""
from __future__ import annotations

import json
import signal
import time

import numpy as np
import pytest
from conftest import wait_until
from test_launch import LAUNCH, STARTUP_TIMEOUT_S, graph_name, start_launch, stop_launch
from test_ros_cli import TIMEOUT_S, background, cli_subscriptions, command, mapper, run_all  # noqa: F401 (fixtures)
from test_viewer import start_viewer

from mav_explore_cli.launch import parse_arguments, read_launch_file
from mav_explore_mapper.client import MapperClient


# ---- 4: a reset is idempotent ----

def test_a_reset_resent_while_the_mapper_builds_its_world_flies_the_same_spawn(start_node, ros, monkeypatch):
    """A reset that changes the world takes the mapper a while (building the world and its ground truth); the
    client sends an unanswered request again. One reset call must start one episode, with the seed a single
    reset takes: the node's next one (-1), not one further for every copy sent."""
    start_node("mapper_node", ["-p", "world:=rooms:seed=3", "-p", "seed:=5"])  # its start-up episode takes seed 5
    client = MapperClient(ros, timeout=120.0)
    try:
        client.wait_ready()
        sent = []
        call_async = client._reset_client.call_async
        monkeypatch.setattr(client._reset_client, "call_async", lambda request: sent.append(request) or
                            call_async(request))
        monkeypatch.setattr(MapperClient, "RESEND_S", 0.01)  # far less than a world takes to build
        flown = client.reset(seed=-1, world="rooms:seed=4,width=60,height=40")
        assert len(sent) >= 2, "the reset was answered before it was sent again: nothing was tested"
        assert len({request.request_id for request in sent}) == 1  # every copy is the same request
        assert flown.success, flown.message
        assert flown.message.startswith("episode 2, seed 6, world 'rooms:seed=4,width=60,height=40'"), flown.message
        assert (flown.initial.episode_id, flown.seed, flown.world) == (2, 6, "rooms:seed=4,width=60,height=40")
        monkeypatch.undo()
        after = client.reset(seed=-1)  # ...and the copies left the sequence where one reset leaves it
        assert (after.initial.episode_id, after.seed) == (3, 7), after.message
        # The same seed in the same world is the same spawn, however many copies were sent.
        again = client.reset(seed=6, world="rooms:seed=4,width=60,height=40")
        assert (again.initial.pose.position.x, again.initial.pose.position.y) == (
            flown.initial.pose.position.x, flown.initial.pose.position.y)
    finally:
        client.close()


# ---- 6: hz says when the topic has gone quiet ----

def test_hz_says_no_new_messages_once_the_topic_stops_instead_of_the_old_rate(background, ros, mapper):
    hz = background("topic", "hz", "/step_result")
    wait_until(lambda: cli_subscriptions(ros, "/step_result") == 1, TIMEOUT_S, "hz subscribing", spin_node=ros)
    steps = []
    hz.wait_output("average rate:", ros, between=lambda: steps.append(mapper.step(len(steps) % 4)))
    # The mapper is quiet now: within a report or two hz must say so, and print no rate after that.
    deadline = time.monotonic() + 60.0
    while "no new messages" not in hz.output().rsplit("average rate:", 1)[1]:
        assert hz.proc.poll() is None, hz.err.read_text()
        assert time.monotonic() < deadline, f"hz still reports a rate for a quiet topic:\n{hz.output()[-600:]}"
        import rclpy
        rclpy.spin_once(ros, timeout_sec=0.1)
    quiet = hz.output().rsplit("average rate:", 1)[1].split("no new messages", 1)[1]
    hz.wait_output(quiet + "no new messages", ros)  # one more report, and it says the same
    assert "average rate:" not in hz.output().rsplit("average rate:", 1)[1]
    hz.proc.send_signal(signal.SIGINT)
    assert hz.wait() == 0, hz.err.read_text()


# ---- 7: the viewer serves clients that speak the protocol's older name ----

def test_the_viewer_serves_a_client_offering_only_foxglove_websocket_v1_and_names_what_it_wants(start_node, ros,
                                                                                                mapper):
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect
    viewer, port = start_viewer(start_node)
    with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.websocket.v1"], open_timeout=30.0) as ws:
        assert ws.subprotocol == "foxglove.websocket.v1"
        ops, channels = [], {}
        deadline = time.monotonic() + 30.0
        while "/step_result" not in channels:
            assert time.monotonic() < deadline, f"no /step_result advertised: {ops}"
            message = json.loads(ws.recv(timeout=30.0))
            ops.append(message["op"])
            channels.update({c["topic"]: c for c in message.get("channels", [])})
        assert ops[0] == "serverInfo" and channels["/step_result"]["schemaName"] == "mav_explore_msgs/msg/StepResult"
    with pytest.raises(InvalidStatus) as refused:
        connect(f"ws://127.0.0.1:{port}", subprotocols=["ros.rosbridge.v2"], open_timeout=30.0)
    assert refused.value.response.status_code == 400
    said = bytes(refused.value.response.body).decode()
    assert "foxglove.sdk.v1" in said and "foxglove.websocket.v1" in said and "offered: ros.rosbridge.v2" in said
    wait_until(lambda: "ros.rosbridge.v2" in viewer.output(), 30.0, "the refusal logged", spin_node=ros,
               process=viewer)
    assert "foxglove.sdk.v1" in viewer.output().split("ros.rosbridge.v2", 1)[1].splitlines()[0]


# ---- 8: an episode with nothing after its reset was not explored ----

def test_bag_export_draws_only_the_episodes_that_were_explored(tmp_path):
    """The mapper's start-up step result (episode 1, step 0) and a reset followed by another reset (episode 2)
    are in every recording of a mission; only episode 3 moved."""
    import subprocess

    from rclpy.serialization import serialize_message
    from std_msgs.msg import Header

    from mav_explore_bag.writer import BagWriter
    from mav_explore_cli.processes import ros2_run_path
    from mav_explore_mapper.commands import StepOutput
    from mav_explore_mapper.ros_messages import occupancy_grid_message, step_result_message

    def answer(episode: int, step: int):
        output = StepOutput(step, np.zeros((8, 8), np.float32), np.ones((8, 8), np.uint8), (0.0, 0.0), 0.2, 2.0,
                            3, False, (1.0 + 0.5 * step, 2.0, 0.0), 10 + step, 0.1 * step)
        return step_result_message(output, episode, Header())

    results = [answer(1, 0), answer(2, 0), *(answer(3, step) for step in range(6))]
    grid = occupancy_grid_message(np.ones((20, 20), np.uint8), (0.0, 0.0), 0.2, Header(frame_id="map"))
    writer = BagWriter(tmp_path / "bag")
    writer.add_topic("/step_result", "mav_explore_msgs/msg/StepResult", "")
    writer.add_topic("/map", "nav_msgs/msg/OccupancyGrid", "")
    for time_ns, message in enumerate(results):
        writer.write("/step_result", serialize_message(message), time_ns)
    writer.write("/map", serialize_message(grid), len(results))
    writer.close()

    def export(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([ros2_run_path("mav-explore"), "bag", "export", str(tmp_path / "bag"), *args],
                              capture_output=True, text=True, timeout=300)

    done = export("--output", str(tmp_path / "out"))
    assert done.returncode == 0, done.stdout + done.stderr
    assert sorted(p.name for p in (tmp_path / "out").glob("trajectory_episode_*.png")) == ["trajectory_episode_3.png"]
    report = json.loads(done.stdout[done.stdout.index("{"):])
    assert report["episodes"] == [3] and report["not_explored"] == [1, 2]
    assert len((tmp_path / "out" / "mission.csv").read_text().splitlines()) == 1 + len(results)  # every row kept
    only_reset = export("--output", str(tmp_path / "one"), "--episode", "1")
    assert only_reset.returncode == 1 and "episode 1 has no steps after its reset" in only_reset.stdout, \
        only_reset.stdout


# ---- 13: the frontier agent's mission starts no policy server ----

def test_mission_launch_with_the_frontier_agent_starts_no_policy_server(tmp_path, ros):
    path = LAUNCH / "mission.launch.xml"
    assert "policy_server_node" in [n.executable for n in read_launch_file(path, parse_arguments([]))]  # dqn
    launcher = start_launch(tmp_path, path, ["agent:=frontier"])
    try:
        wanted = {("mapper_node", "/"), ("explore_node", "/")}
        wait_until(lambda: wanted <= set(ros.get_node_names_and_namespaces()), STARTUP_TIMEOUT_S,
                   f"{sorted(wanted)} on the graph", spin_node=ros, process=launcher)
        # The launcher starts the file's nodes in order and says so: explore_node, the last, has been started.
        assert "[launch] explore_node started" in launcher.output()
        assert "policy_server_node" not in launcher.output()
        assert "policy_server_node" not in {name for name, _ in ros.get_node_names_and_namespaces()}
    finally:
        stop_launch(launcher)
    assert [graph_name(n) for n in read_launch_file(path, parse_arguments(["agent:=random"]))] == [
        ("mapper_node", "/"), ("explore_node", "/")]
    assert ("policy_server_node", "/uav1") in [graph_name(n) for n in read_launch_file(
        path, parse_arguments(["agent:=dqn", "namespace:=uav1"]))]


# ---- 14: Ctrl-C under traffic ----

def test_ctrl_c_of_a_mapper_under_traffic_prints_no_error(start_node, ros):
    mapper_node = start_node("mapper_node", ["-p", "world:=rooms:seed=3", "-p", "map_period:=0.05"])
    client = MapperClient(ros, timeout=120.0)
    try:
        client.reset()  # answered (sent again until it is): the mapper has matched this process's endpoints
        client.step(0)  # the node answers steps: it is spinning
        for _ in range(500):  # a burst, so that the node is stepping and publishing when the signal comes
            client.send(len(client._results) % 4)
        wait_until(lambda: len(client._results) >= 20, 60.0, "the mapper answering the burst", spin_node=ros)
        mapper_node.proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 10.0
        while mapper_node.proc.poll() is None and time.monotonic() < deadline:
            client.send(0)  # traffic goes on until it has exited
        assert mapper_node.proc.wait(timeout=10.0) == 0, mapper_node.output()
        mapper_node.wait_output()
        assert "after shutdown" not in mapper_node.output() and "context is invalid" not in mapper_node.output(), \
            mapper_node.output()[-2000:]
        assert "Traceback" not in mapper_node.output(), mapper_node.output()[-2000:]
    finally:
        client.close()


# ---- 15: hidden names, as ros2 lists them ----

def test_lists_hide_hidden_names_unless_asked_and_services_include_the_parameter_services(ros, mapper):
    from mav_explore_msgs.action import Explore
    from rclpy.action import ActionServer
    server = ActionServer(ros, Explore, "explore", lambda goal: Explore.Result())  # /explore/_action/* on the graph
    try:
        topics, all_topics, services, all_services = run_all(
            command("topic", "list", "--spin-time", "10"),
            command("topic", "list", "--include-hidden-topics", "--spin-time", "10"),
            command("service", "list", "--spin-time", "10"),
            command("service", "list", "--include-hidden-services", "--spin-time", "10"))
        for done in (topics, all_topics, services, all_services):
            assert done.returncode == 0, done.stderr
        assert "/step_result" in topics.stdout.split() and "/explore/_action/feedback" not in topics.stdout
        assert not [t for t in topics.stdout.split() if "/_" in t], topics.stdout
        assert {"/step_result", "/explore/_action/feedback", "/explore/_action/status"} <= set(all_topics.stdout.split())
        assert {"/reset", "/mapper_node/get_parameters", "/mapper_node/set_parameters"} <= set(services.stdout.split())
        assert "/explore/_action/send_goal" not in services.stdout
        assert {"/reset", "/mapper_node/get_parameters", "/explore/_action/send_goal"} <= set(
            all_services.stdout.split())
        assert services.stdout.split() == sorted(services.stdout.split())
    finally:
        server.destroy()
