"""The nodes used together as the README tells a user to: the recorder first, a replay into a running graph, exits
under the traffic of three robots, an actor without its mapper."""
from __future__ import annotations

import signal
import time

import pytest
from conftest import wait_until

from mav_explore_bag.interface import is_recording
from mav_explore_bag.reader import BagReader
from mav_explore_mapper.client import MapperClient
from mav_explore_mapper.interface import LOCKSTEP_QOS


def record_a_mission(start_node, ros, bag, steps: int = 20) -> None:
    recorder = start_node("recorder_node", ["-p", f"output:={bag}", "-p", "topics:=[/action, /step_result]",
                                            "-p", "wait_for_topics:=true", "-p", "discovery_period:=0.05"])
    assert not is_recording(ros, ["/action"]), "the recorder subscribed before its topics had publishers"
    mapper = start_node("mapper_node", ["-p", "world:=rooms:seed=1"])
    client = MapperClient(ros, timeout=30.0)
    client.wait_ready()
    wait_until(lambda: is_recording(ros, ["/action", "/step_result"]), 30, "the recorder on both topics",
               spin_node=ros)
    client.reset(seed=1)
    for action in range(steps):
        assert client.step(action % 4).error == ""
    client.close()
    assert recorder.stop(signal.SIGINT, timeout=10.0) < 10.0
    mapper.stop()


def test_a_recorder_started_first_waits_for_its_topics_and_records_the_mission_whole(start_node, ros, tmp_path):
    """From its first message on, the bag holds every topic: every command after the one that may have come just
    before the first recorded answer (dropped while the other topic had not delivered yet), and the answer of
    every recorded command."""
    from mav_explore_msgs.msg import ActionCommand, StepResult
    from rclpy.serialization import deserialize_message
    record_a_mission(start_node, ros, tmp_path / "bag")
    reader = BagReader(tmp_path / "bag")
    messages = [(m.topic, deserialize_message(m.data, ActionCommand if m.topic == "/action" else StepResult))
                for m in reader.messages()]
    assert len({topic for topic, _ in messages[:3]}) == 2, "one topic joined the recording late"
    actions = [m.step_id for topic, m in messages if topic == "/action"]
    answers = [m.step_id for topic, m in messages if topic == "/step_result"]
    assert actions == list(range(actions[0], 21)) and answers[-1] == 20
    assert set(range(answers[0] + 2, 21)) <= set(actions) and set(range(actions[0], 21)) <= set(answers)


def test_a_replay_into_a_running_graph_sends_no_commands_unless_asked(start_node, ros, tmp_path):
    from mav_explore_msgs.msg import ActionCommand, StepResult
    from rclpy.serialization import deserialize_message
    record_a_mission(start_node, ros, tmp_path / "bag")
    reader = BagReader(tmp_path / "bag")
    recorded = [deserialize_message(m.data, StepResult) for m in reader.messages({"/step_result"})]
    recorded_actions = reader.topics()["/action"].count
    live = start_node("mapper_node", ["-p", "world:=rooms:seed=1"])  # a live mapper that would obey replayed commands
    actions, results = [], []
    subscriptions = [ros.create_subscription(ActionCommand, "/action", actions.append, LOCKSTEP_QOS),
                     ros.create_subscription(StepResult, "/step_result", results.append, LOCKSTEP_QOS)]
    try:
        replay = start_node("replay_node", ["-p", f"bag:={tmp_path / 'bag'}", "-p", "rate:=20.0",
                                            "-p", "wait_for_subscribers:=true"], wait=False)
        wait_until(lambda: replay.proc.poll() is not None and len(results) >= len(recorded), 60,
                   "the replay to finish", spin_node=ros)
        assert replay.proc.returncode == 0 and "not playing command topics /action" in replay.output()
        assert actions == [] and all(r.error == "" for r in results), [r.error for r in results if r.error][:3]
        # The bag's answers; the live mapper answered no command (its own reset answer has step id 0).
        assert sum(r.step_id > 0 for r in results) == sum(r.step_id > 0 for r in recorded)
        # Asked for by name, the commands are played. Without the mapper, this test's subscription is the only
        # one, so wait_for_subscribers waits for it (the mapper's alone would let the replay start before it).
        live.stop()
        asked = start_node("replay_node", ["-p", f"bag:={tmp_path / 'bag'}", "-p", "rate:=20.0",
                                           "-p", "topics:=[/action]", "-p", "wait_for_subscribers:=true"],
                           wait=False)
        wait_until(lambda: len(actions) >= recorded_actions, 60, "the asked-for commands", spin_node=ros, process=None)
        asked.proc.wait(timeout=30)
    finally:
        for subscription in subscriptions:
            ros.destroy_subscription(subscription)


