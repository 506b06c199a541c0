"""The platform: executables where `ros2 run` looks, message round trips between processes, colcon discovery,
clean exits on signals, and DDS traffic that never leaves loopback."""
from __future__ import annotations

import ipaddress
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from importlib.metadata import distribution
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import REPO, publish_until, ros2_run_path, wait_until

PEER = [sys.executable, str(Path(__file__).with_name("echo_peer.py"))]
SILENT_MAPPER = [sys.executable, str(Path(__file__).with_name("silent_mapper.py"))]
STUCK_PEER = [sys.executable, str(Path(__file__).with_name("stuck_peer.py"))]


def console_scripts() -> list[str]:
    return sorted(e.name for e in distribution("mav_explore").entry_points if e.group == "console_scripts")


def node_executables() -> list[str]:
    return [name for name in console_scripts() if name.endswith("_node")]


def test_every_executable_is_where_ros2_run_looks_and_runs():
    from ament_index_python.packages import get_package_share_directory, get_packages_with_prefixes
    packages = get_packages_with_prefixes()
    assert {"mav_explore", "mav_explore_msgs"} <= set(packages)
    assert Path(get_package_share_directory("mav_explore"), "package.xml").is_file()
    assert "mapper_node" in console_scripts() and "mav-explore" in console_scripts()
    for name in console_scripts():
        path = ros2_run_path(name)
        assert Path(path).resolve() == Path(sys.executable).with_name(name).resolve()
    help_text = subprocess.run([ros2_run_path("mav-explore"), "--help"], capture_output=True, text=True, check=True)
    assert "bench" in help_text.stdout


@pytest.fixture
def node_arguments(tmp_path):
    """What each node needs to start and keep running: the replay a bag to loop, the recorder a folder."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from mav_explore_bag.writer import BagWriter
    writer = BagWriter(tmp_path / "bag")
    writer.add_topic("/chatter", "std_msgs/msg/String", "")
    writer.write("/chatter", serialize_message(String(data="hello")), 1)
    writer.close()
    return {"replay_node": ["-p", f"bag:={tmp_path / 'bag'}", "-p", "loop:=true"],
            "recorder_node": ["-p", f"output:={tmp_path / 'recorded'}"]}


# rclpy declares these on every node; every other parameter is the node's own.
ROS_OWN_PARAMETERS = {"use_sim_time", "start_type_description_service"}
# One value per node that differs from its shipped config file (the defaults): only the file can have set it.
CONFIG_CHANGES = {"env_node": {"seed": 7, "timeout": 12.5}, "mapper_node": {"seed": 5, "map_period": 0.5},
                  "recorder_node": {"chunk_size": 65536, "compression": "zstd"}, "replay_node": {"rate": 2.5},
                  "trainer_node": {"publish_every": 50, "seed": 3},
                  "policy_server_node": {"wall_threshold": 200.0, "torch_threads": 2},
                  "explore_node": {"max_steps": 1234, "agent": "frontier"},
                  "sim_robot_node": {"speed": 3.0, "seed": 2}, "viewer_node": {"port": 0, "discovery_period": 0.2}}


def call_service(ros, kind, name: str, requests: list, what: str, timeout: float = 60.0) -> list:
    """Call a service of another process from the probe node, one request after the other; the responses. A
    request unanswered for 2 s is sent again (all of these are idempotent): a response can be lost while the
    server's reply writer has not matched the new client yet."""
    client = ros.create_client(kind, name)
    try:
        wait_until(client.service_is_ready, timeout, f"service '{name}'", spin_node=ros)
        responses = []
        for request in requests:
            deadline = time.monotonic() + timeout
            while True:
                future, resend = client.call_async(request), min(time.monotonic() + 2.0, deadline)
                wait_until(lambda: future.done() or time.monotonic() > resend, timeout, what, spin_node=ros)
                if future.done():
                    break
                client.remove_pending_request(future)
                assert time.monotonic() < deadline, f"no answer on '{name}' within {timeout} s: {what}"
            assert future.result() is not None, f"{what}: {future.exception()}"
            responses.append(future.result())
        return responses
    finally:
        ros.destroy_client(client)


