"""explore_node as other stacks use it: a mission is a ROS action served beside mapper_node and
policy_server_node, each in its own process; its feedback, result, path and markers arrive over ROS; a mission
can be cancelled; a second goal during a mission is refused; the launch mission ends the node by itself; a signal
mid-mission aborts the goal with a result; the node says what it serves and logs pauses."""
from __future__ import annotations

import signal

import pytest
import torch
from conftest import wait_until

from mav_explore_rl.checkpoints import policy_checkpoint
from mav_explore_rl.env_config import EnvConfig
from mav_explore_rl.learner import DQNLearner
from mav_explore_rl.learner_config import LearnerConfig

TIMEOUT_S = 60.0


@pytest.fixture
def explore_client(ros):
    from mav_explore_msgs.action import Explore
    from rclpy.action import ActionClient
    client = ActionClient(ros, Explore, "explore")
    yield client
    client.destroy()


def send(ros, client, feedback: list, **goal):
    from mav_explore_msgs.action import Explore
    wait_until(lambda: client.server_is_ready(), TIMEOUT_S, "the explore action server", spin_node=ros)
    future = client.send_goal_async(Explore.Goal(**goal), feedback_callback=lambda f: feedback.append(f.feedback))
    wait_until(future.done, TIMEOUT_S, "the goal's answer", spin_node=ros)
    return future.result()


def result_of(ros, handle, process):
    future = handle.get_result_async()
    wait_until(future.done, TIMEOUT_S, "the mission's result", spin_node=ros, process=process)
    return future.result()


def pause_client(ros):
    """ask(paused) -> the pause_exploration service's response."""
    from std_srvs.srv import SetBool
    pause = ros.create_client(SetBool, "pause_exploration")

    def ask(paused: bool):
        future = pause.call_async(SetBool.Request(data=paused))
        wait_until(future.done, TIMEOUT_S, "the pause service's answer", spin_node=ros)
        return future.result()
    return pause, ask


def said(process, text: str) -> bool:
    return text in process.output()


def wait_for_words(ros, process, text: str) -> None:
    """Until the process has written `text` (its log lines reach the file in their own time)."""
    wait_until(lambda: said(process, text), TIMEOUT_S, f"{process.name} saying {text!r}", spin_node=ros,
               process=process)


def test_a_dqn_mission_over_ros_reports_its_progress_and_ends_at_its_budget(start_node, ros, tmp_path,
                                                                            explore_client):
    from action_msgs.msg import GoalStatus
    from nav_msgs.msg import Path
    from visualization_msgs.msg import MarkerArray
    model = tmp_path / "model.pt"
    rules = EnvConfig()  # the policy server's: a model for the default rules' frames (their path trail)
    learner = DQNLearner(LearnerConfig(), channels=rules.frames * rules.frame_channels)
    torch.save(policy_checkpoint(learner, rules.no_reverse, rules.trail_steps), model)
    paths, markers = [], []
    subscriptions = [ros.create_subscription(Path, "exploration_path", paths.append, 10),
                     ros.create_subscription(MarkerArray, "exploration_markers", markers.append, 10)]
    processes = [start_node("mapper_node", ["-p", "world:=rooms:seed=2"]),
                 start_node("policy_server_node", ["-p", f"checkpoint:={model}"]),
                 start_node("explore_node", ["-p", "agent:=dqn", "-p", "global_planner:=best-position"])]
    feedback = []
    handle = send(ros, explore_client, feedback, max_steps=80)
    assert handle.accepted
    refused = send(ros, explore_client, [], max_steps=10)  # one mission at a time
    assert not refused.accepted
    answer = result_of(ros, handle, processes[2])
    result = answer.result
    assert answer.status == GoalStatus.STATUS_SUCCEEDED
    assert result.end_reason == "step_budget" and result.steps == 80
    assert 0.0 < result.coverage <= 1.0 and result.distance_m > 0.0
    # Feedback and result travel on topics of their own: the last feedback may arrive after the result.
    wait_until(lambda: feedback and feedback[-1].steps == 80, TIMEOUT_S, "the mission's last feedback",
               spin_node=ros)
    steps = [f.steps for f in feedback]
    assert steps == sorted(steps) and steps[-1] == 80 and len(steps) >= 5
    coverages = [f.coverage for f in feedback]
    assert coverages == sorted(coverages) and coverages[-1] == pytest.approx(result.coverage)
    assert {f.state for f in feedback} <= {"local", "global", "home"}
    segments = [(s.first_step, s.last_step, s.kind) for s in result.planned_segments]
    assert all(1 <= first <= last <= 80 and kind in ("best-position", "home") for first, last, kind in segments)
    assert all(a[1] < b[0] for a, b in zip(segments, segments[1:])), segments  # in order, none overlapping
    # a feedback sent while a plan was flown follows a step of that plan
    for f in feedback:
        if f.state in ("global", "home"):
            assert any(first <= f.steps <= last for first, last, _ in segments), (f.steps, segments)
    wait_until(lambda: paths and len(paths[-1].poses) == 81, TIMEOUT_S, "the whole path", spin_node=ros)
    assert paths[-1].header.frame_id == "map"
    wait_until(lambda: markers, TIMEOUT_S, "the markers", spin_node=ros)
    assert {m.ns for m in markers[-1].markers} == {"frontiers", "plan"}
    for subscription in subscriptions:
        ros.destroy_subscription(subscription)
    for process in reversed(processes):
        assert process.stop(signal.SIGINT, timeout=3.0) <= 3.0, f"{process.name}:\n{process.output()}"
        assert process.proc.returncode == 0, f"{process.name} exited {process.proc.returncode}:\n{process.output()}"


