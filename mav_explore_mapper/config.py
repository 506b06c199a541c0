"""The mapper's settings, each with its description and allowed range, declared once.

The ROS node declares its parameters from these fields, and both refuse a value outside its range with a
message that names the parameter.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from mav_explore_ros import settings as _settings
from mav_explore_ros.settings import setting


@dataclass(frozen=True)
class MapperConfig:
    resolution: float = setting(0.2, "voxel size in metres", 0.05, 1.0)
    submap_size: int = setting(128, "cells along each side of the local submap", 16, 512)
    esdf_max_distance: float = setting(2.0, "ESDF truncation distance in metres", 0.2, 10.0)
    robot_radius: float = setting(0.3, "robot radius in metres", 0.05, 2.0)
    collision_margin: float = setting(0.05, "extra clearance in metres below which a move is a collision", 0.0, 1.0)
    step_size: float = setting(0.5, "default move length in metres (an action's magnitude 0)", 0.05, 5.0)
    max_step_size: float = setting(2.0, "longest move an action may ask for, in metres", 0.05, 10.0)
    fov_deg: float = setting(100.0, "depth camera field of view in degrees (360 = lidar)", 1.0, 360.0)
    rays: int = setting(352, "rays of the depth slice", 1, 4096)
    max_range: float = setting(6.0, "sensor range in metres", 0.5, 50.0)
    range_noise_std: float = setting(0.05, "standard deviation of range noise in metres", 0.0, 1.0)
    dropout_prob: float = setting(0.02, "probability that a ray returns nothing", 0.0, 1.0)
    spurious_prob: float = setting(0.01, "probability that a ray returns at a random shorter range", 0.0, 1.0)
    log_odds_hit: float = setting(0.85, "log-odds added to a cell where a ray ends on a return", 0.01, 10.0)
    log_odds_miss: float = setting(-0.4, "log-odds added to a cell a ray passes through", -10.0, -0.01)
    log_odds_clamp: float = setting(3.5, "log-odds are kept within +-this value", 0.1, 50.0)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            check_setting(f.name, getattr(self, f.name))
        if self.step_size > self.max_step_size:
            raise ValueError(f"step_size {self.step_size} must not exceed max_step_size {self.max_step_size}")

    @property
    def fov(self) -> float:
        return math.radians(self.fov_deg)

    def replace(self, **changes: Any) -> "MapperConfig":
        return dataclasses.replace(self, **changes)


def settings() -> dict[str, dataclasses.Field]:
    return _settings.settings_of(MapperConfig)


def check_setting(name: str, value: Any) -> None:
    """Raise ValueError naming the setting and its range when `value` is not allowed."""
    spec = settings().get(name)
    if spec is None:
        raise ValueError(f"unknown mapper parameter '{name}'")
    _settings.check_setting(spec, value, "parameter")
