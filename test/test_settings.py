"""One declaration per setting: the parameter files in config/ say what the nodes declare, and the learner graph
trains the network `mav-explore train` trains."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from conftest import REPO, wait_until
from mav_explore_cli.launch import read_launch_file
from mav_explore_rl.learner_config import LearnerConfig
from mav_explore_rl.training import load_learner_config, preset_path
from mav_explore_ros.settings import check_setting, settings_of
from test_launch import STARTUP_TIMEOUT_S, node_parameters

CONFIG = REPO / "config"
LAUNCH = REPO / "launch"
ROS_OWN = {"use_sim_time", "start_type_description_service"}  # every rclpy node's, not ours
# Given on the command line, so a file's value is not compared and a file may leave them out: what a node needs
# to run at all, and the string arrays a file leaves unset (a commented line; rclpy lists no parameter of a node
# holding one unset).
GIVEN = {"env_node": {"wait_for_mapper": True},  # without a mapper, the default gives up within 10 s
         "recorder_node": {"topics": "[/chatter]"},
         "replay_node": {"loop": True,  # else it exits at the bag's end
                         "topics": "[/chatter]", "commands": "[/cmd]"},  # and "bag", the one to play
         "viewer_node": {"topics": "[/chatter]"}}


def parameter_file(node: str) -> dict:
    return yaml.safe_load((CONFIG / f"{node}.yaml").read_text())[node]["ros__parameters"]


def ros_arguments(parameters: dict) -> list[str]:
    return [word for name, value in parameters.items()
            for word in ("-p", f"{name}:={str(value).lower() if isinstance(value, bool) else value}")]


def small_bag(folder: Path) -> Path:
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from mav_explore_bag.writer import BagWriter
    writer = BagWriter(folder, compression="none")
    writer.add_topic("/chatter", "std_msgs/msg/String", "")
    writer.write("/chatter", serialize_message(String(data="x")), 1)
    writer.close()
    return folder


NODES = ("env_node", "explore_node", "mapper_node", "policy_server_node", "recorder_node", "replay_node",
         "sim_robot_node", "trainer_node", "viewer_node")


def test_every_node_has_a_parameter_file_and_every_file_a_node():
    assert sorted(p.stem for p in CONFIG.glob("*_node.yaml")) == sorted(NODES)


def test_each_parameter_file_gives_exactly_the_parameters_its_node_declares_with_their_defaults(start_node, ros,
                                                                                               tmp_path):
    """Every node is started bare (the parameters it needs to run given) and asked over the graph what it
    declares: a key missing from its file, one it does not declare, or a value that is not its default fails."""
    needs = {**GIVEN, "replay_node": {**GIVEN["replay_node"], "bag": str(small_bag(tmp_path / "bag"))}}
    # all at once: most of the time is each one's imports
    processes = {node: start_node(node, ros_arguments(needs.get(node, {})), wait=False) for node in NODES}
    problems = []
    for node in NODES:
        wait_until(lambda: (node, "/") in ros.get_node_names_and_namespaces(), STARTUP_TIMEOUT_S, f"{node} on the "
                   "graph", spin_node=ros, process=processes[node])
        given = needs.get(node, {})
        declared = {name: value for name, value in node_parameters(ros, "/" + node).items()
                    if name not in ROS_OWN}
        file = parameter_file(node)
        missing = sorted(set(declared) - set(file) - set(given))
        extra = sorted(set(file) - set(declared))
        different = {name: (file[name], declared[name]) for name in set(file) & set(declared)
                     if name not in given and
                     (file[name] != declared[name] or type(file[name]) is not type(declared[name]))}
        if missing or extra or different:
            problems.append(f"config/{node}.yaml: missing {missing}, not declared {extra}, "
                            f"(file, default) differ {different}")
    assert not problems, "\n".join(problems)


def test_the_learner_graph_trains_the_network_mav_explore_train_trains(start_node, ros):
    """trainer_node, given what learn.launch.xml gives it, holds the learner config of `mav-explore train`."""
    (trainer,) = [n for n in read_launch_file(LAUNCH / "learn.launch.xml", {}) if n.executable == "trainer_node"]
    files = [p for p in trainer.parameters if isinstance(p, Path)]
    assert files, "learn.launch.xml gives trainer_node no parameter file"
    start_node("trainer_node", [word for path in files for word in ("--params-file", str(path))])
    held = node_parameters(ros, "/trainer_node", sorted(settings_of(LearnerConfig)))
    assert LearnerConfig(**held) == load_learner_config(preset_path("default"))


PRESETS = [CONFIG / "trainer_default.yaml", CONFIG / "trainer_thesis.yaml",
           *sorted((REPO / "docs" / "experiments").glob("trainer_*.yaml"))]


@pytest.mark.parametrize("path", PRESETS, ids=lambda p: p.name)
def test_a_learner_preset_gives_learner_settings_with_allowed_values(path):
    (section,) = yaml.safe_load(path.read_text()).values()
    fields = settings_of(LearnerConfig)
    assert set(section["ros__parameters"]) <= set(fields)
    for name, value in section["ros__parameters"].items():
        check_setting(fields[name], value, "trainer setting")


@pytest.mark.parametrize("path", [p for p in PRESETS if p.parent.name == "experiments"], ids=lambda p: p.name)
def test_an_ablation_lists_only_what_it_changes_from_the_default(path):
    (section,) = yaml.safe_load(path.read_text()).values()
    default = load_learner_config(preset_path("default"))
    same = sorted(name for name, value in section["ros__parameters"].items() if getattr(default, name) == value)
    assert not same, f"{path.name} repeats the default's {same}"


# What a launch file gives a node on purpose where the node's own default would not do. Any other value a launch
# file writes out must be the node's default (as its config/ file says, checked above), so that a default changed
# in the node's declaration cannot be left behind, silently different, in a launch file.
LAUNCH_CHOICES = {
    ("trainer_node", "output"): "a run folder, where the node's default writes none",
    ("trainer_node", "actors"): "the actors the learner graph starts",
    ("policy_server_node", "checkpoint"): "the learner graph starts from untrained weights",
    ("mapper_node", "world"): "the file's world",
    ("mapper_node", "mode"): "live mode",
    ("mapper_node", "fov_deg"): "live mode: a 360 degree laser",
    ("env_node", "seed"): "one world seed per actor",
    ("env_node", "actor_id"): "the actor's id",
    ("env_node", "actor_index"): "the actor's rung on the epsilon ladder",
    ("env_node", "actors"): "the ladder's length",
    ("env_node", "policy"): "actors decide through their policy server",
    ("env_node", "wait_for_mapper"): "the mapper starts beside it",
    ("env_node", "send_transitions"): "actors feed the trainer",
    ("env_node", "epsilon"): "an actor's fixed epsilon",
    ("env_node", "noisy_exploration"): "actors explore under their own noisy-layer noise",
    ("explore_node", "mode"): "live mode",
    ("explore_node", "agent"): "live mode flies the frontier agent",
    ("explore_node", "global_planner"): "live mode's planner",
    ("explore_node", "timeout"): "the first answer waits for the policy server's model to load",
}


@pytest.mark.parametrize("path", sorted(LAUNCH.glob("*.launch.xml")), ids=lambda p: p.name)
def test_a_launch_file_writes_out_only_node_defaults_or_its_listed_choices(path):
    differ = []
    for node in read_launch_file(path, {}):
        if not (CONFIG / f"{node.executable}.yaml").exists():
            continue
        defaults = parameter_file(node.executable)
        for name, value in (p for p in node.parameters if isinstance(p, tuple)):
            given = yaml.safe_load(value) if isinstance(value, str) and value else value  # as ROS types a launch value
            if name in defaults and (node.executable, name) not in LAUNCH_CHOICES and given != defaults[name]:
                differ.append(f"{node.executable} {name}: {value!r}, its default {defaults[name]!r}")
    assert not differ, f"{path.name} gives values that are neither defaults nor LAUNCH_CHOICES: {differ}"
