"""`mav-explore demo` (`make demo`): an exploration mission on a real map, as a user would run it in four
terminals.

recorder_node, mapper_node (simulating the map), policy_server_node (the shipped model) and explore_node (the
DQN as local agent, the best-position planner, one mission at start) run as processes of their own; the mission
is recorded to an MCAP bag. When explore_node has ended the mission, this process reads the bag back, draws the
coverage curve and the trajectory from the mapper's recorded answers over the last map it published, checks the
bag, and prints a summary line.
"""
from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from mav_explore_planning.evaluation import SHARED_MAPS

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


def run(args) -> int:
    from mav_explore_msgs.msg import StepResult
    from nav_msgs.msg import OccupancyGrid
    from nav_msgs.msg import Path as PathMessage
    from rclpy.serialization import deserialize_message

    from mav_explore_bag.reader import BagReader, check
    from mav_explore_cli import evaluate, plots
    from mav_explore_cli.processes import NodeProcess, mapper_session
    from mav_explore_mapper.ros_messages import occupancy_from_grid_message
    from mav_explore_mapper.worlds import make_world

    args.output.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    label = evaluate.label(args.agent, args.global_planner)
    print(f"demo: {label} explores '{args.world}' over ROS, at most {args.steps} steps")
    bag, logs = args.output / "bag", args.output / "logs"
    for old in (bag, logs):  # keep only this run's bag and logs
        if old.exists():
            shutil.rmtree(old)
    topics = ("/step_result", "/action", "/map", "/pose", "/exploration_path")
    recorder_args = ["-p", f"output:={bag}", "-p", "discovery_period:=0.1", "-p", f"topics:=[{', '.join(topics)}]"]
    mapper_args = ["-p", f"world:={args.world}", "-p", "map_period:=0.5", "-p", f"seed:={args.seed}"]
    explorer_args = ["-p", f"agent:={args.agent}", "-p", f"global_planner:={args.global_planner}", "-p",
                     f"max_steps:={args.steps}", "-p", "start_on_launch:=true"]
    with mapper_session("mav_explore_demo", logs, mapper_args, recorder_args, topics[:3]) as (node, client):
        paths: list[PathMessage] = []
        node.create_subscription(PathMessage, "exploration_path", paths.append, 1)  # for the progress bar only
        helpers = []
        try:
            if args.agent == "dqn":
                model = ["-p", f"checkpoint:={args.model.resolve()}"] if args.model else []
                helpers.append(NodeProcess.ros2_run("policy_server_node", model, logs))  # explore_node waits for it
            explorer = NodeProcess.ros2_run("explore_node", explorer_args, logs)
            helpers.append(explorer)
            bar = tqdm(total=args.steps, desc="exploring", unit="step")
            while explorer.proc.poll() is None:
                client.spin_until(lambda: explorer.proc.poll() is not None or
                                  (paths and len(paths[-1].poses) - 1 > bar.n), "explore_node", 60.0)
                if paths:
                    bar.update(len(paths[-1].poses) - 1 - bar.n)
            bar.close()
            if explorer.proc.returncode != 0:
                raise SystemExit(f"demo: explore_node exited {explorer.proc.returncode}:\n{explorer.output()[-2000:]}")
        finally:
            for process in reversed(helpers):
                process.stop(timeout=10.0)
    exit_codes = {process.name: process.proc.returncode for process in helpers}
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
    ended = next((line.split("mission ended (", 1)[1].split(")", 1)[0] for line in explorer.output().splitlines()
                  if "mission ended (" in line), "")
    coverage = np.array([r.coverage for r in results])
    poses = np.array([(r.pose.position.x, r.pose.position.y) for r in results])
    known, origin, resolution = occupancy_from_grid_message(maps[-1])
    plots.coverage_plot({label: coverage}, args.output / "coverage.png",
                        title=f"Coverage over ROS: {args.world.split('/')[-1]}")
    plots.trajectory_plot(make_world(args.world), known, origin, resolution, poses, args.output / "trajectory.png",
                          title=f"{label}: {len(results) - 1} steps, coverage {coverage[-1]:.2f}")
    healthy, report, contents = check(bag)
    reached = np.nonzero(coverage >= 0.9)[0]
    summary = {"world": args.world, "agent": label, "steps": len(results) - 1, "mission": ended,
               "final_coverage": round(float(coverage[-1]), 4),
               "steps_to_90": int(reached[0]) if reached.size else None,
               "collisions": int(sum(r.collision for r in results)), "wall_s": round(time.monotonic() - started, 1),
               "pictures": [str(args.output / "coverage.png"), str(args.output / "trajectory.png")],
               "bag": str(bag), "bag_healthy": healthy, "bag_topics": contents["topics"], "exit_codes": exit_codes}
    (args.output / "summary.json").write_text(json.dumps(summary, indent=2))
    for line in report:
        print(line)
    print(f"replay it: replay_node --ros-args -p bag:={bag}   or: mav-explore bag export {bag}")
    print(f"demo: {label} on {args.world.split('/')[-1]}: coverage {coverage[-1]:.3f} after {len(results) - 1} "
          f"steps (mission ended: {ended or 'not reported'}), {summary['collisions']} collisions, {summary['wall_s']} s")
    return 0 if healthy and not any(exit_codes.values()) else 1
