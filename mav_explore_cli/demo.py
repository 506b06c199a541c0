"""`mav-explore demo`: the project end to end as it stands.

A mapper_node runs in its own process on a real map and a recorder_node records the mission to an MCAP bag;
this process drives the mapper over ROS topics, lockstep, with a random policy that never repeats a move that
was just refused, then draws the coverage curve and the trajectory over the map the mapper published, and checks
the bag. (The learned agent and the frontier planner take the policy's place as they land.)
"""
from __future__ import annotations

import json
import shutil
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
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", type=Path, default=Path("demo_output"))
    parser.set_defaults(run=run)


def random_non_repeating_action(rng: np.random.Generator, refused: int | None) -> int:
    choices = [a for a in range(4) if a != refused]
    return int(rng.choice(choices))


def run(args) -> int:
    from nav_msgs.msg import OccupancyGrid

    from mav_explore_bag.reader import check
    from mav_explore_cli import plots
    from mav_explore_cli.processes import mapper_session
    from mav_explore_mapper.interface import MAP_QOS
    from mav_explore_mapper.ros_messages import occupancy_from_grid_message
    from mav_explore_mapper.worlds import make_world

    args.output.mkdir(parents=True, exist_ok=True)
    print(f"demo: mapper_node on '{args.world}', {args.steps} steps of a random policy over ROS")
    bag, logs = args.output / "bag", args.output / "logs"
    for old in (bag, logs):  # keep only this run's bag and logs
        if old.exists():
            shutil.rmtree(old)
    topics = ("/step_result", "/action", "/map", "/pose")
    recorder_args = ["-p", f"output:={bag}", "-p", "discovery_period:=0.1", "-p", f"topics:=[{', '.join(topics)}]"]
    mapper_args = ["-p", f"world:={args.world}", "-p", "map_period:=0.2"]
    with mapper_session("mav_explore_demo", logs, mapper_args, recorder_args, topics[:3]) as (node, client):
        maps: list[OccupancyGrid] = []
        node.create_subscription(OccupancyGrid, "map", maps.append, MAP_QOS)
        response = client.reset(seed=args.seed, world=args.world)
        if not response.success:
            raise SystemExit(f"demo: reset refused: {response.message}")
        rng = np.random.default_rng(args.seed)
        result = response.initial
        poses, coverage, collisions, refused = [], [result.coverage], 0, None
        poses.append((result.pose.position.x, result.pose.position.y))
        for _ in tqdm(range(args.steps), desc="exploring", unit="step"):
            action = random_non_repeating_action(rng, refused)
            result = client.step(action)
            refused = action if result.collision else None
            collisions += result.collision
            poses.append((result.pose.position.x, result.pose.position.y))
            coverage.append(result.coverage)
        stamp = result.header.stamp
        client.spin_until(lambda: maps and (maps[-1].header.stamp.sec, maps[-1].header.stamp.nanosec)
                           >= (stamp.sec, stamp.nanosec), "topic 'map'", 10.0)

    known, origin, resolution = occupancy_from_grid_message(maps[-1])
    truth = make_world(args.world)
    plots.coverage_plot({"random (no repeated refused move)": np.array(coverage)}, args.output / "coverage.png",
                        title=f"Coverage over ROS: {args.world.split('/')[-1]}")
    plots.trajectory_plot(truth, known, origin, resolution, np.array(poses),
                          args.output / "trajectory.png", title=f"{args.steps} steps, final coverage "
                                                                f"{coverage[-1]:.2f}")
    healthy, report, contents = check(bag)
    summary = {"world": args.world, "steps": args.steps, "final_coverage": round(float(coverage[-1]), 4),
               "collisions": int(collisions), "known_voxels": int(result.known_voxels),
               "pictures": [str(args.output / "coverage.png"), str(args.output / "trajectory.png")],
               "bag": str(bag), "bag_healthy": healthy, "bag_topics": contents["topics"]}
    (args.output / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    for line in report:
        print(line)
    print(f"replay it: replay_node --ros-args -p bag:={bag}   or: mav-explore bag export {bag}")
    return 0 if healthy else 1
