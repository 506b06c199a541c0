"""mapper_node as a user meets it: a separate process, real topics and services, bad input, namespaces, live data."""
from __future__ import annotations

import math
import subprocess

import numpy as np
import pytest
from conftest import MAPS, ros2_run_path, wait_until

from mav_explore_mapper.client import MapperClient
from mav_explore_mapper.simulation import SimulatedMapper
from mav_explore_mapper.ros_messages import step_output_from_message
from mav_explore_mapper.worlds import make_world

HOUSE = MAPS / "aws_small_house" / "map.yaml"


@pytest.fixture
def mapper(start_node, ros):
    start_node("mapper_node", ["-p", "world:=rooms:seed=1"])
    client = MapperClient(ros)
    client.wait_ready(30)
    yield client
    client.close()


def test_lockstep_steps_equal_the_core_for_the_same_seed(mapper):
    response = mapper.reset(seed=11, world=f"map:{HOUSE}")
    assert response.success, response.message
    core = SimulatedMapper()
    expected = [core.reset(11, make_world(f"map:{HOUSE}"))]
    got = [step_output_from_message(response.initial)]
    for action in np.random.default_rng(11).integers(0, 4, size=40):
        result = mapper.step(int(action))
        assert result.error == "" and result.step_id == len(got)
        got.append(step_output_from_message(result))
        expected.append(core.step(int(action)))
    for g, e in zip(got, expected):
        assert g.esdf.tobytes() == e.esdf.tobytes() and g.occupancy.tobytes() == e.occupancy.tobytes()
        assert (g.new_voxels, g.collision, g.known_voxels) == (e.new_voxels, e.collision, e.known_voxels)
        assert g.pose[:2] == pytest.approx(e.pose[:2]) and g.coverage == pytest.approx(e.coverage, rel=1e-6)
        assert g.submap_origin == pytest.approx(e.submap_origin)


def test_standard_topics_for_other_stacks(mapper, ros):
    from geometry_msgs.msg import PoseStamped
    from mav_explore_msgs.msg import LocalMap
    from nav_msgs.msg import OccupancyGrid
    from std_msgs.msg import Bool, UInt32

    from mav_explore_mapper.interface import LOCKSTEP_QOS, MAP_QOS
    seen: dict[str, list] = {name: [] for name in ("esdf_submap", "new_voxels", "collision", "pose")}
    kinds = {"esdf_submap": LocalMap, "new_voxels": UInt32, "collision": Bool, "pose": PoseStamped}
    subs = [ros.create_subscription(kinds[n], n, seen[n].append, LOCKSTEP_QOS) for n in seen]
    wait_until(lambda: all(s.get_publisher_count() for s in subs), 20, "standard topics", spin_node=ros)
    mapper.reset(seed=2)
    result = mapper.step(2)
    stamp = result.header.stamp

    def step_seen() -> bool:
        # Late-joining volatile readers may also get the start-up episode's messages: look for this step's.
        return (any(m.header.stamp == stamp for m in seen["pose"])
                and any(m.header.stamp == stamp for m in seen["esdf_submap"])
                and result.new_voxels in [m.data for m in seen["new_voxels"]]
                and result.collision in [m.data for m in seen["collision"]])
    wait_until(step_seen, 10, "the step on every standard topic", spin_node=ros)
    pose = next(m for m in seen["pose"] if m.header.stamp == stamp)
    assert pose.header.frame_id == "map" and pose.pose.position.x == pytest.approx(result.pose.position.x)
    assert seen["esdf_submap"][-1].width == 128 and len(seen["esdf_submap"][-1].esdf) == 128 * 128
    # The map is transient local: a subscriber that comes late still gets the latest one.
    maps = []
    ros.create_subscription(OccupancyGrid, "map", maps.append, MAP_QOS)
    wait_until(lambda: maps, 10, "the map (transient local)", spin_node=ros)
    grid = maps[-1]
    data = np.array(grid.data, dtype=np.int8)
    assert grid.info.resolution == pytest.approx(0.2) and data.size == grid.info.width * grid.info.height
    assert set(np.unique(data)) <= {-1, 0, 100} and (data == 0).sum() > 0


