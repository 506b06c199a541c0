"""`mav-explore bag info|doctor|export`: look into recorded bags, with the ROS Python libraries installed in the
venv (rclpy and the message packages decode what `export` reads).

info    topics, types, message counts, duration and files; exits 1 (naming the damage) on a damaged file
doctor  integrity check (truncated file, missing index, missing schema, unreadable records); exits 1 on problems
export  a mission to CSV (one row per step_result) and PNGs (coverage of every episode, trajectories over the map)
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
from rclpy.serialization import deserialize_message

from mav_explore_bag.definitions import import_message_type
from mav_explore_bag.reader import BagReader, check
from mav_explore_mapper.interface import MAP_TOPIC, STEP_RESULT_TOPIC
from mav_explore_mapper.ros_messages import occupancy_from_grid_message
from mav_explore_rl import reports
from mav_explore_ros.names import absolute


MAX_TRAJECTORY_PICTURES = 20  # a long recording's CSV has every episode; pictures are drawn for the last ones


def add_parser(commands) -> None:
    parser = commands.add_parser("bag", help="inspect, check and export bags", description=__doc__)
    verbs = parser.add_subparsers(dest="verb", required=True)
    for verb, run in (("info", info), ("doctor", doctor), ("export", export)):
        sub = verbs.add_parser(verb)
        sub.add_argument("bag", type=Path, help="bag folder or .mcap file")
        sub.set_defaults(run=run)
        if verb == "export":
            sub.add_argument("--output", type=Path, help="folder for the CSV and PNGs (default: <bag>/export)")
            sub.add_argument("--namespace", default="", help="robot namespace of the mission topics")
            sub.add_argument("--episode", type=int, help="only this episode (the mapper's episode id)")


def info(args) -> int:
    """The contents; exit code 1 (and the damage named) when a file is damaged, whatever metadata.yaml says."""
    reader = BagReader(args.bag)
    topics = reader.topics()
    meta = reader.metadata or {}
    duration = meta.get("duration", {}).get("nanoseconds")
    print(f"bag:      {args.bag}")
    print(f"files:    {', '.join(f.name for f in reader.files)} "
          f"({sum(f.stat().st_size for f in reader.files if f.is_file()) / 1e6:.2f} MB)")
    if duration is not None:
        print(f"duration: {duration / 1e9:.3f} s")
    print(f"messages: {sum(t.count for t in topics.values())}")
    width = max((len(n) for n in topics), default=5)
    for name, topic in sorted(topics.items()):
        print(f"  {name:<{width}}  {topic.count:>8}  {topic.type}")
    healthy, report, _ = check(args.bag)
    for line in report:
        if line.startswith("problem"):
            print(line)
    if not healthy:
        print("the bag is damaged: the counts above are what metadata.yaml says, not what can be read "
              f"(mav-explore bag doctor {args.bag})")
    return 0 if healthy else 1


def doctor(args) -> int:
    ok, report, summary = check(args.bag)
    print(json.dumps(summary, indent=2))
    for line in report:
        print(line)
    print("bag is healthy" if ok else f"bag has problems ({sum(r.startswith('problem') for r in report)})")
    return 0 if ok else 1


def export(args) -> int:

    result_topic, map_topic = absolute(args.namespace, STEP_RESULT_TOPIC), absolute(args.namespace, MAP_TOPIC)
    reader = BagReader(args.bag)
    output = args.output or (args.bag if args.bag.is_dir() else args.bag.parent) / "export"
    output.mkdir(parents=True, exist_ok=True)
    step_type = import_message_type("mav_explore_msgs/msg/StepResult")
    grid_type = import_message_type("nav_msgs/msg/OccupancyGrid")
    rows, grid = [], None
    for message in reader.messages({result_topic, map_topic}):
        if message.topic == map_topic:
            grid = deserialize_message(message.data, grid_type)
            continue
        result = deserialize_message(message.data, step_type)
        if result.error:
            continue
        rows.append({"time_s": message.log_time_ns / 1e9, "episode_id": result.episode_id,
                     "step_id": result.step_id, "x": result.pose.position.x, "y": result.pose.position.y,
                     "coverage": result.coverage, "new_voxels": result.new_voxels,
                     "known_voxels": result.known_voxels, "collision": int(result.collision)})
    if not rows:
        elsewhere = sorted(name[:-len("/step_result")] for name in reader.topics()
                           if name.endswith("/step_result") and name != result_topic)
        hint = f"; namespaces with one: {', '.join(elsewhere)} (use --namespace {elsewhere[0]})" if elsewhere else ""
        print(f"export: no {result_topic} messages in '{args.bag}'{hint}")
        return 1
    with open(output / "mission.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    # One numbering everywhere: the mapper's episode id (env_node and the step results carry it too). An episode
    # with nothing after its reset's answer (step 0) was never explored: the mapper's start-up episode, a reset
    # followed by another one. It stays in the CSV, but is no episode of the pictures.
    recorded = sorted({r["episode_id"] for r in rows})
    episodes = explored = sorted({r["episode_id"] for r in rows if r["step_id"] > 0})
    if args.episode is not None:
        if args.episode not in episodes:
            why = "has no steps after its reset" if args.episode in recorded else "is not"
            print(f"export: episode {args.episode} {why} in '{args.bag}' (explored episodes: "
                  f"{', '.join(map(str, episodes)) or 'none'})")
            return 1
        episodes = [args.episode]
    if not episodes:
        print(f"export: no episode of '{args.bag}' has a step after its reset (episodes {', '.join(map(str, recorded))}"
              f" were only reset): nothing was explored; the step results are in {output / 'mission.csv'}")
        return 1
    by_episode = {e: [r for r in rows if r["episode_id"] == e] for e in episodes}
    reports.coverage_plot({f"episode {e}": np.array([r["coverage"] for r in by_episode[e]]) for e in episodes},
                          output / "coverage.png", title=f"Coverage: {args.bag.name}")
    pictures = [output / "coverage.png"]
    if grid is not None:
        known, origin, resolution = occupancy_from_grid_message(grid)
        for e in episodes[-MAX_TRAJECTORY_PICTURES:]:
            path = output / f"trajectory_episode_{e}.png"
            reports.trajectory_plot(None, known, origin, resolution,
                                    np.array([(r["x"], r["y"]) for r in by_episode[e]]), path,
                                    title=f"Trajectory of episode {e}: {args.bag.name} (the last map)")
            pictures.append(path)
    for problem in reader.problems:
        print(f"problem: {problem}")
    print(json.dumps({"rows": len(rows), "csv": str(output / "mission.csv"), "episodes": episodes,
                      "not_explored": [e for e in recorded if e not in explored],
                      "pictures": [str(p) for p in pictures]}, indent=2))
    return 0
