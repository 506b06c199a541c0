"""Recording and replay: bags judged by independent readers (mcap + mcap-ros2-support, rosbags), replayed onto
the graph, inspected, exported, damaged, filled to a full disk, and turned back into episodes."""
from __future__ import annotations

import re
import shutil
import signal
import subprocess
from collections import Counter

import numpy as np
import pytest
import yaml
from conftest import wait_until

from mav_explore_bag.definitions import complete_definition
from mav_explore_bag.interface import is_recording
from mav_explore_bag.reader import BagReader, check
from mav_explore_bag.writer import BagWriter
from mav_explore_cli.processes import ros2_run_path
from mav_explore_mapper.client import MapperClient

MISSION_TOPICS = ("step_result", "esdf_submap", "new_voxels", "collision", "pose")
STEPS = 60


def mav_explore(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([ros2_run_path("mav-explore"), *map(str, args)], capture_output=True, text=True,
                          timeout=120)


def wait_recording(ros, topics: list[str], timeout: float = 30.0) -> None:
    wait_until(lambda: is_recording(ros, topics), timeout, f"recorder_node on {topics}", spin_node=ros)


def test_complete_definitions_carry_every_dependency_once():
    text = complete_definition("mav_explore_msgs/msg/StepResult")
    assert text.startswith("# What the mapper answers")
    for dep in ("mav_explore_msgs/msg/LocalMap", "std_msgs/msg/Header", "builtin_interfaces/msg/Time",
                "geometry_msgs/msg/Pose", "geometry_msgs/msg/Point", "geometry_msgs/msg/Quaternion"):
        assert text.count(f"\nMSG: {dep}\n") == 1, dep
    assert "=" * 80 + "\nMSG: " in text


def topics_on_disk(bag) -> set[str]:
    """The topics of the messages a recorder has put on disk so far (its bag still open)."""
    if not any(bag.glob("*.mcap")):
        return set()
    return {message.topic for message in BagReader(bag).messages()}


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    """A recorded mission: a recorder started first (every topic), then a namespaced mapper reset until the
    recorder gets its messages, and driven STEPS steps from one more reset (the mission's episode)."""
    import rclpy
    from rclpy.node import Node

    from mav_explore_cli.processes import NodeProcess
    folder = tmp_path_factory.mktemp("mission")
    bag = folder / "bag"
    logs = folder / "logs"
    rclpy_context = rclpy.Context()
    rclpy.init(context=rclpy_context)
    node = Node("mission_driver", context=rclpy_context)
    from rclpy.executors import SingleThreadedExecutor
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    recorder = NodeProcess.ros2_run("recorder_node", ["-p", f"output:={bag}", "-p", "discovery_period:=0.1",
                                                      "-p", "chunk_size:=65536"], logs)
    mapper = NodeProcess.ros2_run("mapper_node", ["-r", "__ns:=/uav1", "-p", "world:=rooms:seed=2",
                                                  "-p", "map_period:=0.1"], logs)
    try:
        client = MapperClient(node, "/uav1", timeout=30.0, executor=executor)
        client.wait_ready()
        client.spin_until(lambda: is_recording(node, [f"/uav1/{t}" for t in MISSION_TOPICS + ("map",)]),
                          "recorder_node subscribing to /uav1 topics", 30.0)
        # The mapper's writers match the recorder's new readers some time after the graph shows them: reset
        # (which publishes on every mission topic) until every mission topic has reached the bag, so that the
        # mission itself is recorded whole. A step result fills a chunk, so each one puts the chunk on disk.
        for _ in range(100):
            client.reset(seed=1)
            if {f"/uav1/{t}" for t in MISSION_TOPICS} <= topics_on_disk(bag):
                break
        else:
            raise AssertionError(f"the mission topics never all reached the bag: {topics_on_disk(bag)}")
        reset = client.reset(seed=3)
        results = [reset.initial] + [client.step(int(a)) for a in np.random.default_rng(3).integers(0, 4, STEPS)]
        assert recorder.stop(signal.SIGINT, timeout=10.0) < 10.0, recorder.output()
        assert recorder.proc.returncode == 0, recorder.output()
    finally:
        recorder.stop()
        mapper.stop()
        node.destroy_node()
        rclpy_context.try_shutdown()
    return {"bag": bag, "episode": reset.initial.episode_id, "results": results, "log": recorder.output()}


def test_independent_readers_read_every_message_of_a_recorded_mission(mission):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    bag = mission["bag"]
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap" and meta["relative_file_paths"]
    listed = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert {f"/uav1/{t}" for t in MISSION_TOPICS} | {"/uav1/map"} <= set(listed), "namespaced topics found late"
    assert "transient_local" in listed["/uav1/map"]["topic_metadata"]["offered_qos_profiles"]

    # mcap + mcap-ros2-support: every message decodes with the schema stored in the file.
    decoded = Counter()
    episode_steps = []
    mission_topics = {f"/uav1/{t}": [] for t in MISSION_TOPICS}
    for path in meta["relative_file_paths"]:
        with open(bag / path, "rb") as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            assert reader.get_header().profile == "ros2"
            for schema, channel, message, ros_msg in reader.iter_decoded_messages():
                assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
                assert "offered_qos_profiles" in channel.metadata
                decoded[channel.topic] += 1
                mission_topics.get(channel.topic, []).append(ros_msg)
                if channel.topic == "/uav1/step_result" and ros_msg.episode_id == mission["episode"]:
                    episode_steps.append(ros_msg.step_id)
    assert episode_steps == list(range(STEPS + 1)), "every step of the episode, in order, once"
    assert all(decoded[name] == listed[name]["message_count"] for name in listed)

    # rosbags, a separate rosbag2 implementation, reads the folder through metadata.yaml.
    counted = Counter()
    with AnyReader([bag]) as reader:
        for connection, timestamp, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            counted[connection.topic] += 1
            if connection.topic == "/uav1/esdf_submap":
                assert message.width == 128 and len(message.esdf) == 128 * 128
    assert counted == decoded
    # Every mission topic carries the facts of every step of the episode, in order (after those of the resets
    # before it).
    results = mission["results"]
    assert len(results) == STEPS + 1
    for topic, field in (("new_voxels", "new_voxels"), ("collision", "collision")):
        assert [m.data for m in mission_topics[f"/uav1/{topic}"][-len(results):]] == \
            [getattr(r, field) for r in results], topic
    assert [(m.pose.position.x, m.pose.position.y) for m in mission_topics["/uav1/pose"][-len(results):]] == \
        [(r.pose.position.x, r.pose.position.y) for r in results]
    for recorded, result in zip(mission_topics["/uav1/esdf_submap"][-3:], results[-3:]):
        np.testing.assert_array_equal(np.array(recorded.esdf, dtype=np.float32), np.array(result.submap.esdf))


def test_bag_info_doctor_and_export(mission, tmp_path):
    info = mav_explore("bag", "info", mission["bag"])
    assert info.returncode == 0 and "/uav1/step_result" in info.stdout and "mav_explore_msgs/msg/StepResult" in info.stdout
    doctor = mav_explore("bag", "doctor", mission["bag"])
    assert doctor.returncode == 0 and "bag is healthy" in doctor.stdout, doctor.stdout
    export = mav_explore("bag", "export", mission["bag"], "--namespace", "/uav1", "--output", tmp_path)
    assert export.returncode == 0, export.stdout + export.stderr
    rows = (tmp_path / "mission.csv").read_text().splitlines()
    assert rows[0].startswith("time_s,episode_id,step_id,x,y,coverage") and len(rows) >= STEPS + 2
    pictures = ["coverage.png"] + sorted(p.name for p in tmp_path.glob("trajectory_episode_*.png"))
    # the mission's episode drawn; the fixture's warm-up resets are episodes without a step, not drawn
    assert pictures == ["coverage.png", f"trajectory_episode_{mission['episode']}.png"], pictures
    for picture in pictures:
        assert (tmp_path / picture).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    unnamed = mav_explore("bag", "export", mission["bag"], "--output", tmp_path / "unnamed")
    assert unnamed.returncode == 1 and "namespaces with one: /uav1 (use --namespace /uav1)" in unnamed.stdout


def test_replay_publishes_the_bag_with_its_qos(mission, start_node, ros):
    from mav_explore_msgs.msg import StepResult
    from nav_msgs.msg import OccupancyGrid
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    received, maps = [], []
    ros.create_subscription(StepResult, "/uav1/step_result", received.append,
                            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    ros.create_subscription(OccupancyGrid, "/uav1/map", maps.append,
                            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
    topics = BagReader(mission["bag"]).topics()
    recorded = topics["/uav1/step_result"].count
    replay = start_node("replay_node", ["-p", f"bag:={mission['bag']}", "-p", "rate:=20.0", "-p",
                                        "topics:=[/uav1/step_result, /uav1/map]", "-p", "wait_for_subscribers:=true"],
                        wait=False)
    wait_until(lambda: replay.proc.poll() is not None, 60, "the replay to finish", spin_node=ros)
    played = recorded + topics["/uav1/map"].count
    assert replay.proc.returncode == 0 and f"{played} messages published" in replay.output(), replay.output()
    wait_until(lambda: len(received) >= recorded, 10, "the replayed step results", spin_node=ros)
    assert [m.step_id for m in received][-STEPS:] == list(range(1, STEPS + 1)) and len(received) == recorded
    assert maps, "the map was played"
    # Played with the recorded QoS: a late subscriber to the latched map still gets it.
    late = []
    replay = start_node("replay_node", ["-p", f"bag:={mission['bag']}", "-p", "topics:=[/uav1/map]",
                                        "-p", "loop:=true"])
    latched = wait_until(lambda: [i.qos_profile for i in ros.get_publishers_info_by_topic("/uav1/map")
                                  if i.node_name == "replay_node"], 20, "the replayed map's publisher", spin_node=ros)
    assert latched[0].durability == DurabilityPolicy.TRANSIENT_LOCAL
    ros.create_subscription(OccupancyGrid, "/uav1/map", late.append,
                            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
    wait_until(lambda: late, 20, "a latched map from the replay", spin_node=ros, process=replay)
    assert "/uav1/pose" not in {name for name, _ in ros.get_topic_names_and_types()
                                if any(i.node_name == "replay_node" for i in ros.get_publishers_info_by_topic(name))}


def test_a_truncated_bag_is_reported_and_what_remains_is_played(mission, tmp_path, start_node, ros):
    from mav_explore_msgs.msg import StepResult
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    source = mission["bag"]
    damaged = tmp_path / "damaged"
    damaged.mkdir()
    files = sorted(source.glob("*.mcap"))
    data = files[0].read_bytes()
    (damaged / files[0].name).write_bytes(data[:int(len(data) * 0.6)])  # cut mid-file, as a crash would
    ok, report, _ = check(damaged)
    assert not ok and any("metadata.yaml is missing" in r for r in report)
    assert any("truncated" in r for r in report)
    doctor = mav_explore("bag", "doctor", damaged)
    assert doctor.returncode == 1 and "truncated" in doctor.stdout
    info = mav_explore("bag", "info", damaged)
    assert info.returncode == 1 and "the bag is damaged" in info.stdout and "truncated" in info.stdout
    with_metadata = tmp_path / "with_metadata"  # a file cut after the recorder finished: metadata.yaml still counts
    shutil.copytree(source, with_metadata)
    mcap = sorted(with_metadata.glob("*.mcap"))[0]
    mcap.write_bytes(mcap.read_bytes()[:int(len(data) * 0.6)])
    info = mav_explore("bag", "info", with_metadata)
    assert info.returncode == 1 and "the bag is damaged" in info.stdout, info.stdout
    reader = BagReader(damaged)
    recovered = sum(1 for m in reader.messages() if m.topic == "/uav1/step_result")
    assert 0 < recovered < BagReader(source).topics()["/uav1/step_result"].count
    assert any("unreadable after byte" in p and p.endswith("the summary and the index are missing)")
               for p in reader.problems), reader.problems
    received = []
    ros.create_subscription(StepResult, "/uav1/step_result", received.append,
                            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    replay = start_node("replay_node", ["-p", f"bag:={damaged}", "-p", "rate:=50.0", "-p",
                                        "topics:=[/uav1/step_result]"], wait=False)
    wait_until(lambda: replay.proc.poll() is not None, 60, "the replay of a damaged bag to finish", spin_node=ros)
    assert replay.proc.returncode == 0 and "bag damaged" in replay.output(), replay.output()
    assert f"{recovered} messages published" in replay.output()


def test_corruption_missing_schema_and_unknown_types_are_reported_not_crashed_on(mission, tmp_path):
    from mcap.reader import make_reader
    from mcap.writer import Writer
    source = sorted(mission["bag"].glob("*.mcap"))[0]
    with open(source, "rb") as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    chunk = chunks[len(chunks) // 2]
    corrupted = bytearray(source.read_bytes())
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    corrupted[middle:middle + 64] = bytes(64)  # zeros in the middle of a compressed chunk
    (tmp_path / "corrupted.mcap").write_bytes(bytes(corrupted))
    doctor = mav_explore("bag", "doctor", tmp_path / "corrupted.mcap")
    assert doctor.returncode == 1 and "problem:" in doctor.stdout and "unreadable after byte" in doctor.stdout
    # A channel without schema, and one of a type that is not installed anywhere here.
    with open(tmp_path / "odd.mcap", "wb") as stream:
        writer = Writer(stream)
        writer.start(profile="ros2")
        bare = writer.register_channel("/bare", "cdr", 0, {"offered_qos_profiles": ""})
        schema = writer.register_schema("unknown_pkg/msg/Thing", "ros2msg", b"int32 value\n")
        thing = writer.register_channel("/thing", "cdr", schema, {"offered_qos_profiles": ""})
        for i in range(3):
            writer.add_message(bare, i, b"\x00\x01\x00\x00", i)
            writer.add_message(thing, i, b"\x00\x01\x00\x00\x07\x00\x00\x00", i)
        writer.finish()
    ok, report, summary = check(tmp_path / "odd.mcap")
    assert not ok and any("'/bare' has no schema" in r for r in report)
    assert "unknown_pkg/msg/Thing" in summary["unknown_types"]
    info = mav_explore("bag", "info", tmp_path / "odd.mcap")
    assert info.returncode == 1 and "unknown_pkg/msg/Thing" in info.stdout and "no schema" in info.stdout


def test_a_full_disk_stops_recording_with_a_clear_error_and_a_readable_bag(start_node, ros, tmp_path):
    """A 1 MiB tmpfs as the bag's disk: the recorder says so, stops, and what it wrote is readable."""
    from std_msgs.msg import String
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    disk = tmp_path / "small_disk"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(disk)], capture_output=True)
    assert mounted.returncode == 0, f"cannot mount a small tmpfs: {mounted.stderr.decode()}"
    try:
        recorder = start_node("recorder_node", ["-p", f"output:={disk / 'bag'}", "-p", "topics:=[/chatter]",
                                                "-p", "chunk_size:=8192", "-p", "compression:=none",
                                                "-p", "discovery_period:=0.1"])
        publisher = ros.create_publisher(String, "/chatter", QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        wait_recording(ros, ["/chatter"])
        text = "x" * 4000
        sent = 0

        def stopped():
            nonlocal sent
            for _ in range(10):
                publisher.publish(String(data=f"{sent:06d}{text}"))
                sent += 1
            return "recording stopped" in recorder.output() or sent > 2000
        wait_until(stopped, 60, "the recorder to notice the full disk", spin_node=ros, process=recorder)
        assert "recording stopped" in recorder.output() and "No space left on device" in recorder.output()
        assert recorder.proc.poll() is None, "the recorder keeps running"
        recorder.stop()
        reader = BagReader(disk / "bag")
        readable = [m for m in reader.messages()]
        assert len(readable) > 50 and all(m.topic == "/chatter" for m in readable)
    finally:
        subprocess.run(["umount", str(disk)], capture_output=True)


def test_splitting_by_size_gives_several_files_read_as_one_bag(tmp_path):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    writer = BagWriter(tmp_path / "split", max_bytes=20_000, chunk_size=4096, compression="zstd")
    writer.add_topic("/chatter", "std_msgs/msg/String", "")
    noise = np.random.default_rng(0)
    for i in range(300):  # incompressible text, so that the files really grow
        text = f"{i:05d}" + noise.bytes(100).hex()
        writer.write("/chatter", serialize_message(String(data=text)), 1_000_000 * i)
    writer.close()
    meta = yaml.safe_load((tmp_path / "split" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert len(meta["relative_file_paths"]) > 2 and meta["message_count"] == 300
    assert sum(f["message_count"] for f in meta["files"]) == 300
    ok, report, _ = check(tmp_path / "split")
    assert ok, report
    from rclpy.serialization import deserialize_message
    texts = [deserialize_message(m.data, String).data[:5] for m in BagReader(tmp_path / "split").messages()]
    assert texts == [f"{i:05d}" for i in range(300)]


def test_recorded_missions_become_the_environments_episodes(start_node, ros, tmp_path):
    from mav_explore_rl.env import MavExploreEnv
    from mav_explore_rl.env_config import EnvConfig
    from mav_explore_rl.offline import episodes_from_bag
    start_node("mapper_node", ["-p", "world:=rooms:seed=4"])
    recorder = start_node("recorder_node", ["-p", f"output:={tmp_path / 'bag'}", "-p",
                                            "topics:=[/step_result, /action]", "-p", "discovery_period:=0.1"])
    wait_recording(ros, ["/step_result"])
    env = MavExploreEnv(transport="ros", world="rooms:seed=4", denoiser=None, max_episode_steps=25)
    live = []
    try:
        for seed in (1, 2):
            obs, _ = env.reset(seed=seed)
            if seed == 1:
                # The environment connects at its first reset; the recorder subscribes to `action` once it sees the
                # environment's publisher, and no command may go before that publisher has matched it.
                wait_recording(ros, ["/step_result", "/action"])
                wait_until(lambda: env.transport.client._action_pub.get_subscription_count() >= 2, 30,
                           "the mapper and the recorder on the environment's action topic", spin_node=ros)
            episode = {"observations": [obs], "actions": [], "rewards": []}
            rng = np.random.default_rng(seed)
            while True:
                action = int(rng.integers(4))
                obs, reward, terminated, truncated, _ = env.step(action)
                episode["observations"].append(obs), episode["actions"].append(action)
                episode["rewards"].append(reward)
                if terminated or truncated:
                    episode["ended"] = (terminated, truncated)
                    break
            live.append(episode)
    finally:
        env.close()
    recorder.stop()
    episodes, problems = episodes_from_bag(tmp_path / "bag", config=EnvConfig(max_episode_steps=25))
    assert not problems and len(episodes) == 2  # step ids start again at 1 in the second episode
    for offline, online in zip(episodes, live):
        assert offline.actions.tolist() == online["actions"]
        np.testing.assert_allclose(offline.rewards, online["rewards"], rtol=1e-6)
        assert (offline.observations == np.stack(online["observations"])).all()
        assert (offline.terminated, offline.truncated) == online["ended"]


class LidarRobot:
    """A simulated lidar robot for the live mapper: it holds its heading (`yaw`) whatever way it moves, flies to
    each goal and scans there, noise-free, against a true world whose corner lies at `corner` in the map frame."""

    RAYS, RANGE_MAX = 360, 8.0

    def __init__(self, world, corner: tuple[float, float], yaw: float, clearance: float = 0.6):
        self.world, self.corner, self.yaw, self.clearance = world, np.asarray(corner, dtype=float), yaw, clearance
        self.x, self.y = self.free_point_near(0.0, -2.5)

    def is_clear(self, x: float, y: float) -> bool:
        """No wall within `clearance` of (x, y) in the map frame, and inside the world."""
        res, cells = self.world.resolution, self.world.occupied
        (wx, wy), reach = (x, y) - self.corner, int(np.ceil(self.clearance / res))
        col, row = int(wx // res), int(wy // res)
        if not (reach <= row < cells.shape[0] - reach and reach <= col < cells.shape[1] - reach):
            return False
        rows, cols = np.mgrid[row - reach:row + reach + 1, col - reach:col + reach + 1]
        near = np.hypot((cols + 0.5) * res - wx, (rows + 0.5) * res - wy) <= self.clearance
        return not cells[rows[near], cols[near]].any()

    def free_point_near(self, x: float, y: float) -> tuple[float, float]:
        for radius in np.arange(0.0, 10.0, 0.2):
            for angle in np.linspace(0.0, 2 * np.pi, 16, endpoint=False):
                px, py = x + radius * np.cos(angle), y + radius * np.sin(angle)
                if self.is_clear(px, py):
                    return float(px), float(py)
        raise AssertionError(f"no free point near ({x}, {y})")

    def odom(self):
        from nav_msgs.msg import Odometry
        msg = Odometry()
        msg.header.frame_id, msg.child_frame_id = "odom", "base_link"
        msg.pose.pose.position.x, msg.pose.pose.position.y = self.x, self.y
        msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = np.sin(self.yaw / 2), np.cos(self.yaw / 2)
        return msg

    def scan(self):
        from sensor_msgs.msg import LaserScan

        from mav_explore_mapper.raycast import simulate_scan
        increment = 2 * np.pi / self.RAYS
        msg = LaserScan(angle_min=-np.pi, angle_max=-np.pi + (self.RAYS - 1) * increment, angle_increment=increment,
                        range_min=0.1, range_max=self.RANGE_MAX)
        msg.header.frame_id = "base_scan"
        angles = self.yaw + msg.angle_min + np.arange(self.RAYS) * increment
        ranges, hits = np.empty(self.RAYS), np.empty(self.RAYS, dtype=bool)
        wx, wy = (self.x, self.y) - self.corner
        simulate_scan(self.world.occupied, self.world.resolution, wx, wy, angles, self.RANGE_MAX,
                      np.zeros(self.RAYS), np.ones((3, self.RAYS)), 0.0, 0.0, 0.0, ranges, hits)
        msg.ranges = [float(r) if hit else float("inf") for r, hit in zip(ranges, hits)]  # REP 117: no return
        return msg


LIVE_MAP = (30.0, 30.0, -15.0, -15.0)  # width, height, corner x, y of the live map (metres)
LIVE_STEPS = 16
SCANS_PER_STEP = 2  # the robot scans twice at each goal: the mapper answers each scan


def drive_live_mission(ros, mapper, robot: LidarRobot, results: list, goals: list, odom_pub, scan_pub,
                       action_pub) -> list[int]:
    """Scans before the first command, then LIVE_STEPS random moves that keep the robot clear of the walls, each
    answered by SCANS_PER_STEP scans at its goal; the actions sent."""
    import time

    from mav_explore_msgs.msg import ActionCommand

    from mav_explore_mapper.commands import ACTION_DIRECTIONS
    width, height, corner_x, corner_y = LIVE_MAP

    def scan_until_answered(step_id: int, scans: int) -> None:
        """Scan at the robot's pose, one scan at a time (sent again when one is lost: best effort), until
        `scans` answers of `step_id` carry that pose."""
        def at_pose() -> int:
            return sum(1 for r in results if r.step_id == step_id and not r.error
                       and abs(r.pose.position.x - robot.x) < 1e-6 and abs(r.pose.position.y - robot.y) < 1e-6)
        for _ in range(10 * scans):
            if at_pose() >= scans:
                return
            known, give_up = len(results), time.monotonic() + 1.0
            odom_pub.publish(robot.odom())
            scan_pub.publish(robot.scan())
            wait_until(lambda: len(results) > known or time.monotonic() > give_up, 5, "an answer to a scan",
                       spin_node=ros, process=mapper)
        raise AssertionError(f"no {scans} answers of step {step_id} at ({robot.x}, {robot.y}): {results[-3:]}")

    def inside(x: float, y: float) -> bool:
        return corner_x + 1.0 < x < corner_x + width - 1.0 and corner_y + 1.0 < y < corner_y + height - 1.0

    scan_until_answered(0, SCANS_PER_STEP)  # before the first command: the episode's first observation
    rng = np.random.default_rng(7)
    sent = []
    for step_id in range(1, LIVE_STEPS + 1):
        targets = {a: (robot.x, robot.y) + ACTION_DIRECTIONS[a] * 0.5 for a in range(4)}
        action = int(rng.choice([a for a, t in targets.items() if inside(*t) and robot.is_clear(*t)]))
        known_goals = len(goals)
        action_pub.publish(ActionCommand(step_id=step_id, action=action))
        sent.append(action)
        wait_until(lambda: len(goals) > known_goals, 20, f"the goal of step {step_id}", spin_node=ros,
                   process=mapper)
        goal = goals[-1].pose.position
        assert (goal.x, goal.y) == pytest.approx(tuple(targets[action]))
        robot.x, robot.y = goal.x, goal.y  # its own controller flies it there, heading unchanged
        scan_until_answered(step_id, SCANS_PER_STEP)
    return sent


def test_a_recorded_live_mission_gives_back_the_actions_that_were_sent(start_node, ros, tmp_path):
    """A lidar robot holding yaw 0.3 rad (its heading says nothing about its moves) driven by ActionCommands
    through a live-mode mapper: the bag gives back exactly the commanded actions, one step per command whatever
    the number of scans that answered it. Recorded in another order, the same; without one action, the episode
    is cut there and the problem named."""
    from geometry_msgs.msg import PoseStamped
    from mav_explore_msgs.msg import ActionCommand, StepResult
    from nav_msgs.msg import Odometry
    from rclpy.qos import qos_profile_sensor_data
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import LaserScan

    from mav_explore_mapper.interface import LOCKSTEP_QOS
    from mav_explore_mapper.worlds import make_world
    from mav_explore_mapper.ros_messages import step_output_from_message
    from mav_explore_rl.env_config import EnvConfig
    from mav_explore_rl.episode_rules import EpisodeRules
    from mav_explore_rl.offline import episodes_from_bag
    width, height, corner_x, corner_y = LIVE_MAP
    mapper = start_node("mapper_node", ["-p", "mode:=live", "-p", f"live_width:={width}", "-p",
                                        f"live_height:={height}", "-p", f"live_origin_x:={corner_x}", "-p",
                                        f"live_origin_y:={corner_y}"])
    recorder = start_node("recorder_node", ["-p", f"output:={tmp_path / 'bag'}", "-p",
                                            "topics:=[/action, /step_result]", "-p", "discovery_period:=0.1"])
    # The true world's corner at the live map's corner: a map-frame pose minus the corner is a place in the grid.
    robot = LidarRobot(make_world("rooms:seed=1"), (corner_x, corner_y), yaw=0.3)
    results, goals = [], []
    subscriptions = [ros.create_subscription(StepResult, "/step_result", results.append, LOCKSTEP_QOS),
                     ros.create_subscription(PoseStamped, "/goal", goals.append, LOCKSTEP_QOS)]
    odom_pub = ros.create_publisher(Odometry, "/odom", qos_profile_sensor_data)
    scan_pub = ros.create_publisher(LaserScan, "/scan", qos_profile_sensor_data)
    action_pub = ros.create_publisher(ActionCommand, "/action", LOCKSTEP_QOS)
    try:
        wait_recording(ros, ["/action", "/step_result"])
        wait_until(lambda: odom_pub.get_subscription_count() and scan_pub.get_subscription_count()
                   and action_pub.get_subscription_count() >= 2  # the mapper and the recorder
                   and all(s.get_publisher_count() for s in subscriptions), 30, "the mapper's topics matched",
                   spin_node=ros, process=mapper)
        sent = drive_live_mission(ros, mapper, robot, results, goals, odom_pub, scan_pub, action_pub)
    finally:
        for subscription in subscriptions:
            ros.destroy_subscription(subscription)
        for publisher in (odom_pub, scan_pub, action_pub):
            ros.destroy_publisher(publisher)

    assert recorder.stop(signal.SIGINT, timeout=10.0) < 10.0 and recorder.proc.returncode == 0, recorder.output()
    assert all(r.pose.orientation.z == pytest.approx(np.sin(0.15)) for r in results), "the heading never changed"
    assert len(set(sent)) >= 3, f"the moves {sent} cannot tell the recorded actions from a guess"

    config = EnvConfig(max_episode_steps=LIVE_STEPS)
    episodes, problems = episodes_from_bag(tmp_path / "bag", config=config)
    assert not problems and len(episodes) == 1, problems
    episode = episodes[0]
    assert episode.episode_id == 1 and episode.actions.tolist() == sent
    # One step per command: the new voxels of all its answers (as recorded), a collision if any of them was one.
    reader = BagReader(tmp_path / "bag")
    recorded = list(reader.messages())
    answers = {step_id: [] for step_id in range(LIVE_STEPS + 1)}
    for message in recorded:
        if message.topic == "/step_result":
            result = deserialize_message(message.data, StepResult)
            if not result.error:
                answers[result.step_id].append(result)
    first = answers.pop(0)[-1]  # the last scan before the first command: the episode's first observation
    assert all(len(a) >= SCANS_PER_STEP for a in answers.values()), {k: len(a) for k, a in answers.items()}
    rules = EpisodeRules(config)  # the frontier shaping reads each step's last answer, from the first one on
    rules.reset(step_output_from_message(first))
    expected = [rules.step(sum(r.new_voxels for r in a), any(r.collision for r in a), step_output_from_message(a[-1]))
                for a in answers.values()]
    np.testing.assert_allclose(episode.rewards, [reward for reward, _, _ in expected], rtol=1e-6)
    assert (episode.terminated, episode.truncated) == (False, True)  # by max_episode_steps, at the last step
    assert episode.observations.shape[0] == LIVE_STEPS + 1 and np.isnan(episode.coverage).all()

    # Every answer recorded before any action, the actions last first: the same episode. Without the action of
    # step 9: the steps before it, and the problem named.
    topics = reader.topics()
    for name, skipped in (("reordered", None), ("missing", 9)):
        writer = BagWriter(tmp_path / name)
        for topic in ("/step_result", "/action"):
            writer.add_topic(topic, topics[topic].type, topics[topic].offered_qos_profiles)
        actions = [m for m in recorded if m.topic == "/action"
                   and deserialize_message(m.data, ActionCommand).step_id != skipped]
        for time_ns, message in enumerate([m for m in recorded if m.topic == "/step_result"] + actions[::-1]):
            writer.write(message.topic, message.data, time_ns)
        writer.close()
        again, problems = episodes_from_bag(tmp_path / name, config=config)
        if skipped is None:
            assert not problems and [e.actions.tolist() for e in again] == [sent]
            assert (again[0].observations == episode.observations).all()
        else:
            assert [e.actions.tolist() for e in again] == [sent[:skipped - 1]]
            assert not again[0].terminated and not again[0].truncated
            assert len(problems) == 1 and "episode 1:" in problems[0] and "step 9 " in problems[0], problems


def test_actions_pair_with_steps_by_id_across_episodes_and_refusals(tmp_path):
    """Step ids start again at 1 in every simulated episode and a command carries no episode id: the n-th
    recorded command of a step id goes to the n-th episode that answered or refused that id, whatever the
    order of arrival. A refused command uses up its own action, not that of the command that followed it."""
    from mav_explore_msgs.msg import ActionCommand
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Header

    from mav_explore_mapper.commands import StepOutput
    from mav_explore_mapper.ros_messages import error_result_message, step_result_message
    from mav_explore_rl.offline import episodes_from_bag

    def answer(episode: int, step: int, new_voxels: int):
        output = StepOutput(step, np.zeros((8, 8), np.float32), np.ones((8, 8), np.uint8), (0.0, 0.0), 0.2, 2.0,
                            new_voxels, False, (1.0, 2.0, 0.0), 10 + step, 0.1 * step)
        return step_result_message(output, episode, Header())

    def refusal(episode: int, step: int):
        return error_result_message(step, episode, "action 7 is not one of 0..3", (1.0, 2.0, 0.0), 10, Header())

    # (episode, step id, action) of the commands, as sent; the mapper's answers in the order it gave them.
    commands = [(1, 1, 7), (1, 1, 0), (1, 2, 1), (2, 1, 2), (2, 2, 3), (2, 2, 1)]
    answers = [answer(1, 0, 0), refusal(1, 1), answer(1, 1, 5), answer(1, 2, 3),
               answer(2, 0, 0), answer(2, 1, 4), answer(2, 2, 0), refusal(2, 2)]
    writer = BagWriter(tmp_path / "bag")
    writer.add_topic("/step_result", "mav_explore_msgs/msg/StepResult", "")
    writer.add_topic("/action", "mav_explore_msgs/msg/ActionCommand", "")
    messages = [("/step_result", serialize_message(m)) for m in answers]
    messages += [("/action", serialize_message(ActionCommand(step_id=s, action=a))) for _, s, a in commands]
    for time_ns, (topic, data) in enumerate(messages):  # every answer before any command
        writer.write(topic, data, time_ns)
    writer.close()
    episodes, problems = episodes_from_bag(tmp_path / "bag")
    assert not problems
    assert [(e.episode_id, e.actions.tolist()) for e in episodes] == [(1, [0, 1]), (2, [2, 3])]
    assert episodes[0].coverage.tolist() == pytest.approx([0.0, 0.1, 0.2])


def test_a_bad_bag_path_is_refused_at_start_up():
    result = subprocess.run([ros2_run_path("replay_node"), "--ros-args", "-p", "bag:=/nonexistent/bag"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "'bag'" in result.stderr


def test_a_killed_recorder_loses_at_most_its_last_chunk(start_node, ros, tmp_path):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String
    recorder = start_node("recorder_node", ["-p", f"output:={tmp_path / 'bag'}", "-p", "topics:=[/chatter]",
                                            "-p", "chunk_size:=4096", "-p", "compression:=none",
                                            "-p", "discovery_period:=0.1"])
    publisher = ros.create_publisher(String, "/chatter", QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    wait_recording(ros, ["/chatter"])
    for i in range(600):
        publisher.publish(String(data=f"{i:05d}" + "z" * 90))
    bag_file = tmp_path / "bag" / "bag_0.mcap"
    # Wait until more than half of it reached the file (chunks are flushed as they fill: about 120 bytes a
    # message, so 40 kB hold some 320 messages), then kill without warning.
    wait_until(lambda: bag_file.exists() and bag_file.stat().st_size > 40_000, 30, "chunks on disk",
               spin_node=ros, process=recorder)
    recorder.proc.send_signal(signal.SIGKILL)
    recorder.proc.wait()
    reader = BagReader(tmp_path / "bag")
    readable = list(reader.messages())
    assert len(readable) >= 250
    # Reading stops at the first incomplete record, or at the end of the file where its footer should be (a
    # killed recorder writes none, so even a kill between two chunks is reported): what lies after the last
    # complete chunk is less than one chunk.
    stops = [p for p in reader.problems if "unreadable after byte" in p]
    assert len(stops) == 1, reader.problems
    stopped_at, size = (int(n) for n in re.search(r"after byte (\d+) of (\d+)", stops[0]).groups())
    assert size - stopped_at <= 4096 + 512, stops
    from rclpy.serialization import deserialize_message
    texts = [deserialize_message(m.data, String).data[:5] for m in readable]
    assert texts == [f"{i:05d}" for i in range(len(texts))]


def test_duration_splits_and_replay_offset_and_unknown_types(tmp_path, monkeypatch, start_node, ros):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    import mav_explore_bag.writer as writer_module
    clock = [0.0]
    monkeypatch.setattr(writer_module.time, "monotonic", lambda: clock[0])
    writer = BagWriter(tmp_path / "timed", max_seconds=1.0)
    writer.add_topic("/timed_chatter", "std_msgs/msg/String", "")
    for i in range(30):
        clock[0] = i * 0.1  # 3 s of recording
        writer.write("/timed_chatter", serialize_message(String(data=str(i))), int(i * 1e8))
    writer.close()
    monkeypatch.undo()
    files = yaml.safe_load((tmp_path / "timed" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["files"]
    assert len(files) == 3 and [f["message_count"] for f in files] == [10, 10, 10]
    # Played from 2 s on: the last 10 messages only. (A topic of this test's own: wait_for_subscribers must wait
    # for this subscription, not be satisfied by one an earlier test left on another topic of the same name.)
    received = []
    ros.create_subscription(String, "/timed_chatter", received.append, QoSProfile(depth=100,
                                                                           reliability=ReliabilityPolicy.RELIABLE))
    replay = start_node("replay_node", ["-p", f"bag:={tmp_path / 'timed'}", "-p", "start_offset:=2.0",
                                        "-p", "wait_for_subscribers:=true", "-p", "rate:=10.0"], wait=False)
    wait_until(lambda: replay.proc.poll() is not None, 30, "the replay to finish", spin_node=ros)
    wait_until(lambda: len(received) >= 10, 10, "the replayed messages", spin_node=ros)
    assert [m.data for m in received] == [str(i) for i in range(20, 30)]
    # A bag with a type that is not installed: listed and skipped, the rest plays.
    from mcap.writer import Writer
    (tmp_path / "mixed").mkdir()
    with open(tmp_path / "mixed" / "mixed.mcap", "wb") as stream:
        mcap = Writer(stream)
        mcap.start(profile="ros2")
        known = mcap.register_channel("/mixed_chatter", "cdr", mcap.register_schema(
            "std_msgs/msg/String", "ros2msg", b"string data\n"), {"offered_qos_profiles": ""})
        odd = mcap.register_channel("/thing", "cdr", mcap.register_schema(
            "unknown_pkg/msg/Thing", "ros2msg", b"int32 value\n"), {"offered_qos_profiles": ""})
        for i in range(3):
            mcap.add_message(known, i, serialize_message(String(data=f"m{i}")), i)
            mcap.add_message(odd, i, b"\x00\x01\x00\x00\x07\x00\x00\x00", i)
        mcap.finish()
    received = []
    ros.create_subscription(String, "/mixed_chatter", received.append, QoSProfile(
        depth=100, reliability=ReliabilityPolicy.RELIABLE))
    replay = start_node("replay_node", ["-p", f"bag:={tmp_path / 'mixed' / 'mixed.mcap'}",
                                        "-p", "wait_for_subscribers:=true"], wait=False)
    wait_until(lambda: replay.proc.poll() is not None, 30, "the mixed replay to finish", spin_node=ros)
    assert replay.proc.returncode == 0 and "not playing '/thing'" in replay.output(), replay.output()
    wait_until(lambda: len(received) >= 3, 10, "the known topic's messages", spin_node=ros)
    assert [m.data for m in received] == ["m0", "m1", "m2"]
