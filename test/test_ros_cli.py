"""`mav-explore ros ...` as a ROS user types it, against live nodes (mapper_node, explore_node, each its own
process): the ros2 CLI's argument order, YAML in and out, --once and --field, a goal's feedback and result, Ctrl-C
cancelling a goal, and names that are not on the graph refused with those that are."""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from conftest import wait_until

from mav_explore_cli.processes import ros2_run_path
from mav_explore_cli.ros import NotOnGraph, field_of, fill, rate_report, to_plain
from mav_explore_mapper.client import MapperClient

TIMEOUT_S = 300.0  # a command on the loaded 2-core VM was seen to take 20 s to start (its imports) and more
CLI_NODE = "_mav_explore_ros_"
LATCHED_PEER = [sys.executable, str(Path(__file__).with_name("latched_peer.py"))]


def command(*args: str) -> list[str]:
    return [ros2_run_path("mav-explore"), "ros", *args]


def run_all(*commands: list[str]) -> list[subprocess.CompletedProcess]:
    """Run commands side by side (each starts slowly) and return what each did."""
    processes = [subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for c in commands]
    done = []
    for c, process in zip(commands, processes):
        try:
            out, err = process.communicate(timeout=TIMEOUT_S)
        finally:
            process.kill()
        done.append(subprocess.CompletedProcess(c, process.returncode, out, err))
    return done


class Background:
    """A command left running (echo, hz, send_goal), its output collected in files, stopped by its PID."""

    def __init__(self, tmp_path, *args: str):
        self.out, self.err = tmp_path / f"out-{time.monotonic_ns()}", tmp_path / f"err-{time.monotonic_ns()}"
        with open(self.out, "w") as out, open(self.err, "w") as err:
            # Started as a terminal starts a command, so that SIGINT is a user's Ctrl-C: this test process's own
            # SIGINT disposition is not the user's (a CI job started with `&` ignores it, and rclpy's init and
            # shutdown replace and restore it), and a command that inherits "ignored" never sees the Ctrl-C.
            self.proc = subprocess.Popen(command(*args), stdout=out, stderr=err, text=True,
                                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))

    def output(self) -> str:
        return self.out.read_text()

    def wait_output(self, text: str, ros, between=lambda: None) -> None:
        deadline = time.monotonic() + TIMEOUT_S
        while text not in self.output():
            assert self.proc.poll() is None, f"exited {self.proc.returncode}:\n{self.output()}\n{self.err.read_text()}"
            assert time.monotonic() < deadline, f"no '{text}' in:\n{self.output()}\n{self.err.read_text()}"
            between()
            import rclpy
            rclpy.spin_once(ros, timeout_sec=0.1)

    def wait(self, timeout: float = TIMEOUT_S) -> int:
        try:
            return self.proc.wait(timeout=timeout)
        finally:
            self.proc.kill()


@pytest.fixture
def background(tmp_path):
    """background(*args) -> Background: a command left running, killed by its PID when the test ends, whatever
    its outcome."""
    started: list[Background] = []

    def start(*args: str) -> Background:
        started.append(Background(tmp_path, *args))
        return started[-1]
    yield start
    for command in started:
        command.proc.kill()
        command.proc.wait()


def cli_subscriptions(ros, topic: str) -> int:
    """How many of the commands subscribe to `topic` now."""
    return sum(info.node_name.startswith(CLI_NODE) for info in ros.get_subscriptions_info_by_topic(topic))


@pytest.fixture
def mapper(start_node, ros):
    start_node("mapper_node", ["-p", "world:=rooms:seed=3"])
    client = MapperClient(ros, timeout=60.0)
    client.wait_ready()
    yield client
    client.close()


# ---- without ROS: YAML in, YAML out ----

