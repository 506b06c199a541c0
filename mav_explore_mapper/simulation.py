"""The simulated mapper: a robot in a true world, its noisy depth sensor, and the occupancy map it builds. Each
move is checked against the world (a collision warning leaves the robot where it was), the robot's footprint and
a scan facing the move are integrated, and the answer is the core's StepOutput. Plain numpy/OpenCV/numba, no ROS.
"""
from __future__ import annotations

import math

import numpy as np

from mav_explore_mapper import raycast
from mav_explore_mapper.commands import ACTION_DIRECTIONS, ACTION_YAWS, CommandError, StepOutput, move_length, \
    next_step_id
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.ground_truth import GroundTruth
from mav_explore_mapper.occupancy_map import OccupancyMap
from mav_explore_mapper.worlds import World, make_world

# Samples per metre when checking a move against the true world's clearance.
PATH_SAMPLES_PER_M = 20


def sensor_offsets(config: MapperConfig) -> np.ndarray:
    """Ray directions relative to the heading: a fan over the field of view, or a full circle for a lidar."""
    if config.fov_deg >= 360.0:
        return np.arange(config.rays) / config.rays * 2.0 * math.pi - math.pi
    if config.rays == 1:
        return np.zeros(1)
    return np.linspace(-0.5, 0.5, config.rays) * config.fov