def parameters_of(ros, node: str, names: list[str]) -> dict:
    """The values a running node holds, read back through its `get_parameters` service (None: declared without
    a value, which the service answers with no value at all)."""
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python
    responses = call_service(ros, GetParameters, f"/{node}/get_parameters",
                             [GetParameters.Request(names=[name]) for name in names], f"{node}'s parameters")
    return {name: parameter_value_to_python(r.values[0]) if r.values else None for name, r in zip(names, responses)}


def ros_arguments_as_values(arguments: list[str]) -> dict:
    """{name: value} of the `-p name:=value` arguments, values parsed as YAML the way ROS parses them."""
    return {name: yaml.safe_load(value) for flag, pair in zip(arguments, arguments[1:]) if flag == "-p"
            for name, value in [pair.split(":=", 1)]}


def in_start_order(names: list[str]) -> list[str]:
    """The mapper first: env_node drives it, and answers its own services between the mapper's answers."""
    return sorted(names, key=lambda name: name != "mapper_node")


def test_nodes_run_from_the_ament_index_with_their_config_files(start_node, ros, node_arguments, tmp_path):
    """Each node runs with a copy of its config file in which one value or more is changed, and holds every value
    of that file (what the command line sets on top of it excepted) once it runs."""
    assert set(CONFIG_CHANGES) == set(node_executables())
    for name in in_start_order(node_executables()):
        config = REPO / "config" / f"{name}.yaml"
        assert config.is_file(), f"config/{name}.yaml is missing"
        shipped = yaml.safe_load(config.read_text())[name]["ros__parameters"]
        assert all(shipped[key] != value for key, value in CONFIG_CHANGES[name].items()), "not a change"
        changed = tmp_path / f"{name}.yaml"
        changed.write_text(yaml.safe_dump({name: {"ros__parameters": {**shipped, **CONFIG_CHANGES[name]}}}))
        arguments = node_arguments.get(name, [])
        process = start_node(name, ["--params-file", str(changed), *arguments])
        expected = {**shipped, **CONFIG_CHANGES[name], **ros_arguments_as_values(arguments)}
        held = parameters_of(ros, name, sorted(expected))
        assert process.proc.poll() is None, process.output()
        wrong = {key: (held[key], value) for key, value in expected.items()
                 if held[key] != value or type(held[key]) is not type(value)}
        assert not wrong, f"{name}: (held, in the file) {wrong}"
        if name != "mapper_node":  # the mapper stays for env_node, the others need not load the machine
            process.stop()


def test_parameters_of_every_node_but_the_mapper_are_read_only(start_node, ros, node_arguments):
    """A change of any of their parameters, to a valid value of its type, is refused naming the parameter, and
    the value stays."""
    from rcl_interfaces.srv import DescribeParameters, ListParameters, SetParameters
    from rclpy.parameter import Parameter
    start_node("mapper_node")  # env_node's mapper: without one, its steps wait (and its services with them)
    for name in ("env_node", "recorder_node", "replay_node", "trainer_node", "policy_server_node", "explore_node",
                 "sim_robot_node"):
        process = start_node(name, node_arguments.get(name, []))
        listed = call_service(ros, ListParameters, f"/{name}/list_parameters", [ListParameters.Request()],
                              f"{name}'s parameter names")[0].result.names
        names = sorted(set(listed) - ROS_OWN_PARAMETERS)
        assert len(names) >= 5, listed
        descriptors = call_service(ros, DescribeParameters, f"/{name}/describe_parameters",
                                   [DescribeParameters.Request(names=names)], f"{name}'s descriptors")[0].descriptors
        before = parameters_of(ros, name, names)
        changes = []
        for descriptor in descriptors:
            kind, value = Parameter.Type(descriptor.type), before[descriptor.name]
            new = {Parameter.Type.BOOL: lambda: not value, Parameter.Type.INTEGER: lambda: value + 1,
                   Parameter.Type.DOUBLE: lambda: value + 0.5, Parameter.Type.STRING: lambda: value + "_changed",
                   Parameter.Type.STRING_ARRAY: lambda: [*(value or []), "/changed"]}[kind]()
            changes.append(Parameter(descriptor.name, kind, new).to_parameter_msg())
        results = call_service(ros, SetParameters, f"/{name}/set_parameters",
                               [SetParameters.Request(parameters=changes)], f"{name}'s answer to a change")[0].results
        assert len(results) == len(changes)
        for change, result in zip(changes, results):
            assert not result.successful, f"{name} took a change of '{change.name}'"
            assert re.search(rf"read-only parameter: {re.escape(change.name)}\b", result.reason), result.reason
        assert parameters_of(ros, name, names) == before, f"{name} changed a refused parameter"
        process.stop()  # (env_node drives the mapper: it need not load the machine while the others are asked)


