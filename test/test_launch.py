"""The launch files and `mav-explore launch`: what the XML subset reads to, what is refused by name, each shipped
file run with its nodes on the graph and holding the parameters it gives them (so a file that `ros2 launch` would
reject, or whose parameters no node declares, cannot land), Ctrl-C and a required node's exit."""
from __future__ import annotations

import signal
import textwrap
from pathlib import Path

import pytest
import yaml

from conftest import GRAPH_TIMEOUT_S, REPO, NodeProcess, ros2_run_path, wait_until
from mav_explore_cli.launch import LaunchError, parse_arguments, read_launch_file

LAUNCH = REPO / "launch"
STARTUP_TIMEOUT_S = 180.0  # torch and numba imports on the loaded 2-core VM
SHARE = "$(find-pkg-share mav_explore)"


def launch_file(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "test.launch.xml"
    path.write_text(f"<launch>\n{textwrap.dedent(body)}\n</launch>\n")
    return path


# ------------------------------------------------------------------------------------------ reading, refusing
def test_substitutions_namespaces_groups_and_conditions_read_as_ros2_launch_reads_them(tmp_path):
    path = launch_file(tmp_path, f"""
        <arg name="robots" default="1"><choice value="1"/><choice value="2"/></arg>
        <arg name="world" default="rooms:seed=$(var robots)"/>
        <let name="config" value="{SHARE}/config"/>
        <node pkg="mav_explore" exec="mapper_node" on_exit="shutdown">
          <param from="$(var config)/mapper_node.yaml"/>
          <param name="world" value="$(var world)"/>
          <param name="map_period" value=""/>
        </node>
        <group>
          <push-ros-namespace namespace="fleet"/>
          <let name="world" value="primitives"/>
          <group if="$(eval '$(var robots) &gt;= 2')">
            <push-ros-namespace namespace="uav2"/>
            <node pkg="mav_explore" exec="env_node"><remap from="transitions" to="/transitions"/></node>
          </group>
          <node pkg="mav_explore" exec="env_node" namespace="uav1"><param name="world" value="$(var world)"/></node>
          <node pkg="mav_explore" exec="explore_node" namespace="/top"/>
        </group>
        <node pkg="mav_explore" exec="recorder_node" namespace="after">
          <param name="output" value="$(var world)"/>
        </node>
    """)
    one = read_launch_file(path, {})
    assert [n.label for n in one] == ["mapper_node", "fleet/uav1/env_node", "top/explore_node", "after/recorder_node"]
    mapper, env, _, recorder = one
    share = Path(ros2_run_path("mapper_node")).parents[2] / "share" / "mav_explore"
    assert mapper.parameters == (share / "config" / "mapper_node.yaml", ("world", "rooms:seed=1"), ("map_period", ""))
    assert mapper.shutdown_on_exit and not env.shutdown_on_exit
    assert mapper.command()[mapper.command().index("--ros-args") + 1:] == [
        "--params-file", str(share / "config" / "mapper_node.yaml"), "-p", "world:=rooms:seed=1", "-p",
        "map_period:=''"]
    assert env.parameters == (("world", "primitives"),)  # the group's let
    assert recorder.parameters == (("output", "rooms:seed=1"),)  # ...stays in the group
    assert env.command()[env.command().index("--ros-args") + 1:] == ["-r", "__ns:=/fleet/uav1", "-p",
                                                                     "world:=primitives"]
    two = read_launch_file(path, {"robots": "2"})
    assert [n.label for n in two][1:3] == ["fleet/uav2/env_node", "fleet/uav1/env_node"]
    assert two[1].remappings == (("transitions", "/transitions"),)


@pytest.mark.parametrize("body, refused", [
    ('<include file="other.launch.xml"/>', "<include>"),
    ('<node pkg="mav_explore" exec="mapper_node" respawn="true"/>', "'respawn'"),
    ('<node pkg="mav_explore" exec="mapper_node" on_exit="restart"/>', "on_exit"),
    ('<group scoped="false"/>', "'scoped'"),
    ('<node pkg="mav_explore" exec="mapper_node"><param name="w" value="$(env HOME)"/></node>', "$(env)"),
    ('<group if="$(eval \'1 + 1\')"/>', "$(eval)"),
    ('<group if="yes"/>', "true, false, 1 or 0"),
    ('<node pkg="mav_explore" exec="mapper_node"><param name="a"><param name="b" value="1"/></param></node>',
     "<param> inside <param>"),
    ('<node pkg="mav_explore" exec="no_such_node"/>', "no executable 'no_such_node'"),
    ('<node pkg="no_such_package" exec="mapper_node"/>', "no_such_package"),
    ('<node pkg="mav_explore" exec="mapper_node"><param from="/no/such.yaml"/></node>', "/no/such.yaml"),
    ('<node pkg="mav_explore" exec="mapper_node"/><node pkg="mav_explore" exec="mapper_node"/>', "/mapper_node"),
    ('<arg name="n" default="1"><choice value="2"/></arg>', "one of 2"),
    ('<arg name="n"/>', "n:=VALUE"),
    ('<node pkg="mav_explore" exec="$(var nothing)"/>', "$(var nothing)"),
])
def test_anything_outside_the_subset_is_refused_by_name(tmp_path, body, refused):
    with pytest.raises(LaunchError) as error:
        read_launch_file(launch_file(tmp_path, body), {})
    assert refused in str(error.value)


def test_arguments_the_file_does_not_declare_are_refused_with_those_it_has(tmp_path):
    with pytest.raises(LaunchError, match="no argument wrold .*its arguments: actors, epsilon"):
        read_launch_file(LAUNCH / "learn.launch.xml", parse_arguments(["wrold:=rooms"]))
    with pytest.raises(LaunchError, match="NAME:=VALUE"):
        parse_arguments(["world=rooms"])
    result = NodeProcess("mav-explore", [ros2_run_path("mav-explore"), "launch", str(launch_file(
        tmp_path, '<include file="x.launch.xml"/>'))], tmp_path)
    assert result.proc.wait(timeout=60) == 2 and "<include>" in result.output()


# --------------------------------------------------------------------------------------- the shipped files, run
def file_parameters(path: Path, node_name: str) -> dict:
    """What a parameter file gives the node `node_name` (its full name), by rcl's matching of the node keys."""
    found = {}
    for key, section in (yaml.safe_load(path.read_text()) or {}).items():
        if key == "/**" or key.lstrip("/") == node_name.lstrip("/") or \
                (key.startswith("/**/") and node_name.endswith("/" + key[4:])):
            found.update(section.get("ros__parameters", {}))
    return found


def given_parameters(node) -> dict:
    """Every parameter the launch file gives the node, typed as launch_ros types them (YAML), later ones winning."""
    given = {}
    for parameter in node.parameters:
        if isinstance(parameter, Path):
            section = file_parameters(parameter, "/" + node.label)
            assert section, f"{parameter} gives /{node.label} nothing (its node keys do not match its full name)"
            given.update(section)
        else:
            name, value = parameter
            given[name] = yaml.safe_load(value) if value else ""
    return given


def call(ros, service_type, name: str, request):
    client = ros.create_client(service_type, name)
    try:
        wait_until(client.service_is_ready, GRAPH_TIMEOUT_S, name, spin_node=ros)
        future = client.call_async(request)  # a node is on the graph before its constructor ends and it spins
        wait_until(future.done, STARTUP_TIMEOUT_S, f"answer of {name}", spin_node=ros)
        return future.result()
    finally:
        ros.destroy_client(client)


def node_parameters(ros, full_name: str, names: list[str] | None = None) -> dict:
    """The node's declared parameters (all, or `names`) and their values, asked over the graph."""
    from rcl_interfaces.srv import GetParameters, ListParameters
    from rclpy.parameter import parameter_value_to_python
    if names is None:
        names = list(call(ros, ListParameters, f"{full_name}/list_parameters", ListParameters.Request()).result.names)
    values = call(ros, GetParameters, f"{full_name}/get_parameters", GetParameters.Request(names=names)).values
    return {name: parameter_value_to_python(value) for name, value in zip(names, values)}


def graph_name(node) -> tuple[str, str]:
    """(name, namespace) as the graph lists the node."""
    namespace, _, name = ("/" + node.label).rpartition("/")
    return name, namespace or "/"


def start_launch(tmp_path: Path, path: Path, arguments: list[str]) -> NodeProcess:
    return NodeProcess("mav-explore launch", [ros2_run_path("mav-explore"), "launch", str(path), *arguments],
                       tmp_path, env={"ROS_LOG_DIR": str(tmp_path / "ros_log")})


def stop_launch(launcher: NodeProcess) -> int:
    """Ctrl-C: every node stopped (killed after 2 s); the exit code, checked against what the launcher said."""
    launcher.stop(signal.SIGINT, timeout=60.0)
    code, output = launcher.proc.returncode, launcher.output()
    assert code == (137 if "did not exit within" in output else 0), output[-3000:]
    return code


# The running arguments (small and inside tmp_path) and, for the parameter check, the arguments that start the
# most nodes: every actor group of the learn file.
SHIPPED = {
    "mission.launch.xml": (["agent:=dqn"], []),  # the policy server runs for the dqn agent only
    "learn.launch.xml": (["actors:=1", "output:={tmp}/run"], ["actors:=4"]),
    "live.launch.xml": ([], []),
    "learn_actors.launch.xml": (["first_actor:=1", "last_actor:=1", "actors:=1"], ["last_actor:=16", "actors:=16"]),
    "learn_learner.launch.xml": (["output:={tmp}/run", "policy_server:=true"], ["policy_server:=true"]),
    "record.launch.xml": (["output:={tmp}/bag"], []),
}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_each_launch_file_runs_its_nodes_holding_the_parameters_it_gives(tmp_path, ros, name):
    running_args, widest_args = ([a.format(tmp=tmp_path) for a in args] for args in SHIPPED[name])
    path = LAUNCH / name
    running = read_launch_file(path, parse_arguments(running_args))
    widest = read_launch_file(path, parse_arguments(widest_args))
    launcher = start_launch(tmp_path, path, running_args)
    try:
        wanted = {graph_name(node) for node in running}
        wait_until(lambda: wanted <= set(ros.get_node_names_and_namespaces()), STARTUP_TIMEOUT_S,
                   f"{sorted(wanted)} on the graph", spin_node=ros, process=launcher)
        declared = {node.executable: set(node_parameters(ros, "/" + node.label)) for node in running}
        for node in widest:  # every node of the file, every parameter: declared by its executable
            undeclared = set(given_parameters(node)) - declared[node.executable]
            assert not undeclared, f"{name}: /{node.label} is given {sorted(undeclared)}, not declared by " \
                                   f"{node.executable}"
        for node in running:  # and the running nodes hold the values the file gives them
            given = given_parameters(node)
            held = node_parameters(ros, "/" + node.label, sorted(given))
            assert held == given, f"{name}: /{node.label} holds {held}, the file gives {given}"
        for line in ("[launch]", *(f"[{n.label}]" for n in running if n.executable == "mapper_node")):
            assert line in launcher.output()  # the nodes' lines come prefixed with their names
    finally:
        stop_launch(launcher)


def test_the_learn_graph_moves_transitions_from_an_actor_namespace_to_the_trainer(tmp_path, ros):
    from mav_explore_msgs.msg import TransitionBatch

    from mav_explore_rl.interface import TRANSITIONS_QOS
    batches = []
    subscription = ros.create_subscription(TransitionBatch, "/transitions", batches.append, TRANSITIONS_QOS)
    launcher = start_launch(tmp_path, LAUNCH / "learn.launch.xml", ["actors:=1", f"output:={tmp_path}/run"])
    try:
        wait_until(lambda: batches, STARTUP_TIMEOUT_S, "a TransitionBatch from /actor1/env_node", spin_node=ros,
                   process=launcher)
        assert {b.actor_id for b in batches} == {1}
    finally:
        ros.destroy_subscription(subscription)
        stop_launch(launcher)


# ------------------------------------------------------------------------------------ Ctrl-C and required exits
def recorder_and_failing_explorer(tmp_path: Path, required: bool) -> Path:
    return launch_file(tmp_path, f"""
        <node pkg="mav_explore" exec="recorder_node">
          <param name="output" value="{tmp_path / 'bag'}"/>
          <param name="topics" value="[/nothing]"/>
        </node>
        <node pkg="mav_explore" exec="explore_node"{' on_exit="shutdown"' if required else ''}>
          <param name="agent" value="oracle"/>
        </node>
    """)


def test_a_required_node_ending_stops_the_others_and_gives_its_exit_code(tmp_path):
    launcher = start_launch(tmp_path, recorder_and_failing_explorer(tmp_path, required=True), [])
    assert launcher.proc.wait(timeout=STARTUP_TIMEOUT_S) == 2, launcher.output()  # explore_node's bad parameter
    output = launcher.output()
    assert "[explore_node] error: parameter 'agent'" in output and "[launch] explore_node exited with code 2" in output
    assert "[launch] stopping recorder_node" in output and "[launch] recorder_node exited with code" in output


def test_a_node_that_is_not_required_ends_alone_and_ctrl_c_then_gives_its_code(tmp_path, ros):
    launcher = start_launch(tmp_path, recorder_and_failing_explorer(tmp_path, required=False), [])
    try:
        wait_until(lambda: "explore_node exited with code 2" in launcher.output(), STARTUP_TIMEOUT_S,
                   "explore_node's exit", spin_node=ros, process=launcher)
        wait_until(lambda: ("recorder_node", "/") in ros.get_node_names_and_namespaces(), STARTUP_TIMEOUT_S,
                   "recorder_node still on the graph", spin_node=ros, process=launcher)
    finally:
        launcher.stop(signal.SIGINT, timeout=60.0)
    assert launcher.proc.returncode == 2, launcher.output()  # the first failure's code
    if "did not exit within" not in launcher.output():
        assert (tmp_path / "bag" / "metadata.yaml").exists()  # the recorder was stopped, not killed
