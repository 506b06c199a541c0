"""`mav-explore demo` (`make demo`): an exploration mission on a real map, as a user would run it with the
package's launch files.

record.launch.xml (recorder_node) and mission.launch.xml (mapper_node simulating the map, policy_server_node
serving the shipped model, explore_node) run under this project's launcher, every node its own process. Once the
recorder records the mission's topics, this process sends explore_node an `explore` goal (the DQN as local agent,
the frontier planner by default) and follows its feedback; when the mission has ended, it stops the nodes,
reads the bag back, draws the coverage curve and the trajectory from the mapper's recorded answers over the last
map it published (the steps flown from a global plan in the plan's colour, from the goal's result), checks the bag,
and prints a summary line. The summary says what was flown (world, seed, spawn: the pose of the episode's first
step result in the bag) and how the frontier baseline did from the same spawn: the frontier agent's mission on
the same world, seed and step budget, in-process on the simulated mapper (seconds; the mission over ROS takes
minutes), whose coverage curve the picture draws beside the demo's.
"""
from __future__ import annotations

import dataclasses
import json
import math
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
from mav_explore_cli.threads import add_threads_option
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.interface import LOCKSTEP_QOS, MAP_QOS, MAP_TOPIC, STEP_RESULT_TOPIC
from mav_explore_mapper.ros_messages import occupancy_from_grid_message
from mav_explore_mapper.worlds import make_world
from mav_explore_missions.evaluation import SHARED_MAPS, run_episode
from mav_explore_missions.interface import EXPLORE_ACTION, PAUSE_SERVICE
from mav_explore_missions.mission import MISSION_PLANNER, MissionConfig
from mav_explore_rl import reports
from mav_explore_rl.checkpoints import PolicyError

DEFAULT_MAP = SHARED_MAPS / "navigation_tutorials" / "willow-full.yaml"


def add_parser(commands) -> None:
    parser = commands.add_parser("demo", help="explore a real map over ROS and draw what happened",
                                 description=__doc__)
    parser.add_argument("--world", default=f"map:{DEFAULT_MAP}" if DEFAULT_MAP.exists() else "rooms:seed=1",
                        help="world spec (default: the Willow Garage floor plan from ../shared/maps)")
    parser.add_argument("--steps", type=int, default=MissionConfig.max_steps, help="the mission's step budget")
    parser.add_argument("--agent", choices=("dqn", "frontier", "random"), default="dqn")
    parser.add_argument("--global-planner", choices=("none", "best-position", "frontier"),
                        default=MISSION_PLANNER)
    parser.add_argument("--model", type=Path, help="the dqn agent's model.pt or the run folder of mav-explore train "
                        "holding it (default: the shipped model)")
    parser.add_argument("--seed", type=int, default=0,
                        help="the mapper's first seed: mapper_node starts an episode of it at start, and the mission's "
                             "reset takes the next one (--seed + 1: the summary says which was flown)")
    parser.add_argument("--output", type=Path, default=Path("demo_output"))
    add_threads_option(parser, "the policy server decides with")
    parser.set_defaults(run=run)


TOPICS = ("/step_result", "/action", "/map", "/pose", "/exploration_path")


def mission_nodes(args, bag: Path, topics: tuple[str, ...]) -> list:
    """The recorder first, then the mission's nodes, as the package's launch files start them."""
    recorder = read_launch_file(launch_file_path("record.launch.xml"),
                                {"output": str(bag), "topics": f"[{', '.join(topics)}]"})
    mission = {"world": args.world, "seed": str(args.seed), "map_period": "0.5", "agent": args.agent,
               "planner": args.global_planner, "max_steps": str(args.steps)}
    if args.model:
        mission["checkpoint"] = str(evaluate.model_file(args.model).resolve())
    # mission.launch.xml leaves the policy server's torch_threads to its default; the demo's --threads sets it.
    return recorder + [dataclasses.replace(node, parameters=node.parameters + (("torch_threads", str(args.threads)),))
                       if node.executable == "policy_server_node" else node
                       for node in read_launch_file(launch_file_path("mission.launch.xml"), mission)]


def spawn_of(first) -> dict:
    """The spawn of an episode: the pose of its step-0 step result (x, y in metres, yaw in radians)."""
    q = first.pose.orientation
    return {"x": round(first.pose.position.x, 3), "y": round(first.pose.position.y, 3),
            "yaw": round(math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z)), 3)}


def frontier_baseline(world, seed: int, steps: int) -> dict:
    """The frontier agent's mission on the same world, seed (so the same spawn) and step budget, in-process."""
    entry, path, _ = run_episode(world, "frontier", "none", seed, MissionConfig(max_steps=steps), None,
                                 MapperConfig())
    x, y = path[0]
    return {"agent": "frontier", "seed": seed, "spawn": {"x": round(float(x), 3), "y": round(float(y), 3)},
            "final_coverage": entry["final_coverage"], "steps": entry["steps"],
            "steps_to_90": entry["steps_to_90"], "collisions": entry["collisions"], "coverage": entry["coverage"]}