def filled(kind, rng):
    """A message of `kind` with every field set to something other than its default."""
    from mav_explore_msgs.msg import ActionCommand, LocalMap, StepResult
    if kind is LocalMap:
        msg = LocalMap(resolution=0.2, width=4, height=3)
        msg.header.frame_id = "map"
        msg.origin.x, msg.origin.y = -1.5, 2.25
        msg.esdf = rng.normal(size=12).astype(np.float32).tolist()
        msg.occupancy = rng.integers(0, 3, size=12).astype(np.uint8).tolist()
        return msg
    if kind is ActionCommand:
        return ActionCommand(step_id=2**40 + 3, action=ActionCommand.LEFT, magnitude=0.75)
    msg = StepResult(episode_id=7, step_id=11, new_voxels=42, collision=True, known_voxels=1000, coverage=0.5,
                     error="none")
    msg.submap = filled(LocalMap, rng)
    msg.pose.position.x, msg.pose.orientation.w = 3.5, 1.0
    return msg


def fields_equal(a, b) -> bool:
    if hasattr(a, "get_fields_and_field_types"):
        return all(fields_equal(getattr(a, f), getattr(b, f)) for f in a.get_fields_and_field_types())
    if isinstance(a, float):
        # float32 fields come back rounded to float32
        return math.isnan(b) if math.isnan(a) else math.isclose(a, b, rel_tol=1e-7)
    return list(a) == list(b) if hasattr(a, "__len__") and not isinstance(a, str) else a == b


def test_every_message_and_service_round_trips_through_another_process(start_node, ros):
    from mav_explore_msgs.msg import ActionCommand, LocalMap, StepResult
    from mav_explore_msgs.srv import ResetEpisode
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    start_node("echo_peer", command=PEER)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    rng = np.random.default_rng(5)
    assert (LocalMap.UNKNOWN, LocalMap.FREE, LocalMap.OCCUPIED) == (0, 1, 2)
    assert (ActionCommand.UP, ActionCommand.DOWN, ActionCommand.RIGHT, ActionCommand.LEFT) == (0, 1, 2, 3)
    for kind in (LocalMap, ActionCommand, StepResult):
        name = kind.__name__
        received = []
        sub = ros.create_subscription(kind, f"roundtrip/{name}/echo", received.append, qos)
        pub = ros.create_publisher(kind, f"roundtrip/{name}", qos)
        wait_until(lambda: pub.get_subscription_count() and sub.get_publisher_count(), 20, f"{name} peers",
                   spin_node=ros)
        sent = filled(kind, rng)
        publish_until(pub, sent, lambda: received, 20, f"{name} echo", spin_node=ros)
        assert fields_equal(sent, received[0]), name
        ros.destroy_subscription(sub)
        ros.destroy_publisher(pub)
    client = ros.create_client(ResetEpisode, "roundtrip/reset")
    wait_until(client.service_is_ready, 20, "roundtrip/reset", spin_node=ros)
    future = client.call_async(ResetEpisode.Request(seed=9, world="rooms:seed=3"))
    wait_until(future.done, 10, "reset response", spin_node=ros)
    response = future.result()
    assert (response.success, response.message, response.initial.step_id) == (True, "9:rooms:seed=3", 9)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_every_node_exits_within_3_s_of_a_signal(start_node, ros, sig, node_arguments):
    """Exit code 0: a node that the signal's default action killed (-sig) did not clean up."""
    assert {"mapper_node", "env_node", "recorder_node", "replay_node"} <= set(node_executables())
    for name in node_executables():
        # A name of its own: the node found on the graph is the one started here, never one of an earlier test
        # (a node killed there can stay listed by DDS for a minute after its process is gone).
        unique = f"{name}_exit_{sig.name.lower()}"
        process = start_node(name, [*node_arguments.get(name, []), "-r", f"__node:={unique}"], node_name=unique)
        seconds = process.stop(sig, timeout=3.0)
        assert seconds <= 3.0, f"{name} did not exit within 3 s of {sig.name}:\n{process.output()}"
        assert process.proc.returncode == 0, f"{name} exited with {process.proc.returncode}:\n{process.output()}"
        if name == "recorder_node":  # it finished the bag before exiting
            assert Path(node_arguments[name][1].split(":=", 1)[1], "metadata.yaml").is_file()


