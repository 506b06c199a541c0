"""Conversions between the mapper core's outputs and ROS messages, filled from numpy buffers.

Array fields are built with array.array.frombytes: assigning a numpy array to a float32[] field makes the
generated setter check every element (~1 ms for a 128x128 submap), a typed array is taken as it is (~5 us).
"""
from __future__ import annotations

import array
import math

import numpy as np
from geometry_msgs.msg import Pose, PoseStamped
from mav_explore_msgs.msg import LocalMap, StepResult
from nav_msgs.msg import OccupancyGrid
from std_msgs.msg import Header

from mav_explore_mapper.cells import FREE, OCCUPIED, UNKNOWN
from mav_explore_mapper.commands import StepOutput


def typed_array(values: np.ndarray, typecode: str) -> array.array:
    out = array.array(typecode)
    out.frombytes(np.ascontiguousarray(values).tobytes())
    return out


def pose_message(x: float, y: float, yaw: float) -> Pose:
    pose = Pose()
    pose.position.x, pose.position.y = float(x), float(y)
    pose.orientation.z, pose.orientation.w = math.sin(yaw / 2.0), math.cos(yaw / 2.0)
    return pose


def yaw_of(pose: Pose) -> float:
    q = pose.orientation
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def local_map_message(output: StepOutput, header: Header) -> LocalMap:
    msg = LocalMap()
    msg.header = header
    msg.resolution = float(output.resolution)
    msg.max_distance = float(output.max_distance)
    msg.height, msg.width = (int(n) for n in output.esdf.shape)
    msg.origin.x, msg.origin.y = (float(v) for v in output.submap_origin)
    msg.esdf = typed_array(output.esdf.astype(np.float32, copy=False).ravel(), "f")
    msg.occupancy = typed_array(output.occupancy.astype(np.uint8, copy=False).ravel(), "B")
    return msg


def step_result_message(output: StepOutput, episode_id: int, header: Header) -> StepResult:
    msg = StepResult()
    msg.header = header
    msg.episode_id = int(episode_id)
    msg.step_id = int(output.step_id)
    msg.submap = local_map_message(output, header)
    msg.new_voxels = int(output.new_voxels)
    msg.collision = bool(output.collision)
    msg.pose = pose_message(*output.pose)
    msg.known_voxels = int(output.known_voxels)
    msg.coverage = float(output.coverage)
    msg.coverage_connected = float(output.coverage_connected)
    return msg


def error_result_message(step_id: int, episode_id: int, error: str, pose: tuple[float, float, float],
                         known_voxels: int, header: Header) -> StepResult:
    """A refusal: the step id it answers, why, the unchanged pose and known count; the submap is left empty."""
    msg = StepResult()
    msg.header = header
    msg.submap.header = header
    msg.episode_id = int(episode_id)
    msg.step_id = int(step_id)
    msg.error = error
    msg.known_voxels = int(known_voxels)
    msg.coverage = msg.coverage_connected = float("nan")
    msg.pose = pose_message(*pose)
    return msg


def step_output_from_message(msg: StepResult) -> StepOutput:
    """The core's view of a StepResult received over ROS; ValueError naming the field when its submap is
    malformed (sizes that do not add up, a resolution or truncation that is not a positive number)."""
    submap = msg.submap
    rows, cols = int(submap.height), int(submap.width)
    esdf = np.frombuffer(submap.esdf, dtype=np.float32)
    occupancy = np.frombuffer(submap.occupancy, dtype=np.uint8)
    if rows * cols == 0 or esdf.size != rows * cols or occupancy.size != rows * cols:
        raise ValueError(f"step_result submap is {cols}x{rows} cells but carries {esdf.size} ESDF and "
                         f"{occupancy.size} occupancy values")
    for field in ("resolution", "max_distance"):
        value = getattr(submap, field)
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"step_result submap field '{field}' is {value}, not a positive number")
    return StepOutput(
        step_id=int(msg.step_id), esdf=esdf.reshape(rows, cols), occupancy=occupancy.reshape(rows, cols),
        submap_origin=(submap.origin.x, submap.origin.y), resolution=float(submap.resolution),
        max_distance=float(submap.max_distance), new_voxels=int(msg.new_voxels),
        collision=bool(msg.collision), pose=(msg.pose.position.x, msg.pose.position.y, yaw_of(msg.pose)),
        known_voxels=int(msg.known_voxels), coverage=float(msg.coverage),
        coverage_connected=float(msg.coverage_connected))


def occupancy_grid_message(state: np.ndarray, origin: tuple[float, float], resolution: float,
                           header: Header) -> OccupancyGrid:
    """nav_msgs/OccupancyGrid of the known map: -1 unknown, 0 free, 100 occupied."""
    grid = OccupancyGrid()
    grid.header = header
    grid.info.resolution = float(resolution)
    grid.info.height, grid.info.width = (int(n) for n in state.shape)
    grid.info.origin.position.x, grid.info.origin.position.y = (float(v) for v in origin)
    grid.info.origin.orientation.w = 1.0
    values = np.full(state.shape, -1, dtype=np.int8)
    values[state == FREE] = 0
    values[state == OCCUPIED] = 100
    grid.data = typed_array(values.ravel(), "b")
    return grid


def occupancy_from_grid_message(grid: OccupancyGrid) -> tuple[np.ndarray, tuple[float, float], float]:
    """(cells UNKNOWN / FREE / OCCUPIED, corner position, resolution) of a nav_msgs/OccupancyGrid; any value
    from 1 to 100 counts as occupied, -1 (or anything else) as unknown."""
    data = np.frombuffer(grid.data, dtype=np.int8) if isinstance(grid.data, (bytes, array.array)) \
        else np.asarray(grid.data, dtype=np.int8)
    data = data.reshape(grid.info.height, grid.info.width)
    cells = np.full(data.shape, UNKNOWN, dtype=np.uint8)
    cells[data == 0] = FREE
    cells[(data > 0) & (data <= 100)] = OCCUPIED
    return cells, (grid.info.origin.position.x, grid.info.origin.position.y), float(grid.info.resolution)


def pose_stamped_message(pose: tuple[float, float, float], header: Header) -> PoseStamped:
    msg = PoseStamped()
    msg.header = header
    msg.pose = pose_message(*pose)
    return msg