def run(args) -> int:
    try:
        nodes = mission_nodes(args, args.output / "bag", TOPICS)
    except PolicyError as exc:
        print(f"mav-explore demo: {exc}")
        return 2
    args.output.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    label = evaluate.label(args.agent, args.global_planner)
    threads = (f", the policy server on {args.threads} torch thread{'' if args.threads == 1 else 's'} (--threads)"
               if args.agent == "dqn" else "")
    print(f"demo: {label} explores '{args.world}' over ROS, at most {args.steps} steps{threads}")
    bag, logs = args.output / "bag", args.output / "logs"
    for old in (bag, logs):  # keep only this run's bag and logs
        if old.exists():
            shutil.rmtree(old)
    # A batch job: the nodes get time to exit cleanly (the bag finished), not the 2 s of an interactive launch.
    supervisor = Supervisor(nodes, logs, echo=None, grace=10.0)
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
        spin_until(lambda: is_recording(node, TOPICS), "recorder on every mission topic", 60.0)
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
    # mapper_node's own first episode (1) has --seed; every reset of explore_node takes the next seed.
    seed, spawn = args.seed + episode - 1, spawn_of(results[0])
    world = make_world(args.world)
    baseline = frontier_baseline(world, seed, args.steps)
    coverage = np.array([r.coverage for r in results])
    poses = np.array([(r.pose.position.x, r.pose.position.y) for r in results])
    known, origin, resolution = occupancy_from_grid_message(maps[-1])
    segments = [(s.first_step, s.last_step, s.kind) for s in mission.planned_segments]
    if mission.steps != len(results) - 1:  # the segments count the mission's steps; the path is the bag's
        print(f"demo: the bag has {len(results) - 1} steps, the mission {mission.steps}: the planner's steps are not "
              f"coloured")
        segments = []
    reports.coverage_plot({label: coverage}, args.output / "coverage.png",
                          title=f"Coverage over ROS: {args.world.split('/')[-1]}, seed {seed}",
                          baselines={"frontier baseline (in-process, same spawn)": np.array(baseline["coverage"])})
    reports.trajectory_plot(world, known, origin, resolution, poses, args.output / "trajectory.png",
                            title=f"{label}: {len(results) - 1} steps, coverage {coverage[-1]:.2f}", segments=segments)
    healthy, report, contents = check(bag)
    reached = np.nonzero(coverage >= 0.9)[0]
    summary = {"world": args.world, "seed": seed, "spawn": spawn, "agent": label, "steps": len(results) - 1,
               "mission": mission.end_reason, "final_coverage": round(float(coverage[-1]), 4),
               "steps_to_90": int(reached[0]) if reached.size else None,
               "collisions": int(sum(r.collision for r in results)), "planned_segments": [list(s) for s in segments],
               "wall_s": round(time.monotonic() - started, 1),
               "pictures": [str(args.output / "coverage.png"), str(args.output / "trajectory.png")],
               "bag": str(bag), "bag_healthy": healthy, "bag_topics": contents["topics"], "exit_codes": exit_codes,
               "baseline": {k: v for k, v in baseline.items() if k != "coverage"}}
    (args.output / "summary.json").write_text(json.dumps(summary, indent=2))
    for line in report:
        print(line)
    print(f"replay it: replay_node --ros-args -p bag:={bag}   or: mav-explore bag export {bag}")
    print(f"demo: {summary['wall_s']} s; pictures and summary.json in {args.output}")
    lead = summary["final_coverage"] - baseline["final_coverage"]
    # the same seed gives the same spawn unless the mapper's settings differ from the defaults the baseline flies
    where = "the same spawn" if (baseline["spawn"]["x"], baseline["spawn"]["y"]) == (spawn["x"], spawn["y"]) else \
        f"its own spawn ({baseline['spawn']['x']:.2f}, {baseline['spawn']['y']:.2f})"
    print(f"demo: {label} on {args.world.split('/')[-1]}, seed {seed}, spawn ({spawn['x']:.2f}, {spawn['y']:.2f}, "
          f"yaw {spawn['yaw']:.2f}): coverage {coverage[-1]:.3f} after {len(results) - 1} steps (mission ended: "
          f"{mission.end_reason}), {summary['collisions']} collisions; the frontier baseline from {where}: "
          f"{baseline['final_coverage']:.3f} after {baseline['steps']} steps, {baseline['collisions']} collisions "
          f"({'ahead' if lead > 0 else 'behind' if lead < 0 else 'level'} by {abs(lead):.3f})")
    return 0 if healthy and not failure else 1