@pytest.mark.parametrize("action, magnitude, step_id, why", [
    (7, 0.0, None, "unknown action"), (0, float("nan"), None, "not a finite"), (0, -1.0, None, "outside"),
    (0, 50.0, None, "outside"), (0, 0.0, 1, "not after")])
def test_bad_commands_get_an_error_and_change_nothing(mapper, action, magnitude, step_id, why):
    mapper.reset(seed=3)
    good = mapper.step(1)
    assert good.step_id == 1
    refused = mapper.step(action, magnitude, step_id=step_id)
    assert why in refused.error
    assert refused.known_voxels == good.known_voxels
    assert (refused.pose.position.x, refused.pose.position.y) == (good.pose.position.x, good.pose.position.y)
    after = mapper.step(1)  # still serving
    assert after.error == "" and after.known_voxels >= good.known_voxels


@pytest.mark.parametrize("world, why", [("caves:seed=1", "unknown world kind"),
                                        ("map:/nonexistent/nothing.yaml", "cannot read"),
                                        ("primitives:width=1e9", "more than the limit of 25,000,000"),
                                        ("rooms:width=-5", "option 'width' must be a positive")])
def test_a_reset_to_a_bad_world_is_refused_and_the_old_world_kept(mapper, world, why):
    first = mapper.reset(seed=4)
    response = mapper.reset(seed=4, world=world)
    assert not response.success and why in response.message
    again = mapper.reset(seed=4)
    assert again.success and again.initial.known_voxels == first.initial.known_voxels
    assert mapper.step(0).error == ""


def test_two_namespaced_mappers_run_side_by_side(start_node, ros):
    start_node("mapper_node", ["-r", "__ns:=/uav1", "-p", "world:=rooms:seed=1"], namespace="/uav1")
    start_node("mapper_node", ["-r", "__ns:=/uav2", "-p", f"world:=map:{HOUSE}"], namespace="/uav2")
    one, two = MapperClient(ros, "/uav1"), MapperClient(ros, "/uav2")
    one.wait_ready(30)
    two.wait_ready(30)
    a, b = one.reset(seed=5), two.reset(seed=5)
    assert a.success and b.success
    assert a.initial.known_voxels != b.initial.known_voxels or a.initial.pose != b.initial.pose
    for _ in range(5):
        ra, rb = one.step(2), two.step(3)
        assert ra.error == rb.error == ""
    assert (ra.step_id, rb.step_id) == (5, 5)
    names = dict(ros.get_topic_names_and_types())
    assert "/uav1/step_result" in names and "/uav2/step_result" in names and "/uav1/map" in names


@pytest.mark.parametrize("override, name", [("resolution:=5.0", "resolution"), ("rays:=0", "rays"),
                                            ("mode:=flying", "mode"), ("world:=caves:seed=1", "world"),
                                            ("world:=primitives:width=1e9", "world")])