def test_yaml_values_fill_messages_as_ros2_takes_them_and_wrong_fields_are_named():
    from mav_explore_msgs.action import Explore
    from mav_explore_msgs.msg import StepResult
    from visualization_msgs.msg import MarkerArray
    goal = fill(Explore.Goal(), {"max_steps": 100, "global_planner": "frontier", "max_distance_m": 5})
    assert (goal.max_steps, goal.global_planner, goal.max_distance_m) == (100, "frontier", 5.0)  # 5 -> 5.0
    result = fill(StepResult(), {"pose": {"position": {"x": 1}}, "submap": {"esdf": [1, 2.5]}})
    assert result.pose.position.x == 1.0 and list(result.submap.esdf) == [1.0, 2.5]
    markers = fill(MarkerArray(), {"markers": [{"ns": "a", "id": 3}, {"ns": "b"}]})
    assert [(m.ns, m.id) for m in markers.markers] == [("a", 3), ("b", 0)]
    with pytest.raises(ValueError, match="'max_step' is not a field of Explore_Goal; its fields: max_steps"):
        fill(Explore.Goal(), {"max_step": 1})
    with pytest.raises(ValueError, match="field 'pose.position.x' is double: cannot take 'far'"):
        fill(StepResult(), {"pose": {"position": {"x": "far"}}})
    with pytest.raises(ValueError, match="takes a mapping"):
        fill(Explore.Goal(), 3)


def test_messages_print_as_yaml_with_long_arrays_cut_and_fields_picked_by_path():
    from mav_explore_msgs.msg import StepResult
    message = StepResult(step_id=4, coverage=0.5)
    message.submap.esdf = [0.25] * 300
    plain = to_plain(message, truncate=3)
    assert plain["step_id"] == 4 and plain["coverage"] == 0.5
    assert plain["submap"]["esdf"] == [0.25, 0.25, 0.25, "..."]
    assert yaml.safe_load(yaml.safe_dump(plain))["pose"]["orientation"]["w"] == 1.0
    assert field_of(message, "submap.esdf")[0] == 0.25 and field_of(message, None) is message
    with pytest.raises(ValueError, match="'cover' is not a field of StepResult; its fields: header"):
        field_of(message, "cover")
    with pytest.raises(ValueError, match="'coverage.x': 'x' is not a field of float"):
        field_of(message, "coverage.x")


def test_rates_are_reported_as_ros2_topic_hz_does():
    assert rate_report([1.0]) is None
    report = rate_report([0.0, 0.1, 0.2, 0.4])
    assert report.startswith("average rate: 7.500\n\tmin: 0.100s max: 0.200s")
    assert report.endswith("window: 4")
    assert "'/x' is not on the graph; the topics that are:\n  /a\n  /b" in str(NotOnGraph("topic", "/x", ["/b", "/a"]))


# ---- against live nodes ----

def test_topics_nodes_and_parameters_as_ros2_shows_them(start_node, ros, mapper):
    start_node("explore_node", ["-p", "agent:=frontier"])
    listed, nodes, info, world, explore_parameters, read_only, services, actions = run_all(
        # eight new processes discover the graph at once on 2 cores: the lists and counts look at it for longer
        # than the default 5 s
        command("topic", "list", "-t", "--spin-time", "10"), command("node", "list", "--spin-time", "10"),
        command("topic", "info", "/step_result", "-v", "--spin-time", "10"),
        command("param", "get", "/mapper_node", "world"),
        command("param", "list", "explore_node"), command("param", "set", "/mapper_node", "mode", "live"),
        command("service", "list", "--spin-time", "10"), command("action", "list", "--spin-time", "10"))
    assert services.returncode == 0 and "/reset" in services.stdout.split(), services.stderr
    assert services.stdout.split() == sorted(services.stdout.split())
    # as `ros2 service list`: every node's parameter services, hidden names (the action's) only when asked
    assert "/mapper_node/get_parameters" in services.stdout.split() and "/_action/" not in services.stdout
    assert actions.returncode == 0 and actions.stdout.split() == ["/explore"], actions.stderr
    assert listed.returncode == 0, listed.stderr
    assert "/step_result [mav_explore_msgs/msg/StepResult]" in listed.stdout.splitlines()
    assert {"/map [nav_msgs/msg/OccupancyGrid]", "/exploration_path [nav_msgs/msg/Path]"} <= set(
        listed.stdout.splitlines())
    assert nodes.returncode == 0 and {"/mapper_node", "/explore_node"} <= set(nodes.stdout.split()), nodes.stderr
    assert CLI_NODE not in nodes.stdout  # the command's own node is hidden, as ros2's is
    assert info.returncode == 0, info.stderr
    assert info.stdout.startswith("Type: mav_explore_msgs/msg/StepResult\nPublisher count: 1\n  /mapper_node: "
                                  "reliable, volatile\n"), info.stdout
    assert world.returncode == 0 and world.stdout == "String value is: rooms:seed=3\n", world.stderr
    assert explore_parameters.stdout.startswith("/explore_node:\n") and "  agent" in explore_parameters.stdout
    assert read_only.returncode == 1 and "read-only parameter: mode" in read_only.stderr
    changed = run_all(command("param", "set", "/mapper_node", "seed", "7"))[0]
    assert changed.returncode == 0 and changed.stdout == "Set parameter successful\n", changed.stderr
    seed = run_all(command("param", "get", "/mapper_node", "seed"))[0]
    assert seed.stdout == "Integer value is: 7\n", seed.stderr