def test_a_cancelled_mission_stops_where_it_is(start_node, ros, explore_client):
    from action_msgs.msg import GoalStatus
    processes = [start_node("mapper_node", ["-p", "world:=rooms:seed=2"]),
                 start_node("explore_node", ["-p", "agent:=frontier"])]
    feedback = []
    handle = send(ros, explore_client, feedback, max_steps=100000, global_planner="none")
    wait_until(lambda: feedback and feedback[-1].steps >= 30, TIMEOUT_S, "30 steps of feedback", spin_node=ros)
    cancel = handle.cancel_goal_async()
    wait_until(cancel.done, TIMEOUT_S, "the cancel's answer", spin_node=ros)
    answer = result_of(ros, handle, processes[1])
    assert answer.status == GoalStatus.STATUS_CANCELED and answer.result.end_reason == "cancelled"
    assert 30 <= answer.result.steps < 100000
    again = send(ros, explore_client, [], max_steps=20, global_planner="frontier")  # the node takes the next
    assert again.accepted and result_of(ros, again, processes[1]).result.steps == 20
    unknown = send(ros, explore_client, [], max_steps=20, global_planner="teleport")
    assert not unknown.accepted


def test_a_paused_mission_holds_and_resumes(start_node, ros, explore_client):
    from mav_explore_msgs.msg import StepResult

    from mav_explore_mapper.interface import LOCKSTEP_QOS
    processes = [start_node("mapper_node", ["-p", "world:=rooms:seed=2"]),
                 start_node("explore_node", ["-p", "agent:=frontier"])]
    feedback, answers = [], []
    handle = send(ros, explore_client, feedback, max_steps=400, global_planner="none")
    wait_until(lambda: feedback and feedback[-1].steps >= 20, TIMEOUT_S, "20 steps of feedback", spin_node=ros)
    pause, ask = pause_client(ros)
    assert ask(True).message == "paused"
    wait_until(lambda: feedback[-1].state == "paused", TIMEOUT_S, "feedback saying paused", spin_node=ros)
    subscription = ros.create_subscription(StepResult, "step_result", answers.append, LOCKSTEP_QOS)
    wait_until(lambda: subscription.get_publisher_count() > 0, TIMEOUT_S, "the mapper's step_result", spin_node=ros)
    held = feedback[-1].steps
    assert ask(True).message == "paused"  # a round trip through explore_node's executor: it is alive, and
    assert not answers and feedback[-1].steps == held  # no command was sent meanwhile
    assert ask(False).message == "running"
    answer = result_of(ros, handle, processes[1])
    assert answer.result.steps == 400 and answer.result.end_reason == "step_budget" and answers
    ros.destroy_subscription(subscription)
    ros.destroy_client(pause)