class SimulatedMapper:
    """One robot mapping one world at a time. `reset` starts an episode; `step` answers one move."""

    def __init__(self, config: MapperConfig | None = None, first_seed: int = 0):
        self.config = config or MapperConfig()
        self.truth: GroundTruth | None = None
        self.map: OccupancyMap | None = None
        self.next_seed = first_seed  # what reset(seed=-1) takes; counts up
        self.episode_id = 0
        self.step_id = 0
        self.seed = -1  # of the current episode
        self._position: np.ndarray | None = None  # metres from the world grid's corner; None before any episode
        self._yaw = 0.0
        self._rng = np.random.default_rng(0)
        self._ray_offsets = sensor_offsets(self.config)

    # ----------------------------------------------------------------------------------------------------- episodes
    def set_world(self, world: World) -> None:
        """Take a world for the next episodes (what is derived from it is computed once per world object)."""
        if self.truth is None or self.truth.world is not world:
            self.truth = GroundTruth(world, self.config)

    def reconfigure(self, config: MapperConfig) -> None:
        """New settings, applied from the next reset on: the episode count and the world stay (a generated world
        is rebuilt when the voxel size changed; what is derived from it follows the new robot and sensor)."""
        if config == self.config:
            return
        world = self.truth.world if self.truth is not None else None
        resolution_changed = config.resolution != self.config.resolution
        self.config, self._ray_offsets, self.truth = config, sensor_offsets(config), None
        if world is not None:
            regenerate = resolution_changed and not world.spec.startswith("map:")
            self.set_world(make_world(world.spec, config.resolution) if regenerate or
                           world.resolution > config.resolution else world)

    def take_seed(self, requested: int) -> int:
        """`requested` when it is >= 0, else the next seed of the sequence."""
        if requested >= 0:
            return int(requested)
        seed, self.next_seed = self.next_seed, self.next_seed + 1
        return seed

    def reset(self, seed: int = -1, world: World | None = None,
              spawn: tuple[float, float] | None = None) -> StepOutput:
        """New episode: forget the map, spawn at a random place of the navigable region (or at `spawn`, world
        frame), take a first scan. A seed of -1 takes the next one of the sequence."""
        if world is not None:
            self.set_world(world)
        if self.truth is None:
            raise ValueError("the mapper has no world yet")
        self.seed = self.take_seed(seed)
        self._rng = np.random.default_rng(self.seed)
        truth, res = self.truth, self.truth.world.resolution
        if spawn is None:
            r, c = truth.spawn_cells[self._rng.integers(len(truth.spawn_cells))]
            position = np.array([(c + 0.5) * res, (r + 0.5) * res])
        else:
            position = np.array(spawn, dtype=np.float64) - truth.world.origin
            clearance = raycast.path_clearance(truth.clearance, res, *position, *position, 1)
            needed = self.config.robot_radius + self.config.collision_margin
            if clearance < needed:
                raise ValueError(f"spawn {tuple(spawn)} has {clearance:.2f} m clearance, the robot needs "
                                 f"{needed:.2f} m")
        self.map = OccupancyMap(self.config, truth.voxel_shape, truth.world.origin, truth.region)
        self._position = position
        self._yaw = ACTION_YAWS[int(self._rng.integers(4))]
        self.episode_id += 1
        self.step_id = 0
        counters = raycast.new_counters()
        self.map.sweep(self._position, self._position, counters)
        self._scan(counters)
        return self._finish(counters, collision=False)

    # ----------------------------------------------------------------------------------------------------- stepping
    def check_command(self, action: int, magnitude: float = 0.0, step_id: int | None = None) -> tuple[float, int]:
        """(move length, step id) of a command, or CommandError saying why it is refused."""
        if self._position is None:
            raise CommandError("no episode: call reset first")
        return move_length(self.config, action, magnitude), next_step_id(step_id, self.step_id)

    def step(self, action: int, magnitude: float = 0.0, step_id: int | None = None) -> StepOutput:
        """Move (unless the move collides), sweep the footprint, scan in the direction of the move, integrate.

        `step_id` (default: the next one) must come after the last answered step of the episode."""
        length, step_id = self.check_command(action, magnitude, step_id)
        action = int(action)
        target = self._position + ACTION_DIRECTIONS[action] * length
        samples = max(2, int(math.ceil(length * PATH_SAMPLES_PER_M)) + 1)
        clearance = raycast.path_clearance(self.truth.clearance, self.truth.world.resolution,
                                           self._position[0], self._position[1], target[0], target[1], samples)
        collision = clearance < self.config.robot_radius + self.config.collision_margin
        self._yaw = ACTION_YAWS[action]
        counters = raycast.new_counters()
        if not collision:
            self.map.sweep(self._position, target, counters)
            self._position = target
        self._scan(counters)
        self.step_id = step_id
        return self._finish(counters, collision=bool(collision))

    def _scan(self, counters: np.ndarray) -> None:
        """Simulate the depth slice against the true world, add its noise, integrate it."""
        cfg = self.config
        angles = self._yaw + self._ray_offsets
        ranges, hits = np.empty(angles.size), np.empty(angles.size, dtype=bool)
        raycast.simulate_scan(self.truth.world.occupied, self.truth.world.resolution, self._position[0],
                              self._position[1], angles, cfg.max_range, self._rng.standard_normal(angles.size),
                              self._rng.random((3, angles.size)), cfg.range_noise_std, cfg.spurious_prob,
                              cfg.dropout_prob, ranges, hits)
        self.map.integrate(self._position, angles, ranges, hits, counters)

    def _finish(self, counters: np.ndarray, collision: bool) -> StepOutput:
        new_voxels = self.map.finish(counters)
        esdf, occupancy, origin = self.map.submap(self._position)
        truth = self.truth
        return StepOutput(
            step_id=self.step_id, esdf=esdf, occupancy=occupancy, submap_origin=origin,
            resolution=self.config.resolution, max_distance=self.config.esdf_max_distance,
            new_voxels=new_voxels, collision=collision, pose=self.pose, known_voxels=self.map.known_voxels,
            coverage=self.map.covered_voxels / truth.observable_count,
            coverage_connected=self.map.connected_voxels / truth.connected_count)

    # ------------------------------------------------------------------------------------------------------ outputs
    @property
    def pose(self) -> tuple[float, float, float]:
        ox, oy = self.truth.world.origin
        return (ox + float(self._position[0]), oy + float(self._position[1]), self._yaw)

    def known_map(self) -> tuple[np.ndarray, tuple[float, float]]:
        """The occupancy of the whole world (voxels, without the margin) and its corner's position."""
        return self.map.known_map(), self.map.origin
