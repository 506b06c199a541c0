"""mapper_node: the mapper core on ROS, lockstep by step id (see the mapper contract in DESIGN.md).

Simulation mode answers every `action` with one `step_result` (and the same facts on the standard topics for
other stacks). Live mode integrates another stack's `scan` at the `odom` pose of the scan's stamp instead (a
scan waits for the odometry to reach its stamp), turns actions into `goal` poses for the robot's own controller,
and answers with a step_result after each integrated scan.

Parameters: the mapper's settings, `world` and `seed` apply from the next reset on, `map_period` and
`live_max_jump` at once; `mode` and the live map's extent are read-only (ROS refuses a change, naming them).
"""
from __future__ import annotations

import collections
import sys

import numpy as np
from geometry_msgs.msg import PoseStamped
from mav_explore_msgs.msg import ActionCommand, LocalMap, StepResult
from mav_explore_msgs.srv import ResetEpisode
from nav_msgs.msg import OccupancyGrid, Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Bool, Header, UInt32

from mav_explore_mapper import interface as names
from mav_explore_mapper import ros_messages as conv
from mav_explore_mapper.commands import CommandError, StepOutput
from mav_explore_mapper.config import MapperConfig, check_setting, settings
from mav_explore_mapper.interface import LOCKSTEP_QOS, MAP_QOS
from mav_explore_mapper.live import LiveMapper, OdometryTrack
from mav_explore_mapper.simulation import SimulatedMapper
from mav_explore_mapper.worlds import World, WorldSpecError, make_world
from mav_explore_ros.runtime import StartupError, declare, declare_settings, spin_node

# A world spec that cannot be built is refused with these (a spec over the cell limit is a WorldSpecError; the
# MemoryError is for a machine that has less memory than the limit assumes).
WORLD_ERRORS = (WorldSpecError, ValueError, MemoryError)
WAITING_SCANS = 50  # scans held until the odometry reaches their stamps (a second of a 50 Hz laser)
# Answers to resets with a request id, kept so that a request sent again (its client had no answer in time: the
# node was building a world) gets the same answer and starts no second episode; several clients may interleave.
RESET_ANSWERS_KEPT = 32


def build_world(spec: str, resolution: float) -> World:
    try:
        return make_world(spec, resolution)
    except MemoryError as exc:
        raise WorldSpecError(f"world '{spec}' does not fit in this machine's memory") from exc


