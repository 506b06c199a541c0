"""mapper_node: the mapper core on ROS, lockstep by step id (see the mapper contract in DESIGN.md).

Simulation mode answers every `action` with one `step_result` (and the same facts on the standard topics for
other stacks). Live mode integrates another stack's `scan` at `odom` poses instead, turns actions into `goal`
poses for the robot's own controller, and answers with a step_result after each integrated scan.
"""
from __future__ import annotations

import dataclasses
import math
import sys

import numpy as np
from geometry_msgs.msg import PoseStamped
from mav_explore_msgs.msg import ActionCommand, LocalMap, StepResult
from mav_explore_msgs.srv import ResetEpisode
from nav_msgs.msg import OccupancyGrid, Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Bool, Header, UInt32

from mav_explore_mapper import ros_messages as conv
from mav_explore_mapper.config import MapperConfig, check_setting, settings
from mav_explore_mapper.mapper import ACTION_DIRECTIONS, CommandError, Mapper, StepOutput, check_scan_layout
from mav_explore_mapper.ros_node import StartupError, declare, spin_node
from mav_explore_mapper.worlds import WorldSpecError, make_world

# Deep enough that a recorder (a reliable reader) may fall 100 messages behind without losing any.
LOCKSTEP_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
MAP_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class MapperNode(Node):
    def __init__(self) -> None:
        super().__init__("mapper_node")
        for name, spec in settings().items():
            declare(self, name, spec.default, spec.metadata["description"], spec.metadata["low"],
                    spec.metadata["high"])
        self.mode = declare(self, "mode", "sim", "'sim': simulated world and sensor; 'live': scan + odom input")
        self.world_spec = declare(self, "world", "primitives:seed=0",
                                  "world spec: primitives:seed=N, rooms:seed=N or map:PATH.yaml")
        self.next_seed = declare(self, "seed", 0, "seed of the first episode; later resets count up", 0, 2**31 - 1)
        map_period = declare(self, "map_period", 1.0, "seconds between publications of the whole map", 0.05, 60.0)
        live_size = (declare(self, "live_width", 100.0, "live map extent along x in metres", 1.0, 2000.0),
                     declare(self, "live_height", 100.0, "live map extent along y in metres", 1.0, 2000.0))
        live_origin = (declare(self, "live_origin_x", -50.0, "x of the live map's corner", -1e6, 1e6),
                       declare(self, "live_origin_y", -50.0, "y of the live map's corner", -1e6, 1e6))
        if self.mode not in ("sim", "live"):
            raise StartupError(f"parameter 'mode' must be 'sim' or 'live', got '{self.mode}'")
        try:
            self.mapper = Mapper(self._config_from_parameters())
        except ValueError as exc:
            raise StartupError(str(exc)) from exc
        self.add_on_set_parameters_callback(self._check_parameter_change)

        self.step_pub = self.create_publisher(StepResult, "step_result", LOCKSTEP_QOS)
        self.submap_pub = self.create_publisher(LocalMap, "esdf_submap", LOCKSTEP_QOS)
        self.new_voxels_pub = self.create_publisher(UInt32, "new_voxels", LOCKSTEP_QOS)
        self.collision_pub = self.create_publisher(Bool, "collision", LOCKSTEP_QOS)
        self.pose_pub = self.create_publisher(PoseStamped, "pose", LOCKSTEP_QOS)
        self.map_pub = self.create_publisher(OccupancyGrid, "map", MAP_QOS)
        self.create_subscription(ActionCommand, "action", self._on_action, LOCKSTEP_QOS)
        self.create_service(ResetEpisode, "reset", self._on_reset)
        self.create_timer(map_period, self._publish_map)
        self._map_dirty = False
        self._last_step_id = 0

        if self.mode == "live":
            self.mapper.start_live(*live_size, live_origin)
            self.goal_pub = self.create_publisher(PoseStamped, "goal", LOCKSTEP_QOS)
            self.create_subscription(Odometry, "odom", self._on_odom, qos_profile_sensor_data)
            self.create_subscription(LaserScan, "scan", self._on_scan, qos_profile_sensor_data)
            self._odom: Odometry | None = None
        else:
            try:
                self.mapper.set_world(make_world(self.world_spec, self.mapper.config.resolution))
            except (WorldSpecError, ValueError) as exc:
                raise StartupError(f"parameter 'world': {exc}") from exc
            self._publish(self._reset_episode(self._take_seed(-1)))
        self.get_logger().info(f"mapper ready ({self.mode}, world '{self.world_spec}')")

    # ------------------------------------------------------------------------------------------------ parameters
    def _config_from_parameters(self) -> MapperConfig:
        return MapperConfig(**{name: self.get_parameter(name).value for name in settings()})

    def _check_parameter_change(self, parameters) -> SetParametersResult:
        """Refuse values outside their range; accepted mapper settings take effect at the next reset."""
        changes = {}
        for parameter in parameters:
            if parameter.name in settings():
                try:
                    check_setting(parameter.name, parameter.value)
                except ValueError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
                changes[parameter.name] = parameter.value
        try:
            dataclasses.replace(self.mapper.config, **changes)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    # --------------------------------------------------------------------------------------------------- episodes
    def _take_seed(self, requested: int) -> int:
        if requested >= 0:
            return int(requested)
        seed, self.next_seed = self.next_seed, self.next_seed + 1
        return seed

    def _reset_episode(self, seed: int) -> StepOutput:
        self.mapper.reconfigure(self._config_from_parameters())  # accepted parameter changes apply here
        self._last_step_id = 0
        return self.mapper.reset(seed)

    def _on_reset(self, request: ResetEpisode.Request, response: ResetEpisode.Response) -> ResetEpisode.Response:
        if self.mode == "live":
            response.success, response.message = False, "reset is not available in live mode"
            return response
        if request.world:
            try:
                world = make_world(request.world, self.mapper.config.resolution)
                self.mapper.set_world(world)
            except (WorldSpecError, ValueError) as exc:
                response.success, response.message = False, f"world '{request.world}' refused: {exc}"
                self.get_logger().error(response.message)
                return response
            self.world_spec = request.world
        seed = self._take_seed(request.seed)
        output = self._reset_episode(seed)
        response.initial = self._publish(output)
        response.success, response.message = True, f"episode {self.mapper.episode_id}, seed {seed}"
        return response

    # ----------------------------------------------------------------------------------------------------- steps
    def _on_action(self, msg: ActionCommand) -> None:
        try:
            if msg.step_id <= self._last_step_id:
                raise CommandError(f"step_id {msg.step_id} is not after the last answered step {self._last_step_id}")
            length = self.mapper.validate_command(int(msg.action), float(msg.magnitude))
            if self.mode == "live":
                self._send_goal(int(msg.action), length)
                self._last_step_id = self.mapper.step_id = msg.step_id
                return
            output = self.mapper.step(int(msg.action), float(msg.magnitude), step_id=msg.step_id)
        except CommandError as exc:
            self._refuse(msg.step_id, str(exc))
            return
        self._last_step_id = msg.step_id
        self._publish(output)

    def _refuse(self, step_id: int, error: str) -> None:
        self.get_logger().warning(f"command {step_id} refused: {error}")
        self.step_pub.publish(conv.error_result_message(step_id, self.mapper.episode_id, error, self.mapper.pose,
                                                        self.mapper.known_voxels, self._header()))

    def _header(self) -> Header:
        return Header(stamp=self.get_clock().now().to_msg(), frame_id=conv.FRAME_ID)

    def _publish(self, output: StepOutput) -> StepResult:
        header = self._header()
        result = conv.step_result_message(output, self.mapper.episode_id, self.mapper.config.resolution, header)
        self.step_pub.publish(result)
        self.submap_pub.publish(result.submap)
        self.new_voxels_pub.publish(UInt32(data=result.new_voxels))
        self.collision_pub.publish(Bool(data=result.collision))
        self.pose_pub.publish(PoseStamped(header=header, pose=result.pose))
        self._map_dirty = True
        return result

    def _publish_map(self) -> None:
        if self._map_dirty:
            state, origin = self.mapper.known_map()
            self.map_pub.publish(conv.occupancy_grid_message(state, origin, self.mapper.config.resolution,
                                                             self._header()))
            self._map_dirty = False

    # -------------------------------------------------------------------------------------------------- live mode
    def _send_goal(self, action: int, length: float) -> None:
        x, y, yaw = self.mapper.pose
        dx, dy = ACTION_DIRECTIONS[action] * length
        self.goal_pub.publish(conv.pose_stamped_message((x + dx, y + dy, math.atan2(dy, dx)), self._header()))

    def _on_odom(self, msg: Odometry) -> None:
        self._odom = msg

    def _on_scan(self, msg: LaserScan) -> None:
        if self._odom is None:
            self.get_logger().warning("scan before any odom: not integrated", throttle_duration_sec=5.0)
            return
        pose = self._odom.pose.pose
        try:
            check_scan_layout(len(msg.ranges), len(msg.intensities), msg.angle_min, msg.angle_max,
                              msg.angle_increment)
            output = self.mapper.integrate_scan(
                pose.position.x, pose.position.y, conv.yaw_of(pose), np.asarray(msg.ranges, dtype=np.float64),
                msg.angle_min, msg.angle_increment, msg.range_min, msg.range_max)
        except CommandError as exc:
            self._refuse(self._last_step_id, f"scan refused: {exc}")
            return
        self._publish(output)


def main(args: list[str] | None = None) -> int:
    return spin_node(MapperNode, args)


if __name__ == "__main__":
    sys.exit(main())