def test_the_launch_mission_runs_to_its_end_and_the_node_exits_by_itself(start_node, ros):
    mapper = start_node("mapper_node", ["-p", "world:=rooms:seed=2"])
    # start_on_launch: its first reset may meet a mapper still building its world (10 s default timeout)
    explorer = start_node("explore_node", ["-p", "agent:=frontier", "-p", "start_on_launch:=true", "-p",
                                           "max_steps:=50", "-p", "timeout:=60.0"], wait=False)
    assert explorer.proc.wait(timeout=TIMEOUT_S) == 0, explorer.output()
    assert "mission ended (step_budget)" in explorer.output() and "50 steps" in explorer.output()
    assert mapper.proc.poll() is None


def test_bad_parameters_and_a_missing_mapper_are_reported(start_node):
    bad = start_node("explore_node", ["-p", "agent:=oracle"], wait=False)
    assert bad.proc.wait(timeout=TIMEOUT_S) == 2 and "agent" in bad.output() and "oracle" in bad.output()
    alone = start_node("explore_node", ["-p", "agent:=frontier", "-p", "start_on_launch:=true", "-p",
                                        "timeout:=1.0"], wait=False)
    assert alone.proc.wait(timeout=TIMEOUT_S) == 1
    assert "mission not started" in alone.output() and "reset" in alone.output()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_mid_mission_aborts_its_goal_and_the_client_gets_the_result(start_node, ros, explore_client, sig):
    from action_msgs.msg import GoalStatus
    processes = [start_node("mapper_node", ["-p", "world:=rooms:seed=2"]),
                 start_node("explore_node", ["-p", "agent:=frontier"])]
    feedback = []
    handle = send(ros, explore_client, feedback, max_steps=100000, global_planner="none")
    result = handle.get_result_async()
    wait_until(lambda: feedback and feedback[-1].steps >= 20, TIMEOUT_S, "20 steps of feedback", spin_node=ros)
    explorer = processes[1]
    assert explorer.stop(sig, timeout=5.0) <= 3.0 and explorer.proc.returncode == 0, explorer.output()
    wait_until(result.done, TIMEOUT_S, "the aborted mission's result", spin_node=ros)
    answer = result.result()
    assert answer.status == GoalStatus.STATUS_ABORTED, answer.status
    assert answer.result.end_reason == "aborted" and "SIGINT or SIGTERM" in answer.result.message
    assert answer.result.steps >= 20
    assert said(explorer, "mission ended (aborted)"), explorer.output()


def test_it_says_what_it_serves_logs_pauses_and_a_goal_that_starts_paused(start_node, ros, explore_client):
    start_node("mapper_node", ["-p", "world:=rooms:seed=2"])
    explorer = start_node("explore_node", ["-p", "agent:=frontier"])
    wait_for_words(ros, explorer, "serving missions on action '/explore'")
    for text in ("pause_exploration on '/pause_exploration'", "mapper_node on '/reset', '/action', '/step_result'",
                 "path on '/exploration_path'", "agent frontier"):
        assert said(explorer, text), (text, explorer.output())
    pause, ask = pause_client(ros)
    assert ask(True).message == "no mission running; the next one starts paused"
    wait_for_words(ros, explorer, "paused: no mission running; the next one starts paused")
    handle = send(ros, explore_client, [], max_steps=30, global_planner="none")
    wait_for_words(ros, explorer, "mission started paused")
    assert ask(False).message == "running"
    wait_for_words(ros, explorer, "resumed at step 0: running")
    assert result_of(ros, handle, explorer).result.steps == 30
    ros.destroy_client(pause)


def test_sim_robot_node_says_what_it_publishes_and_waits_for(start_node, ros):
    robot = start_node("sim_robot_node", ["-p", "world:=rooms:seed=1"])
    wait_for_words(ros, robot, "waiting for goals on '/goal'")
    assert said(robot, "publishing a scan on '/scan' and odometry on '/odom' every 0.05 s"), robot.output()