def test_invalid_parameters_are_refused_at_start_up(override, name):
    result = subprocess.run([ros2_run_path("mapper_node"), "--ros-args", "-p", override], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert f"'{name}'" in result.stderr and "Traceback" not in result.stderr


def parameter_setter(ros, node: str):
    """set(name, value) -> SetParametersResult of one change, through the node's set_parameters service."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    client = ros.create_client(SetParameters, f"{node}/set_parameters")
    wait_until(client.service_is_ready, 20, f"{node}/set_parameters", spin_node=ros)

    def set_parameter(name: str, value):
        future = client.call_async(SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
        wait_until(future.done, 10, "set_parameters", spin_node=ros)
        return future.result().results[0]
    return set_parameter


def test_invalid_parameter_changes_are_refused_with_the_range(mapper, ros):
    set_parameter = parameter_setter(ros, "mapper_node")
    refused = set_parameter("esdf_max_distance", 50.0)
    assert not refused.successful and "esdf_max_distance" in refused.reason and "10.0" in refused.reason
    assert set_parameter("esdf_max_distance", 1.5).successful
    response = mapper.reset(seed=1)
    assert response.success and response.initial.submap.max_distance == pytest.approx(1.5)
    result = mapper.step(0)
    esdf = np.frombuffer(result.submap.esdf, dtype=np.float32)
    assert result.error == "" and result.submap.max_distance == pytest.approx(1.5)
    assert esdf.max() == pytest.approx(1.5) and esdf.min() >= -1.5


def test_every_parameter_is_applied_when_changed_or_refused_as_read_only(mapper, ros):
    set_parameter = parameter_setter(ros, "mapper_node")
    for name, value in (("mode", "live"), ("live_width", 20.0), ("live_origin_x", 1.0)):
        result = set_parameter(name, value)
        assert not result.successful and name in result.reason, (name, result.reason)
    # seed: the next reset that asks for none takes it, and the ones after count up.
    assert set_parameter("seed", 77).successful
    assert "seed 77" in mapper.reset(seed=-1).message and "seed 78" in mapper.reset(seed=-1).message
    # world: checked when set (a bad one is refused, naming why), used from the next reset on.
    refused = set_parameter("world", "rooms:width=-5")
    assert not refused.successful and "width" in refused.reason
    assert set_parameter("world", "rooms:seed=5").successful
    response = mapper.reset(seed=3)
    assert response.success and "rooms:seed=5" in response.message
    expected = SimulatedMapper().reset(3, make_world("rooms:seed=5"))
    assert step_output_from_message(response.initial).occupancy.tobytes() == expected.occupancy.tobytes()
    assert mapper.step(0).error == ""


def test_a_changed_map_period_takes_effect_at_once(start_node, ros):
    from nav_msgs.msg import OccupancyGrid

    from mav_explore_mapper.interface import MAP_QOS
    start_node("mapper_node", ["-p", "world:=rooms:seed=1", "-p", "map_period:=60.0"])
    maps = []
    subscription = ros.create_subscription(OccupancyGrid, "map", maps.append, MAP_QOS)
    wait_until(subscription.get_publisher_count, 20, "the map publisher", spin_node=ros)
    assert parameter_setter(ros, "mapper_node")("map_period", 0.05).successful
    wait_until(lambda: maps, 10, "a map within 10 s of map_period 0.05 (it was 60 s)", spin_node=ros)
    ros.destroy_subscription(subscription)


def scan_message(ranges, angle_min=-math.pi, increment=None):
    from sensor_msgs.msg import LaserScan
    n = len(ranges)
    increment = 2 * math.pi / n if increment is None else increment
    msg = LaserScan(angle_min=angle_min, angle_max=angle_min + (n - 1) * increment, angle_increment=increment,
                    range_min=0.1, range_max=8.0)
    msg.header.frame_id = "base_scan"
    msg.ranges = [float(r) for r in ranges]
    return msg


def test_live_mode_maps_another_stacks_scans_and_turns_actions_into_goals(start_node, ros):
    from geometry_msgs.msg import PoseStamped
    from mav_explore_msgs.msg import ActionCommand, StepResult
    from nav_msgs.msg import Odometry
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import LaserScan

    from mav_explore_mapper.interface import LOCKSTEP_QOS
    start_node("mapper_node", ["-p", "mode:=live", "-p", "live_width:=30.0", "-p", "live_height:=30.0",
                               "-p", "live_origin_x:=-15.0", "-p", "live_origin_y:=-15.0"])
    results, goals = [], []
    ros.create_subscription(StepResult, "step_result", results.append, LOCKSTEP_QOS)
    ros.create_subscription(PoseStamped, "goal", goals.append, LOCKSTEP_QOS)
    odom_pub = ros.create_publisher(Odometry, "odom", qos_profile_sensor_data)
    scan_pub = ros.create_publisher(LaserScan, "scan", qos_profile_sensor_data)
    action_pub = ros.create_publisher(ActionCommand, "action", LOCKSTEP_QOS)
    wait_until(lambda: odom_pub.get_subscription_count() and scan_pub.get_subscription_count()
               and action_pub.get_subscription_count(), 30, "live-mode subscriptions", spin_node=ros)
    odom = Odometry()
    odom.pose.pose.position.x, odom.pose.pose.orientation.w = 1.0, 1.0

    def exchange(scan, accept):
        """Publish the scan (again, on best-effort topics) until the mapper answers with a result `accept`s."""
        start = len(results)

        def answered():
            odom_pub.publish(odom)
            scan_pub.publish(scan)
            return next((r for r in results[start:] if accept(r)), None)
        return wait_until(answered, 10, "a live step_result", spin_node=ros)

    ranges = np.full(360, 5.0)
    ranges[:20] = np.inf
    good = exchange(scan_message(ranges), lambda r: r.error == "")
    assert good.known_voxels > 500 and math.isnan(good.coverage)
    assert good.pose.position.x == pytest.approx(1.0)
    known = results[-1].known_voxels  # the same scan may have been integrated more than once
    mismatched = scan_message(ranges)
    mismatched.angle_max += 0.5
    bad = exchange(mismatched, lambda r: r.error != "")
    assert "ranges" in bad.error and bad.known_voxels == known
    nan = exchange(scan_message(np.full(360, np.nan)), lambda r: "NaN" in r.error)
    assert nan.known_voxels == known
    action_pub.publish(ActionCommand(step_id=1, action=ActionCommand.RIGHT))
    wait_until(lambda: goals, 10, "a goal", spin_node=ros)
    assert goals[-1].pose.position.x == pytest.approx(1.5) and goals[-1].header.frame_id == "map"


def test_live_mode_integrates_each_scan_at_the_odometry_of_its_stamp(start_node, ros):
    """Scans and odometry come on separate best-effort topics: a scan is placed at the odometry pose of its own
    stamp (interpolated), not at the newest odometry, and one newer than every odometry waits for it."""
    from mav_explore_msgs.msg import StepResult
    from nav_msgs.msg import Odometry
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import LaserScan

    from mav_explore_mapper.interface import LOCKSTEP_QOS
    start_node("mapper_node", ["-p", "mode:=live", "-p", "live_width:=30.0", "-p", "live_height:=30.0",
                               "-p", "live_origin_x:=-15.0", "-p", "live_origin_y:=-15.0"])
    results = []
    ros.create_subscription(StepResult, "step_result", results.append, LOCKSTEP_QOS)
    odom_pub = ros.create_publisher(Odometry, "odom", qos_profile_sensor_data)
    scan_pub = ros.create_publisher(LaserScan, "scan", qos_profile_sensor_data)
    wait_until(lambda: odom_pub.get_subscription_count() and scan_pub.get_subscription_count(), 30,
               "live-mode subscriptions", spin_node=ros)

    def odom_at(seconds: float, x: float):
        msg = Odometry()
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(seconds), int(round(seconds % 1 * 1e9))
        msg.pose.pose.position.x, msg.pose.pose.orientation.w = x, 1.0
        return msg

    def scan_at(seconds: float):
        msg = scan_message(np.full(360, 5.0))
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(seconds), int(round(seconds % 1 * 1e9))
        return msg

    def answered_at(*messages, unlike: float | None = None):
        """Publish the messages in turn (again, as best effort may lose some) until an answer comes whose x is
        not `unlike` (a late answer to the messages sent before)."""
        start = len(results)

        def answer():
            for publisher, message in messages:
                publisher.publish(message)
            return next((r for r in results[start:] if r.pose.position.x != unlike), None)
        return wait_until(answer, 10, "a live step_result", spin_node=ros)

    # The odometry at 1 s and at 2 s came before the scan taken at 1 s: the scan is where the robot was at 1 s.
    assert answered_at((odom_pub, odom_at(1.0, 1.0)), (odom_pub, odom_at(2.0, 2.0)),
                       (scan_pub, scan_at(1.0))).pose.position.x == pytest.approx(1.0)
    # A scan at 3 s, before any odometry of 3 s: it waits, and the odometry at 4 s places it half-way.
    assert answered_at((scan_pub, scan_at(3.0)), (odom_pub, odom_at(4.0, 4.0)),
                       unlike=1.0).pose.position.x == pytest.approx(3.0)
