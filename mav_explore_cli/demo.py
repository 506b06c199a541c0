"""`mav-explore demo` (`make demo`): an exploration mission on a real map, as a user would run it with the
package's launch files.

record.launch.xml (recorder_node) and mission.launch.xml (mapper_node simulating the map, policy_server_node
serving the shipped model, explore_node) run under this project's launcher, every node its own process. Once the
recorder records the mission's topics, this process sends explore_node an `explore` goal (the DQN as local agent,
the best-position planner by default) and follows its feedback; when the mission has ended, it stops the nodes,
reads the bag back, draws the coverage curve and the trajectory from the mapper's recorded answers over the last
map it published (the steps flown from a global plan in the plan's colour, from the goal's result), checks the bag,
and prints a summary line.
"""
from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np
import rclpy
from mav_explore_msgs.action import Explore
from mav_explore_msgs.msg import StepResult
from nav_msgs.msg import OccupancyGrid
from rclpy.action import ActionClient
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rclpy.time import Time
from std_srvs.srv import SetBool
from tqdm import tqdm

from mav_explore_bag.interface import is_recording
from mav_explore_bag.reader import BagReader, check
from mav_explore_cli import evaluate
from mav_explore_cli.launch import Supervisor, launch_file_path, read_launch_file
from mav_explore_mapper.interface import LOCKSTEP_QOS, MAP_QOS, MAP_TOPIC, STEP_RESULT_TOPIC
from mav_explore_mapper.ros_messages import occupancy_from_grid_message
from mav_explore_mapper.worlds import make_world
from mav_explore_missions.evaluation import SHARED_MAPS
from mav_explore_missions.interface import EXPLORE_ACTION, PAUSE_SERVICE
from mav_explore_rl import reports

DEFAULT_MAP = SHARED_MAPS / "navigation_tutorials" / "willow-full.yaml"


def add_parser(commands) -> None:
    parser = commands.add_parser("demo", help="explore a real map over ROS and draw what happened",
                                 description=__doc__)
    parser.add_argument("--world", default=f"map:{DEFAULT_MAP}" if DEFAULT_MAP.exists() else "rooms:seed=1",
                        help="world spec (default: the Willow Garage floor plan from ../shared/maps)")
    parser.add_argument("--steps", type=int, default=3000, help="the mission's step budget")
    parser.add_argument("--agent", choices=("dqn", "frontier", "random"), default="dqn")
    parser.add_argument("--global-planner", choices=("none", "best-position", "frontier"), default="best-position")
    parser.add_argument("--model", type=Path, help="the dqn agent's model.pt (default: the shipped model)")
    parser.add_argument("--seed", type=int, default=0, help="the mapper's first episode seed (the spawn)")
    parser.add_argument("--output", type=Path, default=Path("demo_output"))
    parser.set_defaults(run=run)


def mission_nodes(args, bag: Path, topics: tuple[str, ...]) -> list:
    """The recorder first, then the mission's nodes, as the package's launch files start them."""
    recorder = read_launch_file(launch_file_path("record.launch.xml"),
                                {"output": str(bag), "topics": f"[{', '.join(topics)}]"})
    mission = {"world": args.world, "seed": str(args.seed), "map_period": "0.5", "agent": args.agent,
               "planner": args.global_planner, "max_steps": str(args.steps)}
    if args.model:
        mission["checkpoint"] = str(args.model.resolve())
    return recorder + read_launch_file(launch_file_path("mission.launch.xml"), mission)