class MapperNode(Node):
    def __init__(self) -> None:
        super().__init__("mapper_node")
        self.mode = declare(self, "mode", "sim", "'sim': simulated world and sensor; 'live': scan + odom input")
        if self.mode not in ("sim", "live"):
            raise StartupError(f"parameter 'mode' must be 'sim' or 'live', got '{self.mode}'")
        simulated = self.mode == "sim"
        mapper_settings = declare_settings(self, MapperConfig, dynamic=settings() if simulated else ())
        world_spec = declare(self, "world", "primitives:seed=0",
                             "world spec (primitives:seed=N, rooms:seed=N or map:PATH.yaml); from the next reset on",
                             dynamic=True)
        seed = declare(self, "seed", 0, "seed of the next episode; later resets count up", 0, 2**31 - 1,
                       dynamic=True)
        map_period = declare(self, "map_period", 1.0, "seconds between publications of the whole map", 0.05, 60.0,
                             dynamic=True)
        live_size = (declare(self, "live_width", 100.0, "live map extent along x in metres", 1.0, 2000.0),
                     declare(self, "live_height", 100.0, "live map extent along y in metres", 1.0, 2000.0))
        live_origin = (declare(self, "live_origin_x", -50.0, "x of the live map's corner", -1e6, 1e6),
                       declare(self, "live_origin_y", -50.0, "y of the live map's corner", -1e6, 1e6))
        max_jump = declare(self, "live_max_jump", 1.0, "odometry jumps longer than this (metres) are not swept "
                           "as free footprint (a relocalisation)", 0.0, 1e6, dynamic=True)
        try:
            config = MapperConfig(**mapper_settings)
        except ValueError as exc:
            raise StartupError(str(exc)) from exc
        self._pending_config: MapperConfig | None = None
        self._pending_world: World | None = None
        self.add_on_set_parameters_callback(self._on_parameter_change)

        self.step_pub = self.create_publisher(StepResult, names.STEP_RESULT_TOPIC, LOCKSTEP_QOS)
        self.submap_pub = self.create_publisher(LocalMap, names.SUBMAP_TOPIC, LOCKSTEP_QOS)
        self.new_voxels_pub = self.create_publisher(UInt32, names.NEW_VOXELS_TOPIC, LOCKSTEP_QOS)
        self.collision_pub = self.create_publisher(Bool, names.COLLISION_TOPIC, LOCKSTEP_QOS)
        self.pose_pub = self.create_publisher(PoseStamped, names.POSE_TOPIC, LOCKSTEP_QOS)
        self.map_pub = self.create_publisher(OccupancyGrid, names.MAP_TOPIC, MAP_QOS)
        self.create_subscription(ActionCommand, names.ACTION_TOPIC, self._on_action, LOCKSTEP_QOS)
        self.create_service(ResetEpisode, names.RESET_SERVICE, self._on_reset)
        self._map_timer = self.create_timer(map_period, self._publish_map)
        self._map_dirty = False
        self._reset_answers: collections.OrderedDict[int, ResetEpisode.Response] = collections.OrderedDict()

        if simulated:
            self.mapper = SimulatedMapper(config, first_seed=seed)
            try:
                self.mapper.set_world(build_world(world_spec, config.resolution))
            except WORLD_ERRORS as exc:
                raise StartupError(f"parameter 'world': {exc}") from exc
            self.world_spec = world_spec
            self._publish(self.mapper.reset())
        else:
            self.mapper = LiveMapper(config, *live_size, live_origin, max_jump)
            self.goal_pub = self.create_publisher(PoseStamped, names.GOAL_TOPIC, LOCKSTEP_QOS)
            self.create_subscription(Odometry, names.ODOM_TOPIC, self._on_odom, qos_profile_sensor_data)
            self.create_subscription(LaserScan, names.SCAN_TOPIC, self._on_scan, qos_profile_sensor_data)
            self._odometry = OdometryTrack()
            self._waiting_scans: collections.deque[LaserScan] = collections.deque()
            self.world_spec = ""
        self.get_logger().info(f"mapper ready ({self.mode}{', world ' + repr(self.world_spec) if simulated else ''})")

    # ------------------------------------------------------------------------------------------------ parameters
    def _on_parameter_change(self, parameters) -> SetParametersResult:
        """Check every change before any is taken; read-only parameters never reach here (ROS refuses them)."""
        values = {p.name: p.value for p in parameters}
        changes = {name: value for name, value in values.items() if name in settings()}
        try:
            for name, value in changes.items():
                check_setting(name, value)
            config = self.mapper.config.replace(**changes) if changes else None
            world = (build_world(values["world"], (config or self.mapper.config).resolution)
                     if "world" in values else None)
        except WORLD_ERRORS as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if config is not None:
            self._pending_config = config
        if world is not None:
            self._pending_world, self.world_spec = world, values["world"]
        if "seed" in values:
            self.mapper.next_seed = int(values["seed"])
        if "map_period" in values:
            self.destroy_timer(self._map_timer)
            self._map_timer = self.create_timer(float(values["map_period"]), self._publish_map)
        if "live_max_jump" in values:
            self.mapper.max_jump = float(values["live_max_jump"])
        return SetParametersResult(successful=True)

    # --------------------------------------------------------------------------------------------------- episodes
    def _on_reset(self, request: ResetEpisode.Request, response: ResetEpisode.Response) -> ResetEpisode.Response:
        """A reset; one whose request id was answered before gets that answer again, and nothing changes."""
        if request.request_id and request.request_id in self._reset_answers:
            self.get_logger().debug(f"reset request {request.request_id} sent again: answered as before")
            return self._reset_answers[request.request_id]
        response = self._reset(request, response)
        if request.request_id:
            self._reset_answers[request.request_id] = response
            while len(self._reset_answers) > RESET_ANSWERS_KEPT:
                self._reset_answers.popitem(last=False)
        return response

    def _reset(self, request: ResetEpisode.Request, response: ResetEpisode.Response) -> ResetEpisode.Response:
        if self.mode == "live":
            response.success, response.message = False, "reset is not available in live mode"
            return response
        try:
            if self._pending_config is not None:
                self.mapper.reconfigure(self._pending_config)
                self._pending_config = None
            if request.world:
                self._pending_world = build_world(request.world, self.mapper.config.resolution)
                self.world_spec = request.world
            if self._pending_world is not None:
                self.mapper.set_world(self._pending_world)
                self._pending_world = None
            output = self.mapper.reset(int(request.seed))
        except WORLD_ERRORS as exc:
            response.success, response.message = False, f"world '{request.world or self.world_spec}' refused: {exc}"
            self.get_logger().error(response.message)
            return response
        response.initial = self._publish(output)
        response.success = True
        response.seed, response.world = int(self.mapper.seed), self.world_spec
        response.message = f"episode {self.mapper.episode_id}, seed {self.mapper.seed}, world '{self.world_spec}'"
        return response

    # ----------------------------------------------------------------------------------------------------- steps
    def _on_action(self, msg: ActionCommand) -> None:
        try:
            if self.mode == "live":
                goal = self.mapper.command(int(msg.action), float(msg.magnitude), int(msg.step_id))
                self.goal_pub.publish(conv.pose_stamped_message(goal, self._header()))
                return
            output = self.mapper.step(int(msg.action), float(msg.magnitude), step_id=int(msg.step_id))
        except CommandError as exc:
            self._refuse(msg.step_id, str(exc))
            return
        self._publish(output)

    def _refuse(self, step_id: int, error: str) -> None:
        self.get_logger().warning(f"command {step_id} refused: {error}")
        known = self.mapper.map.known_voxels if self.mapper.map is not None else 0
        self.step_pub.publish(conv.error_result_message(step_id, self.mapper.episode_id, error, self.mapper.pose,
                                                        known, self._header()))

    def _header(self) -> Header:
        return Header(stamp=self.get_clock().now().to_msg(), frame_id=names.FRAME_ID)

    def _publish(self, output: StepOutput) -> StepResult:
        header = self._header()
        result = conv.step_result_message(output, self.mapper.episode_id, header)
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
    def _on_odom(self, msg: Odometry) -> None:
        pose = msg.pose.pose
        self._odometry.add(stamp_ns(msg.header.stamp), pose.position.x, pose.position.y, conv.yaw_of(pose))
        self._integrate_waiting_scans()

    def _on_scan(self, msg: LaserScan) -> None:
        if len(self._waiting_scans) == WAITING_SCANS:
            newest = self._odometry.newest_ns
            self.get_logger().warning(
                f"{WAITING_SCANS} scans wait for odometry at their stamps (the newest scan's is "
                f"{stamp_ns(msg.header.stamp) / 1e9:.3f} s, the newest odometry's "
                f"{'none yet' if newest is None else f'{newest / 1e9:.3f} s'}): the oldest is dropped; do both "
                "come from one clock?", throttle_duration_sec=5.0)
            self._waiting_scans.popleft()
        self._waiting_scans.append(msg)
        self._integrate_waiting_scans()

    def _integrate_waiting_scans(self) -> None:
        """Integrate, in order, the scans whose time the odometry has reached."""
        while self._waiting_scans and not self._odometry.waits_for(stamp_ns(self._waiting_scans[0].header.stamp)):
            self._integrate_scan(self._waiting_scans.popleft())

    def _integrate_scan(self, msg: LaserScan) -> None:
        pose = self._odometry.pose_at(stamp_ns(msg.header.stamp))
        if pose is None:
            self.get_logger().warning(f"a scan older than the odometry kept ({self._odometry.keep_ns / 1e9:g} s): "
                                      "not integrated", throttle_duration_sec=5.0)
            return
        try:
            output = self.mapper.integrate_scan(
                *pose, np.asarray(msg.ranges, dtype=np.float64), msg.angle_min, msg.angle_max,
                msg.angle_increment, msg.range_min, msg.range_max, len(msg.intensities))
        except CommandError as exc:
            self._refuse(self.mapper.step_id, f"scan refused: {exc}")
            return
        if self.mapper.last_jump is not None:
            self.get_logger().warning(f"odometry jumped {self.mapper.last_jump:.2f} m (more than live_max_jump "
                                      f"{self.mapper.max_jump} m): no footprint swept across the jump")
        self._publish(output)


def stamp_ns(stamp) -> int:
    return int(stamp.sec) * 10**9 + int(stamp.nanosec)


def main(args: list[str] | None = None) -> int:
    return spin_node(MapperNode, args)


if __name__ == "__main__":
    sys.exit(main())
