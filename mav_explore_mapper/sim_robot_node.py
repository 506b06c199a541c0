"""sim_robot_node: a small simulated robot for trying live mode without one — what another robot stack would give
mapper_node in live mode. It flies in a world (a spec, as mapper_node takes them), publishes a 360° laser scan
(sensor_msgs/LaserScan, `scan`) and its pose (nav_msgs/Odometry, `odom`) every `scan_period`, and follows the
mapper's `goal`s (geometry_msgs/PoseStamped) in a straight line at `speed`, stopping short where the true world
leaves it less than radius + margin of clearance (as a robot's own controller would).
"""
from __future__ import annotations

import math
import sys

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Header

from mav_explore_mapper import interface as names
from mav_explore_mapper import raycast
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.ground_truth import GroundTruth
from mav_explore_mapper.interface import LOCKSTEP_QOS
from mav_explore_mapper.ros_messages import pose_message, yaw_of
from mav_explore_mapper.simulation import PATH_SAMPLES_PER_M
from mav_explore_mapper.worlds import WorldSpecError, make_world
from mav_explore_ros.runtime import StartupError, declare, spin_node

RAYS = 360


class SimRobotNode(Node):
    def __init__(self) -> None:
        super().__init__("sim_robot_node")
        spec = declare(self, "world", "rooms:seed=1", "the world the robot flies in (a world spec)")
        seed = declare(self, "seed", 0, "seed of the start place (a random navigable place)", 0, 2**31 - 1)
        self.speed = declare(self, "speed", 2.0, "flying speed in m/s", 0.01, 100.0)
        period = declare(self, "scan_period", 0.05, "seconds between scans", 0.001, 10.0)
        # the mapper's sensor range: the mapper takes the scan it is built for
        self.max_range = declare(self, "max_range", MapperConfig().max_range, "laser range in metres", 0.5, 50.0)
        config = MapperConfig()
        try:
            self.world = make_world(spec, config.resolution)
        except (WorldSpecError, ValueError, OSError) as exc:
            raise StartupError(f"parameter 'world': {exc}") from exc
        self.truth = GroundTruth(self.world, config)
        self.needed = config.robot_radius + config.collision_margin
        r, c = self.truth.spawn_cells[np.random.default_rng(seed).integers(len(self.truth.spawn_cells))]
        res = self.world.resolution
        self.position = np.array([(c + 0.5) * res, (r + 0.5) * res])  # metres from the world grid's corner
        self.yaw = 0.0
        self.goal: np.ndarray | None = None
        self.step_m = self.speed * period
        self.scan_pub = self.create_publisher(LaserScan, names.SCAN_TOPIC, LOCKSTEP_QOS)
        self.odom_pub = self.create_publisher(Odometry, names.ODOM_TOPIC, LOCKSTEP_QOS)
        self.create_subscription(PoseStamped, names.GOAL_TOPIC, self._on_goal, LOCKSTEP_QOS)
        self.create_timer(period, self._tick)
        x, y = self.position + self.world.origin
        self.get_logger().info(
            f"flying in '{spec}' from ({x:.2f}, {y:.2f}) m: publishing a scan on "
            f"'{self.resolve_topic_name(names.SCAN_TOPIC)}' and odometry on "
            f"'{self.resolve_topic_name(names.ODOM_TOPIC)}' every {period:g} s; waiting for goals on "
            f"'{self.resolve_topic_name(names.GOAL_TOPIC)}' (flown at "
            f"{self.speed:g} m/s, e.g. from mapper_node mode:=live)")

    def _on_goal(self, msg: PoseStamped) -> None:
        self.goal = np.array([msg.pose.position.x, msg.pose.position.y]) - self.world.origin
        self.yaw = yaw_of(msg.pose)

    def _tick(self) -> None:
        if self.goal is not None:
            self._fly()
        header = Header(stamp=self.get_clock().now().to_msg(), frame_id=names.FRAME_ID)
        x, y = self.position + self.world.origin
        odometry = Odometry(header=header, child_frame_id="base_link")
        odometry.pose.pose = pose_message(float(x), float(y), self.yaw)
        self.odom_pub.publish(odometry)
        self.scan_pub.publish(self._scan(header))

    def _fly(self) -> None:
        """One scan period towards the goal, unless that comes closer to the true world than the robot may."""
        offset = self.goal - self.position
        distance = float(np.hypot(*offset))
        target = self.goal if distance <= self.step_m else self.position + offset / distance * self.step_m
        length = float(np.hypot(*(target - self.position)))
        samples = max(2, int(math.ceil(length * PATH_SAMPLES_PER_M)) + 1)
        if raycast.path_clearance(self.truth.clearance, self.world.resolution, *self.position, *target,
                                  samples) < self.needed:
            self.goal = None  # blocked: it stops where it is, as a controller would
            return
        self.position = target
        if distance <= self.step_m:
            self.goal = None

    def _scan(self, header: Header) -> LaserScan:
        increment = 2.0 * math.pi / RAYS
        angles = self.yaw - math.pi + np.arange(RAYS) * increment
        ranges, hits = np.empty(RAYS), np.empty(RAYS, dtype=bool)
        raycast.simulate_scan(self.world.occupied, self.world.resolution, *self.position, angles, self.max_range,
                              np.zeros(RAYS), np.ones((3, RAYS)), 0.0, 0.0, 0.0, ranges, hits)
        ranges = np.where(hits, ranges, np.inf)
        return LaserScan(header=header, angle_min=-math.pi, angle_max=-math.pi + (RAYS - 1) * increment,
                         angle_increment=increment, range_min=0.05, range_max=self.max_range,
                         ranges=ranges.astype(np.float32).tolist())


def main(args: list[str] | None = None) -> int:
    return spin_node(SimRobotNode, args)


if __name__ == "__main__":
    sys.exit(main())
