"""Live mode end to end: a simulated robot in a process of its own publishes LaserScan + Odometry from a world and
flies the goals mapper_node (live mode) sends it, and explore_node explores that world through them; the map
the mapper publishes is checked against the world the robot flew in."""
from __future__ import annotations

import signal

import numpy as np
from conftest import wait_until

from mav_explore_mapper.cells import UNKNOWN
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.ground_truth import GroundTruth
from mav_explore_mapper.raycast import OBSERVABLE
from mav_explore_mapper.worlds import make_world

WORLD = "rooms:seed=3,width=16,height=10"
LIVE = ["-p", "mode:=live", "-p", "live_width:=20.0", "-p", "live_height:=14.0", "-p", "live_origin_x:=-2.0",
        "-p", "live_origin_y:=-2.0", "-p", "fov_deg:=360.0", "-p", "map_period:=0.2"]


def test_explore_node_explores_a_robots_world_through_the_live_mapper(start_node, ros):
    from nav_msgs.msg import OccupancyGrid, Odometry

    from mav_explore_mapper.interface import LOCKSTEP_QOS, MAP_QOS
    from mav_explore_mapper.ros_messages import occupancy_from_grid_message
    maps, odometry = [], []
    subscriptions = [ros.create_subscription(OccupancyGrid, "map", maps.append, MAP_QOS),
                     ros.create_subscription(Odometry, "odom", odometry.append, LOCKSTEP_QOS)]
    robot = start_node("sim_robot_node", ["-p", f"world:={WORLD}", "-p", "speed:=5.0", "-p", "scan_period:=0.02"])
    mapper = start_node("mapper_node", LIVE)
    explorer = start_node("explore_node", ["-p", "mode:=live", "-p", "agent:=frontier", "-p", "start_on_launch:=true",
                                           "-p", "max_steps:=1500", "-p", "timeout:=60.0"], wait=False)
    wait_until(lambda: explorer.proc.poll() is not None, 240.0, "explore_node to end its mission", spin_node=ros,
               process=explorer)
    assert explorer.proc.returncode == 0, explorer.output()
    assert "mission ended (no_reachable_frontier)" in explorer.output()
    assert "coverage nan" in explorer.output()  # live: no ground truth on the mapper's side
    ended_at = maps[-1].header.stamp if maps else None
    wait_until(lambda: maps and maps[-1].header.stamp != ended_at, 10.0, "the mapper's map after the mission",
               spin_node=ros)
    known, origin, resolution = occupancy_from_grid_message(maps[-1])
    # The robot's world against what the mapper knows: the free space observable from where a robot can fly.
    world = make_world(WORLD)
    truth = GroundTruth(world, MapperConfig(fov_deg=360.0))
    offset = np.rint((np.array(world.origin) - origin) / resolution).astype(int)
    rows, cols = truth.voxel_shape
    seen = known[offset[1]:offset[1] + rows, offset[0]:offset[0] + cols] != UNKNOWN
    observable = (truth.region & OBSERVABLE) > 0
    assert (seen & observable).sum() / observable.sum() >= 0.85  # 0.90 when measured; scans come as they come
    positions = np.array([(o.pose.pose.position.x, o.pose.pose.position.y) for o in odometry])
    assert np.ptp(positions[:, 0]) > 5.0 and np.ptp(positions[:, 1]) > 3.0  # it flew the goals, through the rooms
    for subscription in subscriptions:
        ros.destroy_subscription(subscription)
    for process in (mapper, robot):
        assert process.stop(signal.SIGINT, timeout=3.0) <= 3.0, process.output()
        assert process.proc.returncode == 0, process.output()


def test_a_robot_in_a_world_that_cannot_be_loaded_says_so(start_node):
    robot = start_node("sim_robot_node", ["-p", "world:=map:/nonexistent/floor.yaml"], wait=False)
    assert robot.proc.wait(timeout=30.0) == 2 and "/nonexistent/floor.yaml" in robot.output()