def test_echo_once_with_a_field_and_hz_follow_the_mapper_stepping(background, ros, mapper):
    coverage = background("topic", "echo", "/step_result", "--once", "--field", "coverage")
    pose = background("topic", "echo", "pose", "geometry_msgs/msg/PoseStamped", "--once")
    hz = background("topic", "hz", "/step_result")
    wait_until(lambda: cli_subscriptions(ros, "/step_result") == 2 and cli_subscriptions(ros, "/pose") == 1, TIMEOUT_S,
               "the three commands subscribing", spin_node=ros)  # each once it has found the topic's publisher
    answers = []
    hz.wait_output("average rate:", ros, between=lambda: answers.append(mapper.step(len(answers) % 4)))
    # The graph lists an echo's subscription before the mapper has matched it: step on until both have had theirs.
    deadline = time.monotonic() + TIMEOUT_S
    while coverage.proc.poll() is None or pose.proc.poll() is None:
        assert time.monotonic() < deadline, f"{coverage.output()!r} {pose.output()!r}"
        answers.append(mapper.step(len(answers) % 4))
    assert coverage.wait() == 0 and pose.wait() == 0
    value, end = coverage.output().split("\n")[:2]
    assert end == "---" and float(value) in [pytest.approx(a.coverage) for a in answers]
    seen = yaml.safe_load(pose.output().split("\n---\n")[0])
    assert seen["header"]["frame_id"] == "map"
    assert seen["pose"]["position"]["x"] in [pytest.approx(a.pose.position.x) for a in answers]
    hz.proc.send_signal(signal.SIGINT)
    assert hz.wait() == 0, hz.err.read_text()
    assert "\tmin: " in hz.output() and "window: " in hz.output()


def test_echo_gets_a_latched_message_that_went_by_before_its_publisher_was_discovered(background, ros,
                                                                                       start_node):
    """A late joiner on a latched topic: echo finds the topic through a (volatile) subscription of another node,
    before the transient local publisher exists; that publisher then publishes once. Echo must wait for the
    publisher and subscribe as it offers (transient local) to get the message: a volatile subscription made at
    once would wait for ever."""
    from std_msgs.msg import String
    topic = "/latched"
    other = ros.create_subscription(String, topic, lambda _: None, 10)
    try:
        echo = background("topic", "echo", topic, "--once", "--field", "data", "--timeout", str(TIMEOUT_S))
        wait_until(lambda: any(n.startswith(CLI_NODE) for n in ros.get_node_names()), TIMEOUT_S,
                   "the echo command on the graph", spin_node=ros)
        start_node("latched_peer", command=LATCHED_PEER)
        assert echo.wait(timeout=60.0) == 0, echo.err.read_text()
        assert echo.output() == "published once\n---\n"
    finally:
        ros.destroy_subscription(other)


def test_a_service_call_resets_the_mapper_with_yaml_values(mapper):
    reset, misspelt = run_all(
        command("service", "call", "/reset", "mav_explore_msgs/srv/ResetEpisode", "{seed: 3, world: 'rooms:seed=4'}"),
        command("service", "call", "reset", "mav_explore_msgs/srv/ResetEpisode", "{sed: 3}"))
    assert reset.returncode == 0, reset.stderr
    response = yaml.safe_load(reset.stdout.split("response:\n", 1)[1])
    assert response["success"] is True and "rooms:seed=4" in response["message"]
    assert response["initial"]["step_id"] == 0 and response["initial"]["submap"]["esdf"][-1] == "..."
    assert misspelt.returncode == 1
    assert "'sed' is not a field of ResetEpisode_Request; its fields: seed, world" in misspelt.stderr


