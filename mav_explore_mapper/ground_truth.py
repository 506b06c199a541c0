"""What is derived once per true world: where the robot can be, and which part of the world counts for coverage.

The world is taken at its own resolution (a map's pixels): clearance and collisions come from an exact distance
field of its cells, so a door as wide as the map draws it is as wide for the robot. Only the robot's knowledge
lives on the mapper's voxels. Two coverage regions are computed on those voxels:

- observable: the free space the robot can observe from where it can go: voxels holding a free cell that the
  nearest place of the navigable region (the largest region where the robot's radius plus margin fits) sees,
  in a straight line within the sensor's range. (Cells seen only from farther places, such as the depth of a
  corridor too narrow to enter, are left out: the figure errs towards what every exploration can reach.)
- connected: every voxel holding a free cell connected to the navigable region, seen or not (the older, harsher
  figure: it also counts rooms behind gaps too narrow for the robot).
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from mav_explore_mapper import raycast
from mav_explore_mapper.config import MapperConfig
from mav_explore_mapper.worlds import World



class GroundTruth:
    def __init__(self, world: World, config: MapperConfig):
        if world.resolution > config.resolution + 1e-9:
            raise ValueError(f"world '{world.spec}' is at {world.resolution} m, coarser than the mapper's "
                             f"{config.resolution} m voxels")
        self.world = world
        res = world.resolution
        free = np.ascontiguousarray(~world.occupied, dtype=np.uint8)
        distance = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * res
        # Distance from a cell centre to the nearest blocked cell's edge (its centre less half a cell).
        self.clearance = np.maximum(distance - 0.5 * res, 0.0).astype(np.float64)
        needed = config.robot_radius + config.collision_margin
        traversable = (self.clearance >= needed).astype(np.uint8)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(traversable, connectivity=4)
        if count < 2:
            raise ValueError(f"world '{world.spec}' has no place where a robot of radius "
                             f"{config.robot_radius} m fits")
        largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        navigable = labels == largest
        self.spawn_cells = np.argwhere(navigable)  # (row, column) of the world grid

        rows, cols = world.shape
        self.voxel_shape = (int(math.ceil(rows * res / config.resolution - 1e-9)),
                            int(math.ceil(cols * res / config.resolution - 1e-9)))
        _, free_labels = cv2.connectedComponents(free, connectivity=4)
        r, c = self.spawn_cells[0]
        connected_cells = free_labels == free_labels[r, c]
        connected = self._to_voxels(connected_cells, config.resolution)

        # The nearest navigable cell of every cell (OpenCV labels each zero pixel and gives every pixel the label
        # of its nearest one), then one short line of sight per free cell.
        _, nearest = cv2.distanceTransformWithLabels((~navigable).astype(np.uint8), cv2.DIST_L2, 5,
                                                     labelType=cv2.DIST_LABEL_PIXEL)
        label_r, label_c = np.zeros(int(nearest.max()) + 1, np.intp), np.zeros(int(nearest.max()) + 1, np.intp)
        label_r[nearest[navigable]], label_c[nearest[navigable]] = self.spawn_cells[:, 0], self.spawn_cells[:, 1]
        cells_r, cells_c = np.nonzero(connected_cells)
        labels = nearest[cells_r, cells_c]
        observable = np.zeros(self.voxel_shape, dtype=np.bool_)
        raycast.mark_in_sight(world.occupied, cells_r, cells_c, label_r[labels], label_c[labels],
                              config.max_range / res, res / config.resolution, observable)
        self.region = (observable * raycast.OBSERVABLE + connected * raycast.CONNECTED).astype(np.uint8)
        self.observable_count = int(observable.sum())
        self.connected_count = int(connected.sum())

    def _to_voxels(self, cells: np.ndarray, voxel_size: float) -> np.ndarray:
        """Voxels holding at least one of the world's `cells` (each cell belongs to the voxel of its centre)."""
        scale = self.world.resolution / voxel_size
        rows, cols = np.nonzero(cells)
        voxels = np.zeros(self.voxel_shape, dtype=np.bool_)
        voxels[((rows + 0.5) * scale).astype(np.intp), ((cols + 0.5) * scale).astype(np.intp)] = True
        return voxels