def run(args) -> int:
    args.output.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    label = evaluate.label(args.agent, args.global_planner)
    print(f"demo: {label} explores '{args.world}' over ROS, at most {args.steps} steps")
    bag, logs = args.output / "bag", args.output / "logs"
    for old in (bag, logs):  # keep only this run's bag and logs
        if old.exists():
            shutil.rmtree(old)
    topics = ("/step_result", "/action", "/map", "/pose", "/exploration_path")
    # A batch job: the nodes get time to exit cleanly (the bag finished), not the 2 s of an interactive launch.
    supervisor = Supervisor(mission_nodes(args, bag, topics), logs, echo=None, grace=10.0)
    rclpy.init()
    node = Node("mav_explore_demo")
    try:
        supervisor.start()

        def spin_until(condition, what: str, timeout: float) -> None:
            deadline = time.monotonic() + timeout
            while not condition():
                if not supervisor.watch():
                    raise SystemExit(f"demo: a node ended while waiting for {what}: {supervisor.exit_codes}; logs "
                                     f"in {logs}")
                if time.monotonic() > deadline:
                    raise SystemExit(f"demo: no {what} within {timeout:.0f} s; logs in {logs}")
                rclpy.spin_once(node, timeout_sec=0.05)

        explore = ActionClient(node, Explore, EXPLORE_ACTION)
        pause = node.create_client(SetBool, PAUSE_SERVICE)
        # The mapper publishes its map within map_period of a step: the bag's last map is the final one once a
        # map is newer than the last answer.
        stamps = {}
        for topic, message_type, qos in ((MAP_TOPIC, OccupancyGrid, MAP_QOS),
                                         (STEP_RESULT_TOPIC, StepResult, LOCKSTEP_QOS)):
            node.create_subscription(message_type, topic, lambda message, topic=topic: stamps.update(
                {topic: Time.from_msg(message.header.stamp)}), qos)

        def set_paused(paused: bool) -> None:
            answer = pause.call_async(SetBool.Request(data=paused))
            spin_until(answer.done, "answer of pause_exploration", 30.0)

        # The bag must hold the whole mission: explore_node publishes `action` only once a mission has started,
        # so the mission starts paused (after its reset) and goes on once the recorder takes `action` too.
        spin_until(lambda: explore.server_is_ready() and pause.service_is_ready() and
                   is_recording(node, ("/step_result", "/map")), "explore action server and recorder", 180.0)
        set_paused(True)
        bar = tqdm(total=args.steps, desc="exploring", unit="step")
        sent = explore.send_goal_async(Explore.Goal(max_steps=args.steps, global_planner=args.global_planner),
                                       feedback_callback=lambda f: bar.update(f.feedback.steps - bar.n))
        spin_until(sent.done, "answer to the explore goal", 30.0)
        if not sent.result().accepted:
            raise SystemExit("demo: explore_node refused the mission")
        spin_until(lambda: is_recording(node, topics), "recorder on every mission topic", 60.0)
        set_paused(False)
        finished = sent.result().get_result_async()
        while not finished.done():  # feedback every 10 steps: a mission that stops answering is reported
            steps = bar.n
            spin_until(lambda: finished.done() or bar.n > steps, "mission progress", 60.0)
        bar.close()
        mission = finished.result().result
        spin_until(lambda: MAP_TOPIC in stamps and stamps[MAP_TOPIC] > stamps.get(STEP_RESULT_TOPIC, Time()),
                   "map after the last step", 30.0)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        failure = supervisor.stop()
    exit_codes = supervisor.exit_codes
    # What happened, from the bag (the recorder has stopped, so it is whole): every answer of the mapper, and
    # the last map it published.
    results, maps = [], []
    for message in BagReader(bag).messages({"/step_result", "/map"}):
        if message.topic == "/step_result":
            results.append(deserialize_message(message.data, StepResult))
        else:
            maps.append(deserialize_message(message.data, OccupancyGrid))
    episode = results[-1].episode_id  # the mission's: explore_node started a new episode
    results = sorted((r for r in results if r.episode_id == episode), key=lambda r: r.step_id)
    coverage = np.array([r.coverage for r in results])
    poses = np.array([(r.pose.position.x, r.pose.position.y) for r in results])
    known, origin, resolution = occupancy_from_grid_message(maps[-1])
    segments = [(s.first_step, s.last_step, s.kind) for s in mission.planned_segments]
    if mission.steps != len(results) - 1:  # the segments count the mission's steps; the path is the bag's
        print(f"demo: the bag has {len(results) - 1} steps, the mission {mission.steps}: the planner's steps are not "
              f"coloured")
        segments = []
    reports.coverage_plot({label: coverage}, args.output / "coverage.png",
                          title=f"Coverage over ROS: {args.world.split('/')[-1]}")
    reports.trajectory_plot(make_world(args.world), known, origin, resolution, poses, args.output / "trajectory.png",
                            title=f"{label}: {len(results) - 1} steps, coverage {coverage[-1]:.2f}", segments=segments)
    healthy, report, contents = check(bag)
    reached = np.nonzero(coverage >= 0.9)[0]
    summary = {"world": args.world, "agent": label, "steps": len(results) - 1, "mission": mission.end_reason,
               "final_coverage": round(float(coverage[-1]), 4),
               "steps_to_90": int(reached[0]) if reached.size else None,
               "collisions": int(sum(r.collision for r in results)), "planned_segments": [list(s) for s in segments],
               "wall_s": round(time.monotonic() - started, 1),
               "pictures": [str(args.output / "coverage.png"), str(args.output / "trajectory.png")],
               "bag": str(bag), "bag_healthy": healthy, "bag_topics": contents["topics"], "exit_codes": exit_codes}
    (args.output / "summary.json").write_text(json.dumps(summary, indent=2))
    for line in report:
        print(line)
    print(f"replay it: replay_node --ros-args -p bag:={bag}   or: mav-explore bag export {bag}")
    print(f"demo: {label} on {args.world.split('/')[-1]}: coverage {coverage[-1]:.3f} after {len(results) - 1} "
          f"steps (mission ended: {mission.end_reason}), {summary['collisions']} collisions, {summary['wall_s']} s")
    return 0 if healthy and not failure else 1