def test_every_node_exits_within_2_s_of_sigterm_under_three_robots_traffic(start_node, ros, tmp_path):
    """Three robots, each a mapper driven by its env_node at full speed, and one recorder taking their missions.
    Progress is read from the actors' logs, so that this process adds no reader of its own to the traffic."""
    robots = ["/uav1", "/uav2", "/uav3"]
    topics = [f"{robot}/{name}" for robot in robots for name in ("step_result", "action")]
    processes = {"recorder_node": start_node("recorder_node", ["-p", f"output:={tmp_path / 'bag'}",
                                                               "-p", f"topics:=[{', '.join(topics)}]",
                                                               "-p", "discovery_period:=0.1"])}
    for robot in robots:
        processes[f"mapper_node {robot}"] = start_node(
            "mapper_node", ["-r", f"__ns:={robot}", "-p", "world:=rooms:seed=1"], namespace=robot)
        processes[f"env_node {robot}"] = start_node(
            "env_node", ["-r", f"__ns:={robot}", "-p", "world:=rooms:seed=1", "-p", "timeout:=30.0"],
            namespace=robot)
    wait_until(lambda: is_recording(ros, topics), 60, "the recorder on every robot's mission", spin_node=ros)
    actors = [processes[f"env_node {robot}"] for robot in robots]
    wait_until(lambda: all("episode 2:" in actor.output() for actor in actors), 120,
               "every robot through two episodes", spin_node=ros)
    seconds = {name: process.stop(signal.SIGTERM, timeout=5.0) for name, process in processes.items()}
    slow = {name: round(s, 2) for name, s in seconds.items() if s > 2.0}
    assert not slow, f"nodes took more than 2 s to exit on SIGTERM: {slow}"
    codes = {name: process.proc.returncode for name, process in processes.items()}
    assert set(codes.values()) == {0}, codes
    counts = {name: topic.count for name, topic in BagReader(tmp_path / "bag").topics().items()}
    assert all(counts[f"{robot}/step_result"] > 0 for robot in robots), counts


def test_an_actor_without_its_mapper_gives_up_after_its_timeout(start_node):
    actor = start_node("env_node", ["-p", "episodes:=1", "-p", "timeout:=1.0", "-p", "mapper_namespace:=/nobody"],
                       wait=False)  # it may have given up before the graph shows it
    deadline = time.monotonic() + 30.0
    code = actor.proc.wait(timeout=max(deadline - time.monotonic(), 0.0))
    assert code == 1, actor.output()
    assert "/nobody/reset" in actor.output() and "giving up" in actor.output()


@pytest.mark.parametrize("override, message", [("resolution:=-1", "resolution")])
def test_an_integer_literal_for_a_float_parameter_is_judged_by_its_range(override, message):
    import subprocess

    from conftest import ros2_run_path
    result = subprocess.run([ros2_run_path("mapper_node"), "--ros-args", "-p", override], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2 and message in result.stderr and "[0.05, 1.0]" in result.stderr, result.stderr
    assert "decimal point" in result.stderr