def test_an_actor_waiting_for_a_reset_answer_exits_at_once_on_sigterm(start_node, ros):
    """A mapper that takes the reset request and never answers it (stuck, or dying while DDS still lists it):
    env_node, waiting within its 60 s timeout, ends the wait on SIGTERM instead of resending until the timeout."""
    mapper = start_node("silent_mapper", command=SILENT_MAPPER)
    actor = start_node("env_node", ["-p", "timeout:=60.0"])
    wait_until(lambda: "reset request received" in mapper.output(), 60, "env_node's reset request", spin_node=ros,
               process=actor)
    seconds = actor.stop(signal.SIGTERM, timeout=5.0)
    assert seconds <= 2.0, f"env_node took {seconds} s to exit on SIGTERM:\n{actor.output()}"
    assert actor.proc.returncode == 0, actor.output()


def test_a_node_stuck_in_a_callback_is_ended_after_a_signal_showing_where_it_hung(start_node, ros):
    """Whatever a node is doing, it does not outlive a signal by more than runtime.EXIT_LIMIT_S: then it ends
    with exit code 1 and the stacks of its threads, the stuck callback's among them."""
    peer = start_node("stuck_peer", command=STUCK_PEER)
    wait_until(lambda: "stuck in a callback" in peer.output(), 60, "the stuck callback", spin_node=ros, process=peer)
    seconds = peer.stop(signal.SIGTERM, timeout=15.0)
    assert seconds < 15.0 and peer.proc.returncode == 1, (seconds, peer.proc.returncode, peer.output())
    assert "Timeout" in peer.output() and 'stuck_peer.py", line' in peer.output(), peer.output()


TRIES_TO_CATCH_A_START = 5


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_trainer_node_given_a_signal_while_starting_exits_quietly_and_fast(start_node, ros, sig):
    """A signal as soon as trainer_node is on the graph, while it is still building its learner (importing
    torch): exit code 0 within 3 s, and nothing said about a context that is no longer valid."""
    # A name of its own, as above: a trainer_node still listed from an earlier test would let the signal come
    # before this one is on the graph, before it has any handler. The start lasts about a second after the node
    # is listed, and on a loaded machine this process may see the listing later than that: such a try says
    # nothing about a signal while starting, and the next (a bounded few) is made.
    for attempt in range(TRIES_TO_CATCH_A_START):
        unique = f"trainer_node_starting_{sig.name.lower()}_{attempt}"
        trainer = start_node("trainer_node", ["-r", f"__node:={unique}"], node_name=unique)
        seconds = trainer.stop(sig, timeout=10.0)
        output = trainer.output()
        if "weights version 1" not in output:
            break
    assert "weights version 1" not in output, f"the trainer had started already in {attempt + 1} tries"
    assert seconds <= 3.0 and trainer.proc.returncode == 0, (seconds, trainer.proc.returncode, output)
    assert "Error" not in output and "Traceback" not in output, output


