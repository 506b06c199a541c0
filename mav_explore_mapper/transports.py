"""How the environment reaches the mapper: in-process (fast training; LocalTransport) or over ROS (a running
mapper_node; ros_transport.RosTransport).

Both run the same mapper core and answer with the core's StepOutput, so the environment has one code path and a
policy trained in-process meets the same observations over ROS. A submap describes itself (resolution, size,
truncation); the environment's observation space is built for one such description (`config`), and an answer
that does not fit it is refused naming the field and both values.
"""
from __future__ import annotations

import math

from mav_explore_mapper.commands import StepOutput
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.known_map import KnownMap
from mav_explore_mapper.simulation import SimulatedMapper
from mav_explore_mapper.worlds import World, make_world


def check_submap(output: StepOutput, expected: MapperConfig, where: str) -> StepOutput:
    """`output` if its submap is what `expected` describes; ValueError naming the field and both values."""
    rows, cols = output.esdf.shape
    for field, got, wanted in (("width", cols, expected.submap_size), ("height", rows, expected.submap_size),
                               ("resolution", output.resolution, expected.resolution),
                               ("max_distance", output.max_distance, expected.esdf_max_distance)):
        if not math.isclose(got, wanted, rel_tol=1e-6):
            raise ValueError(f"answer on {where}: submap {field} is {got:g}, the environment was built for "
                             f"{wanted:g} (pass mapper_config matching the mapper_node's parameters)")
    return output


class LocalTransport:
    """The mapper core in this process; worlds are built once per spec and kept."""

    def __init__(self, mapper_config: MapperConfig | None = None):
        self.mapper = SimulatedMapper(mapper_config)
        self.config = self.mapper.config
        self._worlds: dict[str, World] = {}

    def reset(self, seed: int, world: str) -> StepOutput:
        if world not in self._worlds:
            self._worlds = {world: make_world(world, self.config.resolution)}  # keep one: worlds can be large
        return self.mapper.reset(seed, self._worlds[world])

    def step(self, action: int, magnitude: float = 0.0) -> StepOutput:
        """`magnitude` 0: the configured move length."""
        return self.mapper.step(action, magnitude)

    def known_map(self):
        """The whole known map (known_map.KnownMap), for what plans on it: the teacher, the mission's hand-over."""
        grid, origin = self.mapper.known_map()
        return KnownMap(grid, tuple(origin), self.config.resolution)

    def close(self) -> None:
        self._worlds.clear()
