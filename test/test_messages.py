"""The conversions between the mapper core and ROS messages, without starting rclpy or any process."""
from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import Pose
from mav_explore_msgs.msg import LocalMap
from nav_msgs.msg import OccupancyGrid
from std_msgs.msg import Header

from mav_explore_mapper import ros_messages as conv
from mav_explore_mapper.cells import FREE, OCCUPIED, UNKNOWN
from mav_explore_mapper.commands import StepOutput
from mav_explore_ros.names import absolute, namespaced


def an_output(rows: int = 3, cols: int = 4, seed: int = 0) -> StepOutput:
    rng = np.random.default_rng(seed)
    return StepOutput(step_id=12, esdf=rng.uniform(-1.5, 1.5, (rows, cols)).astype(np.float32),
                      occupancy=rng.integers(0, 3, (rows, cols)).astype(np.uint8), submap_origin=(-1.25, 3.5),
                      resolution=0.2, max_distance=1.5, new_voxels=17, collision=True, pose=(1.0, -2.0, 0.7),
                      known_voxels=900, coverage=0.25, coverage_connected=0.2)


def test_a_step_output_survives_the_round_trip_through_step_result():
    output = an_output()
    msg = conv.step_result_message(output, episode_id=3, header=Header(frame_id="map"))
    assert (msg.episode_id, msg.submap.width, msg.submap.height) == (3, 4, 3)
    assert msg.submap.max_distance == pytest.approx(1.5) and msg.submap.resolution == pytest.approx(0.2)
    back = conv.step_output_from_message(msg)
    assert back.esdf.tobytes() == output.esdf.tobytes() and back.occupancy.tobytes() == output.occupancy.tobytes()
    assert back.esdf.shape == (3, 4)  # row-major: rows are y
    assert (back.step_id, back.new_voxels, back.collision, back.known_voxels) == (12, 17, True, 900)
    assert back.pose == pytest.approx(output.pose) and back.submap_origin == pytest.approx(output.submap_origin)
    assert back.max_distance == pytest.approx(1.5) and back.resolution == pytest.approx(0.2)
    assert back.coverage == pytest.approx(0.25) and back.coverage_connected == pytest.approx(0.2)


@pytest.mark.parametrize("spoil, why", [
    (lambda m: setattr(m.submap, "width", 5), "carries 12 ESDF"),
    (lambda m: setattr(m.submap, "occupancy", [0] * 11), "11 occupancy"),
    (lambda m: setattr(m.submap, "max_distance", 0.0), "'max_distance' is 0.0"),
    (lambda m: setattr(m.submap, "max_distance", float("nan")), "'max_distance' is nan"),
    (lambda m: setattr(m.submap, "resolution", -0.2), "'resolution'"),
    (lambda m: setattr(m.submap, "height", 0), "0 cells|carries")])
def test_a_malformed_submap_is_refused_naming_what_is_wrong(spoil, why):
    msg = conv.step_result_message(an_output(), episode_id=1, header=Header())
    spoil(msg)
    with pytest.raises(ValueError, match=why):
        conv.step_output_from_message(msg)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5, math.pi / 2, math.pi - 1e-9])
def test_yaw_survives_the_quaternion(yaw):
    assert conv.yaw_of(conv.pose_message(0.0, 0.0, yaw)) == pytest.approx(yaw)
    assert conv.yaw_of(Pose()) == 0.0


def test_an_error_answer_keeps_the_pose_and_carries_no_submap():
    msg = conv.error_result_message(5, 2, "step_id 5 is not after the last answered step 7", (1.0, 2.0, 0.0), 40,
                                    Header())
    assert msg.error.startswith("step_id 5") and msg.known_voxels == 40 and len(msg.submap.esdf) == 0
    assert math.isnan(msg.coverage) and math.isnan(msg.coverage_connected)
    assert (msg.pose.position.x, msg.pose.position.y) == (1.0, 2.0)


def test_occupancy_grids_go_and_come_back_with_the_standard_values():
    state = np.array([[UNKNOWN, FREE, OCCUPIED], [FREE, FREE, UNKNOWN]], dtype=np.uint8)
    grid = conv.occupancy_grid_message(state, (-3.0, 4.0), 0.2, Header(frame_id="map"))
    assert (grid.info.width, grid.info.height) == (3, 2) and list(grid.data) == [-1, 0, 100, 0, 0, -1]
    cells, origin, resolution = conv.occupancy_from_grid_message(grid)
    assert (cells == state).all() and origin == (-3.0, 4.0) and resolution == pytest.approx(0.2)
    other = OccupancyGrid()  # another stack's grid: any occupancy above 0 is occupied, -1 unknown
    other.info.width, other.info.height = 4, 1
    other.data = [-1, 0, 65, 100]
    assert conv.occupancy_from_grid_message(other)[0].tolist() == [[UNKNOWN, FREE, OCCUPIED, OCCUPIED]]


def test_local_map_arrays_are_filled_from_buffers_of_the_right_type():
    msg = conv.local_map_message(an_output(128, 128), Header())
    assert isinstance(msg, LocalMap) and len(msg.esdf) == len(msg.occupancy) == 128 * 128
    assert msg.esdf.typecode == "f" and msg.occupancy.typecode == "B"


@pytest.mark.parametrize("namespace, name, relative, full", [
    ("", "step_result", "step_result", "/step_result"), ("/", "map", "/map", "/map"),
    ("/uav1", "action", "/uav1/action", "/uav1/action"), ("/uav1/", "reset", "/uav1/reset", "/uav1/reset"),
    ("uav2", "pose", "uav2/pose", "/uav2/pose")])
def test_topic_names_under_a_namespace(namespace, name, relative, full):
    assert namespaced(namespace, name) == relative and absolute(namespace, name) == full