def test_names_not_on_the_graph_are_refused_with_those_that_are(mapper):
    soon = ("--timeout", "10")  # what the graph has is listed once the name has not appeared for this long
    topic, node, parameter, service, wrong_type, action = run_all(
        command("topic", "echo", "/stp_result", *soon), command("param", "get", "/maper_node", "world", *soon),
        command("param", "get", "/mapper_node", "wrld", *soon),
        command("service", "call", "/rest", "mav_explore_msgs/srv/ResetEpisode", *soon),
        command("service", "call", "/reset", "std_srvs/srv/SetBool", *soon),
        command("action", "send-goal", "/explore", "mav_explore_msgs/action/Explore", "{}", *soon))
    for done in (topic, node, parameter, service, wrong_type, action):
        assert done.returncode == 1 and done.stdout == "", done
    assert "topic '/stp_result' is not on the graph; the topics that are:" in topic.stderr
    assert "\n  /step_result\n" in topic.stderr
    assert "node '/maper_node' is not on the graph" in node.stderr and "\n  /mapper_node" in node.stderr
    assert "parameter 'wrld' of /mapper_node is not on the graph; the parameters of /mapper_node that are" in parameter.stderr
    assert "\n  world" in parameter.stderr
    assert "service '/rest' is not on the graph" in service.stderr and "\n  /reset" in service.stderr
    assert "/mapper_node/get_parameters" not in service.stderr  # a misspelt service's suggestions leave them out
    assert "service '/reset' is of type mav_explore_msgs/srv/ResetEpisode, not std_srvs/srv/SetBool" in \
        wrong_type.stderr
    assert "action '/explore' is not on the graph; the actions that are:\n  (none)" in action.stderr


def test_send_goal_prints_feedback_and_the_result(start_node, mapper):
    start_node("explore_node", ["-p", "agent:=frontier"])
    done, resumed = run_all(command("action", "send_goal", "/explore", "mav_explore_msgs/action/Explore",
                                    "{max_steps: 30, global_planner: frontier}"),
                            command("service", "call", "/pause_exploration", "std_srvs/srv/SetBool", "{data: false}"))
    assert resumed.returncode == 0 and "response:\nsuccess: true\n" in resumed.stdout, resumed.stderr
    assert done.returncode == 0, done.stderr
    assert "Sending goal:\nmax_steps: 30\n" in done.stdout and "Goal accepted with ID: " in done.stdout
    feedback = [yaml.safe_load(part.split("\n\n")[0]) for part in done.stdout.split("Feedback:\n")[1:]]
    assert feedback and [f["steps"] for f in feedback] == sorted(f["steps"] for f in feedback)
    result = yaml.safe_load(done.stdout.split("Result:\n", 1)[1].split("\n\n")[0])
    assert result["end_reason"] == "step_budget" and result["steps"] == 30
    assert done.stdout.rstrip().endswith("Goal finished with status: SUCCEEDED")


def test_ctrl_c_cancels_the_goal(start_node, background, ros, mapper):
    explore = start_node("explore_node", ["-p", "agent:=frontier"])
    goal = background("action", "send-goal", "explore", "mav_explore_msgs/action/Explore",
                      "{max_steps: 1000000}")
    goal.wait_output("Goal accepted with ID", ros)  # feedback can be printed before the goal's answer is handled
    goal.wait_output("Feedback:", ros)
    goal.proc.send_signal(signal.SIGINT)
    assert goal.wait() == 130, goal.err.read_text()
    assert "Cancelling the goal..." in goal.output()
    assert goal.output().rstrip().endswith("Goal finished with status: CANCELED"), goal.output()
    result = yaml.safe_load(goal.output().split("Result:\n", 1)[1].split("\n\n")[0])
    assert result["end_reason"] == "cancelled" and result["steps"] < 1000000
    assert explore.proc.poll() is None, explore.output()
