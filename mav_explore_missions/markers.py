"""What explore_node shows of a mission, for RViz or Foxglove: the robot's path (nav_msgs/Path) and the frontiers
and the current plan (visualization_msgs/MarkerArray)."""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import Path
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from mav_explore_mapper.known_map import KnownMap
from mav_explore_mapper.ros_messages import pose_message
from mav_explore_missions.mission import Mission
from mav_explore_planning.frontiers import frontier_mask
from mav_explore_planning.lattice import moved


def path_message(path, header: Header) -> Path:
    """The robot's path ((x, y) after every step) as a nav_msgs/Path."""
    return Path(header=header, poses=[PoseStamped(header=header, pose=pose_message(x, y, 0.0)) for x, y in path])


def mission_markers(mission: Mission, known: KnownMap, header: Header) -> MarkerArray:
    """The frontiers of the known map and the plan being flown (the global plan, or the frontier agent's)."""
    rows, cols = np.nonzero(frontier_mask(known.grid))
    frontiers = Marker(header=header, ns="frontiers", id=0, type=Marker.CUBE_LIST, action=Marker.ADD)
    frontiers.scale.x = frontiers.scale.y = frontiers.scale.z = known.resolution
    frontiers.color = ColorRGBA(r=1.0, g=0.2, b=0.2, a=0.8)
    frontiers.points = [Point(x=known.origin[0] + (c + 0.5) * known.resolution,
                              y=known.origin[1] + (r + 0.5) * known.resolution) for r, c in zip(rows, cols)]
    plan = Marker(header=header, ns="plan", id=1, type=Marker.LINE_STRIP, action=Marker.ADD)
    plan.scale.x = 0.05
    plan.color = ColorRGBA(r=0.1, g=0.4, b=1.0, a=1.0)
    flown = mission.plan or getattr(mission.agent, "plan", None)  # the global plan, or the frontier agent's
    if flown is not None:
        position = mission.position
        points = [position]
        for move in flown.moves:
            position = moved(position, move)
            points.append(position)
        plan.points = [Point(x=float(x), y=float(y)) for x, y in points]
    else:
        plan.action = Marker.DELETE
    return MarkerArray(markers=[frontiers, plan])