def test_ctrl_c_pressed_again_while_policy_server_node_starts_or_stops_exits_quietly(start_node, ros):
    """An impatient user: Ctrl-C as soon as policy_server_node is on the graph (it is still importing torch and
    loading its model), then again and again until it has gone. The later signals must not interrupt the clean-up
    that the first one started: the exit code is the first signal's (0) and no traceback is printed."""
    server = start_node("policy_server_node")
    deadline = time.monotonic() + 30.0
    signals = 0
    while server.proc.poll() is None and time.monotonic() < deadline:
        server.proc.send_signal(signal.SIGINT)
        signals += 1
        try:
            server.proc.wait(timeout=0.002)  # a fresh Ctrl-C every few ms: some land in the clean-up
        except subprocess.TimeoutExpired:
            pass
    seconds_left = deadline - time.monotonic()
    server.stop()
    output = server.output()
    assert signals >= 2 and seconds_left > 0, (signals, output)
    assert "Traceback" not in output and "KeyboardInterrupt" not in output, output
    assert server.proc.returncode == 0, (server.proc.returncode, output)


def test_dds_traffic_stays_on_loopback(start_node, ros, tmp_path):
    """Every datagram the mapper sends, discovery included, goes to 127.0.0.0/8 or ::1."""
    from mav_explore_mapper.client import MapperClient
    if shutil.which("strace") is None:
        pytest.fail("strace is missing: `make setup` installs it")
    log = tmp_path / "strace.log"
    process = start_node("mapper_node", prefix=["strace", "-f", "-e", "trace=sendto,sendmsg,sendmmsg", "-o",
                                                 str(log)])
    client = MapperClient(ros)
    client.wait_ready(20)
    client.reset(seed=1)
    for action in range(4):
        assert client.step(action).error == ""
    # strace detaches on SIGINT and would leave the node running: signal the traced node itself, by its PID.
    children = Path(f"/proc/{process.pid}/task/{process.pid}/children").read_text().split()
    assert len(children) == 1, children
    os.kill(int(children[0]), signal.SIGINT)
    process.proc.wait(timeout=10)
    text = log.read_text()
    v4 = re.findall(r'inet_addr\("([0-9.]+)"\)', text)
    v6 = re.findall(r'inet_pton\(AF_INET6, "([0-9a-f:.]+)"', text)
    assert v4, "strace saw no IPv4 datagrams: the capture did not work"
    outside = {a for a in v4 + v6 if not ipaddress.ip_address(a).is_loopback}
    assert not outside, f"DDS sent to addresses off this machine: {sorted(outside)}"


def test_colcon_discovers_both_packages_in_dependency_order(tmp_path):
    colcon = Path(sys.executable).with_name("colcon")
    result = subprocess.run([str(colcon), "list", "--paths", ".", "mav_explore_msgs", "--topological-order"],
                            cwd=REPO, capture_output=True, text=True, env={**os.environ, "COLCON_LOG_PATH": str(tmp_path)})
    assert result.returncode == 0, result.stderr
    rows = [line.split("\t") for line in result.stdout.strip().splitlines()]
    assert [(name, kind) for name, _, kind in rows] == [("mav_explore_msgs", "(ros.ament_cmake)"),
                                                      ("mav_explore", "(ros.ament_python)")]


def test_colcon_builds_both_packages_as_a_ros_user_would(tmp_path):
    """`colcon build --paths . mav_explore_msgs` on a copy of the sources puts every executable where ros2 run
    looks in the colcon install space."""
    source = tmp_path / "src"
    shutil.copytree(REPO, source, ignore=shutil.ignore_patterns(".venv", "build", "install", "log", ".git",
                                                                  "demo_output", "bags", "__pycache__"))
    colcon = Path(sys.executable).with_name("colcon")
    result = subprocess.run([str(colcon), "build", "--paths", ".", "mav_explore_msgs", "--cmake-args",
                             f"-DPython3_EXECUTABLE={sys.executable}", "-DBUILD_TESTING=OFF"],
                            cwd=source, capture_output=True, text=True, timeout=600,
                            env={**os.environ, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"})
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    install = source / "install"
    assert (install / "mav_explore_msgs" / "share" / "mav_explore_msgs" / "msg" / "LocalMap.msg").is_file()
    assert (install / "mav_explore" / "share" / "ament_index" / "resource_index" / "packages" / "mav_explore").is_file()
    for name in console_scripts():
        assert os.access(install / "mav_explore" / "lib" / "mav_explore" / name, os.X_OK), name
